"""Writing output files safely: through a temporary sibling that replaces the file only when it is complete.

Every tool writes its outputs (drop files, reports, plots, videos, textures) through `atomic_output`, so a crash,
a full disk or Ctrl-C leaves either the old file or none, never half a file and never a temporary file; and the new
file gets the permissions the umask gives any new file (a temporary file is created private, mode 0600).
"""
from __future__ import annotations

import os
import re
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

TEMP_SUFFIX = ".tmp"


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


UMASK = _current_umask()
"""The process's umask when this module was imported (reading it means setting it, so it is read once)."""


def new_file_mode() -> int:
    """The mode a plain new file gets under the umask (0o644 under the usual 022)."""
    return 0o666 & ~UMASK


def temp_sibling(path: Path) -> Path:
    """A new, empty, hidden temporary file beside `path`, `.<name>.<random>.tmp<suffix>` (the suffix kept, for
    writers that choose a format by it), mode as `new_file_mode`."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_SUFFIX + path.suffix, dir=path.parent)
    try:
        os.fchmod(fd, new_file_mode())
    finally:
        os.close(fd)
    return Path(tmp)


_TEMP_NAME = re.compile(r"\..+\.tmp(\.[^.]+)?")


def is_temp_name(name: str) -> bool:
    """True for the name of a `temp_sibling` file or folder (`.<name>.<random>.tmp`, maybe with a suffix)."""
    return _TEMP_NAME.fullmatch(name) is not None


def fsync_path(path: Path) -> None:
    """Flush a file or folder to disk (where the platform allows; a failure is ignored)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_output(path, durable: bool = False) -> Iterator[Path]:
    """Write `path` atomically: yields a temporary sibling to write to (by any writer that takes a path: a plot, a
    video encoder, `open`); when the block ends normally it replaces `path`, when it raises (Ctrl-C included) the
    temporary file is deleted and `path` is left as it was.

    Args:
        path: the file to write; missing folders above it are made.
        durable: fsync the file and its folder (datasets: survive a power cut).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(path)
    try:
        yield tmp
        if durable:
            fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_path(path.parent)


__all__ = ["UMASK", "new_file_mode", "temp_sibling", "is_temp_name", "fsync_path", "atomic_output"]
