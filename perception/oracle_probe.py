"""How much of the end error the robot's inputs leave: B6 refitted with simulation truth that no robot sees.

    python -m perception.oracle_probe --data data/SR --checkpoints checkpoints [--eval data/DC150] \\
        [--report R.json] [--markdown R.md]

A diagnostic, not a model: its oracle columns come from the simulator's truth and the scenario's per-drop draws,
which `docs/DESIGN.md` ("What a model may see") keeps from every model. It answers one question: if B6 (the shipped
checkpoint's features, hyper-parameters and target frame, refitted) were also told

- `table`: the drop's table-top material (one-hot) and its friction and restitution factors
  (`sim.realism.materials`; drawn per drop under `realistic`), or
- `impacts`: where and when the first impact and the last impact that the recording holds were (perfect
  localisation of what can be heard), relative to the last observed track point and frame, plus the number of
  impact peaks heard, or
- `both`,

how low would its mean end error go? Rows are scored by K-fold cross-validation over `--data` (all its splits),
and, with `--eval`, fitted on all of `--data` and scored on `--eval`. A floor well above a target says that the target
needs other sensors, not another model.

Exit status 2 with one line on stderr for a user error (a missing folder or checkpoint, a dataset that is not
`realistic`).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ORACLES = ("robot inputs", "table", "impacts", "both")
"""The rows: B6's own inputs, then with each oracle group added."""


class ProbeError(ValueError):
    """A dataset or checkpoint the probe cannot use."""


def sensor_draws(ds) -> list:
    """Each drop's `sim.realism.draw.SensorDraw` under the dataset's scenario (None for each under `ideal`)."""
    from sim.realism.draw import draw_sensors
    from sim.scenario import scenario_from_dict

    sc = scenario_from_dict(ds.drops.manifest["scenario"])
    return [draw_sensors(sc.sensors, seed, sc.table.center_xy_m, sc.table.size_m) for seed in ds.seeds]


def table_columns(ds, draws: list | None = None) -> tuple[np.ndarray, list[str]]:
    """(n, 6) the drops' table material one-hot (sorted names) and its friction and restitution factors, from
    `draws` (default `sensor_draws`).

    Raises:
        ProbeError: the dataset's scenario draws nothing (the `ideal` preset: one table for every drop).
    """
    from sim.realism.materials import MATERIALS

    names = sorted(MATERIALS)
    rows = []
    for draw in sensor_draws(ds) if draws is None else draws:
        if draw is None:
            raise ProbeError(f"{ds.path}: its scenario uses the ideal sensors, whose table never changes; the table "
                             f"oracle needs a realistic dataset")
        m = draw.physics.table_material
        rows.append([float(m == k) for k in names] + [MATERIALS[m].friction_factor, MATERIALS[m].restitution_factor])
    return np.asarray(rows, dtype=float), [f"material_{k}" for k in names] + ["friction_factor",
                                                                              "restitution_factor"]


CLICK_GUARD_S = 0.01
"""A recorded peak more than this before the physics' first impact is the gripper's release click (s)."""


def audible_impact_times(fields: dict, av_offset_s: float = 0.0) -> np.ndarray:
    """(P,) sim times (s) of the impact peaks a drop's recording holds: the generator's peak times
    (`audio_peak_times_s`, clip time) less the drop's audio-video offset, without the release click.

    The physics' own last contact (`last_impact_t_s`) is no such time: the object's last micro-contacts while it
    slides to rest are inaudible, and it lies a median 0.3 cm from the end (SR, 2026-12-22), so an oracle built on it
    would hand the model the answer."""
    t = np.asarray(fields["audio_peak_times_s"], dtype=float) - float(av_offset_s)
    return t[t >= float(fields["first_impact_t_s"]) - CLICK_GUARD_S]


def av_offsets(ds, draws: list | None = None) -> np.ndarray:
    """(n,) each drop's drawn audio-video offset (s; 0 under the ideal sensors), from `draws` (default
    `sensor_draws`)."""
    draws = sensor_draws(ds) if draws is None else draws
    return np.array([0.0 if d is None else d.camera.av_offset_s for d in draws])


