"""Evaluate B1 and every checkpoint in a folder on a dataset: the paper's Table 1, Fig. 5 and error histograms.

    python -m perception.evaluate --data data/S --checkpoints checkpoints/ --report table1.json --markdown table1.md \
        [--split test|all] [--plots DIR] [--models multimodal b1 b6] [--view-height 0.30]

Every `*.pt` file in `--checkpoints` is loaded with `perception.learning.checkpoint.load_checkpoint` and reported
under its file
name's stem (`b6.pt` -> "b6"); B1 (no training) is always added as "b1" unless a `b1.pt` is there. Each drop's
`Observation` is read once and the same list goes to every model's `predict_batch` (in chunks of `--chunk` drops,
so the audio of a whole dataset is never in memory at once); models never see the truth.

Metrics (`perception.learning.metrics`): task success rate at the scenario's `recovery.view_height_m` (or
`--view-height`) and
at 0.25, 0.30, 0.35, 0.45 m; target displacement error (cm): mean, standard deviation, median; the two-tailed paired
t-test p-value of each model's per-drop errors against the "multimodal" model's (null for the multimodal model itself
and when there is no multimodal checkpoint), and the same p-values Holm-Bonferroni adjusted over the family of the
baselines compared (`holm_adjust`: every model but the multimodal one whose p-value is defined; six with the shipped
checkpoints), so that "p < 0.05 against every baseline" holds at a family-wise error rate of 0.05. The object's half-size for the visibility margin is half the scenario's
`object.size_m`.

JSON report::

    {"view_height_m": 0.3,
     "models": {"multimodal": {"task_success_rate": f, "task_success_by_height": {"0.25": f, ...},
                               "tde_cm_mean": f, "tde_cm_std": f, "tde_cm_median": f,
                               "p_value_vs_multimodal": f or null, "p_value_vs_multimodal_holm": f or null,
                               "n": int}, "b1": {...}, ...}}

(exactly these keys; the markdown table's caption names the dataset, split and drop count.)

With `--plots DIR`: `fig5_trajectories.png` (the paper's Fig. 5: a few drops' true complete trajectories and every
model's prediction, wrist px at the release pose), `errors_<model>.png` (a histogram of each model's displacement
errors) and, with a multimodal checkpoint, `paired_<model>.png` (each other model's per-drop error against the
multimodal model's: the pairs behind the t-test).

A lockbox folder (its manifest has the `lockbox` marker) is refused: it is scored once, by `python -m
perception.lockbox score` (docs/results.md, Lockboxes).

Exit status: 0 done; 2 bad input (a missing or foreign dataset or checkpoint folder, a lockbox, no checkpoint, a
corrupt or unknown checkpoint, an unknown split or model, a model that cannot predict on this dataset, an unwritable
output), one line on stderr.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from perception.data.format import DatasetError
from perception.data.observation import ObservationDataset, observation_of, truth_of, view_height_of
from perception.errors import PerceptionError
from perception.learning.metrics import (displacement_error_cm, height_key, paired_p_value, summarise,
                                         task_success_by_height)

SPLIT_CHOICES = ("test", "all", "train", "val")
REFERENCE = "multimodal"
MODEL_ORDER = ("multimodal", "b1", "b2", "b3", "b4", "b5", "b6")
N_FIG5 = 4


class EvaluationError(PerceptionError):
    """Bad input to the evaluation: folders, checkpoints, split or model names."""


def holm_adjust(p_values: dict) -> dict:
    """Holm-Bonferroni adjusted p-values of a family of tests: {name: p or None} -> {name: adjusted p or None}.

    The m defined p-values, sorted ascending p_(1) <= ... <= p_(m), get p~_(i) = max_{j <= i} min(1, (m - j + 1) p_(j))
    (Holm 1979, in its adjusted-p-value form): rejecting every hypothesis with p~ < alpha controls the family-wise
    error rate at alpha. Adjusted values are >= the raw ones, at most 1 and in the raw values' order. None entries
    (undefined tests) stay None and do not count in m; ties keep their input order.

    Raises:
        EvaluationError: a p-value is not a number in [0, 1].
    """
    defined = []
    for name, p in p_values.items():
        if p is None:
            continue
        if isinstance(p, bool) or not isinstance(p, (int, float, np.floating)) or not (0.0 <= float(p) <= 1.0):
            raise EvaluationError(f"p-value of {name!r} is {p!r}; a p-value is a number in [0, 1]")
        defined.append((float(p), name))
    defined.sort(key=lambda pn: pn[0])                  # stable: ties keep their order
    m = len(defined)
    out: dict = {name: None for name in p_values}
    running = 0.0
    for j, (p, name) in enumerate(defined):
        running = max(running, min(1.0, (m - j) * p))
        out[name] = running
    return out


def find_checkpoints(folder) -> list[Path]:
    """The `*.pt` files of a folder, sorted.

    Raises:
        EvaluationError: the folder is missing or holds no checkpoint.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise EvaluationError(f"{folder}: checkpoint folder does not exist")
    files = sorted(p for p in folder.glob("*.pt") if p.is_file())
    if not files:
        raise EvaluationError(f"{folder}: no checkpoint (*.pt) files; train one with `python -m perception.train`")
    return files


