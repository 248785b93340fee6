"""Table-top materials `realistic` draws from: contact values for the physics and plate values for the table's modes.

The scenario's object carries the contact values calibrated on the default table (an MDF top: docs/drop_statistics.md),
and the table's own values are multipliers (Bullet multiplies the two bodies' friction and restitution). A material
therefore gives multipliers relative to MDF, and the plate's bending stiffness, density and damping for
`sim.audio.config.TablePlateConfig`. Sources and the reasoning behind each number: docs/sensor_realism.md.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TableMaterial:
    """One table-top material.

    Attributes:
        friction_factor: the pair's sliding friction relative to wood on MDF.
        restitution_factor: the pair's coefficient of restitution relative to wood on MDF.
        youngs_modulus_pa, density_kg_m3: the plate's values for its bending modes.
        damping_factor: the plate's Rayleigh damping (alpha and beta) relative to MDF's.
    """

    friction_factor: float
    restitution_factor: float
    youngs_modulus_pa: float
    density_kg_m3: float
    damping_factor: float


MATERIALS: dict[str, TableMaterial] = {
    # The calibrated default: the values of sim.audio.config.TablePlateConfig and of the calibrated object.
    "mdf": TableMaterial(1.0, 1.0, 4.0e9, 750.0, 1.0),
    # Birch plywood: stiffer and lighter, less internal loss; wood on wood friction like MDF's.
    "plywood": TableMaterial(1.05, 1.05, 8.0e9, 650.0, 0.6),
    # Melamine (high-pressure laminate) over particle board: a smoother, harder skin on a softer core.
    "laminate": TableMaterial(0.75, 1.1, 3.0e9, 680.0, 1.2),
    # Solid beech or oak: stiffest, lowest loss.
    "solid_wood": TableMaterial(1.15, 0.95, 12.0e9, 720.0, 0.5),
}

__all__ = ["MATERIALS", "TableMaterial"]