def impact_columns(ds, last_xy: np.ndarray, direction: np.ndarray, offsets_s: np.ndarray | None = None
                   ) -> tuple[np.ndarray, list[str]]:
    """(n, 7) the true xy of the first impact and of the last audible one (m, along and across the direction of
    travel from the last observed point), their times after the last observed frame (s), and the number of impact
    peaks heard (`audible_impact_times`), from each drop's truth; `offsets_s`: (n,) the drops' audio-video offsets
    (default `av_offsets`)."""
    from perception.models.b6 import to_target

    offsets_s = av_offsets(ds) if offsets_s is None else np.asarray(offsets_s, dtype=float)
    rows = []
    for i in range(len(ds)):
        f = ds.truth(i).fields
        n_obs = int(f["n_observed"])
        t_last_frame = float(np.asarray(f["frame_times_s"], dtype=float)[max(n_obs - 1, 0)])
        heard = audible_impact_times(f, offsets_s[i])
        t_first = float(f["first_impact_t_s"])
        t_heard = float(heard[-1]) if len(heard) else t_first
        row = []
        for xy, t_event in ((np.asarray(f["first_impact_xy_m"], dtype=float)[:2], t_first),
                            (_true_xy_at(f, t_heard), t_heard)):
            along, across = to_target((xy - last_xy[i])[None], direction[i][None], "track")[0]
            row += [float(along), float(across), t_event - t_last_frame]
        row.append(float(len(heard)))
        rows.append(row)
    names = ["first_impact_along_m", "first_impact_across_m", "first_impact_dt_s", "last_heard_along_m",
             "last_heard_across_m", "last_heard_dt_s", "n_heard"]
    return np.asarray(rows, dtype=float), names


def _true_xy_at(fields: dict, t_s: float) -> np.ndarray:
    """The object's true xy at sim time `t_s` (m), linearly interpolated along its true trajectory."""
    t = np.asarray(fields["true_t_s"], dtype=float)
    p = np.asarray(fields["true_position_m"], dtype=float)
    return np.array([np.interp(t_s, t, p[:, 0]), np.interp(t_s, t, p[:, 1])])


def probe(data, checkpoint_b6, eval_data=None, folds: int = 5, seed: int = 0, log=print) -> dict:
    """The probe's figures (module docstring): {"data", "eval", "rows": [{"oracle", "n_features",
    "cv_tde_cm_mean", "cv_errors_cm", "eval_tde_cm_mean", "eval_errors_cm"}], "after_last_heard_cm": {set: {"median",
    "mean", "p90"}}} (errors per drop, cm; the last entry: how far each drop's object ends from where it was at the
    last impact its recording holds)."""
    from perception.models.b6 import B6, cv_error_cm, dataset_design, fit_regressors, from_target, to_target

    cfg = checkpoint_b6.config
    sets = {"data": data} if eval_data is None else {"data": data, "eval": eval_data}
    design = {}
    for key, ds in sets.items():
        draws = sensor_draws(ds)
        tab, _ = table_columns(ds, draws)               # first: it refuses an ideal dataset
        log(f"features of {len(ds)} drops of {ds.path}")
        X, _, last, d, _, end = dataset_design(ds, cfg, progress=False)
        imp, _ = impact_columns(ds, last, d, av_offsets(ds, draws))
        design[key] = {"robot inputs": X, "table": np.hstack([X, tab]), "impacts": np.hstack([X, imp]),
                       "both": np.hstack([X, tab, imp]), "last": last, "d": d, "end": end}
    out = {"data": str(data.path), "eval": str(eval_data.path) if eval_data is not None else None,
           "target_frame": cfg.target_frame, "regressor": dict(cfg.regressor), "folds": folds, "rows": [],
           "after_last_heard_cm": {}}
    for key, D in design.items():
        heard = D["impacts"][:, -4:-2]                  # the last heard impact, along and across (m)
        gap = np.linalg.norm(D["last"] + from_target(heard, D["d"], "track") - D["end"], axis=1) * 100
        out["after_last_heard_cm"][key] = {"median": float(np.median(gap)), "mean": float(gap.mean()),
                                           "p90": float(np.percentile(gap, 90))}
    D = design["data"]
    for name in ORACLES:
        cv, err = cv_error_cm(D[name], D["last"], D["d"], D["end"], cfg.regressor, cfg.target_frame, folds, seed)
        row = {"oracle": name, "n_features": int(D[name].shape[1]), "cv_tde_cm_mean": cv,
               "cv_errors_cm": err.tolist()}
        if eval_data is not None:
            E = design["eval"]
            regs = fit_regressors(D[name], to_target(D["end"] - D["last"], D["d"], cfg.target_frame), cfg.regressor,
                                  seed)
            fitted = B6(cfg, regs, [f"x{k}" for k in range(D[name].shape[1])])
            e = np.linalg.norm(fitted.predict_features(E[name], E["last"], E["d"]) - E["end"], axis=1) * 100
            row["eval_tde_cm_mean"], row["eval_errors_cm"] = float(e.mean()), e.tolist()
        log(f"  {name:13s} {row['n_features']:3d} features: CV {cv:.2f} cm"
            + (f", {eval_data.path.name} {row['eval_tde_cm_mean']:.2f} cm" if eval_data is not None else ""))
        out["rows"].append(row)
    return out


