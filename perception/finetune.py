"""Fine-tune trained models on a small new dataset with k-fold cross-validation (the paper's Table 2 protocol).

    python -m perception.finetune --data data/H --checkpoint checkpoints/multimodal.pt --folds 5 --report ft_H.json
    python -m perception.finetune --data data/H --checkpoints checkpoints/ --folds 5 --report table2_H.json \
        --markdown table2_H.md

Every drop of the dataset is used (its split is ignored): the drops are shuffled with `--seed` into `--folds` folds;
for each fold the model is evaluated on the fold as it is (zero-shot), then adapted to the other folds and evaluated
on the fold again. Each drop is thus predicted once before and once after adapting by a model that never trained on
it. How a model adapts:
- a network (multimodal, B2-B5) is fine-tuned with the paper's settings (Adam with 0 momentum, i.e. beta1 = 0, lr
  1e-5, batch 4, 3 epochs; the last epoch kept: there is no validation split; `--lr`, `--momentum`, `--epochs`,
  `--batch-size`, `--train-only` change them);
- B6 boosts on: more trees fitted to its residuals on the other folds (`perception.models.b6.continue_boosting`;
  `--b6-trees`, `--b6-learning-rate`);
- B1 has no trained parameters: its "after" is its "before".

`--checkpoint FILE` reports one model: the end-location error (cm; mean, std, median) and the task success rate at
the scenario's view height before and after, a two-tailed paired t-test between them and, as a yardstick, the
zero-shot end points shifted by the other folds' mean residual (`shift_corrected`); `--out` also writes the model
adapted to all the drops. `--heldout DIR` also evaluates the model as it is, each fold's adapted model and the model
adapted to all the drops on every drop of another dataset of the same kind (no seed shared): a larger test of the
same change than the folds' held-out parts, where those are too small to resolve it. `--checkpoints DIR` does the
cross-validation for B1 and every checkpoint in the folder on the same folds (the paper's Table 2: its models
fine-tuned) and adds each model's paired t-test against the multimodal model, before and after; `--markdown` writes
that table. Exit status 2 with one line on stderr for a user error.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable

import numpy as np


class FineTuneError(Exception):
    """Bad input to the fine-tuning: arguments, models."""


REFERENCE = "multimodal"     # the model the others are t-tested against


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


def cross_validate_with(n: int, folds: int, seed: int, zero_shot: Callable, adapt: Callable | None,
                        truth_end_xy_m: np.ndarray, log=print) -> dict:
    """The k-fold protocol, for any model: each drop predicted once as it is and once after adapting to the folds
    that do not hold it.

    Args:
        zero_shot: test indices -> (k, 2) end points of the model as it is.
        adapt: training indices -> a function of test indices -> (k, 2) end points of the model adapted to those
            training drops; None for a model with nothing to adapt (its "after" is its "before").
        truth_end_xy_m: (n, 2) true end points (m), for the per-fold log line.

    Returns:
        {"before_end_xy_m": (n, 2), "after_end_xy_m": (n, 2), "folds": [[indices]]}.
    """
    before = np.full((n, 2), np.nan)
    after = np.full((n, 2), np.nan)
    parts = fold_indices(n, folds, seed)
    for k, test_idx in enumerate(parts):
        train_idx = np.setdiff1d(np.arange(n), test_idx)
        before[test_idx] = zero_shot(test_idx)
        after[test_idx] = before[test_idx] if adapt is None else adapt(train_idx)(test_idx)
        e0 = 100 * np.linalg.norm(before[test_idx] - truth_end_xy_m[test_idx], axis=1).mean()
        e1 = 100 * np.linalg.norm(after[test_idx] - truth_end_xy_m[test_idx], axis=1).mean()
        log(f"fold {k + 1}/{folds}: {len(train_idx)} adapt / {len(test_idx)} held out drops: "
            f"end error {e0:.2f} -> {e1:.2f} cm")
    return {"before_end_xy_m": before, "after_end_xy_m": after, "folds": [p.tolist() for p in parts]}


def cross_validate(base, data, folds: int, recipe, seed: int, progress: bool = True, log=print,
                   train_only: tuple[str, ...] = (), on_adapted: Callable | None = None) -> dict:
    """`cross_validate_with` for a network on its `TrainData`: fine-tuned with `recipe` (see `fine_tune`).
    `on_adapted`, if given, is called with each fold's fine-tuned model."""
    def adapt(train_idx):
        model = fine_tune(base, data.subset(train_idx), recipe, train_only)
        if on_adapted is not None:
            on_adapted(model)
        return lambda test_idx: _ends(model, data.subset(test_idx))

    return cross_validate_with(len(data), folds, seed, lambda idx: _ends(base, data.subset(idx)), adapt,
                               data.end_xy_m, log)


