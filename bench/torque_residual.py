"""The external-torque estimate's residual in free motion, over seeded closed-loop episodes: what the monitor's
default thresholds (`devices.monitor.DEFAULT_EXTERNAL_TORQUE_LIMITS_NM`) and deviation threshold rest on.

    python bench/torque_residual.py [--scenario cube_30cm] [--episodes 10] [--seed 1000000] [--predictor NAME]

Runs `demo.trial.TrialRunner` episodes with the torque and deviation stops switched off (thresholds 1e6) and, for
every executed motion, keeps the monitor's peak |measured - model| torque per joint and the largest tracking error.
Prints the per-joint maximum and 99th percentile over the motions, the largest tracking error, how many motions
touched the table (simulator truth, which must be 0 for a motion to count as free) and the default thresholds'
margin over the measured maximum.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402

from rig.cli import Parser, description_of, fail, non_negative_int, positive_int  # noqa: E402
from rig.seeds import block  # noqa: E402


def main(argv=None) -> int:
    parser = Parser(prog="python bench/torque_residual.py", description=description_of(__doc__))
    parser.add_argument("--scenario", default="cube_30cm", help="scenario YAML path or bundled name")
    parser.add_argument("--episodes", type=positive_int, default=10, help="episodes run")
    parser.add_argument("--seed", type=non_negative_int, default=block("demo").start, help="first seed")
    parser.add_argument("--predictor", default=None, help="search-only, or a model name / checkpoint "
                                                          "(default: the shipped model)")
    args = parser.parse_args(argv)
    from demo.trial import TrialRunner
    from devices.monitor import DEFAULT_EXTERNAL_TORQUE_LIMITS_NM, MonitorConfig
    from recovery.errors import RecoveryError
    from recovery.prediction import load_predictor
    from sim.errors import SimError
    from sim.pybullet_arm import PyBulletDriver
    from sim.scenario import load_scenario

    try:
        sc = load_scenario(args.scenario)
        predictor = load_predictor(args.predictor)
    except (SimError, RecoveryError) as exc:
        return fail(exc)
    peaks, errors, touched = [], [], 0
    record_only = MonitorConfig(max_deviation_rad=1e6, external_torque_limits_nm=(1e6,) * 7)

    class Recording(PyBulletDriver):
        def __init__(self, world):
            super().__init__(world, monitor=record_only)

        def execute(self, trajectory):
            nonlocal touched
            before = self.table_contact_steps
            result = super().execute(trajectory)
            if self.table_contact_steps > before:
                touched += 1
            elif result.peak_external_torque_nm is not None:
                peaks.append(result.peak_external_torque_nm)
                errors.append(result.max_tracking_error_rad)
            return result

    with TrialRunner(sc, predictor, driver_factory=Recording) as runner:
        for seed in range(args.seed, args.seed + args.episodes):
            r = runner.run(seed)
            print(f"seed {seed}: {r.outcome} {r.reason}; {len(peaks)} free motions so far", flush=True)
    if not peaks:
        return fail("no free motion was recorded")
    p = np.array(peaks)
    limits = np.array(DEFAULT_EXTERNAL_TORQUE_LIMITS_NM)
    np.set_printoptions(precision=3, suppress=True)
    print(f"{len(p)} free motions over {args.episodes} episodes ({touched} motions with a table contact left out)")
    print(f"peak |external torque| per joint, max (N·m):  {p.max(axis=0)}")
    print(f"peak |external torque| per joint, p99 (N·m):  {np.percentile(p, 99, axis=0)}")
    print(f"default thresholds (N·m):                     {limits}")
    print(f"threshold / max:                              {limits / p.max(axis=0)}")
    print(f"largest tracking error: {max(errors):.5f} rad (monitor threshold {MonitorConfig().max_deviation_rad} rad)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
