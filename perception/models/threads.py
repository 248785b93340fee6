"""One thread for the numeric libraries while a single drop is predicted.

A drop's arrays are small (a few hundred GCC frames, three small networks): splitting their matrix products and
convolutions over threads costs more in hand-offs than it gains. On the 2-core machine a one-drop prediction of the
default multimodal model takes about 19 ms with one thread and 24-29 ms (90th percentile above 120 ms) with the
libraries' default of one thread per core (`python bench/inference.py [--no-thread-limit]`). `single_threaded()` limits OpenBLAS, OpenMP (torch's included) and torch's
own intra-op pool to one thread for a block and restores them after.

The limits are process-wide, not per thread: heavy numeric work in another thread of the process runs on one thread
too while a prediction is in progress.
"""
from __future__ import annotations

import contextlib
import functools
import sys
from typing import Iterator

# The libraries whose loading brings thread pools (numpy's and scipy's OpenBLAS, torch's OpenMP, scikit-learn's).
_POOL_LIBRARIES = ("numpy", "scipy", "torch", "sklearn")


@functools.lru_cache(maxsize=16)
def _controller(loaded: tuple[bool, ...]):
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def thread_pools():
    """The `threadpoolctl.ThreadpoolController` of the pools loaded so far: found once per set of loaded libraries
    (finding them costs about 1 ms, as much as a B6 prediction's trees), again after one of them is imported."""
    return _controller(tuple(name in sys.modules for name in _POOL_LIBRARIES))


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """Run the block with every numeric thread pool (and torch's intra-op threads, if torch is loaded) at one
    thread; the previous settings are restored on exit, also after an exception."""
    torch = sys.modules.get("torch")
    with thread_pools().limit(limits=1):
        previous = None
        if torch is not None:
            previous = torch.get_num_threads()
            torch.set_num_threads(1)
        try:
            yield
        finally:
            if previous is not None:
                torch.set_num_threads(previous)


__all__ = ["single_threaded", "thread_pools"]