def load_models(files: list[Path], only: list[str] | None = None) -> dict:
    """name -> model for the checkpoint files (stem as name) plus B1; `only` keeps these names (in that order)."""
    from perception.learning.checkpoint import load_checkpoint       # torch: imported when models are loaded
    from perception.models import load_all
    from perception.models.b1 import B1

    load_all()
    models: dict = {}
    for f in files:
        if only is not None and f.stem not in only:
            continue
        models[f.stem] = load_checkpoint(f)
        models[f.stem].checkpoint_path = str(f)
    if "b1" not in models and (only is None or "b1" in only):
        models["b1"] = B1()
        models["b1"].checkpoint_path = None
    if only is not None:
        missing = [n for n in only if n not in models]
        if missing:
            have = ", ".join(sorted({f.stem for f in files} | {"b1"}))
            raise EvaluationError(f"--models: no checkpoint for {', '.join(missing)}; available: {have}")
    order = {n: i for i, n in enumerate(MODEL_ORDER)}
    return dict(sorted(models.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])))


def predict_each(model, observations: list, calibration) -> list:
    """One answer per drop: its `Prediction`, or the exception the model raised for it (a `PredictionError` with its
    reason, or any other exception: an untyped failure, itself a finding). The batch is tried first; when it raises,
    each drop is tried alone, so one drop the model refuses does not cost the others their answers."""
    try:
        return list(model.predict_batch(observations, calibration))
    except Exception:  # noqa: BLE001 - find which drops fail, and how
        pass
    out = []
    for obs in observations:
        try:
            out.append(model.predict_batch([obs], calibration)[0])
        except Exception as exc:  # noqa: BLE001 - reported per drop by the caller
            out.append(exc)
    return out


def model_entry(errors_cm: np.ndarray, pred_xy: np.ndarray, truth_pos: np.ndarray, calibration, view_height_m: float,
                object_half_size_m: float) -> dict:
    """One model's report entry without p-values (`summarise`'s keys) for its (n,) errors and (n, 2) predictions."""
    by_h = task_success_by_height(pred_xy, truth_pos, calibration, view_height_m, object_half_size_m)
    return summarise(errors_cm, by_h, view_height_m)


