"""Typed errors of the recovery stack. Every message names the bad value and the valid range or choices.

Tree::

    RecoveryError
    ├── IKFailed               no joint configuration reaches the pose (`reason`)
    ├── TargetUnreachable      the predicted spot is not a place the arm may go (`reason`)
    ├── ObjectNotFound         the object is not in the wrist image after the bounded search
    └── GraspFailed            the fingers closed on nothing, or the object slipped out

The arm's own errors (`DriverError`, `EnvelopeViolation`) are the device interface's: `devices.errors`.
"""
from __future__ import annotations


class RecoveryError(Exception):
    """Base class of every error raised by the recovery stack."""


class IKFailed(RecoveryError):
    """Inverse kinematics found no configuration for the requested pose.

    Attributes:
        reason: one of `IK_REASONS`.
    """

    def __init__(self, reason: str, message: str):
        if reason not in IK_REASONS:
            raise ValueError(f"IKFailed reason {reason!r} is not valid; valid reasons are {', '.join(IK_REASONS)}")
        super().__init__(f"[{reason}] {message}")
        self.reason = reason


IK_REASONS = ("out_of_reach", "joint_limits", "keep_out", "did_not_converge", "invalid_target")
"""out_of_reach: no configuration reaches the pose even ignoring joint limits; joint_limits: only configurations
beyond the limits do; keep_out: every solution found puts the arm into the table keep-out or out of the workspace;
did_not_converge: the solver stalled; invalid_target: a NaN or malformed target."""


class TargetUnreachable(RecoveryError):
    """The target is not a place the arm may go (off the table, in the base keep-out, beyond reach, no IK).

    Attributes:
        reason: a short machine-readable word (e.g. "off_table", "base_keep_out", "out_of_reach", "no_ik").
    """

    def __init__(self, reason: str, message: str):
        super().__init__(f"[{reason}] {message}")
        self.reason = reason


class ObjectNotFound(RecoveryError):
    """The object was not seen in the wrist image, even after the bounded search."""


class GraspFailed(RecoveryError):
    """The grasp did not hold the object (fingers closed fully, or the object was not lifted)."""


__all__ = ["RecoveryError", "IKFailed", "IK_REASONS", "TargetUnreachable", "ObjectNotFound", "GraspFailed"]
