"""The execution monitor (devices.monitor) and the external-torque estimate (devices.torque) on the PyBullet rig.

Ground truth: Bullet's own inverse dynamics of the same URDF for the model torque, and the simulator's contact points
(the driver's report-only `table_contact_steps`) for when the arm really touches the table.
"""
import numpy as np
import pybullet as pb
import pytest

from devices.arm import ExecutionResult, JointState, JointTrajectory, StopReason
from devices.envelope import EnvelopeConfig, SafetyEnvelope
from devices.errors import DriverError
from devices.monitor import DEFAULT_EXTERNAL_TORQUE_LIMITS_NM, ExecutionMonitor, MonitorConfig
from devices.torque import ExternalTorqueEstimator
from recovery.ik import solve_grasp_pose
from recovery.motion import MotionPlanner
from rig.seeds import block
from robots.kinematics import arm_kinematics, top_down_grasp_rotation
from sim.pybullet_arm import PyBulletDriver
from sim.scenario import load_scenario
from sim.world import DropWorld

SEEDS = block("tests").seeds(40, offset=1500)


@pytest.fixture(scope="module")
def world():
    with DropWorld(load_scenario("cube_30cm")) as w:
        yield w


def test_the_model_torque_is_bullets_inverse_dynamics(world):
    """RNEA over the URDF's inertias against Bullet's calculateInverseDynamics of the same URDF (fixed base)."""
    est = ExternalTorqueEstimator(world.robot, finger_m=0.02)
    arm = world.arm
    rng = np.random.default_rng(SEEDS[0])
    for _ in range(20):
        q, v, a = rng.uniform(-2, 2, 7), rng.uniform(-1, 1, 7), rng.uniform(-5, 5, 7)
        ours = est.model_torque_nm(q, v, a)
        full = dict(zip(arm.arm_joints, zip(q, v, a)))
        full.update({j: (0.02, 0.0, 0.0) for j in arm.finger_joints})
        order = sorted(full)          # Bullet takes every movable joint, in joint index order
        theirs = pb.calculateInverseDynamics(arm.body_id, [full[j][0] for j in order], [full[j][1] for j in order],
                                             [full[j][2] for j in order], physicsClientId=arm._cid)
        theirs = np.array([theirs[order.index(j)] for j in arm.arm_joints])
        assert np.allclose(ours, theirs, rtol=1e-6, atol=1e-6), (ours, theirs)
    # The estimate is measured minus model: a pure model torque reads as no external torque.
    assert np.allclose(est.external_nm(q, v, a, ours), 0.0, atol=1e-12)


def test_the_contact_wrench_is_the_force_pushed_on_the_grasp_frame(world):
    """A known force applied by Bullet at the grasp frame while the arm holds still, read back from the change of the
    external-torque estimate (`contact_wrench`): force to 0.05 N (Bullet's constraint solver leaves up to 0.02 N at
    these poses; a wrong sign, axis or frame is off by newtons), no moment about the frame's origin."""
    world.reset(SEEDS[11])
    world.release()
    world.scene.place_object([-0.5, -0.5, 0.015], [0, 0, 0, 1])          # the cube out of the way
    robot, arm = world.robot, world.arm
    est = ExternalTorqueEstimator(robot)
    link = arm.link_index[robot.grasp_frame]
    with PyBulletDriver(world) as driver:
        for k, (xy, yaw, force) in enumerate([((0.50, 0.10), 0.3, (3.0, -4.0, 20.0)),
                                              ((0.40, -0.20), -1.0, (-15.0, 5.0, -8.0))]):
            q = solve_grasp_pose(robot, [xy[0], xy[1], 0.15], yaw, current_q=driver.joint_state().positions_rad).q
            MotionPlanner(robot).move_to(driver, q)
            driver.wait(0.5)
            before = driver.joint_state()
            for _ in range(1000):                                 # 1 s: the motors settle under the load
                at = arm.link_pose(robot.grasp_frame)[:3, 3]
                pb.applyExternalForce(arm.body_id, link, force, at.tolist(), pb.WORLD_FRAME,
                                      physicsClientId=arm._cid)
                pb.stepSimulation(physicsClientId=arm._cid)
            after = driver.joint_state()
            ext = [est.external_nm(st.positions_rad, st.velocities_rad_s, np.zeros(7), st.torques_nm)
                   for st in (before, after)]
            wrench = est.contact_wrench(after.positions_rad, ext[1] - ext[0], robot.grasp_frame)
            assert np.allclose(wrench[:3], force, atol=0.05), (k, wrench)
            assert np.allclose(wrench[3:], 0.0, atol=0.01), (k, wrench)
            driver.wait(0.3)                                      # the load gone, the next pose starts at rest


