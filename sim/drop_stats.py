"""Drop statistics of a scenario from physics alone (no rendering, no audio), as used to calibrate the release.

    python -m sim.drop_stats scenarios/cube_30cm.yaml --drops 200 [--workers 2] [--plot docs/drop_statistics.png]

Prints the fraction of drops that end outside the wrist camera's initial view, leave the table, hit the robot or do
not come to rest within the duration, and the distribution of travel after the first impact (straight-line xy
distance from the first impact's contact point to the resting centre).
"""
from __future__ import annotations

import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.errors import SimError
from sim.scenario import Scenario, load_scenario


@dataclass(frozen=True)
class DropOutcome:
    """The few facts of one drop that the statistics need."""

    seed: int
    travel_after_first_impact_m: float
    ends_outside_wrist_view: bool
    left_table: bool
    hit_robot: bool
    rest_time_s: float  # NaN when not at rest within the duration
    n_impacts: int
    end_xy_m: tuple[float, float]


def drop_outcome(scenario: Scenario, seed: int) -> DropOutcome:
    from sim.drop import simulate_drop

    r = simulate_drop(scenario, seed, cameras=(), audio=False)
    return DropOutcome(seed, r.travel_after_first_impact_m, r.ends_outside_wrist_view, r.left_table, r.hit_robot,
                       float("nan") if r.rest_time_s is None else r.rest_time_s, len(r.impacts),
                       (float(r.end_position_m[0]), float(r.end_position_m[1])))


def _outcome_job(args):
    return drop_outcome(*args)


def drop_outcomes(scenario: Scenario, seeds, workers: int = 1) -> list[DropOutcome]:
    """Outcomes of the given seeds, in seed order, over `workers` processes."""
    jobs = [(scenario, int(s)) for s in seeds]
    if workers <= 1:
        return [_outcome_job(j) for j in jobs]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(_outcome_job, jobs, chunksize=4))


def summarize(outcomes: list[DropOutcome]) -> dict:
    travel = np.array([o.travel_after_first_impact_m for o in outcomes])
    rest = np.array([o.rest_time_s for o in outcomes])
    return {
        "drops": len(outcomes),
        "ends_outside_wrist_view": float(np.mean([o.ends_outside_wrist_view for o in outcomes])),
        "left_table": float(np.mean([o.left_table for o in outcomes])),
        "hit_robot": float(np.mean([o.hit_robot for o in outcomes])),
        "not_at_rest": float(np.mean(np.isnan(rest))),
        "rest_time_max_s": float(np.nanmax(rest)) if np.isfinite(rest).any() else float("nan"),
        "rest_time_median_s": float(np.nanmedian(rest)) if np.isfinite(rest).any() else float("nan"),
        "travel_median_m": float(np.median(travel)),
        "travel_p10_m": float(np.percentile(travel, 10)),
        "travel_p90_m": float(np.percentile(travel, 90)),
        "impacts_median": float(np.median([o.n_impacts for o in outcomes])),
    }


def plot_outcomes(scenario: Scenario, outcomes: list[DropOutcome], path: Path) -> None:
    """Histogram of travel and a top-down scatter of end points with the wrist camera's initial view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    from sim.world import DropWorld

    with DropWorld(scenario) as world:
        world.prepare_release(np.random.default_rng(0))
        view = world.release_camera.footprint_on_plane(0.0)
    travel = np.array([o.travel_after_first_impact_m for o in outcomes]) * 100
    ends = np.array([o.end_xy_m for o in outcomes])
    out = np.array([o.ends_outside_wrist_view for o in outcomes])
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    a.hist(travel, bins=30, color="tab:red", alpha=0.75)
    a.axvline(np.median(travel), color="k", ls="--", label=f"median {np.median(travel):.1f} cm")
    a.set_xlabel("travel after the first impact (cm)")
    a.set_ylabel("drops")
    a.legend()
    a.set_title(f"{scenario.name}: {len(outcomes)} seeded drops")
    t = scenario.table
    b.add_patch(Rectangle((t.center_xy_m[0] - t.size_m[0] / 2, t.center_xy_m[1] - t.size_m[1] / 2), *t.size_m,
                          fc="#e8dcc8", ec="#8a7350"))
    b.add_patch(Polygon(view, closed=True, fill=False, ec="tab:blue", ls="--", lw=1.5, label="wrist initial view"))
    b.plot(ends[out, 0], ends[out, 1], ".", color="tab:red", ms=4, label=f"ends outside ({out.mean():.0%})")
    b.plot(ends[~out, 0], ends[~out, 1], ".", color="tab:gray", ms=4, label="ends inside")
    b.plot(*scenario.release.xy_m, "g+", ms=10, label="release")
    b.set_aspect("equal")
    b.set_xlabel("world x (m)")
    b.set_ylabel("world y (m)")
    b.legend(fontsize=7, loc="upper left")
    from sim.export import save_figure

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    from rig.cli import (IMAGE_SUFFIXES, CliError, Parser, check_output_file, description_of, fail, non_negative_int,
                         os_error_text, positive_int)

    parser = Parser(prog="python -m sim.drop_stats", description=description_of(__doc__))
    parser.add_argument("scenario", help="scenario YAML path or bundled name")
    parser.add_argument("--drops", type=positive_int, default=200, help="drops simulated")
    parser.add_argument("--first-seed", type=non_negative_int, default=0, help="seed of the first drop")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, help="worker processes")
    parser.add_argument("--plot", type=Path, default=None, help="write a PNG of the distribution here")
    args = parser.parse_args(argv)
    try:
        if args.plot is not None:
            check_output_file(args.plot, "--plot", IMAGE_SUFFIXES)
    except CliError as exc:
        return fail(exc)
    try:
        scenario = load_scenario(args.scenario)
        outcomes = drop_outcomes(scenario, range(args.first_seed, args.first_seed + args.drops), args.workers)
    except (SimError, ValueError) as exc:  # ValueError: RobotDescriptionError and other bad values
        return fail(exc)
    s = summarize(outcomes)
    print(f"{scenario.name}: {s['drops']} drops (seeds {args.first_seed}..{args.first_seed + args.drops - 1})")
    print(f"  end outside the wrist camera's initial view: {s['ends_outside_wrist_view']:.1%}")
    print(f"  left the table: {s['left_table']:.1%}   hit the robot: {s['hit_robot']:.1%}   "
          f"not at rest within {scenario.physics.duration_s:g} s: {s['not_at_rest']:.1%}")
    print(f"  at rest after: median {s['rest_time_median_s']:.2f} s, max {s['rest_time_max_s']:.2f} s")
    print(f"  travel after the first impact: median {100 * s['travel_median_m']:.1f} cm "
          f"(10th-90th percentile {100 * s['travel_p10_m']:.1f}-{100 * s['travel_p90_m']:.1f} cm); "
          f"median impacts {s['impacts_median']:.0f}")
    if args.plot:
        try:
            plot_outcomes(scenario, outcomes, args.plot)
        except OSError as exc:
            return fail(f"--plot {args.plot}: cannot be written ({os_error_text(exc)})")
        print(f"  wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
