"""Train a model on a dataset's train split (best validation epoch kept) and write its checkpoint.

    python -m perception.train --data data/S --model multimodal --out checkpoints/multimodal.pt
    python -m perception.train --data data/S --model multimodal --config paper --out paper.pt   # an accelerator job
    python -m perception.train --data data/S --model b6 --out checkpoints/b6.pt
    python -m perception.train --data data/S --model multimodal --augment --modality-dropout 0.2 --quality-inputs \
        --out out/robust.pt                                     # trained for noisy audio and cut tracks

Robust training (networks; all off by default; the default checkpoints used --augment --augment-variants 2, and
--quality-inputs for the multimodal model, docs/results.md): `--augment` trains on K
cached perturbed variants per drop (noise 10-60 dB below the impact peak, dead channels, gain/phase mismatch, lost
frames, track noise, cut tracks: perception.learning.augment); `--modality-dropout P` hides the audio inputs of a
fraction P of the training examples; `--quality-inputs` (multimodal, B5) feeds the clip SNR, dead-channel count and
track-cut flag to the fusion layer (perception.models.quality). The recipe (augmentation, dropout) is stored in the
checkpoint's training record, the quality inputs in its state.

Models: multimodal (configurations `default`, `paper`), b2, b3, b4, b5 (networks, trained here), b6 (gradient
boosting, `perception.models.b6.fit`); b1 needs no training. The networks use our recipe by default (Adam, lr 1e-3,
batch 16, 30 epochs, lr / 5 at epochs 10 and 20; docs/results.md compares it with the paper's); `--recipe paper`
gives the authors' (lr 1e-4, batch 4); the `paper` configuration always uses the authors' recipe. Seeded. A progress
bar, one line per epoch, and the epoch log as CSV (`--log`, default next to the checkpoint: NAME.csv). Exit status 2
with one line on stderr for a user error (missing dataset, unknown model, bad numbers, unwritable output).
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path

TRAINABLE = ("multimodal", "b2", "b3", "b4", "b5", "b6")
B6_CONFIGS = ("default", "search")
"""B6's `--config`: its hyper-parameters as searched on S, or searched again on this training split first (5-fold CV,
`perception.models.b6.search`; minutes)."""


def _error(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def train_network(data_dir: Path, name: str, config: str, out: Path, recipe, log_csv: Path | None,
                  progress: bool = True, log=print, ensemble: int = 1, end_weight: float | None = None,
                  quality: bool = False):
    """Train network `name` on `data_dir`'s train split (val for the best epoch); write and return the checkpoint.

    With `ensemble` K > 1, K copies are trained with seeds seed, seed + 1, ... (logs NAME.csv, NAME.s1.csv, ...)
    and the checkpoint averages their outputs.
    """
    import torch

    from perception.learning.checkpoint import save_checkpoint
    from perception.models.base import MODELS
    from perception.models.networks import MultimodalModel  # noqa: F401
    from perception.data.observation import ObservationDataset
    from perception.learning.training import TrainData, fit, reference_point

    train_ds = ObservationDataset(data_dir, "train")
    val_ds = ObservationDataset(data_dir, "val")
    import dataclasses

    import numpy as np

    from perception.models.networks import NetworkModel
    from perception.learning.training import end_errors_cm

    observed = train_ds.observed_px()
    normalizer = train_ds.drops.normalizer if config == "paper" else None
    members, results = [], []
    train = val = None
    for k in range(ensemble):
        r = dataclasses.replace(recipe, seed=recipe.seed + k)
        torch.manual_seed(r.seed)
        model = MODELS[name](config=config, ref_xy=reference_point(observed, train_ds.calibration),
                             normalizer=normalizer, quality=quality)
        if end_weight is not None:
            model.end_weight = float(end_weight)
        if train is None:
            log(f"{model.describe()}: {len(train_ds)} train / {len(val_ds)} val drops of {data_dir}")
            train = TrainData.load(train_ds, model, progress, augment=recipe.augment_config())
            val = TrainData.load(val_ds, model, progress)
        csv_k = log_csv if (log_csv is None or k == 0) else log_csv.with_suffix(f".s{k}.csv")
        result = fit(model, train, val, r, progress=progress, log_csv=csv_k, log=log)
        log(f"seed {r.seed}: best epoch {result.best_epoch}, validation end error {result.best_val_tde_cm:.2f} cm, "
            f"{result.seconds / 60:.1f} min")
        members.append(model)
        results.append(result)
    model = members[0] if ensemble == 1 else NetworkModel.ensemble(members)
    val_tde = float(np.mean(end_errors_cm(model, val)))
    info = {"dataset": str(data_dir), "scenario": train_ds.drops.scenario_name,
            "sensors": dataset_sensor_preset(train_ds.drops.manifest), "n_train": len(train),
            "n_val": len(val), "recipe": recipe.to_dict(), "ensemble": ensemble,
            "seeds": [recipe.seed + k for k in range(ensemble)],
            "best_epoch": [r.best_epoch for r in results] if ensemble > 1 else results[0].best_epoch,
            "member_val_tde_cm": [r.best_val_tde_cm for r in results], "best_val_tde_cm": val_tde,
            "seconds": sum(r.seconds for r in results),
            "command": "python -m perception.train " + " ".join(shlex.quote(a) for a in sys.argv[1:])}
    save_checkpoint(out, model, info)
    log(f"validation end error {val_tde:.2f} cm ({model.describe()}); {info['seconds'] / 60:.1f} min; wrote {out}")
    return model, info


def dataset_sensor_preset(manifest: dict) -> str:
    """The sensor preset a dataset was generated under, from its manifest: 'ideal' or 'realistic' ('ideal' for the
    datasets made before scenarios had a `sensors:` section, which is what they were)."""
    scenario = manifest.get("scenario") if isinstance(manifest, dict) else None
    sensors = scenario.get("sensors") if isinstance(scenario, dict) else None
    preset = sensors.get("preset") if isinstance(sensors, dict) else None
    return str(preset) if preset else "ideal"


def build_parser() -> argparse.ArgumentParser:
    from rig.cli import Parser, description_of

    p = Parser(prog="python -m perception.train", description=description_of(__doc__))
    p.add_argument("--data", required=True, type=Path, help="dataset folder (its train and val splits are used)")
    p.add_argument("--model", required=True, help=f"one of {', '.join(TRAINABLE)}")
    p.add_argument("--config", default="default",
                   help="default or paper (multimodal only); b6: default or search (search its hyper-parameters by "
                        "5-fold CV on the training split first)")
    p.add_argument("--out", required=True, type=Path, help="checkpoint file to write")
    p.add_argument("--recipe", default="ours", help="ours or paper (networks; the paper configuration: paper)")
    p.add_argument("--epochs", type=int, default=None, help="override the recipe's epoch count")
    p.add_argument("--seed", type=int, default=0, help="training seed (the ensemble's k-th member uses seed + k)")
    p.add_argument("--ensemble", type=int, default=1, help="networks: train this many seeds and average them")
    p.add_argument("--end-weight", type=float, default=None,
                   help="networks (default configuration): the end point's weight in the loss (default 10)")
    p.add_argument("--augment", action="store_true",
                   help="networks: train on cached perturbed variants of every drop (default: off)")
    p.add_argument("--augment-variants", type=int, default=4, help="with --augment: variants per drop (default 4)")
    p.add_argument("--augment-seed", type=int, default=0, help="with --augment: the variants' seed (default 0)")
    p.add_argument("--modality-dropout", type=float, default=0.0,
                   help="multimodal, b5: probability that a training example's audio inputs are hidden (default 0)")
    p.add_argument("--quality-inputs", action="store_true",
                   help="multimodal (default configuration), b5: read the clip SNR, dead channels and track-cut "
                        "flag (default: off)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    p.add_argument("--log", type=Path, default=None, help="epoch log CSV (default: the checkpoint's name + .csv)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.model not in TRAINABLE:
        return _error(f"--model {args.model!r} is not valid; choose one of {', '.join(TRAINABLE)} "
                      "(b1 needs no training)")
    if args.model == "b6":
        if args.config not in B6_CONFIGS:
            return _error(f"--config {args.config!r} is not valid for b6; choose {' or '.join(B6_CONFIGS)}")
    elif args.config not in ("default", "paper"):
        return _error(f"--config {args.config!r} is not valid; choose default or paper")
    if args.config == "paper" and args.model != "multimodal":
        return _error("--config paper exists for --model multimodal only")
    if args.recipe not in ("ours", "paper"):
        return _error(f"--recipe {args.recipe!r} is not valid; choose ours or paper")
    if args.epochs is not None and args.epochs < 1:
        return _error(f"--epochs must be at least 1, got {args.epochs}")
    if args.ensemble < 1 or (args.ensemble > 1 and args.model == "b6"):
        return _error(f"--ensemble must be at least 1 (and 1 for b6), got {args.ensemble}")
    if args.end_weight is not None and not (args.end_weight > 0 and args.end_weight < 1e6):
        return _error(f"--end-weight must be a positive number, got {args.end_weight}")
    robust = args.augment or args.modality_dropout != 0 or args.quality_inputs
    if robust and args.model == "b6":
        return _error("--augment, --modality-dropout and --quality-inputs are options of the networks, not b6")
    if args.augment_variants < 1:
        return _error(f"--augment-variants must be at least 1, got {args.augment_variants}")
    if not (0.0 <= args.modality_dropout < 1.0):
        return _error(f"--modality-dropout must be a probability in [0, 1), got {args.modality_dropout}")
    if args.modality_dropout > 0 and args.model not in ("multimodal", "b5"):
        return _error(f"--modality-dropout needs a model that reads audio and the track (multimodal, b5), "
                      f"not {args.model}")
    if args.quality_inputs and (args.model not in ("multimodal", "b5") or args.config != "default"):
        return _error("--quality-inputs exists for --model multimodal or b5 with --config default only")
    if args.threads is not None and args.threads < 1:
        return _error(f"--threads must be at least 1, got {args.threads}")
    if not args.data.is_dir():
        return _error(f"--data {args.data}: no such dataset folder")
    from perception.data.format import DatasetError, read_manifest
    from perception.lockbox import refusal

    try:
        why_not = refusal(read_manifest(args.data), args.data)
    except DatasetError as exc:
        return _error(str(exc))
    if why_not:
        return _error(why_not)
    from rig.cli import CliError, check_output_file

    try:
        check_output_file(args.out, "--out", (".pt",))
        if args.log is not None:
            check_output_file(args.log, "--log", (".csv",))
    except CliError as exc:
        return _error(str(exc))
    import dataclasses

    import torch

    from perception.data.format import DatasetError
    from perception.errors import PerceptionError
    from perception.learning.training import Recipe

    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    recipe = Recipe.paper(args.seed) if (args.recipe == "paper" or args.config == "paper") else Recipe(seed=args.seed)
    if args.epochs is not None:
        recipe = dataclasses.replace(recipe, epochs=args.epochs)
    if args.augment:
        from perception.learning.augment import AugmentConfig

        recipe = dataclasses.replace(recipe, augment=AugmentConfig(variants=args.augment_variants,
                                                                   seed=args.augment_seed).to_dict())
    recipe = dataclasses.replace(recipe, modality_dropout=float(args.modality_dropout))
    log_csv = args.log if args.log is not None else args.out.with_suffix(".csv")
    t0 = time.perf_counter()
    try:
        if args.model == "b6":
            from perception.learning.checkpoint import save_checkpoint
            from perception.models import b6
            from perception.data.observation import ObservationDataset

            train_ds = ObservationDataset(args.data, "train")
            model, info = b6.fit(train_ds, ObservationDataset(args.data, "val"), config=args.config, seed=args.seed)
            info = dict(info, dataset=str(args.data), sensors=dataset_sensor_preset(train_ds.drops.manifest),
                        seconds=time.perf_counter() - t0,
                        command="python -m perception.train " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
            save_checkpoint(args.out, model, info)
            print(f"wrote {args.out}")
        else:
            train_network(args.data, args.model, args.config, args.out, recipe, log_csv,
                          progress=not args.no_progress, ensemble=args.ensemble, end_weight=args.end_weight,
                          quality=args.quality_inputs)
    except (DatasetError, PerceptionError) as exc:
        return _error(str(exc))
    except OSError as exc:
        return _error(f"{exc.filename or ''}: {exc.strerror or exc}")
    except KeyboardInterrupt:
        print("interrupted: no checkpoint written (the epoch log so far is kept)", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
