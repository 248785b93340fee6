"""`holding` from the finger signals a 2F-85 reports (position, requested position, speed, motor force), never from
the simulator's contacts; ground truth: the simulator's contacts and the cube's height (sim.episode_truth)."""
import numpy as np
import pytest

from devices.arm import GripperState, ObjectDetection
from devices.gripper import POSITION_TOLERANCE_M, STALL_SPEED_M_S, detect_object
from recovery.ik import solve_grasp_pose
from recovery.motion import MotionPlanner
from sim.episode_truth import object_held
from sim.pybullet_arm import PyBulletDriver
from sim.scenario import load_scenario
from sim.world import DropWorld


@pytest.fixture(scope="module")
def world():
    with DropWorld(load_scenario("cube_30cm")) as w:
        yield w


def test_the_status_follows_robotiqs_gobj_cases():
    F = 40.0
    assert detect_object(0.050, 0.0, 0.02, 10.0, F) is ObjectDetection.MOVING
    assert detect_object(0.0005, 0.0, 0.0, 1.0, F) is ObjectDetection.AT_REQUESTED
    assert detect_object(0.030, 0.0, 0.0, 39.0, F) is ObjectDetection.STOPPED_CLOSING
    assert detect_object(0.030, 0.085, 0.0, 5.0, F) is ObjectDetection.STOPPED_OPENING
    # Stopped short while closing but not pressing: not a grip (yet).
    assert detect_object(0.030, 0.0, 0.0, 0.1 * F, F) is ObjectDetection.MOVING
    # The thresholds are the module's: just inside / outside them.
    assert detect_object(POSITION_TOLERANCE_M * 0.9, 0.0, 0.0, F, F) is ObjectDetection.AT_REQUESTED
    assert detect_object(POSITION_TOLERANCE_M * 1.1, 0.0, 0.0, F, F) is ObjectDetection.STOPPED_CLOSING
    assert detect_object(0.03, 0.0, STALL_SPEED_M_S * 1.01, F, F) is ObjectDetection.MOVING
    # The old two-field constructor still works (drivers that only know width and holding).
    old = GripperState(0.03, True)
    assert old.holding and old.object_status is None and np.isnan(old.force_n)


def _grasp(world, driver, cube_xyz, force_n):
    planner = MotionPlanner(world.robot)
    driver.open_gripper()
    for dz in (0.10, 0.010):
        q = solve_grasp_pose(world.robot, [cube_xyz[0], cube_xyz[1], cube_xyz[2] + dz], 0.0,
                             current_q=driver.joint_state().positions_rad).q
        assert planner.move_to(driver, q).completed
    return driver.close_gripper(force_n)


def test_holding_comes_from_finger_position_and_force_not_contacts(world, monkeypatch):
    world.reset(11)
    world.scene.place_object([0.42, -0.10, 0.015], [0, 0, 0, 1])
    with PyBulletDriver(world) as driver:
        driver.wait(0.2)
        cube = world.object_state().position_m
        # The driver may not ask the simulator about contacts to answer gripper_state.
        truth_contacts = world.arm.finger_contact_bodies

        def no_contacts(*args, **kwargs):
            raise AssertionError("gripper_state used a simulator contact query")

        monkeypatch.setattr(world.arm, "finger_contact_bodies", no_contacts)
        state = _grasp(world, driver, cube, 30.0)
        assert state.object_status is ObjectDetection.STOPPED_CLOSING and state.holding and state.object_detected
        assert state.width_m == pytest.approx(0.030, abs=3e-3)           # stalled on the 3 cm cube
        assert state.requested_width_m == pytest.approx(0.0, abs=1e-9)   # asked to close fully
        assert state.force_n == pytest.approx(30.0, rel=0.2)             # stalled at the commanded force
        monkeypatch.setattr(world.arm, "finger_contact_bodies", truth_contacts)
        q = solve_grasp_pose(world.robot, [cube[0], cube[1], cube[2] + 0.12], 0.0,
                             current_q=driver.joint_state().positions_rad).q
        MotionPlanner(world.robot).move_to(driver, q)
        driver.wait(0.3)
        truth = object_held(world, 0.015, 0.05)
        assert truth.held and driver.gripper_state().holding            # gripper and truth agree: held
        open_state = driver.open_gripper()
        assert open_state.object_status is ObjectDetection.AT_REQUESTED and not open_state.holding
        driver.wait(0.5)
        assert not object_held(world, 0.015, 0.05).held and not driver.gripper_state().holding


def test_closing_on_nothing_reaches_the_requested_position(world):
    world.reset(12)
    world.scene.place_object([-0.5, -0.5, 0.015], [0, 0, 0, 1])
    with PyBulletDriver(world) as driver:
        state = driver.close_gripper(40.0)
        assert state.object_status is ObjectDetection.AT_REQUESTED and not state.holding
        assert state.width_m < 1e-3 and abs(state.force_n) < 0.2 * 40.0


@pytest.mark.slow
def test_gripper_and_truth_agree_and_no_motion_stops_over_seeded_episodes():
    """Closed-loop episodes: the gripper's reading at the end agrees with the simulator's truth, every grasp it
    claims the simulator confirms, and no free motion is stopped (torque, deviation or geometry)."""
    import io
    import json

    from demo.trial import TrialRunner
    from recovery.prediction import load_predictor
    from rig.seeds import block

    events = io.StringIO()
    grasped = 0
    with TrialRunner(load_scenario("cube_30cm"), load_predictor("search-only"), events_jsonl=events) as runner:
        for seed in block("tests").seeds(6, offset=1600):
            r = runner.run(seed)
            assert r.extra["gripper_holding"] == r.extra["truth_held"], f"seed {seed}"
            assert r.outcome != "missed" and r.table_contact_steps == 0 and r.envelope_violations == 0
            grasped += r.outcome == "grasped"
    assert grasped >= 4                                  # most end held, so the agreement is tested on held objects
    moves = [e for e in map(json.loads, events.getvalue().splitlines()) if e["event"] == "move"]
    assert moves and all(e["stop_reason"] == "completed" for e in moves)