def evaluate(ds: ObservationDataset, models: dict, view_height_m: float, object_half_size_m: float,
             chunk: int = 32, progress: bool = True) -> dict:
    """Run every model on every drop of `ds`; returns the per-drop arrays and the report.

    Returns:
        {"report": {...}, "info": {dataset, split, n_drops, object_half_size_m, checkpoints}, "pred_xy": {name: (n, 2)}, "traj_px": {name: (n, 135, 2)}, "errors": {name: (n,)},
         "truth_xy": (n, 2), "truth_complete_px": (n, 135, 2), "seeds": [...]}
    """
    n = len(ds)
    pred_xy = {k: np.zeros((n, 2)) for k in models}
    traj = {k: np.zeros((n, 135, 2)) for k in models}
    truth_xy, truth_pos, truth_px = np.zeros((n, 2)), np.zeros((n, 3)), np.zeros((n, 135, 2))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="evaluate", unit="drop")
    calib = ds.calibration
    for start in range(0, n, chunk):
        idx = range(start, min(n, start + chunk))
        drops = [ds.drop(i) for i in idx]
        observations = [observation_of(d) for d in drops]
        for i, d in zip(idx, drops):
            t = truth_of(d)
            truth_xy[i], truth_pos[i], truth_px[i] = t.end_xy_m, t.end_position_m, t.complete_px
        del drops
        for name, model in models.items():
            try:
                preds = model.predict_batch(observations, calib)
            except PerceptionError as exc:
                raise EvaluationError(f"model {name!r} cannot predict on {ds.path}: {exc}") from None
            for i, p in zip(idx, preds):
                pred_xy[name][i] = p.end_xy_m
                traj[name][i] = p.trajectory_px
        if bar is not None:
            bar.update(len(idx))
    if bar is not None:
        bar.close()
    errors = {k: displacement_error_cm(pred_xy[k], truth_xy) for k in models}
    out_models = {}
    for name, model in models.items():
        entry = model_entry(errors[name], pred_xy[name], truth_pos, calib, view_height_m, object_half_size_m)
        entry["p_value_vs_multimodal"] = (paired_p_value(errors[name], errors[REFERENCE])
                                          if REFERENCE in models and name != REFERENCE else None)
        out_models[name] = entry
    holm = holm_adjust({k: v["p_value_vs_multimodal"] for k, v in out_models.items()})
    for name, entry in out_models.items():
        entry["p_value_vs_multimodal_holm"] = holm[name]
        entry["n"] = entry.pop("n")               # the documented key order
    report = {"view_height_m": float(view_height_m), "models": out_models}
    info = {"dataset": str(ds.path), "split": ds.split if ds.split is not None else "all", "n_drops": n,
            "object_half_size_m": float(object_half_size_m),
            "checkpoints": {k: getattr(m, "checkpoint_path", None) for k, m in models.items()}}
    return {"report": report, "info": info, "pred_xy": pred_xy, "traj_px": traj, "errors": errors, "truth_xy": truth_xy,
            "truth_complete_px": truth_px, "seeds": ds.seeds}


def format_p(p: float | None) -> str:
    """A p-value for a table: '-' when undefined, 3 significant digits in e-notation below 0.001."""
    return "-" if p is None else (f"{p:.2e}" if p < 1e-3 else f"{p:.3f}")


def markdown_table(report: dict, info: dict) -> str:
    """The report as a markdown table (Table 1); `info` names the dataset, split and drop count."""
    vh = report["view_height_m"]
    heights = [k for k in next(iter(report["models"].values()))["task_success_by_height"]] if report["models"] else []
    others = [h for h in heights if h != height_key(vh)]
    head = (f"| model | task success @ {vh:.2f} m | " + " | ".join(f"@ {h} m" for h in others)
            + " | TDE mean (cm) | TDE std (cm) | TDE median (cm) | p vs multimodal | p (Holm) | n |")
    sep = "|" + "---|" * (head.count("|") - 1)
    rows = [f"Evaluated on {info['dataset']} ({info['split']}, {info['n_drops']} drops); task success with the "
            f"wrist camera {vh:.2f} m above the table over the predicted end point.", "", head, sep]
    for name, m in report["models"].items():
        rows.append(f"| {name} | {100 * m['task_success_rate']:.1f} % | "
                    + " | ".join(f"{100 * m['task_success_by_height'][h]:.1f} %" for h in others)
                    + f" | {m['tde_cm_mean']:.2f} | {m['tde_cm_std']:.2f} | {m['tde_cm_median']:.2f} | "
                      f"{format_p(m['p_value_vs_multimodal'])} | {format_p(m['p_value_vs_multimodal_holm'])} | "
                      f"{m['n']} |")
    return "\n".join(rows) + "\n"