def _push_into_table(world, seed, xy, monitor):
    """From 10 cm above `xy`, a straight descent to 6 cm below the table top (the trajectory would go through it).
    The plan check is skipped and the monitor's workspace box lowered, so that only the monitor's table clearance
    (unless `monitor` loosens it), its torque or its deviation check stops it.
    Returns (result, contact steps during the push, physics steps of the push)."""
    world.reset(seed)
    world.release()
    world.scene.place_object([-0.5, -0.5, 0.015], [0, 0, 0, 1])          # the cube out of the way
    loose = SafetyEnvelope(world.robot, EnvelopeConfig(workspace_min_m=(-1.0, -1.0, -1.0)))
    with PyBulletDriver(world, envelope=loose, monitor=monitor) as driver:
        q_above = solve_grasp_pose(world.robot, [xy[0], xy[1], 0.10], 0.0,
                                   current_q=driver.joint_state().positions_rad).q
        MotionPlanner(world.robot).move_to(driver, q_above)
        driver.wait(0.2)
        sol, _ = arm_kinematics(world.robot).solve(world.robot.grasp_frame, top_down_grasp_rotation(0.0),
                                                   np.array([xy[0], xy[1], -0.06]), [q_above])
        assert sol is not None
        start = driver.joint_state()
        traj = MotionPlanner(world.robot, loose).plan_from(start, sol.q, check=False)
        contacts, steps = driver.table_contact_steps, driver.steps
        # The plan check would refuse this trajectory (it goes through the table): run it past that check, with
        # the monitor `execute` builds.
        mon = ExecutionMonitor(driver.envelope, traj, driver.monitor_config)
        result = mon.finish(driver._execute(traj, mon.observe))
        return result, driver.table_contact_steps - contacts, driver.steps - steps, traj


def test_pushing_into_the_table_stops_on_the_external_torque_within_a_few_steps(world):
    torque_only = MonitorConfig(clearance_slack_m=0.9)
    for k, xy in enumerate([(0.45, 0.0), (0.55, -0.15)]):
        result, contact_steps, steps, traj = _push_into_table(world, SEEDS[1 + k], xy, torque_only)
        assert not result.completed and result.stop_reason is StopReason.EXTERNAL_TORQUE, result.stop_message
        assert 1 <= contact_steps <= 5                   # it did touch, and stopped within 5 ms of touching
        assert steps < 0.6 * traj.duration_s / world.scenario.physics.time_step_s
        assert "external torque" in result.stop_message and "N·m" in result.stop_message
        assert np.any(result.peak_external_torque_nm > np.asarray(DEFAULT_EXTERNAL_TORQUE_LIMITS_NM))
    # Without the torque check the arm pushes on for hundreds of steps until the deviation stop ends it.
    result, contact_steps, _, _ = _push_into_table(world, SEEDS[1], (0.45, 0.0),
                                                   MonitorConfig(clearance_slack_m=0.9,
                                                                 external_torque_limits_nm=None))
    assert result.stop_reason is StopReason.DEVIATION and contact_steps > 100


def test_the_monitor_stops_a_descent_on_the_measured_table_clearance_before_contact(world):
    result, contact_steps, _, _ = _push_into_table(world, SEEDS[4], (0.45, 0.05), MonitorConfig())
    assert result.stop_reason is StopReason.TABLE and contact_steps == 0
    assert "fingertip" in result.stop_message


