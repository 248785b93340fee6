"""The simulated arm's motor commands: one batched call per step moves the arm exactly as one call per joint did."""
import numpy as np
import pybullet as pb
import pytest

from sim.bullet import client_id
from sim.scenario import load_scenario
from sim.world import DropWorld

JUMP_RAD = np.array([0.5, 0.3, -0.5, 0.4, 0.6, -0.5, 0.8])
"""A target offset far enough that every joint runs into its velocity cap (the position gain asks for ~100x more)."""


@pytest.fixture(scope="module")
def cube():
    return load_scenario("cube_30cm")


def _run(world, command, steps=300):
    """Released drop of seed 0, the arm commanded towards the release pose + JUMP_RAD at every step by
    `command(arm, q, v)`; returns (positions (steps, 7) rad, velocities (steps, 7) rad/s, object path (steps, 3) m)."""
    world.reset(0)
    world.release()
    arm = world.arm
    target = arm.joint_positions() + JUMP_RAD
    q, v, obj = [], [], []
    for n in range(steps):
        command(arm, target, np.full(7, 0.01 * n))
        world.step()
        q.append(arm.joint_positions())
        v.append(arm.joint_velocities())
        obj.append(world.object_state().position_m)
    return np.array(q), np.array(v), np.array(obj)


def test_the_batched_command_moves_the_arm_bitwise_as_the_per_joint_commands(cube):
    with DropWorld(cube) as world:
        per_joint = _run(world, lambda arm, q, v: arm.command_positions_per_joint(q, v))
        batched = _run(world, lambda arm, q, v: arm.command_positions(q, v))
        caps = world.arm.velocity_limits
    for a, b in zip(per_joint, batched):
        assert np.array_equal(a, b)
    # The run is one that the caps shape: every joint reaches its cap, none goes past it.
    peak = np.abs(batched[1]).max(axis=0)
    assert np.all(peak > 0.99 * caps) and np.all(peak < 1.01 * caps)


def test_the_batched_command_keeps_the_caps_the_last_per_joint_command_set(cube):
    """Bullet's motors keep their velocity caps between commands (the batched call cannot set them), and a
    teleport makes the next command set them again."""
    with DropWorld(cube) as world:
        arm = world.arm

        def loosen_then_batch(arm, q, v):
            if not loose[0]:
                for k, j in enumerate(arm.arm_joints):    # a per-joint command with 10x the caps, behind the arm's back
                    pb.setJointMotorControl2(arm.body_id, j, pb.POSITION_CONTROL, targetPosition=float(q[k]),
                                             force=float(arm.effort_limits[k]),
                                             maxVelocity=float(10 * arm.velocity_limits[k]),
                                             physicsClientId=client_id(world.client))
                loose[0] = True
            arm.command_positions(q, v)

        loose = [False]
        _, v, _ = _run(world, loosen_then_batch)
        assert np.abs(v).max(axis=0).max() > 3 * arm.velocity_limits.max()      # the loose caps held
        # `_run` resets the world, whose release pose teleports the arm: the caps are set again.
        _, v, _ = _run(world, lambda arm, q, v: arm.command_positions(q, v))
        assert np.all(np.abs(v).max(axis=0) < 1.01 * arm.velocity_limits)


def test_the_targets_are_kept_and_a_wrong_shape_is_refused(cube):
    with DropWorld(cube) as world:
        world.reset(1)
        arm = world.arm
        target = arm.joint_positions() + 0.1
        arm.command_positions(target)
        assert np.array_equal(arm.position_targets_rad, target)
        with pytest.raises(ValueError):
            arm.command_positions(np.zeros(6))
