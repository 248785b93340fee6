"""An on-disk cache of per-drop features of any kind, keyed by feature name, configuration, the feature code's source
and the drop's checksum.

    cache = FeatureCache("data/S", "b6-audio", {"window_ms": 3.0}, code=compute_features)
    x = cache.get(seed, checksum, lambda: compute_features(observation))      # computed once, then read

    X = cached_features(ObservationDataset("data/S", "train"), "b6-audio", config, fn)   # (n, ...) stacked

Layout (the same pattern as `perception.data.torch_dataset`'s audio-feature cache)::

    <dataset>/features/<name>-<config hash>/config.json                      {"name", "config_hash", "config"}
    <dataset>/features/<name>-<config hash>/drop_<seed>.<checksum[:16]>.npy  one drop's features

The key (`<config hash>`) is derived, never typed by hand: the first 12 hex digits of the sha256 of the sorted JSON form
of `{"config": <the configuration>, "code": <code fingerprint>}`. The configuration holds every setting of the feature
functions (their dataclasses' fields, `to_dict()`); the code fingerprint (`code_fingerprint`) is the sha256 of the
source files of the feature code: the modules of the given callables or modules and, transitively, every module of
this project (`perception`, `rig`) they import (found by parsing their `import` statements, function-level imports
included). So a changed setting or an edited line anywhere in the feature code gives a new folder: a cache cannot serve
features of older code. (It may also miss after an edit that does not change the features, e.g. a docstring: the
features are then recomputed once.) `config.json` records the configuration, the fingerprint and the files it covers.

Every read verifies the drop file first: `cached_features` and `stored_checksum` read the whole drop through
`perception.data.format.read_drop_file`, which recomputes its checksum, so a drop edited without its checksum is
refused with the public reader's `DatasetError` on a cache hit as on a miss. The file name carries the first 16 hex digits of the drop file's checksum, so a rebuilt drop or another
dataset sharing a `cache_dir` never gets the features of different audio. Files are written through a temporary file
and `os.replace` (`perception.data.format.atomic_write_bytes`): a killed process leaves no half-written feature
file; a damaged or unreadable one (truncated, not an .npy, an object array) is recomputed and rewritten.

What goes into a cache must be computed from a drop's `Observation` only (the audio and the observed track): never
from its truth fields. Calibration-dependent values belong in the configuration (they are constant per dataset) or,
better, are computed after the cache from the cached observation-only features.
"""
from __future__ import annotations

import ast
import hashlib
import functools
import importlib
import importlib.util
import json
import marshal
import re
import sys
import types
from pathlib import Path
from typing import Any, Callable

import numpy as np

from perception.data.format import (CHECKSUM_KEY, FEATURES_DIR, DatasetError, atomic_write_bytes,
                                    atomic_write_json, drop_filename, read_drop_file)
from perception.errors import PerceptionError

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.]*$")
PROJECT_PACKAGES = ("perception", "rig")
"""Top-level packages whose modules enter a code fingerprint (third-party code is pinned by the environment)."""


class FeatureCacheError(PerceptionError, ValueError):
    """A feature cache was set up with a bad name or configuration, or a feature computation returned no array."""


def _module_of(obj) -> types.ModuleType:
    if isinstance(obj, types.ModuleType):
        return obj
    if isinstance(obj, str):
        return importlib.import_module(obj)
    target = getattr(obj, "__func__", obj)             # bound methods
    if isinstance(target, functools.partial):
        target = target.func
    name = getattr(target, "__module__", None) or getattr(type(target), "__module__", None)
    if name is None or name not in sys.modules:
        raise FeatureCacheError(f"feature code {obj!r}: cannot find the module that defines it")
    return sys.modules[name]


