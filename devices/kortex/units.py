"""Pure translations between the driver interface's units and the Kortex API's (no SDK, no I/O).

- Joint angles: Kortex reports and takes degrees in [0, 360); the interface uses continuous radians. A continuous
  joint's degrees are unwrapped to the radian value nearest a reference (the last measured or commanded angle), so
  the angle stays continuous across the 0/360 seam and over many turns. A limited joint (joint_2, joint_4, joint_6 on
  the Gen3, all within +-pi) has one value in [-pi, pi).
- Velocities deg/s <-> rad/s, torques N m as they are.
- The 2F-85's position is a percentage: 0 % open (the pads `open_gap_m` apart), 100 % closed (`closed_gap_m`); its
  speed is a percentage of its 0.150 m/s top speed; its force a percentage of its 20-235 N range (Robotiq's
  published figures, `shared/facts/gen3.md`).
- Fault flags: the base's `fault_bank_a` bits are Kortex's `Base.SafetyIdentifier` values (Kortex API docs).
"""
from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi

GRIPPER_MAX_SPEED_M_S = 0.150
"""The 2F-85's top finger speed (Robotiq: 20-150 mm/s); 100 % speed in Kortex's gripper commands."""
GRIPPER_SPEED_RANGE_M_S = (0.020, 0.150)
GRIPPER_FORCE_RANGE_N = (20.0, 235.0)
"""The 2F-85's grip force range (Robotiq): 0 % and 100 % force in Kortex's gripper commands."""

ARMSTATE_IN_FAULT = 4
"""Kortex `Common.ArmState.ARMSTATE_IN_FAULT` (the arm's controller stopped it on a fault)."""
ARMSTATE_NAMES = {0: "UNSPECIFIED", 1: "BASE_INITIALIZATION", 2: "IDLE", 3: "INITIALIZATION", 4: "IN_FAULT",
                  5: "MAINTENANCE", 6: "SERVOING_LOW_LEVEL", 7: "SERVOING_READY", 8: "SERVOING_PLAYING_SEQUENCE",
                  9: "SERVOING_MANUALLY_CONTROLLED", 10: "BRAKE_RELEASING"}

SAFETY_FLAGS = {
    0x1: "FIRMWARE_UPDATE_FAILURE", 0x2: "EXTERNAL_COMMUNICATION_ERROR", 0x4: "MAXIMUM_AMBIENT_TEMPERATURE",
    0x8: "MAXIMUM_CORE_TEMPERATURE", 0x10: "JOINT_FAULT", 0x20: "CYCLIC_DATA_JITTER",
    0x40: "REACHED_MAXIMUM_EVENT_LOGS", 0x80: "NO_KINEMATICS_SUPPORT", 0x100: "BRAKE_REMOVAL_FAILURE",
    0x200: "NETWORK_ERROR", 0x400: "UNABLE_TO_REACH_POSE", 0x800: "JOINT_DETECTION_ERROR",
    0x1000: "NETWORK_INITIALIZATION_ERROR", 0x2000: "MAXIMUM_CURRENT", 0x4000: "MAXIMUM_VOLTAGE",
    0x8000: "MINIMUM_VOLTAGE", 0x10000: "MAXIMUM_END_EFFECTOR_TRANSLATION_VELOCITY",
    0x20000: "MAXIMUM_END_EFFECTOR_ORIENTATION_VELOCITY", 0x40000: "MAXIMUM_END_EFFECTOR_TRANSLATION_ACCELERATION",
    0x80000: "MAXIMUM_END_EFFECTOR_ORIENTATION_ACCELERATION", 0x100000: "MAXIMUM_END_EFFECTOR_TRANSLATION_FORCE",
    0x200000: "MAXIMUM_END_EFFECTOR_ORIENTATION_FORCE", 0x400000: "MAXIMUM_END_EFFECTOR_PAYLOAD",
    0x800000: "EMERGENCY_STOP_ACTIVATED", 0x1000000: "EMERGENCY_LINE_ACTIVATED",
    0x2000000: "INRUSH_CURRENT_LIMITER_FAULT", 0x4000000: "NVRAM_CORRUPTED", 0x8000000: "INCOMPATIBLE_FIRMWARE_VERSION",
    0x10000000: "POWERON_SELF_TEST_FAILURE", 0x20000000: "DISCRETE_INPUT_STUCK_ACTIVE",
    0x40000000: "ARM_INTO_ILLEGAL_POSITION"}
"""Kortex `Base.SafetyIdentifier`: the bits of the base's fault and warning banks."""
EMERGENCY_STOP_FLAGS = 0x800000 | 0x1000000
"""EMERGENCY_STOP_ACTIVATED | EMERGENCY_LINE_ACTIVATED."""


# --- joint angles ------------------------------------------------------------------------------------------------
def wrap_pi(angle_rad):
    """Angles wrapped into [-pi, pi) (rad); arrays element-wise."""
    a = np.mod(np.asarray(angle_rad, dtype=float) + math.pi, TWO_PI) - math.pi
    return np.where(a >= math.pi, a - TWO_PI, a)


def radians_to_kortex_degrees(q_rad) -> np.ndarray:
    """Continuous joint angles (rad) as Kortex takes them: degrees in [0, 360)."""
    d = np.mod(np.degrees(np.asarray(q_rad, dtype=float)), 360.0)
    return np.where(d >= 360.0, 0.0, d)  # np.mod of a tiny negative number rounds to 360.0


