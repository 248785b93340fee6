"""Object detection from a gripper's finger signals, as the Robotiq 2F-85 reports it (its gOBJ status).

The 2F-85 reports its finger position, the requested position, its motor current (from which the grip force follows)
and an object-detection status: the fingers stopped by a contact before the requested position while closing
(STOPPED_CLOSING, an object is gripped), while opening (STOPPED_OPENING), moving (MOVING), or at the requested
position (AT_REQUESTED). `detect_object` derives that status from the finger signals for a driver whose gripper does
not report it (the PyBullet driver; a driver for a gripper that reports gOBJ passes it through instead), and
`gripper_state` builds the `GripperState` with `holding` = STOPPED_CLOSING.

Thresholds (Robotiq's 2F-85 figures, see /work/shared/facts/gen3.md): the fingers count as stopped below
`STALL_SPEED_M_S` (2 mm/s, a tenth of the slowest closing speed, 20 mm/s); "short of the requested position" means
by more than `POSITION_TOLERANCE_M` on the pad gap (2 mm: five times the 0.4 mm position resolution per finger); a
stall while closing counts as a grip when the finger force is at least `STALL_FORCE_FRACTION` of the commanded force
(the 2F-85 closes at its force setting until it stalls; a finger merely slowing down has not reached it).
"""
from __future__ import annotations

import math

from devices.arm import GripperState, ObjectDetection

STALL_SPEED_M_S = 2e-3
"""Finger speed (m/s) below which the fingers count as stopped."""
POSITION_TOLERANCE_M = 2e-3
"""Pad-gap difference (m) within which the fingers are at the requested position."""
STALL_FORCE_FRACTION = 0.5
"""Least finger force, as a fraction of the commanded force, for a stall while closing to count as a grip."""


def detect_object(width_m: float, requested_width_m: float, speed_m_s: float, force_n: float,
                  commanded_force_n: float) -> ObjectDetection:
    """The gOBJ status from the pad gap `width_m` (m), the requested gap (m), the fastest finger's speed (m/s), the
    finger force (N per finger, > 0 squeezing; NaN: unknown, not checked) and the commanded force (N)."""
    if abs(speed_m_s) >= STALL_SPEED_M_S:
        return ObjectDetection.MOVING
    if abs(width_m - requested_width_m) <= POSITION_TOLERANCE_M:
        return ObjectDetection.AT_REQUESTED
    if requested_width_m > width_m:
        return ObjectDetection.STOPPED_OPENING
    if math.isnan(force_n) or force_n >= STALL_FORCE_FRACTION * commanded_force_n:
        return ObjectDetection.STOPPED_CLOSING
    return ObjectDetection.MOVING        # stopped short without pressing: not settled yet


def gripper_state(width_m: float, requested_width_m: float, speed_m_s: float, force_n: float,
                  commanded_force_n: float) -> GripperState:
    """A `GripperState` from finger signals (arguments as `detect_object`); holding = STOPPED_CLOSING."""
    status = detect_object(width_m, requested_width_m, speed_m_s, force_n, commanded_force_n)
    return GripperState(float(width_m), status is ObjectDetection.STOPPED_CLOSING, float(requested_width_m),
                        float(force_n), status)


__all__ = ["STALL_SPEED_M_S", "POSITION_TOLERANCE_M", "STALL_FORCE_FRACTION", "detect_object", "gripper_state"]
