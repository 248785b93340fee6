"""The same recovery code on another arm: the Franka Panda of example-robot-data (robots/panda.yaml).

Nothing in recovery/ names an arm: joints, limits, frames, gripper and camera come from the robot file. These
episodes run the Panda scenario end to end and check the outcome against the simulator's ground truth.
"""
from __future__ import annotations

import numpy as np

from demo.trial import TrialRunner
from recovery.moves import Kinematics
from recovery.prediction import load_predictor
from recovery.reachability import OUT_OF_REACH, check_spot
from rig.seeds import block
from robots.description import load_robot_description
from sim.scenario import RecoveryConfig, TableConfig, load_scenario


def test_panda_reachability_uses_its_own_kinematics():
    kin = Kinematics(load_robot_description("panda"))
    assert check_spot([0.5, 0.0], kin, TableConfig(), RecoveryConfig(), 0.015).ok
    far = check_spot([0.95, 0.0], kin, TableConfig(), RecoveryConfig(), 0.015)
    assert far.reason == OUT_OF_REACH


def test_panda_recovers_dropped_cubes_end_to_end():
    sc = load_scenario("panda_cube_30cm_ideal")
    with TrialRunner(sc, load_predictor("search-only")) as runner:
        assert runner.world.robot.name == "panda"
        stays, leaves = block("ci").seeds(3)[0], block("ci").seeds(3)[2]
        for seed in (stays, leaves):    # the first stays in view; the second leaves it (search from the release point)
            r = runner.run(seed)
            assert r.table_contact_steps == 0 and r.envelope_violations == 0
            assert r.outcome == "grasped", f"seed {seed}: {r.reason} {r.extra['message']}"
            assert r.held_height_m > runner.rest_height_m + 0.05          # the simulator sees it lifted
            grasp_xy = r.recovery.grasp.xyz_m[:2]
            assert np.linalg.norm(grasp_xy - r.true_end_xy_m) < 0.01        # grasped where it really lay
            if seed == leaves:
                assert r.lost and not r.visible_at_predicted and r.looks > 1


def test_a_move_starts_from_a_joint_resting_a_hair_beyond_its_limit():
    """Motors holding an IK answer clipped to a limit may read a few microradians beyond it (seen on the Panda's
    joint 2); the next move must still plan and run."""
    from recovery.moves import Mover
    from sim.pybullet_arm import PyBulletDriver
    from sim.world import DropWorld

    sc = load_scenario("panda_cube_30cm_ideal")
    with DropWorld(sc) as world:
        robot = world.robot
        q = np.array(robot.home_q, dtype=float)
        q[1] = robot.lower_limits_rad[1] - 3e-6
        world.arm.reset_configuration(q, robot.finger_open_m)
        with PyBulletDriver(world) as driver:
            assert driver.joint_state().positions_rad[1] < robot.lower_limits_rad[1]
            result = Mover(driver).move_to(robot.home_q, purpose="test")
            assert result.completed
            assert np.allclose(driver.joint_state().positions_rad, robot.home_q, atol=5e-3)
