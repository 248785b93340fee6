"""The scenario's `driver:` section: which arm driver runs the rig, and its settings. No simulator, no vendor SDK.

    driver: {type: pybullet}                                       # the default when the section is left out
    driver: {type: kortex, ip: 192.168.1.10, username: admin}      # a real Gen3 (password: see below)

The section is flat: `type` picks the driver and the other keys are that driver's settings; a key of another driver
is refused, naming the keys the chosen type takes. Which constructor builds a type is the composition layer's
business (`demo.drivers.DRIVERS`); this module only defines and validates the settings, so `sim.scenario` can hold
the section and a real rig can read it without PyBullet. A test keeps `DRIVER_TYPES` and the registry in step.

Kortex credentials: `password` may be left out of the file; the driver then reads the environment variable
`KORTEX_PASSWORD` (scenario dicts are written into dataset manifests and reports, a password should not be), and
falls back to Kinova's factory default (`admin`) when that is unset too.
"""
from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass

from rig.config import bounded, from_mapping
from rig.errors import ConfigError

PASSWORD_ENV = "KORTEX_PASSWORD"
"""Environment variable the Kortex driver reads its password from when the scenario gives none."""


@dataclass(frozen=True)
class PyBulletOptions:
    """The simulated arm's settings: none beyond the scenario's own sections (physics, robot)."""


@dataclass(frozen=True)
class KortexOptions:
    """A Kinova Gen3 through Kinova's `kortex_api` (see `devices.kortex`).

    Attributes:
        ip: the arm base's address (Kinova's factory default 192.168.1.10).
        username, password: the Kortex session's credentials (password None: `$KORTEX_PASSWORD`, else `admin`).
        tcp_port: the high-level Base service's TCP port (Kinova: 10000).
        udp_port: the 1 kHz BaseCyclic service's UDP port (Kinova: 10001).
        control_rate_hz: the rate the trajectory samples are streamed at (Hz; the Gen3's cyclic rate is 1 kHz).
        session_inactivity_timeout_ms: a silent session is closed by the arm after this (ms).
        connection_inactivity_timeout_ms: the arm stops every motion of a session silent this long (ms): the
            safety net of a dropped cable or a killed process (Kinova's examples use 2000 ms; shorter stops sooner).
        start_tolerance_rad: largest gap between a trajectory's first sample and the measured joints (rad).
        abort_tracking_error_rad: a |commanded - measured| joint error above this stops the motion (rad).
        max_missed_frames: consecutive unanswered cyclic frames before the driver gives the connection up.
        gripper_speed_m_s: the fingers' closing and opening speed (m/s; the 2F-85 moves at 0.02-0.15 m/s).
        gripper_force_n: the default grip force (N; the 2F-85 grips with 20-235 N).
        gripper_timeout_s: longest a gripper command may take (s).
    """

    ip: str = "192.168.1.10"
    username: str = "admin"
    password: str | None = None
    tcp_port: int = bounded(10000, 1, 65535)
    udp_port: int = bounded(10001, 1, 65535)
    control_rate_hz: float = bounded(1000.0, 100.0, 1000.0)
    session_inactivity_timeout_ms: int = bounded(60000, 1000, 3600000)
    connection_inactivity_timeout_ms: int = bounded(2000, 100, 60000)
    start_tolerance_rad: float = bounded(0.02, 1e-4, 0.2)
    abort_tracking_error_rad: float = bounded(0.1, 1e-3, 0.5)
    max_missed_frames: int = bounded(20, 1, 1000)
    gripper_speed_m_s: float = bounded(0.05, 0.02, 0.15)
    gripper_force_n: float = bounded(40.0, 20.0, 235.0)
    gripper_timeout_s: float = bounded(3.0, 0.1, 30.0)

    def __post_init__(self):
        if not re.fullmatch(r"[A-Za-z0-9.:\-\[\]]+", self.ip or ""):
            raise ConfigError(f"ip: {self.ip!r} is not an address; give the arm's IPv4 address or host name, "
                              "e.g. 192.168.1.10")
        if not self.username:
            raise ConfigError("username: must not be empty (Kinova's factory default is admin)")
        if self.tcp_port == self.udp_port:
            raise ConfigError(f"tcp_port, udp_port: both are {self.udp_port}; they must differ (Kortex uses 10000 "
                              "for TCP and 10001 for UDP)")

    def resolved_password(self) -> str:
        """The password to log in with: the scenario's, else `$KORTEX_PASSWORD`, else Kinova's default `admin`."""
        if self.password is not None:
            return self.password
        return os.environ.get(PASSWORD_ENV, "admin")


DRIVER_OPTIONS: dict[str, type] = {"pybullet": PyBulletOptions, "kortex": KortexOptions}
"""The settings of every driver type by name (the constructors are `demo.drivers.DRIVERS`)."""
DRIVER_TYPES = tuple(DRIVER_OPTIONS)


def _optional(name: str):
    """A DriverConfig field for the setting `name`: None = not given (its default applies). Its range is checked
    by `options()`, against the driver's own settings class."""
    assert name in {f.name for f in dataclasses.fields(KortexOptions)}, name
    return None


@dataclass(frozen=True)
class DriverConfig:
    """The scenario's `driver` section, as written: `type` and the settings given (None = not given).

    Use `options()` for the chosen driver's settings with its defaults filled in.
    """

    type: str = "pybullet"
    ip: str | None = None
    username: str | None = None
    password: str | None = None
    tcp_port: int | None = _optional("tcp_port")
    udp_port: int | None = _optional("udp_port")
    control_rate_hz: float | None = _optional("control_rate_hz")
    session_inactivity_timeout_ms: int | None = _optional("session_inactivity_timeout_ms")
    connection_inactivity_timeout_ms: int | None = _optional("connection_inactivity_timeout_ms")
    start_tolerance_rad: float | None = _optional("start_tolerance_rad")
    abort_tracking_error_rad: float | None = _optional("abort_tracking_error_rad")
    max_missed_frames: int | None = _optional("max_missed_frames")
    gripper_speed_m_s: float | None = _optional("gripper_speed_m_s")
    gripper_force_n: float | None = _optional("gripper_force_n")
    gripper_timeout_s: float | None = _optional("gripper_timeout_s")

    def given(self) -> dict:
        """The settings given in the file (every key but `type` that is not None)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "type" and getattr(self, f.name) is not None}

    def validate(self) -> None:
        if self.type not in DRIVER_OPTIONS:
            raise ConfigError(f"type: {self.type!r} is not a driver; valid types are {', '.join(DRIVER_TYPES)}")
        valid = [f.name for f in dataclasses.fields(DRIVER_OPTIONS[self.type])]
        for name in self.given():
            if name not in valid:
                takes = f"its keys are type, {', '.join(valid)}" if valid else "it takes no key but type"
                raise ConfigError(f"{name}: not a setting of the {self.type!r} driver; {takes}")
        self.options()

    def options(self):
        """The chosen driver's settings (`PyBulletOptions` or `KortexOptions`), defaults filled in.

        Raises:
            ConfigError: a setting is out of range (the message names it).
        """
        return from_mapping(DRIVER_OPTIONS[self.type], self.given())


assert [f.name for f in dataclasses.fields(DriverConfig)][1:] == [f.name for f in dataclasses.fields(KortexOptions)]

__all__ = ["DRIVER_OPTIONS", "DRIVER_TYPES", "DriverConfig", "KortexOptions", "PyBulletOptions", "PASSWORD_ENV"]
