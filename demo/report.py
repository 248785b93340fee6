"""The demo's figures: one progress line per trial, the summary table and the JSON report.

Report layout::

    {"scenario": str, "predictor": str, "complete": bool, "trials_planned": int,
     "success_rate": f, "task_success_rate": f, "ask_for_help_rate": f,
     "trials": [{"seed": int, "outcome": "grasped" | "asked_for_help" | "missed" | "grasped_unverified",
                 "reason": str, "message": str, "end_error_cm": f | null, "predicted_end_xy_m": [x, y],
                 "true_end_xy_m": [x, y] | null, "visible_at_predicted": bool, "looks": int, "wall_s": f, "sim_s": f}]}

`success_rate` counts grasped trials, `task_success_rate` trials whose object was in the wrist image at the first
look, `ask_for_help_rate` trials that asked for help; each over the trials finished. The demo rewrites the report
after every trial: on a rig without ground truth (a real arm) a grasp is "grasped_unverified" and the end error and
true end are null (unknown). `message` is the recovery's own words for a trial that asked for help (which check or
monitor stopped it, with its figures) and "" for a grasp. `complete` is false until all `trials_planned` have run
(an interrupted run keeps its finished trials and stays incomplete).
"""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

REPORT_KEYS = ("scenario", "predictor", "complete", "trials_planned", "success_rate", "task_success_rate",
               "ask_for_help_rate", "trials")
TRIAL_KEYS = ("seed", "outcome", "reason", "message", "end_error_cm", "predicted_end_xy_m", "true_end_xy_m",
              "visible_at_predicted", "looks", "wall_s", "sim_s")


def _rate(results, predicate) -> float:
    return float(sum(1 for r in results if predicate(r)) / len(results)) if results else 0.0


def build_report(scenario_name: str, predictor_name: str, results, trials_planned: int | None = None,
                 complete: bool = True) -> dict:
    """The JSON report (see the module docstring) of a list of `demo.trial.TrialResult` (`trials_planned`: the
    run's trial count, default the results'; `complete`: whether all of them ran)."""
    return {
        "scenario": str(scenario_name),
        "predictor": str(predictor_name),
        "complete": bool(complete),
        "trials_planned": int(len(results) if trials_planned is None else trials_planned),
        "success_rate": _rate(results, lambda r: r.outcome == "grasped"),
        "task_success_rate": _rate(results, lambda r: r.visible_at_predicted),
        "ask_for_help_rate": _rate(results, lambda r: r.outcome == "asked_for_help"),
        "trials": [r.report_entry() for r in results],
    }


def write_report(path, report: dict) -> Path:
    """Write the report as indented JSON, atomically (`rig.files.atomic_output`); returns the path."""
    from rig.files import atomic_output

    path = Path(path)
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(report, indent=2) + "\n")
    return path


def progress_line(index: int, total: int, result) -> str:
    """One line per trial: `[ 3/20] seed 3: grasped  error 4.1 cm  in view  looks 2  wall 3.1 s  sim 9.8 s`; a trial
    that asked for help gets a second, indented line with the recovery's message."""
    reason = f" ({result.reason})" if result.reason else ""
    view = "in view" if result.visible_at_predicted else "not in view"
    width = len(str(total))
    return (f"[{index:>{width}}/{total}] seed {result.seed}: {result.outcome}{reason}  error "
            f"{result.end_error_cm:5.1f} cm  {view} at first look  looks {result.looks}  wall {result.wall_s:.1f} s"
            f"  sim {result.sim_s:.1f} s" + (f"\n{' ' * (width * 2 + 4)}{result.message}" if result.message else ""))


def summary_table(report: dict, results) -> str:
    """A readable summary of a run: rates, outcomes and reasons, errors and times."""
    n = len(results)
    planned = report.get("trials_planned", n)
    of = "" if report.get("complete", True) else f" of {planned} (interrupted)"
    lines = [f"scenario {report['scenario']}  predictor {report['predictor']}  trials {n}{of}"]
    if n == 0:
        return lines[0]
    err = np.array([r.end_error_cm for r in results], dtype=float)
    err = err[np.isfinite(err)]           # unknown without ground truth
    wall = np.array([r.wall_s for r in results])
    sim = np.array([r.sim_s for r in results])
    grasp_t = [r.time_to_grasp_s for r in results if r.time_to_grasp_s is not None]
    outcomes = Counter(r.outcome for r in results)
    reasons = Counter(r.reason for r in results if r.reason)
    rows = [
        ("grasped", f"{100 * report['success_rate']:.1f} %"),
        ("in view at first look", f"{100 * report['task_success_rate']:.1f} %"),
        ("asked for help", f"{100 * report['ask_for_help_rate']:.1f} %"),
        ("missed (silent)", f"{outcomes.get('missed', 0)}"),
        ("grasped, not verified (no ground truth)", f"{outcomes.get('grasped_unverified', 0)}"),
        ("ask-for-help reasons", ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "-"),
        ("end error median / mean / max", f"{np.median(err):.1f} / {err.mean():.1f} / {err.max():.1f} cm"
                                          if len(err) else "- (no ground truth)"),
        ("looks median / max", f"{np.median([r.looks for r in results]):.0f} / {max(r.looks for r in results)}"),
        ("time to grasp mean (recovery, sim)", f"{np.mean(grasp_t):.1f} s" if grasp_t else "-"),
        ("wall per trial median", f"{np.median(wall):.2f} s"),
        ("sim per trial median", f"{np.median(sim):.2f} s"),
        ("real-time factor (sim / wall)", f"{sim.sum() / wall.sum():.1f} x"),
        ("table contacts / envelope violations", f"{sum(r.table_contact_steps for r in results)} / "
                                                 f"{sum(r.envelope_violations for r in results)}"),
    ]
    width = max(len(k) for k, _ in rows)
    lines += [f"  {k:<{width}}  {v}" for k, v in rows]
    return "\n".join(lines)


__all__ = ["REPORT_KEYS", "TRIAL_KEYS", "build_report", "write_report", "progress_line", "summary_table"]
