"""Wall time per full closed-loop episode (drop + recovery) and its ratio to the simulated time actually stepped.

    python bench/episode.py [--scenario cube_30cm] [--episodes 10] [--seed 1000000] [--predictor search-only]

Each episode is one `demo.trial.TrialRunner.run(seed)`: the seeded drop with both cameras at 30 fps and the audio
synthesis, the wait until the 3 s clip is complete, the prediction, and the recovery (search, servo, grasp, or ask for
help and park) with the arm moved by its motors at the 1 kHz physics step. Prints per episode and as medians: wall
time, simulated time stepped by the physics, their ratio (target: at least 5 times faster than real time at 320x240),
the drop's share of the wall time and the outcome. One process, one BLAS/OpenMP thread; run it on an idle machine.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from rig.cli import Parser, description_of, fail, non_negative_int, positive_int  # noqa: E402
from rig.seeds import block  # noqa: E402


def main(argv=None) -> int:
    parser = Parser(prog="python bench/episode.py", description=description_of(__doc__))
    parser.add_argument("--scenario", default="cube_30cm", help="scenario YAML path or bundled name")
    parser.add_argument("--episodes", type=positive_int, default=10, help="episodes timed")
    parser.add_argument("--seed", type=non_negative_int, default=block("demo").start, help="first seed")
    parser.add_argument("--predictor", default="search-only", help="search-only, or a model name / checkpoint")
    args = parser.parse_args(argv)
    from demo.trial import TrialRunner
    from recovery.errors import RecoveryError
    from recovery.prediction import load_predictor
    from sim.errors import SimError
    from sim.scenario import load_scenario

    try:
        sc = load_scenario(args.scenario)
        predictor = load_predictor(args.predictor)
    except (SimError, RecoveryError) as exc:
        return fail(exc)
    print(f"scenario {sc.name}, wrist {sc.wrist_camera.width}x{sc.wrist_camera.height}, predictor {predictor.name}, "
          f"{args.episodes} episodes from seed {args.seed}, one process")
    rows = []
    with TrialRunner(sc, predictor) as runner:
        runner.run(10_000)                                  # warm-up: imports, caches, marker textures
        print(f"{'seed':>6} {'wall s':>7} {'stepped s':>9} {'ratio':>6} {'drop s':>7}  outcome")
        for seed in range(args.seed, args.seed + args.episodes):
            t0 = time.perf_counter()
            r = runner.run(seed)
            wall = time.perf_counter() - t0
            drop = runner.last_record.timings_s["total"]
            rows.append((wall, r.stepped_s, r.stepped_s / wall, drop))
            print(f"{seed:>6} {wall:7.2f} {r.stepped_s:9.2f} {r.stepped_s / wall:6.2f} {drop:7.2f}  "
                  f"{r.outcome} {r.reason}", flush=True)
    med = [statistics.median(col) for col in zip(*rows)]
    print(f"median {med[0]:7.2f} {med[1]:9.2f} {med[2]:6.2f} {med[3]:7.2f}  (ratio = simulated seconds stepped per "
          f"wall second; target >= 5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
