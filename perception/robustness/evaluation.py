"""Every model under every condition: per-drop answers or refusals, scored with `perception.evaluate`'s metrics.

A condition is a perturbation of each drop's recording (`perception.robustness.perturbations.CONDITIONS`) or, for a
shift (another room, another table), another dataset evaluated as it is. For each (condition, model): task success
over all drops (a refused drop counts as a failure: the robot has no prediction to look at), TDE over the answered
drops (mean, standard deviation, median), the number answered and refused with the refusals' reasons
(`PredictionError.reason`; an exception of another type is counted as `untyped:<its class>`, a crash), and the
paired t-test against the multimodal model on the drops both answered with its Holm adjustment over the baselines.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from perception.data.observation import ObservationDataset, truth_of
from perception.errors import PredictionError
from perception.evaluate import REFERENCE, holm_adjust, model_entry, predict_each
from perception.learning.metrics import displacement_error_cm, paired_p_value
from perception.robustness.perturbations import CONDITIONS, Condition, recording_of


@dataclass
class DatasetRun:
    """One dataset and the conditions to apply to it: `label` names its rows (the shift's name, or None for the
    main dataset, whose rows are the condition names)."""

    ds: ObservationDataset
    conditions: list[Condition]
    label: str | None = None
    count: int | None = None

    @property
    def n(self) -> int:
        return len(self.ds) if self.count is None else min(self.count, len(self.ds))

    def row_name(self, condition: Condition) -> str:
        return condition.name if self.label is None else self.label


def refusal_reason(exc: BaseException) -> str:
    """A refusal's reason: a `PredictionError`'s `reason`, or `untyped:<class name>` for any other exception."""
    return exc.reason if isinstance(exc, PredictionError) else f"untyped:{type(exc).__name__}"


def run_dataset(run: DatasetRun, models: dict, chunk: int = 16, bar=None) -> dict:
    """Answers of every model for every drop of `run` under each of its conditions.

    Returns:
        {row name: {"pred_xy": {model: (n, 2) NaN where refused}, "refused": {model: [reason or None] * n},
                    "messages": {model: {reason: first message}}}, "_truth": (n, 3), "_seeds": [...]}
    """
    n = run.n
    calib = run.ds.calibration
    rows = {run.row_name(c): {"pred_xy": {m: np.full((n, 2), np.nan) for m in models},
                              "refused": {m: [None] * n for m in models}, "messages": {m: {} for m in models}}
            for c in run.conditions}
    truth = np.zeros((n, 3))
    seeds = []
    for start in range(0, n, chunk):
        idx = list(range(start, min(n, start + chunk)))
        drops = [run.ds.drop(i) for i in idx]
        recordings = [recording_of(d) for d in drops]
        for i, d in zip(idx, drops):
            truth[i] = truth_of(d).end_position_m
            seeds.append(int(d.seed))
        drop_seeds = [int(d.seed) for d in drops]
        del drops
        for cond in run.conditions:
            row = rows[run.row_name(cond)]
            observations = [cond.apply(r, calib, s)[0].observation() for r, s in zip(recordings, drop_seeds)]
            for name, model in models.items():
                for i, answer in zip(idx, predict_each(model, observations, calib)):
                    if isinstance(answer, BaseException):
                        reason = refusal_reason(answer)
                        row["refused"][name][i] = reason
                        row["messages"][name].setdefault(reason, " ".join(str(answer).split())[:300])
                    else:
                        row["pred_xy"][name][i] = answer.end_xy_m
            if bar is not None:
                bar.update(len(idx))
    return {**rows, "_truth": truth, "_seeds": seeds}


def score_row(row: dict, truth_pos: np.ndarray, calibration, view_height_m: float, object_half_size_m: float) -> dict:
    """{model: entry} of one condition (see the module docstring for the keys)."""
    out = {}
    errors = {}
    for name, pred in row["pred_xy"].items():
        ok = np.isfinite(pred).all(axis=1)
        n = len(pred)
        if ok.any():
            err = displacement_error_cm(pred[ok], truth_pos[ok, :2])
            entry = model_entry(err, pred[ok], truth_pos[ok], calibration, view_height_m, object_half_size_m)
            # task success over every drop: a refused drop is a failure
            entry["task_success_rate"] = entry["task_success_rate"] * int(ok.sum()) / n
            entry["task_success_by_height"] = {h: v * int(ok.sum()) / n
                                               for h, v in entry["task_success_by_height"].items()}
        else:
            err = np.zeros(0)
            entry = {"task_success_rate": 0.0, "task_success_by_height": {}, "tde_cm_mean": None,
                     "tde_cm_std": None, "tde_cm_median": None, "n": 0}
        full = np.full(n, np.nan)
        full[ok] = err
        errors[name] = full
        entry.pop("n")
        reasons = Counter(r for r in row["refused"][name] if r is not None)
        entry.update({"n_drops": n, "n_answered": int(ok.sum()), "n_refused": int(n - ok.sum()),
                      "refusals": dict(sorted(reasons.items())), "refusal_messages": row["messages"][name]})
        out[name] = entry
    for name, entry in out.items():
        p = None
        if REFERENCE in errors and name != REFERENCE:
            both = np.isfinite(errors[name]) & np.isfinite(errors[REFERENCE])
            p = paired_p_value(errors[name][both], errors[REFERENCE][both]) if both.sum() >= 2 else None
        entry["p_value_vs_multimodal"] = p
    holm = holm_adjust({k: v["p_value_vs_multimodal"] for k, v in out.items()})
    for name, entry in out.items():
        entry["p_value_vs_multimodal_holm"] = holm[name]
    return out


def run_all(runs: list[DatasetRun], models: dict, scoring: dict, chunk: int = 16, progress: bool = True) -> dict:
    """The report: {"models": [...], "conditions": {row: {"description", "kind", "dataset", "models": {...}}}}.

    Args:
        runs: the main dataset with its conditions, then one run per shift.
        models: name -> model (`perception.evaluate.load_models`).
        scoring: dataset path -> (view height m, object half-size m) (`perception.evaluate.scoring_settings`).
    """
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(r.n * len(r.conditions) for r in runs), desc="robustness", unit="drop")
    conditions = {}
    try:
        for run in runs:
            answers = run_dataset(run, models, chunk=chunk, bar=bar)
            view_h, half = scoring[str(run.ds.path)]
            for cond in run.conditions:
                row = run.row_name(cond)
                conditions[row] = {
                    "description": cond.description if run.label is None else f"another dataset: {run.ds.path}",
                    "kind": cond.kind if run.label is None else "shift", "dataset": str(run.ds.path),
                    "view_height_m": view_h,
                    "models": score_row(answers[row], answers["_truth"], run.ds.calibration, view_h, half)}
    finally:
        if bar is not None:
            bar.close()
    return {"models": list(models), "conditions": conditions}


def _cm(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def markdown_report(report: dict, caption: str) -> str:
    """Two tables, rows = conditions, columns = models: TDE (mean, with the median and refusals) and task success."""
    names = report["models"]
    head = "| condition | " + " | ".join(names) + " |"
    sep = "|" + "---|" * (len(names) + 1)
    out = [caption, "", "TDE mean (cm) over the answered drops [median]; `(r k)`: k drops refused (reasons in the "
                        "JSON report).", "", head, sep]
    for row, c in report["conditions"].items():
        cells = []
        for m in names:
            e = c["models"][m]
            cell = f"{_cm(e['tde_cm_mean'])} [{_cm(e['tde_cm_median'])}]"
            if e["n_refused"]:
                cell += f" (r {e['n_refused']})"
            cells.append(cell)
        out.append(f"| {row} | " + " | ".join(cells) + " |")
    out += ["", f"Task success @ {next(iter(report['conditions'].values()))['view_height_m']:.2f} m over all drops "
                "(a refused drop is a failure).", "", head, sep]
    for row, c in report["conditions"].items():
        out.append(f"| {row} | " + " | ".join(f"{100 * c['models'][m]['task_success_rate']:.1f} %" for m in names)
                   + " |")
    return "\n".join(out) + "\n"


__all__ = ["CONDITIONS", "DatasetRun", "markdown_report", "refusal_reason", "run_all", "run_dataset", "score_row"]
