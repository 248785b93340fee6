"""Training cost: seconds per epoch of the default multimodal model, and seconds per training step of the `paper`
and `default` configurations measured in the same run, with their ratio.

    python bench/training.py [--data data/S] [--steps 3] [--threads 2]

- Epoch: one epoch of our recipe (batch 16) over the train split, from the feature cache (filled first, not timed).
- Step: one optimisation step at the paper's batch size (4) for each configuration on the same drops (median of
  `--steps`, after one warm-up step). The paper's network takes tens of seconds per step on a 2-core CPU.
"""
from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np


def _step_seconds(model, data, steps: int) -> float:
    from perception.learning.training import Recipe, fit

    times = []
    recipe = Recipe(epochs=1, batch_size=len(data), lr=1e-4)
    for k in range(steps + 1):
        t0 = time.perf_counter()
        fit(model, data, None, dataclasses.replace(recipe, seed=k), progress=False, log=lambda *_: None)
        if k:
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> int:
    from rig.cli import CliError, Parser, check_existing_dir, description_of, fail, positive_int

    p = Parser(prog="python bench/training.py", description=description_of(__doc__))
    p.add_argument("--data", type=Path, default=Path("data/S"), help="dataset folder (its train split is used)")
    p.add_argument("--steps", type=positive_int, default=3, help="timed steps per configuration")
    p.add_argument("--threads", type=positive_int, default=os.cpu_count() or 1, help="torch threads")
    args = p.parse_args(argv)
    try:
        check_existing_dir(args.data, "--data")
    except CliError as exc:
        return fail(f"{exc} (datasets: docs/datasets.md)")
    import torch

    torch.set_num_threads(args.threads)
    from perception.models.networks import MultimodalModel
    from perception.data.observation import ObservationDataset
    from perception.learning.training import Recipe, TrainData, fit, reference_point

    ds = ObservationDataset(args.data, "train")
    ref = reference_point(ds.observed_px(), ds.calibration)
    default = MultimodalModel("default", ref)
    data = TrainData.load(ds, default)
    t0 = time.perf_counter()
    fit(default, data, None, Recipe(epochs=1), progress=False, log=lambda *_: None)
    epoch_s = time.perf_counter() - t0
    print(f"default: one epoch over {len(data)} drops (batch 16): {epoch_s:.1f} s -> 30 epochs {30 * epoch_s / 60:.1f} "
          f"min ({args.threads} threads)")

    four = np.arange(4)
    step_default = _step_seconds(MultimodalModel("default", ref), data.subset(four), args.steps)
    paper = MultimodalModel("paper", ref, normalizer=ds.drops.normalizer)
    audio = np.stack([paper.audio_feature(ds.observation(i)) for i in four])
    paper_data = dataclasses.replace(data.subset(four), audio=audio)
    step_paper = _step_seconds(paper, paper_data, args.steps)
    print(f"one training step at batch 4: paper {step_paper:.2f} s, default {step_default:.3f} s; "
          f"ratio {step_paper / step_default:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
