"""What every command-line tool of the project does alike (the CLIs and the bench scripts).

- A user error is one line on stderr, `error: <what was wrong and what would do>`, and exit status 2
  (`Parser.error`, `fail`); never a usage block, a traceback, an errno number or a temporary file's name.
- Every option's help says its default (`Parser` appends it where the help text does not).
- Numbers are checked by their type (`integer_at_least`), so `--trials 0` is refused before anything runs.
- Output paths are checked before any work (`check_output_file`, `check_output_dir`): a folder where a file is
  wanted, a file where a folder is wanted, a missing or unwritable parent are refused at once; the files themselves
  are written through `rig.files.atomic_output`, so a failure leaves nothing behind.
- `--help` is fast: a CLI builds its parser from this module and argparse only, and imports the heavy modules after
  parsing.
"""
from __future__ import annotations

import argparse
import errno
import os
import sys
import tempfile
from pathlib import Path
from typing import Callable, Iterable

IMAGE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg")


class CliError(Exception):
    """A bad argument or path: reported as one line, exit status 2."""


def one_line(text) -> str:
    """`text` with every run of whitespace (newlines included) turned into one space."""
    return " ".join(str(text).split())


def os_error_text(exc: OSError) -> str:
    """An OS error in words, without its errno number or the path it was raised for (`permission denied`)."""
    reason = exc.strerror or (errno.errorcode.get(exc.errno, "") if exc.errno else "") or type(exc).__name__
    return reason[0].lower() + reason[1:] if reason else "input/output error"


def fail(message) -> int:
    """Print `message` as one error line on stderr (`error: ...`) and return exit status 2."""
    print(f"error: {one_line(message)}", file=sys.stderr)
    return 2


def description_of(doc: str | None) -> str:
    """The first paragraph of a module docstring as one line: a CLI's description, never cut mid-sentence."""
    return one_line((doc or "").strip().split("\n\n")[0])


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Appends `(default: X)` to every option's help that does not already say its default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text.lower() or action.default is argparse.SUPPRESS or not action.option_strings:
            return text
        if isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
            return text
        if isinstance(action, argparse._StoreTrueAction):
            return f"{text} (default: off)".strip()
        if isinstance(action, argparse._StoreFalseAction):
            return f"{text} (default: on)".strip()
        shown = "not set" if action.default is None else "%(default)s"
        return f"{text} (default: {shown})".strip()


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) and defaults in every option's help."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D401 - argparse's hook
        raise SystemExit(fail(message))


def integer_at_least(least: int, what: str | None = None) -> Callable[[str], int]:
    """An argparse type: a whole number >= `least` (`what` names it in the message)."""
    what = what or ("positive integer" if least == 1 else f"integer >= {least}")

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {what}, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"expected a {what}, got {value}")
        return value

    parse.__name__ = what
    return parse


positive_int = integer_at_least(1, "positive integer")
non_negative_int = integer_at_least(0, "non-negative integer")


def choice_of(choices: Iterable[str], what: str) -> Callable[[str], str]:
    """An argparse type: one of `choices` (the message lists them)."""
    valid = list(choices)

    def parse(text: str) -> str:
        if text not in valid:
            raise argparse.ArgumentTypeError(f"{what} {text!r} is not known; choose one of {', '.join(valid)}")
        return text

    parse.__name__ = what
    return parse


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _write_refusal(folder: Path) -> str | None:
    """Why no new file can be made in `folder` (the OS's reason in words, found by making and deleting one), or
    None when one can."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return os_error_text(exc)
    return None


def _check_can_create_in(path: Path, option: str) -> None:
    """Refuse when the folders above `path` cannot hold it: a file on the way, or no right to write."""
    anchor = _nearest_existing(path.parent)
    if not anchor.is_dir():
        raise CliError(f"{option} {path}: {anchor} is a file, not a folder")
    refusal = _write_refusal(anchor)
    if refusal:
        raise CliError(f"{option} {path}: cannot write in {anchor} ({refusal})")


def check_output_file(path, option: str, suffixes: Iterable[str] | None = None) -> Path:
    """`path` as an output file, checked before any work (missing folders above it are made when it is written,
    by `rig.files.atomic_output`).

    Raises:
        CliError: `path` is a folder, has a suffix outside `suffixes`, or its folder cannot be made or written.
    """
    p = Path(path)
    if p.is_dir():
        raise CliError(f"{option} {p}: is a folder; give a file path")
    if suffixes is not None:
        valid = tuple(s.lower() for s in suffixes)
        if p.suffix.lower() not in valid:
            raise CliError(f"{option} {p}: the file name must end in {' or '.join(valid)}")
    if p.exists() and not os.access(p, os.W_OK):
        raise CliError(f"{option} {p}: the file exists and cannot be written")
    _check_can_create_in(p, option)
    return p


def check_output_dir(path, option: str) -> Path:
    """`path` as an output folder, checked before any work (it is not made here: the caller decides when).

    Raises:
        CliError: `path` is a file, or the folders above it cannot hold it.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise CliError(f"{option} {p}: is a file; give a folder")
    if p.is_dir():
        refusal = _write_refusal(p)
        if refusal:
            raise CliError(f"{option} {p}: cannot write in it ({refusal})")
        return p
    _check_can_create_in(p, option)
    return p


def check_existing_dir(path, option: str) -> Path:
    """`path` as an input folder that must exist.

    Raises:
        CliError: it does not exist, or is a file.
    """
    p = Path(path)
    if not p.exists():
        raise CliError(f"{option} {p}: no such folder")
    if not p.is_dir():
        raise CliError(f"{option} {p}: is a file; give a folder")
    return p


__all__ = ["CliError", "Parser", "DefaultsHelpFormatter", "description_of", "fail", "one_line", "os_error_text",
           "integer_at_least",
           "positive_int", "non_negative_int", "choice_of", "check_output_file", "check_output_dir",
           "check_existing_dir", "IMAGE_SUFFIXES"]