def cross_validate_b6(base, design: tuple, folds: int, seed: int, boosting: dict | None = None, log=print,
                      on_adapted: Callable | None = None) -> dict:
    """`cross_validate_with` for B6 on a dataset's `b6.dataset_design` tuple: adapted by
    `b6.continue_boosting` with `boosting` (None: `b6.CONTINUE_BOOSTING`). `on_adapted`, if given, is called with
    each fold's adapted model."""
    from perception.models.b6 import continue_boosting

    X, _, last, d, _, end = design

    def adapt(train_idx):
        model = continue_boosting(base, X[train_idx], last[train_idx], d[train_idx], end[train_idx], boosting, seed)
        if on_adapted is not None:
            on_adapted(model)
        return lambda idx: model.predict_features(X[idx], last[idx], d[idx])

    return cross_validate_with(len(X), folds, seed, lambda idx: base.predict_features(X[idx], last[idx], d[idx]),
                               adapt, end, log)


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
    from perception.learning.training import fit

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
    out = model.forward_arrays(data.audio, data.observed_px, data.calibration, data.localisation,
                               data.audio_quality)
    return model.decode(out, data.observed_px, data.calibration)[1]


def adapt_and_cross_validate(model, ds, args, train_only: tuple[str, ...], progress: bool, log=print,
                             on_adapted: Callable | None = None) -> dict:
    """One model's `cross_validate_with` result on an `ObservationDataset`, plus "adaptation" (how it adapted, in
    words), "recipe" (its settings) and "adapt_all" (a function -> the model adapted to every drop, on the features
    already loaded; None for a model with nothing to adapt). `on_adapted` is called with each fold's adapted model
    (networks, B6).

    Raises:
        FineTuneError: a model of a kind that cannot be adapted, or `train_only` for a model that is not a network.
    """
    from perception.models.b1 import B1
    from perception.models.b6 import B6, continue_boosting, dataset_design
    from perception.models.networks import NetworkModel
    from perception.learning.training import TrainData

    if train_only and not isinstance(model, NetworkModel):
        raise FineTuneError(f"--train-only applies to networks, not to {model.name}")
    if isinstance(model, NetworkModel):
        recipe = network_recipe(args)
        data = TrainData.load(ds, model, progress=progress)
        cv = cross_validate(model, data, args.folds, recipe, args.seed, progress, log, train_only, on_adapted)
        cv["adapt_all"] = lambda: fine_tune(model, data, recipe, train_only)
        cv["adaptation"] = (f"fine-tuned (Adam, momentum {recipe.momentum:g}, lr {recipe.lr:g}, "
                            f"{recipe.epochs} epochs, batch {recipe.batch_size}"
                            f"{', ' + ', '.join(train_only) + ' only' if train_only else ''})")
        cv["recipe"] = recipe.to_dict()
    elif isinstance(model, B6):
        boosting = b6_boosting(args)
        design = dataset_design(ds, model.config, progress)
        cv = cross_validate_b6(model, design, args.folds, args.seed, boosting, log, on_adapted)
        X, _, last, d, _, end = design
        cv["adapt_all"] = lambda: continue_boosting(model, X, last, d, end, boosting, args.seed)
        cv["adaptation"] = (f"boosted on ({boosting['max_iter']} trees per axis, learning rate "
                            f"{boosting['learning_rate']:g})")
        cv["recipe"] = boosting
    elif isinstance(model, B1):
        ends = np.stack([p.end_xy_m for p in model.predict_batch([ds.observation(i) for i in range(len(ds))],
                                                                  ds.calibration)])
        cv = cross_validate_with(len(ds), args.folds, args.seed, lambda idx: ends[idx], None, ds.end_xy_m(), log)
        cv["adaptation"] = "none (no trained parameters)"
        cv["recipe"] = None
        cv["adapt_all"] = None
    else:
        raise FineTuneError(f"a {model.name!r} model cannot be fine-tuned (networks, b6 and b1 can)")
    return cv


