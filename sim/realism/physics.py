"""Physics realism: the table top's contact values from its drawn material, and the gripper's opening speed.

Under `ideal` the fingers snap open in one step at the release (`sim.world.DropWorld.release`), as in the calibrated
datasets; under `realistic` they are driven open by their motors at the drawn speed, the 2F-85's 20-150 mm/s.
"""
from __future__ import annotations

from sim.realism.draw import PhysicsDraw


def apply_table_material(world, draw: PhysicsDraw) -> None:
    """Set the table's friction and restitution multipliers from the drawn material (relative to the calibrated
    MDF top; Bullet multiplies them with the object's values)."""
    table, m = world.scenario.table, draw.material
    world.client.changeDynamics(world.table_id, -1, lateralFriction=table.lateral_friction * m.friction_factor,
                                restitution=table.restitution * m.restitution_factor)


def finger_speed_mps(draw: PhysicsDraw) -> float:
    """Each finger's speed (m/s): the gap between the pads opens at the drawn speed, each finger moving half of it."""
    return 0.5 * draw.finger_opening_speed_mps


__all__ = ["apply_table_material", "finger_speed_mps"]
