"""Fine-tune a trained network on a small new dataset with k-fold cross-validation (the paper's Table 2 protocol).

    python -m perception.finetune --data data/H --checkpoint checkpoints/multimodal.pt --folds 5 --report ft_H.json

Every drop of the dataset is used (its split is ignored): the drops are shuffled with `--seed` into `--folds` folds;
for each fold the checkpoint's model is evaluated on the fold as it is (zero-shot), then fine-tuned on the other folds
with the paper's settings (Adam, lr 1e-5, batch 4, 3 epochs; the last epoch kept: there is no validation split) and
evaluated on the fold again. Each drop is thus predicted once before and once after fine-tuning by a model that never
trained on it. The report gives the end-location error (cm; mean, std, median) and the task success rate at the
scenario's view height before and after, and a two-tailed paired t-test between them; as a yardstick, also for the
zero-shot end points shifted by the other folds' mean residual (`shift_corrected`). `--out` also writes the model
fine-tuned on all the drops. Exit status 2 with one line on stderr for a user error.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _error(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def fold_indices(n: int, folds: int, seed: int) -> list[np.ndarray]:
    """`folds` disjoint index arrays covering range(n), from a seeded permutation."""
    order = np.random.default_rng(np.random.SeedSequence([seed, 0xF1D])).permutation(n)
    return [np.sort(part) for part in np.array_split(order, folds)]


def summarize_errors(err_cm: np.ndarray) -> dict:
    return {"tde_cm_mean": float(np.mean(err_cm)), "tde_cm_std": float(np.std(err_cm, ddof=1)) if len(err_cm) > 1
            else 0.0, "tde_cm_median": float(np.median(err_cm)), "n": int(len(err_cm))}


def cross_validate(base, data, folds: int, recipe, seed: int, progress: bool = True, log=print,
                   train_only: tuple[str, ...] = ()) -> dict:
    """Per-drop end points before and after fine-tuning, each from the fold that held the drop out.

    Returns:
        {"before_end_xy_m": (n, 2), "after_end_xy_m": (n, 2), "folds": [[indices]]}.
    """
    n = len(data)
    before = np.full((n, 2), np.nan)
    after = np.full((n, 2), np.nan)
    parts = fold_indices(n, folds, seed)
    for k, test_idx in enumerate(parts):
        train_idx = np.setdiff1d(np.arange(n), test_idx)
        held = data.subset(test_idx)
        before[test_idx] = _ends(base, held)
        model = fine_tune(base, data.subset(train_idx), recipe, train_only)
        after[test_idx] = _ends(model, held)
        e0 = 100 * np.linalg.norm(before[test_idx] - held.end_xy_m, axis=1).mean()
        e1 = 100 * np.linalg.norm(after[test_idx] - held.end_xy_m, axis=1).mean()
        log(f"fold {k + 1}/{folds}: {len(train_idx)} fine-tune / {len(test_idx)} held out drops: "
            f"end error {e0:.2f} -> {e1:.2f} cm")
    return {"before_end_xy_m": before, "after_end_xy_m": after, "folds": [p.tolist() for p in parts]}


def shift_corrected(before_xy_m: np.ndarray, truth_xy_m: np.ndarray, folds: list) -> np.ndarray:
    """(n, 2) zero-shot end points moved by the mean zero-shot residual (truth - prediction) of the other folds:
    the simplest adaptation there is (two numbers per fold), as a yardstick. Where it does not lower the error
    either, the new data hold no systematic shift that its folds can learn."""
    out = np.array(before_xy_m, dtype=float)
    n = len(out)
    for test_idx in folds:
        train_idx = np.setdiff1d(np.arange(n), test_idx)
        out[test_idx] += (truth_xy_m[train_idx] - before_xy_m[train_idx]).mean(axis=0)
    return out


def trainable_parts(model) -> list[str]:
    """Names of the network's top-level parts (e.g. audio, track, localisation, fusion, decoder for multimodal)."""
    return [name for name, child in model.net.named_children() if any(True for _ in child.parameters())]


def is_module_path(model, path: str) -> bool:
    """Whether `path` names a module of the network that holds parameters (a top-level part such as `decoder`, or
    one inside it such as `decoder.mlp.5`, the decoder's output layer)."""
    try:
        module = model.net.get_submodule(path)
    except AttributeError:
        return False
    return module is not model.net and any(True for _ in module.parameters())


def _in_parts(param_name: str, parts: tuple[str, ...]) -> bool:
    return any(param_name == p or param_name.startswith(p + ".") for p in parts)


def fine_tune(base, data, recipe, train_only: tuple[str, ...] = ()):
    """A copy of `base` fine-tuned on `data` (every member of an ensemble, each from its own weights).

    Args:
        train_only: the network's modules to train (`is_module_path`: top-level parts or modules inside them); the
            others keep their weights. Empty: every part is trained.
    """
    from perception.models.networks import NetworkModel
    from perception.training import fit

    members = base.members()
    for m in members:
        if train_only:
            for name, param in m.net.named_parameters():
                param.requires_grad_(_in_parts(name, train_only))
        fit(m, data, None, recipe, progress=False, log=lambda *_: None)
        for param in m.net.parameters():
            param.requires_grad_(True)
    return members[0] if len(members) == 1 else NetworkModel.ensemble(members)


