"""The 7-microphone circular array (Azure Kinect DK layout): its configuration and its geometry, defined once.

The simulator places its microphones with `mic_positions_m`, and a model's calibration reads the same positions from
a dataset manifest or a scenario mapping with `mic_positions_from_mapping`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.config import bounded, from_mapping
from rig.errors import ConfigError

N_MICS = 7


@dataclass(frozen=True)
class MicArrayConfig:
    """The 7-microphone array (the `microphones:` section of a scenario).

    Array frame: origin at the centre microphone, z up, rotated by `yaw_deg` about the world z axis. Geometric
    microphone 0 is the centre; 1..6 lie on the circle at 60° steps, microphone 1 at +y of the array frame and the
    next ones clockwise seen from above: (0, r), (r sin60, r/2), (r sin60, -r/2), (0, -r), (-r sin60, -r/2),
    (-r sin60, r/2).

    Attributes:
        centre_xy_m: world (x, y) of the centre microphone (m). The default puts the array on the table beside the
            drop zone, away from the robot's base at the world origin.
        height_m: height of the microphones above the table top, z = 0 (m); 0.04 is the top of an Azure Kinect
            standing on the table.
        yaw_deg: rotation of the array frame about world z (deg, counter-clockwise seen from above).
        radius_m: radius of the circle of six (m); 0.040 per third-party measurements, 0.0425 per Microsoft's
            guidance for 7-microphone circles.
        channel_order: output channel c records geometric microphone channel_order[c]; a permutation of 0..6.
        gain_mismatch_db_std: per-channel gain error drawn per drop, N(0, std) dB (the spec allows ±1 dB).
        delay_mismatch_std_s: per-channel delay error drawn per drop, N(0, std) s; 2.8 µs is 1° of phase at 1 kHz
            (the spec allows ±2°).
    """

    centre_xy_m: tuple[float, ...] = bounded((0.45, -0.35), -10.0, 10.0, length=2)
    height_m: float = bounded(0.04, 0.0, 2.0)
    yaw_deg: float = bounded(0.0, -180.0, 180.0)
    radius_m: float = bounded(0.040, 0.02, 0.06)
    channel_order: tuple[int, ...] = bounded((0, 1, 2, 3, 4, 5, 6), 0, 6, length=7)
    gain_mismatch_db_std: float = bounded(0.5, 0.0, 3.0)
    delay_mismatch_std_s: float = bounded(2.8e-6, 0.0, 1e-4)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if len(self.channel_order) != 7 or sorted(self.channel_order) != list(range(7)):
            raise ConfigError(f"channel_order: {list(self.channel_order)!r} is not a permutation of 0..6")



def local_mic_positions_m(radius_m: float) -> np.ndarray:
    """(7, 2) geometric microphone positions in the array frame (m): centre, then six at 60° steps clockwise seen
    from above starting at +y: (0, r), (r sin60, r/2), (r sin60, -r/2), (0, -r), (-r sin60, -r/2), (-r sin60, r/2)."""
    angles = np.deg2rad(60.0 * np.arange(6))
    ring = radius_m * np.stack([np.sin(angles), np.cos(angles)], axis=1)
    return np.vstack([np.zeros((1, 2)), ring])


def mic_positions_m(config: MicArrayConfig) -> np.ndarray:
    """(7, 3) world positions of the output channels (m): row c is geometric microphone `channel_order[c]`, rotated by
    `yaw_deg` about z, placed at `centre_xy_m`, `height_m` above the table top (z = 0)."""
    local = local_mic_positions_m(config.radius_m)
    yaw = np.deg2rad(config.yaw_deg)
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    xy = local @ rot.T + np.asarray(config.centre_xy_m, dtype=float)
    world = np.column_stack([xy, np.full(N_MICS, float(config.height_m))])
    return world[np.asarray(config.channel_order, dtype=int)]


def mic_positions_from_mapping(section) -> np.ndarray:
    """(7, 3) world microphone positions in channel order from a `microphones:` section given as a mapping (a
    scenario file's, or a dataset manifest's copy of it); missing keys take `MicArrayConfig`'s defaults.

    Raises:
        ConfigError: an unknown key, a wrong type or an out-of-range value.
    """
    return mic_positions_m(from_mapping(MicArrayConfig, section, prefix="microphones"))
