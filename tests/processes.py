"""Running a command-line tool in a child process and pressing Ctrl-C in it, as the tests of interrupted runs do."""
from __future__ import annotations

import signal
import subprocess
import time
from typing import Callable


def start_interruptible(args: list, cwd) -> subprocess.Popen:
    """Start `args` with pipes for stdout and stderr and SIGINT at its default action.

    A shell starts background jobs with SIGINT ignored and a child inherits that: the default is restored in the
    child, so that a test does not depend on how pytest itself was started.
    """
    return subprocess.Popen([str(a) for a in args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def interrupt_when(proc: subprocess.Popen, ready: Callable[[], bool], wait_s: float = 300.0,
                   exit_timeout_s: float = 120.0) -> tuple[str, str]:
    """Send SIGINT once `ready()` holds (or after `wait_s`, or when the process has ended) and return its
    (stdout, stderr); the process is killed if it outlives `exit_timeout_s` or the caller's assertions."""
    try:
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and proc.poll() is None and not ready():
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        return proc.communicate(timeout=exit_timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