def kortex_degrees_to_radians(deg, reference_rad, continuous) -> np.ndarray:
    """Kortex joint angles (degrees, any value; Kortex reports [0, 360)) as continuous radians.

    Args:
        deg: (7,) Kortex angles (deg).
        reference_rad: (7,) the last measured or commanded angles (rad): a continuous joint's result is the radian
            value of `deg` nearest it (within [-pi, pi) of it).
        continuous: (7,) bool, True for the joints without limits; a limited joint's result lies in [-pi, pi).
    """
    a = np.radians(np.asarray(deg, dtype=float))
    ref = np.asarray(reference_rad, dtype=float)
    return np.where(np.asarray(continuous, dtype=bool), ref + wrap_pi(a - ref), wrap_pi(a))


def degrees_per_s_to_radians(deg_s) -> np.ndarray:
    return np.radians(np.asarray(deg_s, dtype=float))


def radians_per_s_to_degrees(rad_s) -> np.ndarray:
    return np.degrees(np.asarray(rad_s, dtype=float))


# --- gripper -----------------------------------------------------------------------------------------------------
def gripper_percent_to_gap_m(percent: float, open_gap_m: float, closed_gap_m: float) -> float:
    """Pad gap (m) at a 2F-85 position percentage (0 % open, 100 % closed), clipped to the stroke."""
    p = min(max(float(percent), 0.0), 100.0)
    return float(open_gap_m - p / 100.0 * (open_gap_m - closed_gap_m))


def gap_m_to_gripper_percent(gap_m: float, open_gap_m: float, closed_gap_m: float) -> float:
    """The 2F-85 position percentage of a pad gap (m), clipped to [0, 100]."""
    p = 100.0 * (open_gap_m - float(gap_m)) / (open_gap_m - closed_gap_m)
    return float(min(max(p, 0.0), 100.0))


def gripper_speed_percent(speed_m_s: float) -> float:
    """The 2F-85 speed percentage of a finger speed (m/s), which must lie in its 0.020-0.150 m/s range.

    Raises:
        ValueError: out of range (the message gives the range).
    """
    lo, hi = GRIPPER_SPEED_RANGE_M_S
    if not (math.isfinite(speed_m_s) and lo <= speed_m_s <= hi):
        raise ValueError(f"gripper speed {speed_m_s!r} m/s is out of range; the 2F-85 moves at {lo}-{hi} m/s")
    return 100.0 * speed_m_s / GRIPPER_MAX_SPEED_M_S


def gripper_force_percent(force_n: float) -> float:
    """The 2F-85 force percentage of a grip force (N): 0 % at 20 N, 100 % at 235 N.

    Raises:
        ValueError: out of range (the message gives the range).
    """
    lo, hi = GRIPPER_FORCE_RANGE_N
    if not (isinstance(force_n, (int, float)) and math.isfinite(force_n) and lo <= force_n <= hi):
        raise ValueError(f"gripper force {force_n!r} N is out of range; valid forces lie in [{lo:g}, {hi:g}] N "
                         "(the 2F-85's range)")
    return 100.0 * (force_n - lo) / (hi - lo)


# --- faults ------------------------------------------------------------------------------------------------------
def fault_names(bank: int) -> tuple[str, ...]:
    """The `Base.SafetyIdentifier` names of the bits set in a fault bank (unknown bits as hex)."""
    names, bank = [], int(bank)
    bit = 1
    while bank >= bit:
        if bank & bit:
            names.append(SAFETY_FLAGS.get(bit, f"0x{bit:x}"))
        bit <<= 1
    return tuple(names)


def feedback_fault(active_state: int, base_fault_bank_a: int, base_fault_bank_b: int,
                   actuator_fault_banks: list[tuple[int, int]]) -> tuple[str, str, tuple[str, ...]] | None:
    """What a cyclic feedback says is wrong, or None.

    Args:
        active_state: the base's `Common.ArmState`.
        base_fault_bank_a, base_fault_bank_b: the base's fault banks.
        actuator_fault_banks: (fault_bank_a, fault_bank_b) of each actuator, joint_1 first.

    Returns:
        (kind, message, flag names) with kind "estop" or "fault"; None when the arm is fine.
    """
    flags = fault_names(base_fault_bank_a) + tuple(f"bank_b:{n}" for n in fault_names(base_fault_bank_b))
    if int(base_fault_bank_a) & EMERGENCY_STOP_FLAGS:
        message = (f"the emergency stop is engaged ({', '.join(flags)}); release it and clear the faults on the "
                   "arm (Kortex ClearFaults) before going on")
        return "estop", message, flags
    joints = [f"joint_{i + 1} (bank A 0x{a:x}, bank B 0x{b:x})" for i, (a, b) in enumerate(actuator_fault_banks)
              if a or b]
    if flags or joints or int(active_state) == ARMSTATE_IN_FAULT:
        what = ", ".join(list(flags) + joints) or "no fault flag set"
        state = ARMSTATE_NAMES.get(int(active_state), str(active_state))
        return "fault", f"the arm reports a fault (arm state {state}: {what}); it has stopped", flags
    return None


__all__ = ["wrap_pi", "radians_to_kortex_degrees", "kortex_degrees_to_radians", "degrees_per_s_to_radians",
           "radians_per_s_to_degrees", "gripper_percent_to_gap_m", "gap_m_to_gripper_percent",
           "gripper_speed_percent", "gripper_force_percent", "fault_names", "feedback_fault", "ARMSTATE_IN_FAULT",
           "EMERGENCY_STOP_FLAGS", "GRIPPER_FORCE_RANGE_N", "GRIPPER_SPEED_RANGE_M_S", "GRIPPER_MAX_SPEED_M_S"]
