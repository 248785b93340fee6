"""Typed errors of the device interfaces. Every message names the bad value and the valid range or choices.

Tree::

    DeviceError
    ├── DriverError            the driver could not do what it was asked (not connected, bad shape, lost contact)
    │   ├── DriverUnavailable  the driver's vendor SDK is not installed (the message says how to get it)
    │   ├── ConnectionLost     the arm stopped answering (the transport failed or frames were lost)
    │   └── ArmFault           the arm's controller reports a fault and stopped the arm
    │       └── EmergencyStop  the emergency stop (button or line) is engaged
    └── EnvelopeViolation      a command left the safety envelope; nothing was sent (`kind` says which check)
"""
from __future__ import annotations


class DeviceError(Exception):
    """Base class of every error raised by a device interface or driver."""


class DriverError(DeviceError):
    """The arm driver could not carry out a request (not connected, malformed command, hardware fault)."""


class DriverUnavailable(DriverError):
    """A driver cannot be built here: its vendor SDK is missing (the message says where to get it)."""


class ConnectionLost(DriverError):
    """The connection to the arm failed mid-command; the arm's own inactivity timeout stops it."""


class ArmFault(DriverError):
    """The arm's controller reports a fault (it has stopped the arm); clear it on the arm before going on.

    Attributes:
        faults: the names of the fault flags that were set (vendor names, e.g. "JOINT_FAULT").
    """

    def __init__(self, message: str, faults: tuple[str, ...] = ()):
        super().__init__(message)
        self.faults = tuple(faults)


class EmergencyStop(ArmFault):
    """The emergency stop is engaged (the button, the line, or a software e-stop); the arm is stopped."""


class EnvelopeViolation(DeviceError):
    """A command lies outside the safety envelope; it was not sent.

    Attributes:
        kind: which check failed, one of `ENVELOPE_KINDS`.
        links: the two links of a "self_collision", else None.
        sample: index of the failing sample in the trajectory (set for "self_collision"), else None.
        time_s: trajectory time of that sample (s), else None.
    """

    def __init__(self, kind: str, message: str, links: tuple[str, str] | None = None, sample: int | None = None,
                 time_s: float | None = None):
        if kind not in ENVELOPE_KINDS:
            raise ValueError(f"EnvelopeViolation kind {kind!r} is not valid; valid kinds are {', '.join(ENVELOPE_KINDS)}")
        super().__init__(f"[{kind}] {message}")
        self.kind = kind
        self.links = links
        self.sample = sample
        self.time_s = time_s


ENVELOPE_KINDS = ("nan", "shape", "position", "velocity", "acceleration", "workspace", "table", "base",
                  "self_collision")