def test_free_motions_never_trigger_the_torque_stop(world):
    """Seeded random motions between envelope-checked poses, some holding the cube: every one completes."""
    rng = np.random.default_rng(SEEDS[5])
    env = SafetyEnvelope(world.robot)
    moves = 0
    for seed in SEEDS[6:10]:
        world.reset(seed)
        world.release()
        with PyBulletDriver(world) as driver:
            driver.wait(0.3)
            planner = MotionPlanner(world.robot, driver.envelope)
            for _ in range(3):
                start = driver.joint_state()
                for _try in range(20):
                    target = start.positions_rad + rng.uniform(-0.35, 0.35, 7)
                    try:
                        env.check_target(target)
                        traj = planner.plan_from(start, target)
                        break
                    except Exception:
                        continue
                else:
                    continue
                result = driver.execute(traj)
                moves += 1
                assert result.completed and result.stop_reason is StopReason.COMPLETED, result.stop_message
                assert np.all(result.peak_external_torque_nm < 0.5 * np.asarray(DEFAULT_EXTERNAL_TORQUE_LIMITS_NM))
                assert result.states_checked == len(traj) - 1
            assert driver.table_contact_steps == 0
    assert moves >= 10


class _Fake:
    def __init__(self, robot):
        self.robot = robot


def test_monitor_checks_one_state_at_a_time(world):
    robot = world.robot
    env = SafetyEnvelope(robot)
    q0 = robot.home_q
    n = 101
    q = np.tile(q0, (n, 1))
    q[:, 0] += np.linspace(0.0, 0.1, n)
    traj = JointTrajectory(np.arange(n) * 1e-3 * 10, q, np.zeros((n, 7)), np.zeros((n, 7)))
    est = ExternalTorqueEstimator(robot)
    tau0 = est.model_torque_nm(q0, np.zeros(7), np.zeros(7))
    mon = ExecutionMonitor(env, traj, MonitorConfig())
    assert mon.observe(JointState(0.0, q0, np.zeros(7), tau0), 0.0) is None
    # Halfway between samples 50 and 51 the commanded joint 1 is interpolated: 0.0505 rad.
    q_mid = q0.copy()
    q_mid[0] += 0.0505
    assert mon.observe(JointState(0.5, q_mid, np.zeros(7), tau0), 0.505) is None
    assert mon.max_deviation_rad < 1e-9
    far = q_mid.copy()
    far[0] += 0.051
    assert mon.observe(JointState(0.5, far, np.zeros(7), tau0), 0.505) is StopReason.DEVIATION
    assert "joint_1" in mon.stop_message
    # After a stop every call answers the same; a driver that then claims completion is an error.
    assert mon.observe(JointState(0.5, q_mid, np.zeros(7), tau0), 0.505) is StopReason.DEVIATION
    with pytest.raises(DriverError, match="completed the trajectory after the monitor stopped it"):
        mon.finish(ExecutionResult(True, JointState(0.5, q_mid, np.zeros(7)), 0.0, 0.5))
    # External torque: the model torque plus 3.2 N·m at joint 2 (threshold 9) passes, plus 9.5 stops.
    for bump, expected in ((3.2, None), (9.5, StopReason.EXTERNAL_TORQUE)):
        mon = ExecutionMonitor(env, traj, MonitorConfig())
        tau = tau0.copy()
        tau[1] += bump
        assert mon.observe(JointState(0.0, q0, np.zeros(7), tau), 0.0) is expected
        assert mon.peak_external_nm[1] == pytest.approx(bump, abs=1e-9)
    # No torques measured: the torque check cannot run, the others do.
    mon = ExecutionMonitor(env, traj, MonitorConfig())
    assert mon.observe(JointState(0.0, q0, np.zeros(7)), 0.0) is None and mon.peak_external_nm is None
    # Joint limit: joint 2 beyond its limit by more than the tolerance.
    beyond = q0.copy()
    beyond[1] = robot.upper_limits_rad[1] + 0.02
    traj2 = JointTrajectory([0.0], beyond[None], np.zeros((1, 7)), np.zeros((1, 7)))
    mon = ExecutionMonitor(env, traj2, MonitorConfig())
    assert mon.observe(JointState(0.0, beyond, np.zeros(7)), 0.0) is StopReason.JOINT_LIMIT
    # A driver that reports no state for a motion is refused; one that stops itself reads as a fault.
    mon = ExecutionMonitor(env, traj, MonitorConfig())
    with pytest.raises(DriverError, match="without reporting any measured state"):
        mon.finish(ExecutionResult(True, JointState(1.0, q[-1], np.zeros(7)), 0.0, 1.0))
    mon.observe(JointState(0.0, q0, np.zeros(7)), 0.0)
    res = mon.finish(ExecutionResult(False, JointState(0.1, q0, np.zeros(7)), 0.0, 0.1))
    assert res.stop_reason is StopReason.FAULT and res.states_checked == 1