def write_plots(result: dict, folder: Path, calibration, n_drops: int = N_FIG5) -> list[Path]:
    """Fig. 5 (sample trajectories against the truth, wrist px) and one error histogram per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    n = len(result["truth_xy"])
    picks = sorted(set(np.linspace(0, n - 1, min(n_drops, n)).round().astype(int).tolist()))
    k = calibration.wrist_camera.intrinsics
    fig, axes = plt.subplots(1, len(picks), figsize=(4.2 * len(picks), 4.0), squeeze=False)
    for ax, i in zip(axes[0], picks):
        t = result["truth_complete_px"][i]
        ax.plot(t[:65, 0], t[:65, 1], "k.-", lw=1.5, ms=3, label="observed")
        ax.plot(t[64:, 0], t[64:, 1], "k--", lw=1.5, label="truth")
        ax.plot(t[-1, 0], t[-1, 1], "k*", ms=10)
        for name, tr in result["traj_px"].items():
            line, = ax.plot(tr[i, 64:, 0], tr[i, 64:, 1], lw=1.2, label=name)
            ax.plot(tr[i, -1, 0], tr[i, -1, 1], "o", color=line.get_color(), ms=4)
        ax.add_patch(plt.Rectangle((-0.5, -0.5), k.width, k.height, fill=False, ec="0.6", lw=0.8))
        ax.set_title(f"drop {result['seeds'][i]}")
        ax.set_xlabel("u (wrist px)")
        ax.set_ylabel("v (wrist px)")
        ax.invert_yaxis()
        ax.set_aspect("equal", adjustable="datalim")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle("Sample trajectories (release-pose wrist image; grey: its frame)")
    fig.tight_layout()
    p = folder / "fig5_trajectories.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    written.append(p)
    top = max(float(np.percentile(e, 99)) for e in result["errors"].values())
    bins = np.linspace(0, max(top, 1.0), 31)
    for name, e in result["errors"].items():
        fig, ax = plt.subplots(figsize=(5, 3.4))
        ax.hist(np.clip(e, 0, bins[-1]), bins=bins, color="C0")
        ax.axvline(float(e.mean()), color="C3", lw=1.2, label=f"mean {e.mean():.2f} cm")
        ax.axvline(float(np.median(e)), color="C2", lw=1.2, ls="--", label=f"median {np.median(e):.2f} cm")
        ax.set_xlabel("target displacement error (cm)")
        ax.set_ylabel("drops")
        ax.set_title(f"{name}: end-location error, {len(e)} drops")
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = folder / f"errors_{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    if REFERENCE in result["errors"]:
        written += _paired_plots(result["errors"], folder, plt)
    return written


def _paired_plots(errors: dict, folder: Path, plt) -> list[Path]:
    """`paired_<model>.png` for every model but the reference: its per-drop error against the multimodal model's
    (the pairs the t-test compares; points above the diagonal are drops where the multimodal model is closer)."""
    ref = errors[REFERENCE]
    written = []
    for name, e in errors.items():
        if name == REFERENCE:
            continue
        top = float(max(np.percentile(ref, 99.5), np.percentile(e, 99.5), 1.0))
        fig, ax = plt.subplots(figsize=(4.4, 4.2))
        ax.plot(np.clip(ref, 0, top), np.clip(e, 0, top), ".", ms=3, alpha=0.6)
        ax.plot([0, top], [0, top], "k-", lw=0.8)
        closer = float(np.mean(ref < e))
        p_value = paired_p_value(e, ref)
        p_text = "undefined" if p_value is None else f"{p_value:.2g}"
        ax.set_xlabel(f"{REFERENCE} error (cm)")
        ax.set_ylabel(f"{name} error (cm)")
        ax.set_title(f"{name} vs {REFERENCE}: mean {e.mean():.2f} vs {ref.mean():.2f} cm,\n"
                     f"p = {p_text}, {REFERENCE} closer on {100 * closer:.0f} % of {len(e)}",
                     fontsize=9)
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
        ax.set_aspect("equal")
        fig.tight_layout()
        p = folder / f"paired_{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written


def scoring_settings(ds: ObservationDataset, view_height_m: float | None = None) -> tuple[float, float]:
    """(view height (m), object half-size (m)) for scoring a dataset: `view_height_m`, or the scenario's
    `recovery.view_height_m`; half the scenario's `object.size_m`.

    Raises:
        EvaluationError: the view height is not in (0, 5] m.
    """
    scenario = ds.drops.manifest.get("scenario", {})
    view_h = view_height_of(scenario) if view_height_m is None else view_height_m
    if not (np.isfinite(view_h) and 0.0 < view_h <= 5.0):
        raise EvaluationError(f"--view-height {view_h!r} must be in (0, 5] m")
    return float(view_h), float(scenario.get("object", {}).get("size_m", 0.03)) / 2.0


def _error(msg: str) -> None:
    print(f"error: {' '.join(str(msg).split())}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    from rig.cli import Parser

    p = Parser(prog="python -m perception.evaluate",
               description="Evaluate B1 and every checkpoint of a folder on a dataset (Table 1).")
    p.add_argument("--data", type=Path, required=True, help="dataset folder")
    p.add_argument("--checkpoints", type=Path, required=True, help="folder of *.pt checkpoints")
    p.add_argument("--report", type=Path, default=None, help="JSON report path")
    p.add_argument("--markdown", type=Path, default=None, help="markdown table path")
    p.add_argument("--split", default="test", help="test (default), all, train or val")
    p.add_argument("--plots", type=Path, default=None, help="folder for Fig. 5 and the error histograms")
    p.add_argument("--models", nargs="+", default=None, help="evaluate only these (checkpoint stems, b1)")
    p.add_argument("--view-height", type=float, default=None,
                   help="camera height for task success (m; default: the scenario's recovery.view_height_m)")
    p.add_argument("--chunk", type=int, default=32, help="drops per predict_batch call (default 32)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from rig.cli import CliError, check_output_dir, check_output_file

    try:
        for option, path, suffixes in (("--report", args.report, (".json",)), ("--markdown", args.markdown, (".md",))):
            if path is not None:
                check_output_file(path, option, suffixes)
        if args.plots is not None:
            check_output_dir(args.plots, "--plots")
    except CliError as exc:
        _error(str(exc))
        return 2
    try:
        if args.split not in SPLIT_CHOICES:
            raise EvaluationError(f"--split {args.split!r} is not valid; choose one of {', '.join(SPLIT_CHOICES)}")
        if args.chunk < 1:
            raise EvaluationError(f"--chunk must be at least 1, got {args.chunk}")
        ds = ObservationDataset(args.data, split=None if args.split == "all" else args.split)
        from perception.lockbox import refusal

        why_not = refusal(ds.drops.manifest, args.data)
        if why_not:
            raise EvaluationError(why_not)
        if len(ds) == 0:
            raise EvaluationError(f"{args.data}: the {args.split} split holds no drops")
        view_h, half = scoring_settings(ds, args.view_height)
        models = load_models(find_checkpoints(args.checkpoints), args.models)
        result = evaluate(ds, models, view_h, half, chunk=args.chunk, progress=not args.quiet)
        report = result["report"]
        if args.report is not None:
            args.report.parent.mkdir(parents=True, exist_ok=True)
            args.report.write_text(json.dumps(report, indent=2) + "\n")
        table = markdown_table(report, result["info"])
        if args.markdown is not None:
            args.markdown.parent.mkdir(parents=True, exist_ok=True)
            args.markdown.write_text(table)
        if args.plots is not None:
            write_plots(result, args.plots, ds.calibration)
    except (EvaluationError, DatasetError, PerceptionError) as exc:     # CheckpointError is a PerceptionError
        _error(str(exc))
        return 2
    except OSError as exc:
        _error(f"I/O error: {exc.strerror or exc}{': ' + str(exc.filename) if exc.filename else ''}")
        return 2
    print(table, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