def network_recipe(args):
    from perception.learning.training import Recipe

    return Recipe(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, milestones=(), weight_decay=0.0,
                  grad_clip=0.0, seed=args.seed, momentum=args.momentum)


def b6_boosting(args) -> dict:
    from perception.models.b6 import CONTINUE_BOOSTING

    return dict(CONTINUE_BOOSTING, max_iter=args.b6_trees, learning_rate=args.b6_learning_rate)


def heldout_predictor(model, heldout_ds, progress: bool) -> Callable:
    """A function of a model of `model`'s kind (itself or adapted from it) -> its (m, 2) end points (m) on every drop
    of `heldout_ds`; the drops' features are computed once.

    Raises:
        FineTuneError: a model that has nothing to adapt (only networks and B6 do).
    """
    from perception.models.b6 import B6, dataset_design
    from perception.models.networks import NetworkModel
    from perception.learning.training import TrainData

    if isinstance(model, NetworkModel):
        data = TrainData.load(heldout_ds, model, progress=progress)
        return lambda m: _ends(m, data)
    if isinstance(model, B6):
        X, _, last, d, _, _ = dataset_design(heldout_ds, model.config, progress)
        return lambda m: m.predict_features(X, last, d)
    raise FineTuneError(f"--heldout: a {model.name!r} model has nothing to adapt (networks and b6 do)")


def error_summary(xy: np.ndarray, truth_xy: np.ndarray, truth_pos: np.ndarray, calibration,
                  height: float) -> tuple[np.ndarray, dict]:
    """(n,) end errors (cm) of (n, 2) end points `xy` (m), and their `summarize_errors` with the task success rate
    at `height` (truth_pos: (n, 3) true rest positions, m)."""
    from perception.learning.metrics import displacement_error_cm, task_success

    e = displacement_error_cm(xy, truth_xy)
    return e, dict(summarize_errors(e), task_success_rate=float(np.mean(task_success(xy, truth_pos, calibration,
                                                                                     height))))


def heldout_report(zero_shot_xy: np.ndarray, fold_xy: list, all_xy: np.ndarray, truth_xy: np.ndarray,
                   truth_pos: np.ndarray, calibration, height: float) -> dict:
    """Errors on a held-out dataset of the model as it is, of each fold's adapted model and of the model adapted to
    every drop: summaries (cm, task success at `height`) and each adapted model's paired t-test against the model as
    it is. All arrays (m, 2) end points (m) of the same m drops; truth_pos (m, 3) rest positions (m)."""
    from perception.learning.metrics import paired_p_value

    e0, zero_shot = error_summary(zero_shot_xy, truth_xy, truth_pos, calibration, height)

    def adapted(xy):
        e, out = error_summary(xy, truth_xy, truth_pos, calibration, height)
        return dict(out, p_value_paired=paired_p_value(e0, e))

    return {"zero_shot": zero_shot, "folds": [adapted(xy) for xy in fold_xy], "all_drops": adapted(all_xy)}


def before_after(cv: dict, truth_xy: np.ndarray, truth_pos: np.ndarray, calibration, height: float) -> dict:
    """Per-drop errors (cm) and summaries (with task success at `height`) of the zero-shot, adapted and
    shift-corrected end points; and the paired t-test between the first two.

    Args:
        truth_xy: (n, 2) true end points (m); truth_pos: (n, 3) true rest positions (m), for task success.
    """
    from perception.learning.metrics import paired_p_value

    ends = {"zero_shot": cv["before_end_xy_m"], "fine_tuned": cv["after_end_xy_m"],
            "shift_corrected": shift_corrected(cv["before_end_xy_m"], truth_xy, cv["folds"])}
    out = {"errors": {}, "ends": ends}
    for key, xy in ends.items():
        out["errors"][key], out[key] = error_summary(xy, truth_xy, truth_pos, calibration, height)
    errors = out["errors"]
    out["p_value_paired"] = paired_p_value(errors["zero_shot"], errors["fine_tuned"])
    return out