def markdown(result: dict) -> str:
    """The probe's table (mean end error, cm; paired p against the robot-inputs row)."""
    from perception.learning.metrics import paired_p_value

    base = result["rows"][0]
    ev = result["eval"] is not None
    head = f"| B6 refitted with | features | {result['folds']}-fold CV on {Path(result['data']).name} (cm) |"
    sep = "|---|---|---|"
    if ev:
        head += f" fitted on it, scored on {Path(result['eval']).name} (cm) | p vs robot inputs |"
        sep += "---|---|"
    lines = [head, sep]
    notes = [f"{Path(result[k]).name}: the object ends a median {g['median']:.1f} cm (mean {g['mean']:.1f}, 90th "
             f"percentile {g['p90']:.1f}) from where it was at the last impact the recording holds"
             for k, g in result.get("after_last_heard_cm", {}).items()]
    for r in result["rows"]:
        line = f"| {r['oracle']} | {r['n_features']} | {r['cv_tde_cm_mean']:.2f} |"
        if ev:
            p = None if r is base else paired_p_value(r["eval_errors_cm"], base["eval_errors_cm"])
            line += f" {r['eval_tde_cm_mean']:.2f} | {'-' if p is None else f'{p:.2g}'} |"
        lines.append(line)
    return "\n".join(lines) + "\n" + "".join(f"\n{n}\n" for n in notes)


def main(argv: list[str] | None = None) -> int:
    from rig.cli import Parser, description_of

    p = Parser(prog="python -m perception.oracle_probe", description=description_of(__doc__))
    p.add_argument("--data", required=True, type=Path, help="realistic dataset folder, all splits (required)")
    p.add_argument("--checkpoints", type=Path, default=Path("checkpoints"),
                   help="folder holding b6.pt, whose configuration is refitted (default checkpoints)")
    p.add_argument("--eval", type=Path, default=None, help="another realistic dataset to score the fits on")
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds (default 5)")
    p.add_argument("--report", type=Path, default=None, help="JSON report to write")
    p.add_argument("--markdown", type=Path, default=None, help="markdown table to write")
    args = p.parse_args(argv)
    from perception.data.format import DatasetError
    from perception.data.observation import ObservationDataset
    from perception.learning.checkpoint import CheckpointError, load_checkpoint
    from perception.models.b6 import B6

    try:
        if args.folds < 2:
            raise ProbeError(f"--folds must be at least 2, got {args.folds}")
        model = load_checkpoint(args.checkpoints / "b6.pt")
        if not isinstance(model, B6):
            raise ProbeError(f"{args.checkpoints / 'b6.pt'}: a {model.name!r} model, not B6")
        data = ObservationDataset(args.data)
        ev = ObservationDataset(args.eval) if args.eval is not None else None
        result = probe(data, model, ev, args.folds, log=lambda s: print(s, file=sys.stderr))
    except (ProbeError, CheckpointError, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    table = markdown(result)
    print(table, end="")
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(result, indent=1) + "\n")
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
