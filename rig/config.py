"""Strict loading of nested dataclasses from YAML mappings.

Every configuration section is a frozen dataclass whose fields carry their type and, where it matters, a valid range
(`bounded(...)`) or a set of choices (`typing.Literal`). `from_mapping` rejects unknown keys, wrong types and
out-of-range values with a `rig.errors.ConfigError` that names the dotted key and what would be valid.
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

from rig.errors import ConfigError

_RANGE = "range"


def bounded(default: Any, lo: float | None = None, hi: float | None = None, *, length: int | None = None) -> Any:
    """A dataclass field whose numeric value (or every element of a tuple value) must lie in [lo, hi].

    Args:
        default: the default value.
        lo, hi: inclusive bounds; None for unbounded.
        length: for tuple fields, the required number of elements.
    """
    meta = {_RANGE: (lo, hi), "length": length}
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple default for sequence fields")
    return dataclasses.field(default=default, metadata=meta)


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (tuple,):
        args = get_args(tp)
        inner = _describe(args[0]) if args else "value"
        return f"a list of {inner}"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp))
    if dataclasses.is_dataclass(tp):
        return "a mapping with keys " + ", ".join(f.name for f in dataclasses.fields(tp))
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def _check_range(key: str, value: float, meta: typing.Mapping[str, Any]) -> None:
    lo, hi = meta.get(_RANGE, (None, None))
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key}: {value!r} is not a finite number")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        lo_s = "-inf" if lo is None else repr(lo)
        hi_s = "inf" if hi is None else repr(hi)
        raise ConfigError(f"{key}: {value!r} is out of range; valid values lie in [{lo_s}, {hi_s}]")


def _convert(key: str, value: Any, tp: Any, meta: typing.Mapping[str, Any]) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, prefix=key)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(f"{key}: {value!r} is not valid; choose one of {', '.join(repr(c) for c in choices)}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(key, value, arg, meta)
            except ConfigError:
                pass
        raise ConfigError(f"{key}: {value!r} is not {_describe(tp)}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected {_describe(tp)}, got {type(value).__name__} {value!r}")
        args = get_args(tp)
        length = meta.get("length")
        if len(args) == 2 and args[1] is Ellipsis:
            elem_types = [args[0]] * len(value)
        else:
            elem_types = list(args)
            length = len(args)
        if length is not None and len(value) != length:
            raise ConfigError(f"{key}: expected {length} elements, got {len(value)}")
        return tuple(_convert(f"{key}[{i}]", v, t, meta) for i, (v, t) in enumerate(zip(value, elem_types)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        _check_range(key, value, meta)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {type(value).__name__} {value!r}")
        _check_range(key, value, meta)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {type(value).__name__} {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {type(value).__name__} {value!r}")
        return value
    raise TypeError(f"{key}: unsupported field type {tp!r}")


def from_mapping(cls: type, data: Any, prefix: str = "") -> Any:
    """Build dataclass `cls` from a mapping, filling defaults for missing keys.

    A section's `validate()` (and `__post_init__`) messages start with a field name relative to the section;
    errors are re-raised with the section's dotted key in front.

    Raises:
        ConfigError: unknown key, wrong type or out-of-range value; the message names the dotted key.
    """
    where = prefix or "scenario"
    if data is None:
        data = {}
    if not isinstance(data, typing.Mapping):
        raise ConfigError(f"{where}: expected a mapping with keys "
                          f"{', '.join(f.name for f in dataclasses.fields(cls))}, "
                            f"got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; valid keys are {', '.join(sorted(fields))}")
    hints = get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _convert(key, value, hints[name], fields[name].metadata)
    missing = [n for n, f in fields.items() if n not in kwargs and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{where}: missing required key {missing[0]!r}")
    try:
        obj = cls(**kwargs)
        validate = getattr(obj, "validate", None)
        if callable(validate):
            validate()
    except ConfigError as exc:
        # A section's own checks name its fields relative to the section: put the section's dotted key in front.
        raise ConfigError(f"{prefix}.{exc}" if prefix else str(exc)) from None
    return obj


def to_mapping(obj: Any) -> Any:
    """The plain (YAML-ready) form of a configuration dataclass: tuples become lists."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_mapping(v) for v in obj]
    return obj


def read_yaml_mapping(path, what: str = "file") -> dict:
    """The top-level mapping of a YAML file (a scenario, a robot description), read strictly.

    Raises:
        ConfigError, one line naming the file: unreadable, empty, a syntax error (with its line, column and problem),
        or a top level that is not a mapping of keys (`what` names what the file should hold).
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise ConfigError(f"{path}: cannot be read ({reason})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or getattr(exc, "context", None) or "not valid YAML"
        raise ConfigError(f"{path}: YAML syntax error{where}: {' '.join(str(problem).split())}") from None
    if data is None:
        raise ConfigError(f"{path}: the file is empty; a {what} is a mapping of keys")
    if not isinstance(data, typing.Mapping):
        raise ConfigError(f"{path}: a {what} is a mapping of keys, but the file holds a {type(data).__name__}")
    return dict(data)