def table2(results: dict) -> dict:
    """name -> report entry of every model (the `--checkpoints` report's "models"), with each model's paired t-test
    against the multimodal model's errors, zero-shot against zero-shot and adapted against adapted, and its per-drop
    end points (m, in the report's drop order) before and after."""
    from perception.learning.metrics import paired_p_value

    ref = results.get(REFERENCE)
    out = {}
    for name, r in results.items():
        p_vs = {key: (paired_p_value(r["errors"][key], ref["errors"][key]) if ref is not None and name != REFERENCE
                      else None) for key in ("zero_shot", "fine_tuned")}
        out[name] = {"adaptation": r["adaptation"], "recipe": r["recipe"], "zero_shot": r["zero_shot"],
                     "fine_tuned": r["fine_tuned"], "shift_corrected": r["shift_corrected"],
                     "p_value_paired": r["p_value_paired"], "p_value_vs_multimodal": p_vs,
                     "end_xy_m": {key: np.round(r["ends"][key], 6).tolist() for key in ("zero_shot", "fine_tuned")}}
    return out


def _p(p) -> str:
    return "-" if p is None else (f"{p:.2e}" if p < 1e-3 else f"{p:.3f}")


def table2_markdown(report: dict) -> str:
    """The `--checkpoints` report as a markdown table (the paper's Table 2)."""
    rows = [f"{report['dataset']}, all {report['n_drops']} drops, {report['folds']}-fold cross-validation (seed "
            f"{report['seed']}): each drop predicted by a model that was not adapted to it. Task success with the "
            f"wrist camera {report['view_height_m']:.2f} m above the table; p: two-tailed paired t-tests.", "",
            "| model | adaptation | zero-shot TDE mean / median (cm) | adapted TDE mean / median (cm) | "
            "task success before / after | p (after vs before) | p vs multimodal, before | "
            "p vs multimodal, after |", "|---|---|---|---|---|---|---|---|"]
    for name, m in report["models"].items():
        z, f = m["zero_shot"], m["fine_tuned"]
        rows.append(f"| {name} | {m['adaptation']} | {z['tde_cm_mean']:.2f} / {z['tde_cm_median']:.2f} | "
                    f"{f['tde_cm_mean']:.2f} / {f['tde_cm_median']:.2f} | {100 * z['task_success_rate']:.1f} % / "
                    f"{100 * f['task_success_rate']:.1f} % | {_p(m['p_value_paired'])} | "
                    f"{_p(m['p_value_vs_multimodal']['zero_shot'])} | {_p(m['p_value_vs_multimodal']['fine_tuned'])} |")
    return "\n".join(rows) + "\n"


