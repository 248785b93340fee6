"""Time per sample of the envelope's self-collision check, and of the execution monitor's per-state check.

    python bench/self_collision.py [--samples 3000]

The self-collision check runs over every sample of every planned trajectory (1 kHz: 1000 samples per second of
motion), the monitor over every measured state. Prints microseconds per sample for: the self-collision check on a
planned motion (home to the release pose), the same on seeded random configurations, the monitor's per-state check
(torque estimate included) and its full geometric check. One process, one BLAS/OpenMP thread.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import time  # noqa: E402

import numpy as np  # noqa: E402

from rig.cli import Parser, description_of, positive_int  # noqa: E402


def _per_call_us(fn, items) -> float:
    t0 = time.perf_counter()
    for x in items:
        fn(x)
    return 1e6 * (time.perf_counter() - t0) / len(items)


def main(argv=None) -> int:
    parser = Parser(prog="python bench/self_collision.py", description=description_of(__doc__))
    parser.add_argument("--samples", type=positive_int, default=3000, help="samples timed per case")
    args = parser.parse_args(argv)
    from devices.arm import JointState
    from devices.envelope import SafetyEnvelope
    from devices.monitor import ExecutionMonitor, MonitorConfig
    from devices.torque import ExternalTorqueEstimator
    from recovery.motion import MotionPlanner
    from rig.seeds import block
    from robots.description import load_robot_description

    robot = load_robot_description("gen3")
    env = SafetyEnvelope(robot)
    traj = MotionPlanner(robot, env).plan(robot.home_q, robot.drop_seed_q)
    planned = traj.positions_rad[np.linspace(0, len(traj) - 1, min(args.samples, len(traj))).astype(int)]
    rng = np.random.default_rng(block("tests").start + 16)
    lo, hi = np.clip(robot.lower_limits_rad, -np.pi, np.pi), np.clip(robot.upper_limits_rad, -np.pi, np.pi)
    random_q = rng.uniform(lo, hi, (args.samples, 7))
    print(f"{len(env.collision_pairs)} collision pairs ({len(env.excluded_adjacent_pairs)} adjacent link pairs "
          f"left out)")
    print(f"self-collision, planned motion ({len(planned)} samples):  {_per_call_us(env.self_collision, planned):7.1f} "
          "us/sample")
    print(f"self-collision, random configurations:             {_per_call_us(env.self_collision, random_q):7.1f} "
          "us/sample")
    tau = ExternalTorqueEstimator(robot)
    states = [JointState(float(t), q, np.zeros(7), tau.model_torque_nm(q, np.zeros(7), a).copy())
              for t, q, a in zip(traj.times_s[:args.samples], traj.positions_rad, traj.accelerations_rad_s2)]
    mon = ExecutionMonitor(env, traj, MonitorConfig())
    print(f"monitor, per measured state:                       "
          f"{_per_call_us(lambda s: mon.observe(s, s.time_s), states):7.1f} us/state "
          f"({mon.geometry_checks} of {mon.states} needed the geometry)")
    print(f"monitor, full geometric check of one state:        "
          f"{_per_call_us(lambda s: env.geometry_problem(s.positions_rad, 0.003), states):7.1f} us/state")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
