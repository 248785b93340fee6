"""The Franka Panda robot file: example-robot-data's URDF, Franka's limits, frames added by the robot file (seen
alike by Pinocchio and by the simulated arm in PyBullet), the strict loader, a drop and a grasp on the same code."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from robots.description import RobotDescriptionError, example_robot_data_dir, load_robot_description
from robots.kinematics import forward_kinematics, look_down_camera_rotation, rotation_angle_rad
from sim.arm_pose import solve_look_down_pose

PANDA = load_robot_description("panda")


def test_urdf_comes_from_example_robot_data_and_limits_are_franka_s():
    assert PANDA.urdf_path.is_relative_to(example_robot_data_dir())
    assert PANDA.urdf_path.name == "panda.urdf"
    published_lo = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    published_hi = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    assert np.allclose(PANDA.lower_limits_rad, published_lo + PANDA.limit_margin_rad)
    assert np.allclose(PANDA.upper_limits_rad, published_hi - PANDA.limit_margin_rad)
    assert not PANDA.continuous.any()
    assert np.allclose(PANDA.velocity_limits_rad_s, [2.175] * 4 + [2.61] * 3)
    assert np.allclose(PANDA.acceleration_limits_rad_s2, [15, 7.5, 10, 12.5, 15, 20, 20])
    assert np.allclose(PANDA.jerk_limits_rad_s3, [7500, 3750, 5000, 6250, 7500, 10000, 10000])
    assert PANDA.finger_joint_names == ("panda_finger_joint1", "panda_finger_joint2")
    assert {f.name for f in PANDA.added_frames} == {PANDA.camera_frame, PANDA.grasp_frame}


def test_added_frames_are_parent_pose_times_offset_in_pinocchio():
    rng = np.random.default_rng(0)
    for q in rng.uniform(PANDA.lower_limits_rad, PANDA.upper_limits_rad, size=(20, 7)):
        for frame in PANDA.added_frames:
            T_parent = forward_kinematics(PANDA, q, frame.parent)
            T = forward_kinematics(PANDA, q, frame.name)
            assert np.allclose(T, T_parent @ frame.offset_matrix(), atol=1e-12)
    # The grasp frame's x is the fingers' closing axis (the hand's y), its z the approach (the hand's z).
    T_hand = forward_kinematics(PANDA, PANDA.home_q, "panda_hand")
    T_grasp = forward_kinematics(PANDA, PANDA.home_q, PANDA.grasp_frame)
    assert np.allclose(T_grasp[:3, 0], T_hand[:3, 1], atol=1e-12)
    assert np.allclose(T_grasp[:3, 2], T_hand[:3, 2], atol=1e-12)


def test_simulated_arm_sees_the_added_frames_where_pinocchio_does():
    from sim.arm import SimulatedArm
    from sim.bullet import connect

    client = connect()
    try:
        arm = SimulatedArm(client, PANDA)
        rng = np.random.default_rng(1)
        worst = 0.0
        for q in [PANDA.home_q, PANDA.drop_seed_q, *rng.uniform(PANDA.lower_limits_rad, PANDA.upper_limits_rad,
                                                                 size=(15, 7))]:
            arm.reset_configuration(q, 0.02)
            for frame in (PANDA.camera_frame, PANDA.grasp_frame, PANDA.end_effector_frame, PANDA.tool_frame):
                T_pb, T_pin = arm.link_pose(frame), forward_kinematics(PANDA, q, frame, finger_m=0.02)
                worst = max(worst, np.linalg.norm(T_pb[:3, 3] - T_pin[:3, 3]))
                assert rotation_angle_rad(T_pb[:3, :3], T_pin[:3, :3]) < 1e-5
        assert worst < 1e-6
        # The motors get the URDF's limits; the fingers are the prismatic finger joints.
        assert np.allclose(arm.effort_limits, [87] * 4 + [12] * 3)
        assert np.allclose(arm.velocity_limits, [2.175] * 4 + [2.61] * 3)
        assert arm.finger_upper_m.tolist() == [0.04, 0.04]
    finally:
        client.disconnect()


def test_drop_seed_is_the_release_pose():
    q = solve_look_down_pose(PANDA, (0.50, 0.0, 0.315), seed_q=PANDA.drop_seed_q)
    assert np.max(np.abs(q - PANDA.drop_seed_q)) < 1e-3
    T_cam = forward_kinematics(PANDA, q, PANDA.camera_frame)
    assert rotation_angle_rad(T_cam[:3, :3], look_down_camera_rotation(0.0)) < 1e-4


def _write(tmp_path, data):
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_loader_checks_added_frames_strictly(tmp_path):
    from robots.description import ROBOTS_DIR

    data = yaml.safe_load((ROBOTS_DIR / "panda.yaml").read_text())
    bad = {**data, "added_frames": {"grasp_frame": {**data["added_frames"]["grasp_frame"], "offset": [0, 0, 0]}}}
    with pytest.raises(RobotDescriptionError, match=r"added_frames.grasp_frame: unknown key\(s\) offset; valid keys "
                                                     r"are parent, xyz_m, rpy_rad"):
        load_robot_description(_write(tmp_path, bad))
    short = {**data, "added_frames": {"grasp_frame": {**data["added_frames"]["grasp_frame"], "xyz_m": [0, 0]}}}
    with pytest.raises(RobotDescriptionError, match="added_frames.grasp_frame.xyz_m: expected a list of 3"):
        load_robot_description(_write(tmp_path, short))
    with pytest.raises(RobotDescriptionError, match="unknown key.*extra_frames"):
        load_robot_description(_write(tmp_path, {**data, "extra_frames": {}}))
    with pytest.raises(RobotDescriptionError, match="example-robot-data's robots are .*panda_description"):
        load_robot_description(_write(tmp_path, {**data, "urdf": "example-robot-data:robots/nope/urdf/nope.urdf"}))
    orphan = {**data, "added_frames": {"grasp_frame": {**data["added_frames"]["grasp_frame"], "parent": "nolink"}}}
    from robots.kinematics import KinematicsError, arm_kinematics

    with pytest.raises(KinematicsError, match="parent link 'nolink' is not in panda.urdf"):
        arm_kinematics(load_robot_description(_write(tmp_path, orphan)))


def test_a_panda_drops_and_grasps_in_the_same_world_code():
    from recovery.ik import solve_grasp_pose
    from recovery.motion import MotionPlanner
    from sim.pybullet_arm import PyBulletDriver
    from sim.scenario import load_scenario
    from sim.world import DropWorld

    with DropWorld(load_scenario("cube_30cm"), robot=PANDA) as world:
        world.reset(0)
        cam = world.wrist_camera()
        assert cam.T_world_cam[:3, 2] == pytest.approx([0, 0, -1], abs=1e-3)       # looking down at the release
        world.release()
        for _ in range(400):
            world.step()
        assert world.contacts.impacts()[0].surface == "table"
        world.scene.place_object([0.45, 0.12, 0.015], [0, 0, 0, 1])
        with PyBulletDriver(world) as driver:
            driver.wait(0.2)
            planner = MotionPlanner(PANDA)
            cube = world.object_state().position_m
            driver.open_gripper()
            for dz in (0.10, 0.008):
                q = solve_grasp_pose(PANDA, [cube[0], cube[1], cube[2] + dz], 0.0,
                                     current_q=driver.joint_state().positions_rad).q
                assert planner.move_to(driver, q).completed
            assert driver.close_gripper().holding
            q = solve_grasp_pose(PANDA, [cube[0], cube[1], cube[2] + 0.15], 0.0,
                                 current_q=driver.joint_state().positions_rad).q
            assert planner.move_to(driver, q).completed
            driver.wait(0.3)
            assert world.object_state().position_m[2] - cube[2] == pytest.approx(0.142, abs=0.01)
            assert driver.gripper_state().holding and driver.table_contact_steps == 0
