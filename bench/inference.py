"""Milliseconds per prediction of every model, features included, on one thread.

    python bench/inference.py [--data data/S] [--split test] [--drops 40] [--checkpoints checkpoints/] [--scipy-filter]
        [--no-thread-limit]

For B1 and every checkpoint in the folder: the median and 90th percentile wall time of `model.predict(observation,
calibration)` over `--drops` drops (each drop's audio features are computed inside the call, as on the robot; the
drop files are read before timing). `predict` runs on one thread by itself (`perception.models.threads`), so the
machine's default thread settings are left as they are: the figures are what a caller gets. Target for the default
multimodal model: at most 20 ms per drop. Run it on an otherwise idle machine.
`--scipy-filter` runs the 1 kHz high-pass with scipy's `sosfilt` instead of the compiled loop that gives the same
samples (`perception.audio.highpass.sosfilt`), to measure what that loop saves; `--no-thread-limit` lets `predict` use
the libraries' default threads, to measure what the one-thread limit saves.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np


SPLITS = ("train", "val", "test", "all")


def main(argv=None) -> int:
    from rig.cli import CliError, Parser, check_existing_dir, choice_of, description_of, fail, positive_int

    p = Parser(prog="python bench/inference.py", description=description_of(__doc__))
    p.add_argument("--data", type=Path, default=Path("data/S"), help="dataset folder")
    p.add_argument("--split", type=choice_of(SPLITS, "split"), default="test", help="the drops timed")
    p.add_argument("--drops", type=positive_int, default=40, help="drops timed per model")
    p.add_argument("--checkpoints", type=Path, default=None, help="checkpoint folder (default: the shipped ones)")
    p.add_argument("--scipy-filter", action="store_true", help="the high-pass by scipy's sosfilt (for comparison)")
    p.add_argument("--no-thread-limit", action="store_true",
                   help="predict with the libraries' default threads (for comparison)")
    args = p.parse_args(argv)
    try:
        if args.checkpoints is not None:
            check_existing_dir(args.checkpoints, "--checkpoints")
            if not any(args.checkpoints.glob("*.pt")):
                raise CliError(f"--checkpoints {args.checkpoints}: holds no .pt checkpoint")
    except CliError as exc:
        return fail(exc)
    try:
        check_existing_dir(args.data, "--data")
    except CliError as exc:
        return fail(f"{exc} (datasets: docs/datasets.md)")
    if args.no_thread_limit:
        import contextlib

        import perception.models.base

        perception.models.base.single_threaded = contextlib.nullcontext
    if args.scipy_filter:
        from scipy import signal

        import perception.audio.gcc
        import perception.audio.highpass

        def scipy_sosfilt(sos, x, zi=None):
            return signal.sosfilt(sos, x, axis=-1) if zi is None else signal.sosfilt(sos, x, axis=-1, zi=zi)

        perception.audio.highpass.sosfilt = perception.audio.gcc.sosfilt = scipy_sosfilt
    from perception.learning.checkpoint import checkpoints_dir, load_checkpoint
    from perception.models import load_all
    from perception.data.observation import ObservationDataset

    from perception.errors import PerceptionError

    folder = args.checkpoints or checkpoints_dir()
    try:
        ds = ObservationDataset(args.data, None if args.split == "all" else args.split)
        models = [load_all()["b1"]()] + [load_checkpoint(f) for f in sorted(folder.glob("*.pt"))]
    except PerceptionError as exc:
        return fail(exc)
    if len(ds) == 0:
        return fail(f"--data {args.data}: the {args.split} split holds no drops")
    n = min(args.drops, len(ds))
    obs = [ds.observation(i) for i in range(n)]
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
