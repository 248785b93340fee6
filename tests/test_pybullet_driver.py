"""The PyBullet driver over the closed-loop world: tracking by motors, grasp by friction, envelope in front."""
import numpy as np
import pytest

from demo.drivers import DRIVERS, make_driver
from devices.arm import JointTrajectory
from devices.errors import DriverError, EnvelopeViolation
from recovery.ik import solve_grasp_pose, solve_view_pose
from recovery.motion import MotionPlanner
from robots.kinematics import forward_kinematics
from sim.pybullet_arm import PyBulletDriver
from sim.scenario import load_scenario
from sim.world import DropWorld


@pytest.fixture(scope="module")
def world():
    with DropWorld(load_scenario("cube_30cm")) as w:
        yield w


def test_registry_builds_the_pybullet_driver(world):
    assert "pybullet" in DRIVERS
    world.reset(0)
    driver = make_driver("pybullet", world)
    assert isinstance(driver, PyBulletDriver)
    with pytest.raises(DriverError, match="valid drivers are pybullet"):
        make_driver("kinova-gen3-real", world)
    with pytest.raises(DriverError, match="not connected"):
        driver.joint_state()


def test_a_trajectory_is_tracked_by_the_motors_within_the_urdf_limits(world):
    world.reset(1)
    world.release()
    with PyBulletDriver(world) as driver:
        driver.wait(0.5)
        start = driver.joint_state()
        target = start.positions_rad + np.array([0.4, 0.2, -0.3, 0.3, 0.5, -0.3, 0.8])
        traj = MotionPlanner(world.robot).plan_from(start, target)
        peak_speed = 0.0
        result = driver.execute(traj)
        assert result.completed
        assert result.duration_s == pytest.approx(traj.duration_s, abs=world.scenario.physics.time_step_s)
        assert result.max_tracking_error_rad < 2e-3
        assert np.max(np.abs(result.final_state.positions_rad - target)) < 1e-3
        driver.wait(0.2)
        assert np.max(np.abs(driver.joint_state().positions_rad - target)) < 1e-4
        assert driver.table_contact_steps == 0
        # The motors are capped by the URDF's effort and velocity limits, not a fixed torque.
        assert np.allclose(world.arm.effort_limits, [39, 39, 39, 39, 9, 9, 9])
        assert np.allclose(world.arm.velocity_limits, [1.3963] * 4 + [1.2218] * 3)
        # The wrist camera seen now is where forward kinematics puts it.
        frame = driver.wrist_frame()
        T = forward_kinematics(world.robot, driver.joint_state().positions_rad, world.robot.camera_frame)
        assert np.allclose(frame.camera.T_world_cam, T, atol=2e-4)
        assert frame.image_rgb.shape == (240, 320, 3)
        assert frame.time_s == pytest.approx(world.time_s)


def _reference_execute(world, traj):
    """The driver's execution loop as it was written first, for comparison: per-step targets interpolated per joint,
    one motor call per joint, the tracking error and the arm-table contacts read after every step. Returns
    (completed, max tracking error rad)."""
    arm, dt = world.arm, world.scenario.physics.time_step_s
    n_steps = int(np.ceil(traj.duration_s / dt - 1e-9))
    t_steps = np.minimum(np.arange(1, n_steps + 1) * dt, traj.duration_s)
    q_steps = np.column_stack([np.interp(t_steps, traj.times_s, traj.positions_rad[:, j]) for j in range(7)])
    v_steps = np.column_stack([np.interp(t_steps, traj.times_s, traj.velocities_rad_s[:, j]) for j in range(7)])
    max_err = 0.0
    for q_target, v_target in zip(q_steps, v_steps):
        arm.command_positions_per_joint(q_target, v_target)
        world.step()
        touching = bool(arm.contact_points_with(world.table_id) or arm.contact_points_with(world.floor_id))
        err = float(np.max(np.abs(arm.joint_positions() - q_target)))
        max_err = max(max_err, err)
        if touching or err > 0.1:
            return False, max_err
    arm.command_positions_per_joint(traj.positions_rad[-1], np.zeros(7))
    return True, max_err


def test_an_execution_is_bitwise_the_reference_loop(world):
    """Batched motor commands, targets computed before the first step and the float tracking error give the same
    motion, the same tracking error and the same end state as one motor call per joint and numpy per step."""
    runs = []
    for execute in ("driver", "reference"):
        world.reset(5)
        world.release()
        with PyBulletDriver(world) as driver:
            driver.wait(0.3)
            start = driver.joint_state()
            traj = MotionPlanner(world.robot).plan_from(start, start.positions_rad + np.array([0.3, -0.2, 0.3, 0.2,
                                                                                                -0.4, 0.3, -0.6]))
            if execute == "driver":
                result = driver.execute(traj)
                completed, max_err = result.completed, result.max_tracking_error_rad
            else:
                completed, max_err = _reference_execute(world, traj)
            driver.wait(0.05)
            runs.append((completed, max_err, world.arm.joint_positions(), world.arm.joint_velocities(),
                         world.object_state().position_m, world.steps))
    (c1, e1, q1, v1, o1, n1), (c2, e2, q2, v2, o2, n2) = runs
    assert c1 and c2 and n1 == n2
    assert e1 == e2 and 0.0 < e1 < 2e-3
    assert np.array_equal(q1, q2) and np.array_equal(v1, v2) and np.array_equal(o1, o2)