def build_parser() -> argparse.ArgumentParser:
    from rig.cli import Parser, description_of

    p = Parser(prog="python -m perception.finetune", description=description_of(__doc__))
    p.add_argument("--data", required=True, type=Path, help="dataset folder (every drop is used)")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", type=Path, help="one trained checkpoint (a network or b6)")
    which.add_argument("--checkpoints", type=Path, help="a folder of checkpoints: B1 and every one of them (Table 2)")
    p.add_argument("--models", nargs="+", default=None, help="with --checkpoints: only these (checkpoint stems, b1)")
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds")
    p.add_argument("--lr", type=float, default=1e-5, help="networks: Adam's learning rate (default 1e-5)")
    p.add_argument("--momentum", type=float, default=0.0,
                   help="networks: Adam's momentum, beta1 (default 0, the paper's; training uses 0.9)")
    p.add_argument("--epochs", type=int, default=3, help="networks: epochs (default 3)")
    p.add_argument("--batch-size", type=int, default=4, help="networks: batch size (default 4)")
    p.add_argument("--seed", type=int, default=0, help="folds and training (default 0)")
    p.add_argument("--train-only", default="", metavar="PARTS",
                   help="with --checkpoint of a network: comma-separated parts of it to fine-tune, the others "
                        "frozen (multimodal: audio, track, localisation, fusion, decoder, or a module inside one such "
                        "as decoder.mlp.5; default: all)")
    p.add_argument("--b6-trees", type=int, default=None, help="B6: trees added per axis (default 50)")
    p.add_argument("--b6-learning-rate", type=float, default=None,
                   help="B6: learning rate of the added trees (default 0.05, the fitted model's)")
    p.add_argument("--report", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--markdown", type=Path, default=None, help="with --checkpoints: write the table as markdown")
    p.add_argument("--out", type=Path, default=None, help="with --checkpoint: also write the model adapted to all "
                                                          "drops")
    p.add_argument("--heldout", type=Path, default=None, metavar="DIR",
                   help="with --checkpoint: also evaluate the model as it is, each fold's adapted model and the "
                        "model adapted to all drops on every drop of this dataset (one with no seed of --data)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _check_args(args) -> None:
    from perception.models.b6 import CONTINUE_BOOSTING

    if args.folds < 2:
        raise FineTuneError(f"--folds must be at least 2, got {args.folds}")
    if not (args.lr > 0 and np.isfinite(args.lr)):
        raise FineTuneError(f"--lr must be a positive number, got {args.lr}")
    if not 0 <= args.momentum < 1:
        raise FineTuneError(f"--momentum (Adam's beta1) must be in [0, 1), got {args.momentum}")
    if args.epochs < 1 or args.batch_size < 2:
        raise FineTuneError(f"--epochs must be >= 1 and --batch-size >= 2, got {args.epochs}, {args.batch_size}")
    args.b6_trees = CONTINUE_BOOSTING["max_iter"] if args.b6_trees is None else args.b6_trees
    args.b6_learning_rate = (CONTINUE_BOOSTING["learning_rate"] if args.b6_learning_rate is None
                             else args.b6_learning_rate)
    if args.b6_trees < 1:
        raise FineTuneError(f"--b6-trees must be at least 1, got {args.b6_trees}")
    if not (0 < args.b6_learning_rate <= 1):
        raise FineTuneError(f"--b6-learning-rate must be in (0, 1], got {args.b6_learning_rate}")
    if args.checkpoints is not None:
        for flag, value in (("--train-only", args.train_only), ("--out", args.out), ("--heldout", args.heldout)):
            if value:
                raise FineTuneError(f"{flag} goes with --checkpoint (one model), not with --checkpoints")
    elif args.models or args.markdown:
        raise FineTuneError("--models and --markdown go with --checkpoints (a folder), not with --checkpoint")
    for flag, folder in (("--data", args.data), ("--heldout", args.heldout)):
        if folder is not None and not folder.is_dir():
            raise FineTuneError(f"{flag} {folder}: no such dataset folder")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from perception.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from perception.data.format import DatasetError
    from perception.errors import PerceptionError
    from perception.evaluate import find_checkpoints, load_models
    from perception.data.observation import ObservationDataset, view_height_of

    from rig.cli import CliError, check_output_file

    progress = not args.no_progress
    try:
        for option, path, suffixes in (("--report", args.report, (".json",)), ("--markdown", args.markdown, (".md",)),
                                       ("--out", args.out, (".pt",))):
            if path is not None:
                check_output_file(path, option, suffixes)
    except CliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        _check_args(args)
        if args.checkpoint is not None:
            models = {args.checkpoint.stem: load_checkpoint(args.checkpoint)}
        else:
            models = load_models(find_checkpoints(args.checkpoints), args.models)
        ds = ObservationDataset(args.data, None)
        from perception.lockbox import refuse_lockbox

        refuse_lockbox(ds, args.data, FineTuneError)
        if len(ds) < args.folds:
            raise FineTuneError(f"--data {args.data}: {len(ds)} drops cannot make {args.folds} folds")
        train_only = tuple(part for part in args.train_only.split(",") if part)
        base = next(iter(models.values()))             # the one model of --checkpoint
        if train_only:
            unknown = [part for part in train_only if not is_module_path(base, part)] if hasattr(base, "net") else []
            if unknown:
                raise FineTuneError(f"--train-only: {unknown[0]!r} is not a module of the {base.name} network; its "
                                    f"parts are {', '.join(trainable_parts(base))} (or a module inside one, e.g. "
                                    "decoder.mlp.5)")
        height = view_height_of(ds.drops.manifest["scenario"])
        truth_xy = ds.end_xy_m()
        truth_pos = np.stack([ds.truth(i).end_position_m for i in range(len(ds))])   # read once, for every model
        heldout = fold_heldout_xy = None
        if args.heldout is not None:
            heldout = ObservationDataset(args.heldout, None)
            refuse_lockbox(heldout, args.heldout, FineTuneError)
            shared = sorted(set(int(x) for x in heldout.seeds) & set(int(x) for x in ds.seeds))
            if shared:
                raise FineTuneError(f"--heldout {args.heldout}: {len(shared)} of its drop seeds are also in --data "
                                    f"(first {shared[0]}); a held-out set must have none")
            predict_heldout = heldout_predictor(base, heldout, progress)
            fold_heldout_xy = []
        results = {}
        adapt_all = None        # --checkpoint: a function -> its model adapted to every drop
        for name, model in models.items():
            print(f"{name}: {model.describe()}: {len(ds)} drops of {args.data}, {args.folds}-fold cross-validation")
            cv = adapt_and_cross_validate(
                model, ds, args, train_only, progress,
                on_adapted=None if heldout is None else (lambda m: fold_heldout_xy.append(predict_heldout(m))))
            results[name] = dict(before_after(cv, truth_xy, truth_pos, ds.calibration, height),
                                 adaptation=cv["adaptation"], recipe=cv["recipe"], folds=cv["folds"])
            if args.checkpoint is not None:
                adapt_all = cv["adapt_all"]
            r = results[name]
            print(f"{name}: {r['adaptation']}: end error (cm) zero-shot {r['zero_shot']['tde_cm_mean']:.2f} "
                  f"(median {r['zero_shot']['tde_cm_median']:.2f}), after {r['fine_tuned']['tde_cm_mean']:.2f} "
                  f"(median {r['fine_tuned']['tde_cm_median']:.2f}); paired t-test p = {_p(r['p_value_paired'])}; "
                  f"for comparison, the zero-shot end points shifted by the other folds' mean residual: "
                  f"{r['shift_corrected']['tde_cm_mean']:.2f}")
        common = {"dataset": str(args.data), "folds": args.folds, "seed": args.seed, "view_height_m": height}
        if args.checkpoint is not None:
            name, model = next(iter(models.items()))
            r = results[name]
            report = dict(common, checkpoint=str(args.checkpoint), model=model.name, adaptation=r["adaptation"],
                          recipe=r["recipe"], train_only=list(train_only), zero_shot=r["zero_shot"],
                          fine_tuned=r["fine_tuned"], shift_corrected=r["shift_corrected"],
                          p_value_paired=r["p_value_paired"])
        else:
            report = dict(common, checkpoints=str(args.checkpoints), n_drops=len(ds),
                          seeds=[int(x) for x in ds.seeds], fold_indices=next(iter(results.values()))["folds"],
                          true_end_xy_m=np.round(truth_xy, 6).tolist(), models=table2(results))
            table = table2_markdown(report)
            print(table, end="")
            if args.markdown:
                args.markdown.parent.mkdir(parents=True, exist_ok=True)
                args.markdown.write_text(table)
        adapted = None
        if heldout is not None:         # heldout_predictor has refused a model with nothing to adapt
            adapted = adapt_all()
            truth_pos_h = np.stack([heldout.truth(i).end_position_m for i in range(len(heldout))])
            report["heldout"] = dict(dataset=str(args.heldout), n_drops=len(heldout), **heldout_report(
                predict_heldout(base), fold_heldout_xy, predict_heldout(adapted), heldout.end_xy_m(), truth_pos_h,
                heldout.calibration, view_height_of(heldout.drops.manifest["scenario"])))
            h = report["heldout"]
            folds_text = ", ".join(f"{f['tde_cm_mean']:.2f} (p = {_p(f['p_value_paired'])})" for f in h["folds"])
            print(f"held out, {len(heldout)} drops of {args.heldout}: end error (cm) as it is "
                  f"{h['zero_shot']['tde_cm_mean']:.2f}; adapted to each fold's training part {folds_text}; adapted "
                  f"to all {len(ds)} drops {h['all_drops']['tde_cm_mean']:.2f} "
                  f"(p = {_p(h['all_drops']['p_value_paired'])})")
        if args.report:
            args.report.parent.mkdir(parents=True, exist_ok=True)
            args.report.write_text(json.dumps(report, indent=2) + "\n")
            print(f"wrote {args.report}")
        if args.out:
            if adapt_all is None:
                raise FineTuneError(f"--out: a {base.name!r} model has nothing to adapt")
            model = adapted if adapted is not None else adapt_all()
            save_checkpoint(args.out, model, dict(base.training, fine_tuned_on=str(args.data),
                                                  fine_tune_recipe=results[args.checkpoint.stem]["recipe"],
                                                  fine_tuned_parts=list(train_only)))
            print(f"wrote {args.out}")
    except (FineTuneError, CheckpointError, DatasetError, PerceptionError) as exc:
        return _error(str(exc))
    except OSError as exc:
        return _error(f"{exc.filename or ''}: {exc.strerror or exc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