def test_bad_monitor_settings_are_refused():
    with pytest.raises(ValueError, match="external_torque_limits_nm"):
        MonitorConfig(external_torque_limits_nm=(1.0, 2.0))
    with pytest.raises(ValueError, match="max_deviation_rad"):
        MonitorConfig(max_deviation_rad=0.0)
    with pytest.raises(ValueError, match="clearance_slack_m"):
        MonitorConfig(clearance_slack_m=float("nan"))
    with pytest.raises(ValueError, match="robot default"):
        MonitorConfig(external_torque_limits_nm="gen3")


def test_torque_thresholds_are_the_robots_own(world):
    import dataclasses

    from devices.monitor import ROBOT_DEFAULT

    assert MonitorConfig().external_torque_limits_nm == ROBOT_DEFAULT
    assert MonitorConfig().torque_limits_for(world.robot) == DEFAULT_EXTERNAL_TORQUE_LIMITS_NM
    unknown = dataclasses.replace(world.robot, name="ur5")
    with pytest.raises(DriverError, match="no default external-torque thresholds for robot 'ur5'.*gen3, panda"):
        MonitorConfig().torque_limits_for(unknown)
    assert MonitorConfig(external_torque_limits_nm=(5.0,) * 7).torque_limits_for(unknown) == (5.0,) * 7


def test_the_fast_per_state_paths_match_the_plan_checks(world):
    """The monitor's vectorised conversion and one-pass forward kinematics give the kinematics' own answers, and the
    reach bound it relies on to skip the geometry of states near a checked sample holds."""
    from devices.pin_config import PinConfiguration

    robot = world.robot
    env = SafetyEnvelope(robot)
    kin = arm_kinematics(robot)
    conv = PinConfiguration(kin, robot.finger_open_m)
    rng = np.random.default_rng(SEEDS[20])
    lo, hi = np.clip(robot.lower_limits_rad, -np.pi, np.pi), np.clip(robot.upper_limits_rad, -np.pi, np.pi)
    for _ in range(200):
        q = rng.uniform(lo, hi)
        assert np.allclose(conv.convert(q), kin.to_pin(q, robot.finger_open_m), rtol=0, atol=1e-15)
        pts = env.points_along(q[None])[0]
        assert np.allclose(env._points_one(q), pts, rtol=0, atol=1e-12)
        slow_ok = True
        try:
            env._check_points(q[None], "state", slack_m=0.003)
        except Exception:
            slow_ok = False
        assert (env.geometry_problem(q, 0.003) is None) == slow_ok
        dq = rng.uniform(-0.05, 0.05, 7) * (rng.uniform(size=7) < 0.5)
        moved = np.linalg.norm(env.points_along((q + dq)[None])[0] - pts, axis=1).max()
        assert moved <= env.reach_bound_m * np.abs(dq).sum() + 1e-12
