"""Geometry of the 7-microphone circular array (Azure Kinect DK layout)."""
from __future__ import annotations

import numpy as np

from sim.audio.config import MicArrayConfig

N_MICS = 7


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
