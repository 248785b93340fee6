"""Ruckig motions against the robot file's limits: start at the current state, end exactly at the target."""
import numpy as np
import pytest

from devices.errors import EnvelopeViolation
from recovery.motion import MotionLimits, MotionPlanner
from robots.description import load_robot_description

REL = 1e-6


@pytest.fixture(scope="module", params=["gen3", "panda"])
def robot(request):
    return load_robot_description(request.param)


def _random_targets(robot, rng, n):
    """Random targets inside the limits, around the drop seed (the envelope would refuse some far poses)."""
    lo = np.where(robot.continuous, -np.inf, robot.lower_limits_rad)
    hi = np.where(robot.continuous, np.inf, robot.upper_limits_rad)
    return [np.clip(robot.drop_seed_q + rng.uniform(-0.6, 0.6, 7), lo, hi) for _ in range(n)]


def test_samples_respect_every_limit_start_at_the_state_and_end_at_the_target(robot):
    planner = MotionPlanner(robot)
    rng = np.random.default_rng(3)
    v_lim, a_lim, j_lim = robot.velocity_limits_rad_s, robot.acceleration_limits_rad_s2, robot.jerk_limits_rad_s3
    for k, target in enumerate(_random_targets(robot, rng, 20)):
        v0 = rng.uniform(-0.3, 0.3, 7) * v_lim if k % 2 else np.zeros(7)
        traj = planner.plan(robot.drop_seed_q, target, start_velocity=v0, check=False)
        dt = planner.control_dt_s
        assert traj.times_s[0] == 0.0
        assert np.allclose(np.diff(traj.times_s), dt, rtol=0, atol=1e-12)          # the control rate
        assert np.array_equal(traj.positions_rad[0], robot.drop_seed_q)
        assert np.array_equal(traj.velocities_rad_s[0], v0)
        assert np.array_equal(traj.positions_rad[-1], target)                      # exactly the target
        assert np.all(traj.velocities_rad_s[-1] == 0) and np.all(traj.accelerations_rad_s2[-1] == 0)
        assert np.all(np.abs(traj.velocities_rad_s) <= v_lim * (1 + REL))
        assert np.all(np.abs(traj.accelerations_rad_s2) <= a_lim * (1 + REL))
        # Jerk from the sampled accelerations (a difference quotient is an average, so it cannot exceed the max).
        jerk = np.diff(traj.accelerations_rad_s2, axis=0) / dt
        assert np.all(np.abs(jerk) <= j_lim * (1 + REL))
        # The sampled positions integrate the sampled velocities and accelerations (trapezoid rule with its end
        # correction, exact for the quadratic velocity between jerk switches).
        v, a = traj.velocities_rad_s, traj.accelerations_rad_s2
        steps = 0.5 * (v[1:] + v[:-1]) * dt + dt * dt / 12.0 * (a[:-1] - a[1:])
        assert np.allclose(traj.positions_rad[0] + np.cumsum(steps, axis=0), traj.positions_rad[1:], rtol=0,
                           atol=1e-6)


def test_a_motion_is_synchronised_and_near_time_optimal(robot):
    planner = MotionPlanner(robot)
    q0 = robot.drop_seed_q
    target = q0.copy()
    target[0] += 1.0                                    # one long joint move
    traj = planner.plan(q0, target)
    v, a, j = robot.velocity_limits_rad_s[0], robot.acceleration_limits_rad_s2[0], robot.jerk_limits_rad_s3[0]
    # Lower bound: the bang-bang time with unlimited jerk; the jerk ramps add at most 2 * a / j.
    t_min = 1.0 / v + v / a if 1.0 > v * v / a else 2 * np.sqrt(1.0 / a)
    assert t_min <= traj.duration_s <= t_min + 2 * a / j + 2 * planner.control_dt_s
    assert np.max(np.abs(traj.velocities_rad_s[:, 0])) == pytest.approx(v, rel=5e-3)   # cruises at the limit


def test_continuous_joints_take_the_short_way_round():
    gen3 = load_robot_description("gen3")
    planner = MotionPlanner(gen3)
    q0 = gen3.drop_seed_q
    target = q0.copy()
    target[6] += 2 * np.pi + 0.3                         # joint_7 (continuous): one extra turn requested
    traj = planner.plan(q0, target)
    assert traj.positions_rad[-1, 6] == pytest.approx(q0[6] + 0.3, abs=1e-12)
    assert np.ptp(traj.positions_rad[:, 6]) == pytest.approx(0.3, abs=1e-9)


def test_scaled_limits_and_envelope_check_before_start(robot):
    slow = MotionPlanner(robot, limits=MotionLimits.from_robot(robot, velocity_scale=0.5))
    fast = MotionPlanner(robot)
    target = robot.drop_seed_q + 0.5
    target = np.where(robot.continuous, target, np.clip(target, robot.lower_limits_rad, robot.upper_limits_rad))
    assert slow.plan(robot.drop_seed_q, target, check=False).duration_s > \
        fast.plan(robot.drop_seed_q, target, check=False).duration_s
    bad = robot.drop_seed_q.copy()
    j = int(np.flatnonzero(~robot.continuous)[0])
    bad[j] = robot.upper_limits_rad[j] + 0.1
    with pytest.raises(EnvelopeViolation) as exc:
        fast.plan(robot.drop_seed_q, bad)
    assert exc.value.kind == "position"
    with pytest.raises(ValueError, match="velocity_scale"):
        MotionLimits.from_robot(robot, velocity_scale=1.5)