def test_a_planned_trajectory_is_checked_once_by_the_drivers_envelope(world, monkeypatch):
    world.reset(6)
    with PyBulletDriver(world) as driver:
        calls = []
        check = driver.envelope.check_trajectory
        monkeypatch.setattr(driver.envelope, "check_trajectory", lambda traj: (calls.append(traj), check(traj)))
        start = driver.joint_state()
        traj = MotionPlanner(world.robot, driver.envelope).plan_from(start, start.positions_rad + 0.05)
        assert len(calls) == 1
        assert driver.execute(traj).completed
        assert len(calls) == 1                               # passed by this very envelope: not checked again
        # Planned against another envelope, or made by hand: the driver's envelope checks it.
        start = driver.joint_state()
        other = MotionPlanner(world.robot).plan_from(start, start.positions_rad - 0.05)
        driver.execute(other)
        assert len(calls) == 2
        q = np.tile(driver.joint_state().positions_rad, (3, 1))
        driver.execute(JointTrajectory(np.arange(3) * 1e-3, q, np.zeros((3, 7)), np.zeros((3, 7))))
        assert len(calls) == 3
    # What passed cannot change afterwards: the samples cannot be made writeable again.
    for arr in (traj.times_s, traj.positions_rad, traj.velocities_rad_s, traj.accelerations_rad_s2):
        with pytest.raises(ValueError):
            arr.flags.writeable = True
        with pytest.raises(ValueError):
            arr[0] = 1.0


def test_a_bad_trajectory_sends_nothing(world):
    world.reset(2)
    with PyBulletDriver(world) as driver:
        start = driver.joint_state()
        steps = driver.steps
        q = np.tile(start.positions_rad, (3, 1))
        q[1, 1] = 9.0
        with pytest.raises(EnvelopeViolation) as exc:
            driver.execute(JointTrajectory(np.arange(3) * 1e-3, q, np.zeros((3, 7)), np.zeros((3, 7))))
        assert exc.value.kind == "position"
        far = np.tile(start.positions_rad + 0.1, (3, 1))
        with pytest.raises(DriverError, match="starts"):
            driver.execute(JointTrajectory(np.arange(3) * 1e-3, far, np.zeros((3, 7)), np.zeros((3, 7))))
        assert driver.steps == steps                     # no physics step: nothing was sent
        assert np.array_equal(driver.joint_state().positions_rad, start.positions_rad)


def test_a_cube_is_grasped_by_contact_and_friction_and_lifted(world):
    """Top-down grasp of a resting cube: the fingers stall on it, and it rises with the gripper, no constraint."""
    world.reset(3)
    world.scene.place_object([0.45, 0.12, 0.015], [0, 0, 0, 1])       # episode set-up: the cube rests there
    with PyBulletDriver(world) as driver:
        driver.wait(0.2)
        planner = MotionPlanner(world.robot)
        constraints_before = world.client.getNumConstraints()
        cube = world.object_state().position_m
        assert driver.open_gripper().width_m == pytest.approx(2 * world.robot.finger_open_m, abs=1e-3)
        for dz in (0.10, 0.010):
            q = solve_grasp_pose(world.robot, [cube[0], cube[1], cube[2] + dz], 0.0,
                                 current_q=driver.joint_state().positions_rad).q
            assert planner.move_to(driver, q).completed
        closed = driver.close_gripper()
        assert closed.holding
        assert closed.width_m == pytest.approx(0.030, abs=3e-3)          # stalled on the 3 cm cube
        q = solve_grasp_pose(world.robot, [cube[0], cube[1], cube[2] + 0.15], 0.0,
                             current_q=driver.joint_state().positions_rad).q
        assert planner.move_to(driver, q).completed
        driver.wait(0.5)
        lifted = world.object_state().position_m
        assert lifted[2] - cube[2] == pytest.approx(0.14, abs=0.01)
        assert np.linalg.norm(lifted[:2] - cube[:2]) < 5e-3              # the coupled fingers centred it
        assert driver.gripper_state().holding
        # Only the fingers' own gear coupling exists: nothing ties the cube to the gripper.
        assert world.client.getNumConstraints() == constraints_before
        assert world.arm.finger_coupling is not None
        assert driver.table_contact_steps == 0
        # Opening drops it again.
        driver.open_gripper()
        driver.wait(0.6)
        assert world.object_state().position_m[2] < 0.03
        assert not driver.gripper_state().holding


def test_closing_on_nothing_is_not_holding(world):
    world.reset(4)
    world.scene.place_object([-0.5, -0.5, 0.015], [0, 0, 0, 1])
    with PyBulletDriver(world) as driver:
        q = solve_view_pose(world.robot, [0.45, 0.0], 0.3, current_q=driver.joint_state().positions_rad).q
        MotionPlanner(world.robot).move_to(driver, q)
        state = driver.close_gripper()
        assert not state.holding and state.width_m < 1e-3
        with pytest.raises(DriverError, match="force"):
            driver.close_gripper(force_n=1e4)