def _ends(model, data) -> np.ndarray:
    out = model.forward_arrays(data.audio, data.observed_px, data.calibration, data.localisation)
    return model.decode(out, data.observed_px, data.calibration)[1]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m perception.finetune", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, type=Path, help="dataset folder (every drop is used)")
    p.add_argument("--checkpoint", required=True, type=Path, help="a trained network checkpoint")
    p.add_argument("--folds", type=int, default=5)
    p.add_argument("--lr", type=float, default=1e-5)
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-only", default="", metavar="PARTS",
                   help="comma-separated parts of the network to fine-tune, the others frozen (multimodal: audio, "
                        "track, localisation, fusion, decoder, or a module inside one such as decoder.mlp.5; "
                        "default: all)")
    p.add_argument("--report", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--out", type=Path, default=None, help="also write the model fine-tuned on all drops")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.folds < 2:
        return _error(f"--folds must be at least 2, got {args.folds}")
    if not (args.lr > 0 and np.isfinite(args.lr)):
        return _error(f"--lr must be a positive number, got {args.lr}")
    if args.epochs < 1 or args.batch_size < 2:
        return _error(f"--epochs must be >= 1 and --batch-size >= 2, got {args.epochs}, {args.batch_size}")
    if not args.data.is_dir():
        return _error(f"--data {args.data}: no such dataset folder")
    from scipy import stats

    from perception.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from perception.dataset_format import DatasetError
    from perception.errors import PerceptionError
    from perception.metrics import task_success
    from perception.models.networks import NetworkModel
    from perception.observation import ObservationDataset
    from perception.training import Recipe, TrainData
    from sim.scenario import scenario_from_dict

    try:
        base = load_checkpoint(args.checkpoint)
        if not isinstance(base, NetworkModel):
            return _error(f"--checkpoint {args.checkpoint}: a {base.name!r} model; fine-tuning needs a network "
                          "(multimodal, b2, b3, b4, b5)")
        ds = ObservationDataset(args.data, None)
        if len(ds) < args.folds:
            return _error(f"--data {args.data}: {len(ds)} drops cannot make {args.folds} folds")
        train_only = tuple(part for part in args.train_only.split(",") if part)
        unknown = [part for part in train_only if not is_module_path(base, part)]
        if unknown:
            return _error(f"--train-only: {unknown[0]!r} is not a module of the {base.name} network; its parts are "
                          f"{', '.join(trainable_parts(base))} (or a module inside one, e.g. decoder.mlp.5)")
        data = TrainData.load(ds, base, progress=not args.no_progress)
        recipe = Recipe(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, milestones=(),
                        weight_decay=0.0, grad_clip=0.0, seed=args.seed)
        print(f"{base.describe()} from {args.checkpoint}: {len(ds)} drops of {args.data}, {args.folds}-fold "
              f"cross-validation, lr {args.lr:g}, {args.epochs} epochs, batch {args.batch_size}, training "
              f"{', '.join(train_only) if train_only else 'every part'}")
        cv = cross_validate(base, data, args.folds, recipe, args.seed, progress=not args.no_progress,
                            train_only=train_only)
        err0 = 100 * np.linalg.norm(cv["before_end_xy_m"] - data.end_xy_m, axis=1)
        err1 = 100 * np.linalg.norm(cv["after_end_xy_m"] - data.end_xy_m, axis=1)
        shifted = shift_corrected(cv["before_end_xy_m"], data.end_xy_m, cv["folds"])
        err_shift = 100 * np.linalg.norm(shifted - data.end_xy_m, axis=1)
        report = {"dataset": str(args.data), "checkpoint": str(args.checkpoint), "model": base.name,
                  "folds": args.folds, "recipe": recipe.to_dict(), "train_only": list(train_only),
                  "zero_shot": summarize_errors(err0),
                  "fine_tuned": summarize_errors(err1),
                  "shift_corrected": summarize_errors(err_shift),
                  "p_value_paired": float(stats.ttest_rel(err0, err1).pvalue) if len(err0) > 1 else None}
        height = scenario_from_dict(ds.drops.manifest["scenario"]).recovery.view_height_m
        truth_pos = np.stack([ds.truth(i).end_position_m for i in range(len(ds))])
        for key, ends in (("zero_shot", cv["before_end_xy_m"]), ("fine_tuned", cv["after_end_xy_m"]),
                          ("shift_corrected", shifted)):
            report[key]["task_success_rate"] = float(np.mean(task_success(ends, truth_pos, ds.calibration, height)))
        report["view_height_m"] = height
        print(f"end error (cm): zero-shot {report['zero_shot']['tde_cm_mean']:.2f} "
              f"(median {report['zero_shot']['tde_cm_median']:.2f}), fine-tuned "
              f"{report['fine_tuned']['tde_cm_mean']:.2f} (median {report['fine_tuned']['tde_cm_median']:.2f}); "
              f"paired t-test p = {report['p_value_paired']:.3g}; for comparison, the zero-shot end points shifted "
              f"by the other folds' mean residual: {report['shift_corrected']['tde_cm_mean']:.2f}")
        if args.report:
            args.report.parent.mkdir(parents=True, exist_ok=True)
            args.report.write_text(json.dumps(report, indent=2) + "\n")
            print(f"wrote {args.report}")
        if args.out:
            model = fine_tune(base, data, recipe, train_only)
            save_checkpoint(args.out, model, dict(base.training, fine_tuned_on=str(args.data),
                                                  fine_tune_recipe=recipe.to_dict(), fine_tuned_parts=list(train_only)))
            print(f"wrote {args.out}")
    except (CheckpointError, DatasetError, PerceptionError) as exc:
        return _error(str(exc))
    except OSError as exc:
        return _error(f"{exc.filename or ''}: {exc.strerror or exc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
