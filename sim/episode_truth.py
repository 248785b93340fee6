"""Simulation ground truth of a closed-loop episode, for metrics only (never given to the recovery stack).

The recovery code sees the world only through its driver. What the metrics need beyond that lives here, in one
place: where the object really is, and whether it is really held (lifted off the table with both fingers touching
it). The arm-table contact count is the PyBullet driver's own (`PyBulletDriver.table_contact_steps`).
"""
from __future__ import annotations

import numpy as np

from devices.ground_truth import HeldTruth   # the `GroundTruth` interface's type (sim.rig.SimGroundTruth)
from sim.world import DropWorld


def object_position_m(world: DropWorld) -> np.ndarray:
    """(3,) the object's true centre in the world frame (m)."""
    return np.asarray(world.object_state().position_m, dtype=float)


def object_held(world: DropWorld, rest_height_m: float, min_lift_m: float) -> HeldTruth:
    """Whether the gripper really holds the object (see `HeldTruth`).

    Args:
        rest_height_m: the object's centre height when it rests on the table (m).
        min_lift_m: how far above that the centre must be (m).
    """
    z = float(object_position_m(world)[2])
    touching = sum(1 for bodies in world.arm.finger_contact_bodies() if world.object_id in bodies)
    return HeldTruth(bool(touching == 2 and z >= rest_height_m + min_lift_m), z, int(touching))


__all__ = ["HeldTruth", "object_position_m", "object_held"]
