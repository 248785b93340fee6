"""Milliseconds per prediction of every model, features included, on one thread.

    python bench/inference.py [--data data/S] [--split test] [--drops 40] [--checkpoints checkpoints/] [--scipy-filter]
        [--no-thread-limit]

For B1 and every checkpoint in the folder: the median and 90th percentile wall time of `model.predict(observation,
calibration)` over `--drops` drops (each drop's audio features are computed inside the call, as on the robot; the
drop files are read before timing). `predict` runs on one thread by itself (`perception.threads`), so the machine's
default thread settings are left as they are: the figures are what a caller gets. Target for the default multimodal model: at most 20 ms per drop. Run it on an otherwise idle machine.
`--scipy-filter` runs the 1 kHz high-pass with scipy's `sosfilt` instead of the compiled loop that gives the same
samples (`perception.highpass.sosfilt`), to measure what that loop saves; `--no-thread-limit` lets `predict` use
the libraries' default threads, to measure what the one-thread limit saves.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=Path("data/S"))
    p.add_argument("--split", default="test")
    p.add_argument("--drops", type=int, default=40)
    p.add_argument("--checkpoints", type=Path, default=None, help="default: the shipped checkpoints")
    p.add_argument("--scipy-filter", action="store_true", help="the high-pass by scipy's sosfilt (for comparison)")
    p.add_argument("--no-thread-limit", action="store_true",
                   help="predict with the libraries' default threads (for comparison)")
    args = p.parse_args()
    if args.no_thread_limit:
        import contextlib

        import perception.models.base

        perception.models.base.single_threaded = contextlib.nullcontext
    if args.scipy_filter:
        from scipy import signal

        import perception.gcc_features
        import perception.highpass

        def scipy_sosfilt(sos, x, zi=None):
            return signal.sosfilt(sos, x, axis=-1) if zi is None else signal.sosfilt(sos, x, axis=-1, zi=zi)

        perception.highpass.sosfilt = perception.gcc_features.sosfilt = scipy_sosfilt
    from perception.checkpoint import checkpoints_dir, load_checkpoint
    from perception.models import load_all
    from perception.observation import ObservationDataset

    folder = args.checkpoints or checkpoints_dir()
    if not args.data.is_dir():
        print(f"error: --data {args.data}: no such dataset folder (generate it: docs/datasets.md)", file=sys.stderr)
        return 2
    ds = ObservationDataset(args.data, args.split)
    n = min(args.drops, len(ds))
    obs = [ds.observation(i) for i in range(n)]
    models = [load_all()["b1"]()] + [load_checkpoint(f) for f in sorted(folder.glob("*.pt"))]
    threads = "default threads" if args.no_thread_limit else "one thread (inside predict)"
    print(f"{n} drops of {args.data} ({args.split}), {threads}, features included, high-pass by "
          f"{'scipy' if args.scipy_filter else 'the compiled loop'}")
    print(f"{'model':<12} {'median ms':>10} {'p90 ms':>8}   description")
    for model in models:
        model.predict(obs[0], ds.calibration)            # warm-up (lazy imports, allocator)
        times = []
        for o in obs:
            t0 = time.perf_counter()
            model.predict(o, ds.calibration)
            times.append(1e3 * (time.perf_counter() - t0))
        print(f"{model.name:<12} {np.median(times):>10.2f} {np.percentile(times, 90):>8.2f}   {model.describe()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
