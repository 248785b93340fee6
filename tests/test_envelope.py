"""The safety envelope: every kind of violation raises before anything is sent; valid motions pass."""
import numpy as np
import pytest

from devices.arm import ArmDriver, ExecutionResult, GripperState, JointState, JointTrajectory
from devices.envelope import EnvelopeConfig, SafetyEnvelope
from devices.errors import DriverError, EnvelopeViolation
from recovery.motion import MotionPlanner
from robots.description import load_robot_description
from robots.kinematics import forward_kinematics

GEN3 = load_robot_description("gen3")


class RecordingDriver(ArmDriver):
    """A driver that only records what reaches `_execute` (the envelope sits in front of it)."""

    def __init__(self, robot, envelope):
        super().__init__(robot, envelope)
        self.sent = []
        self.q = robot.drop_seed_q.copy()

    def connect(self):
        pass

    def disconnect(self):
        pass

    def joint_state(self):
        return JointState(0.0, self.q, np.zeros(7))

    def _execute(self, trajectory, on_state):
        self.sent.append(trajectory)
        self.q = trajectory.positions_rad[-1].copy()
        on_state(self.joint_state(), trajectory.duration_s)        # a teleporting arm: one state, at the end
        return ExecutionResult(True, self.joint_state(), 0.0, trajectory.duration_s)

    def wait(self, duration_s):
        pass

    def open_gripper(self):
        return GripperState(0.085, False)

    def close_gripper(self, force_n=None):
        return GripperState(0.0, False)

    def gripper_state(self):
        return GripperState(0.0, False)

    def wrist_frame(self):
        raise DriverError("no camera")


@pytest.fixture()
def driver():
    return RecordingDriver(GEN3, SafetyEnvelope(GEN3))


def _still(q, n=5, dt=1e-3):
    q = np.asarray(q, dtype=float)
    return JointTrajectory(np.arange(n) * dt, np.tile(q, (n, 1)), np.zeros((n, 7)), np.zeros((n, 7)))


def _line(q0, q1, duration_s, dt=1e-3):
    """Constant-velocity line from q0 to q1 with its velocities stated honestly (zero acceleration inside)."""
    t = np.arange(int(round(duration_s / dt)) + 1) * dt
    s = t / t[-1]
    q = q0 + s[:, None] * (q1 - q0)
    v = np.tile((q1 - q0) / t[-1], (len(t), 1))
    return JointTrajectory(t, q, v, np.zeros_like(q))


def _raises(driver, trajectory, kind):
    with pytest.raises(EnvelopeViolation) as exc:
        driver.execute(trajectory)
    assert exc.value.kind == kind
    assert driver.sent == []            # nothing reached the arm
    return str(exc.value)


def test_a_planned_motion_passes_and_is_sent(driver):
    target = GEN3.drop_seed_q + np.array([0.3, -0.2, 0.1, 0.2, -0.4, 0.3, 0.5])
    traj = MotionPlanner(GEN3).plan(GEN3.drop_seed_q, target)
    driver.execute(traj)
    assert len(driver.sent) == 1


def test_position_violation(driver):
    q = GEN3.drop_seed_q.copy()
    q[3] = GEN3.upper_limits_rad[3] + 0.01             # joint_4 beyond its limit with margin
    msg = _raises(driver, _still(q), "position")
    assert "joint_4" in msg and f"{GEN3.upper_limits_rad[3]:.6f}" in msg


def test_velocity_violation_as_stated_and_as_measured(driver):
    q0 = GEN3.drop_seed_q
    q1 = q0 + np.array([0, 0, 0, 0, 0, 0, 0.2])
    fast = _line(q0, q1, 0.2)                          # joint_7 at 1.0 rad/s > 0.8727 * 1.02
    msg = _raises(driver, fast, "velocity")
    assert "joint_7" in msg and "0.89" in msg           # names the joint and the limit with tolerance
    # The same positions with velocities that understate the speed: the finite differences catch it.
    lying = JointTrajectory(fast.times_s, fast.positions_rad, np.zeros((len(fast), 7)), np.zeros((len(fast), 7)))
    assert "finite difference" in _raises(driver, lying, "velocity")
    # Within the tolerance passes.
    driver.execute(_line(q0, q0 + np.array([0, 0, 0, 0, 0, 0, 0.175]), 0.2))   # 0.875 rad/s < 0.8727 * 1.02
    assert len(driver.sent) == 1


def test_acceleration_violation(driver):
    q0 = GEN3.drop_seed_q
    n = 101
    t = np.arange(n) * 1e-3
    a = np.zeros((n, 7))
    a[:, 0] = 2.0                                      # joint_1 at 2 rad/s^2 > 1.0 * 1.05
    v = a * t[:, None]
    q = q0 + 0.5 * a * t[:, None] ** 2
    msg = _raises(driver, JointTrajectory(t, q, v, a), "acceleration")
    assert "joint_1" in msg
    # Stated accelerations zero: the second differences of the positions still show 2 rad/s^2.
    assert "finite difference" in _raises(driver, JointTrajectory(t, q, v, np.zeros_like(a)), "acceleration")