def _imported_modules(path: Path, package: str) -> set[str]:
    """Names of the project modules a source file imports (any `import` statement, at any depth)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:                                  # relative import
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)     # `from pkg import module`
    return {m for m in found if m.split(".")[0] in PROJECT_PACKAGES}


def _source_file(module_name: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(module_name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


@functools.lru_cache(maxsize=None)
def _fingerprint_of(roots: tuple[str, ...]) -> tuple[str, tuple[str, ...]]:
    files: dict[str, Path] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in files:
            continue
        path = _source_file(name)
        if path is None:
            continue
        files[name] = path
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        todo.extend(sorted(_imported_modules(path, package) - set(files)))
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode() + b"\0" + files[name].read_bytes() + b"\0")
    return h.hexdigest(), tuple(sorted(files))


def code_fingerprint(code) -> tuple[str, list[str]]:
    """(sha256 hex, module names) of the source of the feature code and every project module it imports, transitively.

    Args:
        code: a callable (function, bound method, `functools.partial`, lambda), a module or a module name, or a
            list/tuple of these.

    Raises:
        FeatureCacheError: an entry's module cannot be found.
    """
    items = code if isinstance(code, (list, tuple)) else [code]
    if not items:
        raise FeatureCacheError("feature code: give at least one callable or module whose source the features "
                                "depend on")
    roots = tuple(sorted({_module_of(c).__name__ for c in items}))
    digest, modules = _fingerprint_of(roots)
    unsourced = [c for c in items if _source_file(_module_of(c).__name__) is None]
    if unsourced:                               # defined in __main__ of `python -c`, a notebook: hash the code itself
        h = hashlib.sha256(digest.encode())
        for c in unsourced:
            code = getattr(getattr(c, "__func__", c), "__code__", None)
            if code is None:
                raise FeatureCacheError(f"feature code {c!r}: its module has no source file and it has no code "
                                        f"object to fingerprint; define it in a module")
            h.update(marshal.dumps(code))
        digest = h.hexdigest()
    return digest, list(modules)


def config_digest(config: dict) -> str:
    """12 hex digits naming a JSON-serialisable configuration (sha256 of its sorted, compact JSON form).

    Raises:
        FeatureCacheError: the configuration is not a dict or not JSON-serialisable.
    """
    if not isinstance(config, dict):
        raise FeatureCacheError(f"feature config must be a dict, got {type(config).__name__}")
    try:
        text = json.dumps(config, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise FeatureCacheError(f"feature config is not JSON-serialisable ({exc}); use numbers, strings, lists and "
                                f"dicts only") from None
    return hashlib.sha256(text.encode()).hexdigest()[:12]


class FeatureCache:
    """Per-drop feature files of one feature kind and configuration for one dataset folder.

    Args:
        dataset_path: the dataset folder (the cache lives in `<dataset_path>/features/` unless `cache_dir` is given).
        name: the feature kind, letters, digits, '_' and '.' (e.g. 'b6_audio'); part of the folder name.
        config: every setting the features depend on, JSON-serialisable (hashed into the folder name).
        code: the feature code (a callable, module, module name or a list of them): the source of their modules and
            of every project module they import is hashed into the folder name (`code_fingerprint`).
        cache_dir: another root folder for the cache (e.g. when the dataset is read-only).

    Attributes:
        path: the folder of this name and configuration. hits, misses: reads from the cache and computations in this
        process.
    """

    def __init__(self, dataset_path, name: str, config: dict, code, cache_dir=None):
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise FeatureCacheError(f"feature cache name {name!r} is not valid; use letters, digits, '_' and '.', "
                                    f"starting with a letter or digit")
        self.name = name
        self.config = dict(config) if isinstance(config, dict) else config
        config_digest(config)                                    # type and JSON checks, with their messages
        self.code_hash, self.code_modules = code_fingerprint(code)
        self.hash = config_digest({"config": self.config, "code": self.code_hash})
        root = Path(cache_dir) if cache_dir is not None else Path(dataset_path) / FEATURES_DIR
        self.path = root / f"{name}-{self.hash}"
        self.hits = 0
        self.misses = 0
        self._ready = False

    def _prepare(self) -> None:
        if self._ready:
            return
        self.path.mkdir(parents=True, exist_ok=True)
        cfg_file = self.path / "config.json"
        if not cfg_file.exists():
            atomic_write_json(cfg_file, {"name": self.name, "config_hash": self.hash, "config": self.config,
                                         "code_sha256": self.code_hash, "code_modules": self.code_modules})
        self._ready = True

    def file(self, seed: int, checksum: str) -> Path:
        """The cache file of drop `seed` whose drop file has `checksum` (hex)."""
        if not isinstance(checksum, str) or len(checksum) < 16 or not re.fullmatch(r"[0-9a-f]+", checksum):
            raise FeatureCacheError(f"checksum {checksum!r} is not a hex digest of at least 16 digits")
        return self.path / f"{Path(drop_filename(seed)).stem}.{checksum[:16]}.npy"

    def get(self, seed: int, checksum: str, compute: Callable[[], np.ndarray]) -> np.ndarray:
        """The features of drop `seed` (with drop-file `checksum`): read from the cache, or `compute()`d and stored.

        Args:
            seed: the drop's seed.
            checksum: the drop file's `checksum` entry (hex sha256).
            compute: called without arguments on a miss; returns the features as a numeric numpy array (any shape).

        Returns:
            The features, with the dtype and shape `compute` gave.

        Raises:
            FeatureCacheError: `compute` returned something that is not a numeric array.
        """
        path = self.file(seed, checksum)
        if path.exists():
            try:
                arr = np.load(path, allow_pickle=False)
                if isinstance(arr, np.ndarray) and arr.dtype.kind in "biuf":
                    self.hits += 1
                    return arr
            except (ValueError, OSError, EOFError):
                pass  # damaged file: recompute and overwrite below
        value = np.asarray(compute())
        if value.dtype.kind not in "biuf":
            raise FeatureCacheError(f"feature {self.name!r} of drop {seed}: compute() returned dtype {value.dtype}; "
                                    f"a numeric array is required")
        value = np.ascontiguousarray(value)
        self._prepare()
        atomic_write_bytes(path, lambda f: np.save(f, value, allow_pickle=False))
        self.misses += 1
        return value

    def __repr__(self) -> str:
        return f"FeatureCache({str(self.path)!r}, hits={self.hits}, misses={self.misses})"


def stored_checksum(drop_path: Path) -> str:
    """The `checksum` entry of a drop file, after the public reader has verified it against the file's arrays.

    The whole file is read and its checksum recomputed (`perception.data.format.read_drop_file`): a cached feature
    keyed by this value is never trusted for a drop edited without its checksum.

    Raises:
        DatasetError: the file is missing, damaged, or its arrays do not match its checksum.
    """
    return str(read_drop_file(drop_path)[CHECKSUM_KEY])


def cached_features(ds, name: str, config: dict, fn: Callable[[Any], np.ndarray], progress: bool = True,
                    cache_dir=None, cache: FeatureCache | None = None, code=None) -> np.ndarray:
    """(n, ...) features of every drop of an `ObservationDataset` (in its order), each computed from its Observation.

    Every drop is read and its checksum verified (hit or miss); its features are computed only on a miss.

    Args:
        ds: a `perception.data.observation.ObservationDataset` (any split).
        name, config: the feature kind and its settings (see `FeatureCache`).
        fn: `Observation -> np.ndarray`, the same shape for every drop. It must use the observation only.
        progress: show a tqdm bar.
        cache_dir: another cache root (default `<dataset>/features`).
        cache: an existing `FeatureCache` to use (its counters then count these reads); overrides name/config/code.
        code: the feature code for the key (see `FeatureCache`); default `fn` itself (its module and the project
            modules it imports).

    Returns:
        The stacked features, (n,) + the per-drop shape; (0,) for an empty dataset.

    Raises:
        FeatureCacheError: drops gave features of different shapes. DatasetError: a drop file is missing or damaged.
    """
    from perception.data.observation import observation_of

    fc = cache if cache is not None else FeatureCache(ds.path, name, config, fn if code is None else code,
                                                      cache_dir=cache_dir)
    subset = ds.subset
    seeds = list(subset.seeds)
    it = range(len(seeds))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"features {fc.name}", unit="drop", leave=False)
    out: list[np.ndarray] = []
    for i in it:
        seed = seeds[i]
        drop = subset.load(seed)                    # checked: a drop edited without its checksum raises here
        checksum = str(drop[CHECKSUM_KEY])

        def compute(drop=drop):
            return fn(observation_of(drop))

        value = fc.get(seed, checksum, compute)
        if out and value.shape != out[0].shape:
            raise FeatureCacheError(f"feature {fc.name!r}: drop {seed} gave shape {value.shape}, drop {seeds[0]} gave "
                                    f"{out[0].shape}; features must have one shape per dataset")
        out.append(value)
    if not out:
        return np.zeros((0,))
    return np.stack(out)


__all__ = ["FeatureCache", "FeatureCacheError", "cached_features", "code_fingerprint", "config_digest",
           "stored_checksum", "DatasetError"]
