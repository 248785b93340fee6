"""The one place that imports PyBullet and opens clients, without the banner lines its C code prints.

PyBullet prints "pybullet build time: ..." (stderr) on import and "argv[0]=" (stdout) on every DIRECT connection,
straight to the process's file descriptors. Those lines would break progress bars, the one-line error messages of
the CLIs and machine-read output, so both happen with file descriptors 1 and 2 pointed at /dev/null.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import sys

_libc = ctypes.CDLL(None)


@contextlib.contextmanager
def _quiet_file_descriptors():
    """Point fds 1 and 2 at /dev/null for the duration (Python-level writes are flushed first)."""
    saved = []
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
            fd = stream.fileno()
        except (AttributeError, OSError, ValueError):  # replaced or captured stream without a real fd
            continue
        saved.append((fd, os.dup(fd)))
    try:
        with open(os.devnull, "w") as null:
            for fd, _ in saved:
                os.dup2(null.fileno(), fd)
        yield
    finally:
        _libc.fflush(None)  # C stdio may still hold the banner: flush it into /dev/null before restoring
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


with _quiet_file_descriptors():
    import pybullet as pb  # noqa: E402
    from pybullet_utils import bullet_client  # noqa: E402


def client_id(client: "bullet_client.BulletClient") -> int:
    """The raw physics-client id behind a BulletClient, for calls straight to `pybullet` on per-step paths (the
    wrapper builds a new partial function on every attribute access)."""
    return client._client


def display_problem() -> str | None:
    """Why PyBullet's GUI cannot open here, or None when it can: on Linux it needs an X display it can reach (it would
    otherwise wait on the X server). Checked without connecting: $DISPLAY must be set and its server's socket
    (local: /tmp/.X11-unix/X<n>; remote: TCP port 6000 + n) must answer within half a second."""
    if not sys.platform.startswith("linux"):
        return None
    display = os.environ.get("DISPLAY", "")
    if not display:
        return "no display: $DISPLAY is not set (run headless without --gui, or under xvfb-run)"
    host, _, rest = display.rpartition(":")
    number = rest.split(".")[0]
    if not number.isdigit():
        return f"$DISPLAY {display!r} is not a display name like :0 or host:0"
    import socket

    try:
        if host in ("", "unix"):
            path = f"/tmp/.X11-unix/X{number}"
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.settimeout(0.5)
                s.connect(path)
        else:
            with socket.create_connection((host, 6000 + int(number)), timeout=0.5):
                pass
    except OSError:
        return f"the X display {display!r} does not answer (is its X server running?)"
    return None


def require_display() -> None:
    """Return when PyBullet's GUI can open here; else raise at once (the commands call it before any work).

    Raises:
        SimError: `--gui: <display_problem()>`.
    """
    problem = display_problem()
    if problem:
        from sim.errors import SimError

        raise SimError(f"--gui: {problem}")


def connect(gui: bool = False) -> "bullet_client.BulletClient":
    """A new PyBullet client: headless DIRECT by default, the GUI on request.

    Raises:
        SimError: the GUI was asked for and no display can show it (`require_display`), at once.
    """
    if gui:
        require_display()
        return bullet_client.BulletClient(pb.GUI)
    with _quiet_file_descriptors():
        return bullet_client.BulletClient(pb.DIRECT)


__all__ = ["pb", "connect", "display_problem", "require_display"]