def test_nan_and_shape_violations(driver):
    q = GEN3.drop_seed_q.copy()
    bad = _still(q)
    pos = bad.positions_rad.copy()
    pos[2, 4] = np.nan
    _raises(driver, JointTrajectory(bad.times_s, pos, bad.velocities_rad_s, bad.accelerations_rad_s2), "nan")
    vel = bad.velocities_rad_s.copy()
    vel[0, 0] = np.inf
    _raises(driver, JointTrajectory(bad.times_s, bad.positions_rad, vel, bad.accelerations_rad_s2), "nan")
    late = JointTrajectory(bad.times_s + 0.5, bad.positions_rad, bad.velocities_rad_s, bad.accelerations_rad_s2)
    _raises(driver, late, "shape")
    env = SafetyEnvelope(GEN3)
    with pytest.raises(EnvelopeViolation) as exc:
        env.check_target(np.full(7, np.nan))
    assert exc.value.kind == "nan"
    with pytest.raises(EnvelopeViolation) as exc:
        env.check_target(np.zeros(6))
    assert exc.value.kind == "shape"


def _grasp_height_config(z_grasp, x=0.5):
    """A top-down configuration with the grasp frame at height z_grasp (the bare solver: the recovery IK refuses
    keep-out answers)."""
    from robots.kinematics import arm_kinematics, top_down_grasp_rotation

    solution, _ = arm_kinematics(GEN3).solve(GEN3.grasp_frame, top_down_grasp_rotation(0.0), [x, 0.0, z_grasp],
                                             [GEN3.drop_seed_q])
    return solution.q


def test_table_violation_by_forward_kinematics(driver):
    q_low = _grasp_height_config(0.010)               # pad tips 8.75 mm below the table top
    tip_z = forward_kinematics(GEN3, q_low, GEN3.grasp_frame)[2, 3] - GEN3.pad_size_m[2] / 2
    assert tip_z < 0
    msg = _raises(driver, _still(q_low), "table")
    assert "fingertip" in msg and "0.005" in msg
    # A motion that starts and ends well above the table but dips through it on the way is caught mid-way.
    q_high = _grasp_height_config(0.20)
    down = MotionPlanner(GEN3).plan(q_high, q_low, check=False)
    up = MotionPlanner(GEN3).plan(q_low, q_high, check=False)
    dip = JointTrajectory(np.concatenate([down.times_s, down.duration_s + 1e-3 + up.times_s]),
                          np.concatenate([down.positions_rad, up.positions_rad]),
                          np.concatenate([down.velocities_rad_s, up.velocities_rad_s]),
                          np.concatenate([down.accelerations_rad_s2, up.accelerations_rad_s2]))
    assert "t = " in _raises(driver, dip, "table")
    # Just above the margin passes.
    driver.execute(_still(_grasp_height_config(0.0245)))
    assert len(driver.sent) == 1


def test_base_column_violation(driver):
    """Fingertips inside the Gen3's base column (r 0.05 m + 0.02 m clearance, below 0.285 m) are refused; the same
    grasp farther out passes, and a robot file without a base column has no such check."""
    import dataclasses

    from recovery.ik import solve_grasp_pose

    no_column = dataclasses.replace(GEN3, base_column_radius_m=None, base_column_height_m=None)

    def leaning_grasp(x, yaw=np.pi / 2, tilt_deg=45.0):   # leaning towards the base, solved without the column
        # (nor the self-collision check: a finger inside the base is also a self-collision, caught after the base)
        return solve_grasp_pose(no_column, [x, 0.0, 0.03], yaw_rad=yaw, tilt_rad=-np.radians(tilt_deg),
                                current_q=GEN3.drop_seed_q,
                                envelope=SafetyEnvelope(no_column, EnvelopeConfig(check_self_collision=False))).q

    q_in = leaning_grasp(0.065)
    tips = SafetyEnvelope(GEN3).points_along(q_in[None])[0, -4:]
    assert np.hypot(tips[:, 0], tips[:, 1]).min() < 0.07
    msg = _raises(driver, _still(q_in), "base")
    assert "fingertip" in msg and "0.070" in msg
    # Closing along the radius, leaning 60 deg: one finger would reach past the base axis, into the base itself.
    _raises(driver, _still(leaning_grasp(0.07, yaw=0.0, tilt_deg=60.0)), "base")
    driver.execute(_still(leaning_grasp(0.12)))
    SafetyEnvelope(no_column).check_target(q_in)


def test_workspace_violation(driver):
    env = SafetyEnvelope(GEN3, EnvelopeConfig(workspace_max_m=(0.55, 1.0, 1.5)))
    boxed = RecordingDriver(GEN3, env)
    q = _grasp_height_config(0.2, x=0.60)
    msg = _raises(boxed, _still(q), "workspace")
    assert "x = 0.6" in msg and "[-1.000, 0.550]" in msg


def test_envelope_config_is_validated():
    with pytest.raises(ValueError, match="workspace box"):
        EnvelopeConfig(workspace_min_m=(0, 0, 0), workspace_max_m=(1, -1, 1))
    with pytest.raises(ValueError, match="table_margin_m"):
        EnvelopeConfig(table_margin_m=-0.01)
