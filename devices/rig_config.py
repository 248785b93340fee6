"""The scenario's `devices:` section: the real sensors of a rig whose arm is not simulated.

    driver: {type: kortex, ip: 192.168.1.10}
    devices:
      wrist_camera: {type: rtsp, ip: 192.168.1.10, latency_s: 0.12, T_flange_cam: [[...], [...], [...], [...]]}
      microphones: {type: sounddevice, device: "Azure Kinect", buffer_s: 10}
      av_offset_s: 0.0          # from python -m demo.calibrate sync

The simulated rig renders and synthesises its own sensors, so with `driver: {type: pybullet}` the section must be
absent; every other driver needs at least the wrist camera. `T_flange_cam` is the hand-eye calibration's result
(`python -m demo.calibrate hand-eye`), a 4x4 homogeneous transform (m) from the camera's OpenCV frame to the flange.
The section is checked when the scenario loads, before any device opens; the devices themselves are built by the
composition layer (`demo.rigs`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from rig.config import ConfigError, bounded


@dataclass(frozen=True)
class WristCameraDevice:
    """The wrist camera's stream: `rtsp`, the Gen3's RTSP colour stream at `ip`, frames stamped on arrival minus
    `latency_s` (s), `T_flange_cam` the hand-eye transform (4x4, m); `none`: not given."""

    type: Literal["rtsp", "none"] = "none"
    ip: str = ""
    latency_s: float = bounded(0.0, 0.0, 2.0)
    T_flange_cam: tuple[tuple[float, ...], ...] = ()

    def validate(self) -> None:
        if self.type == "none":
            return
        if not self.ip:
            raise ConfigError("ip: the camera's address is required (the Gen3's, e.g. 192.168.1.10)")
        T = np.asarray(self.T_flange_cam, dtype=float) if self.T_flange_cam else np.zeros((0,))
        if T.shape != (4, 4):
            raise ConfigError("T_flange_cam: required, a 4x4 transform (python -m demo.calibrate hand-eye writes it)")
        R = T[:3, :3]
        if not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9) or \
                not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ConfigError("T_flange_cam: not a rigid transform (its rotation must be orthonormal with "
                              "determinant +1 and its last row 0 0 0 1)")


@dataclass(frozen=True)
class MicrophoneDevice:
    """The microphone array: `sounddevice` opens the USB audio device named (or numbered) `device` at 48 kHz with
    7 channels into a ring buffer of `buffer_s` (s); `none`: a rig without microphones (vision-only models)."""

    type: Literal["sounddevice", "none"] = "none"
    device: str = ""
    buffer_s: float = bounded(10.0, 1.0, 600.0)


@dataclass(frozen=True)
class RigDevicesConfig:
    """The `devices:` section (see the module docstring); `given` is False when the scenario has none."""

    wrist_camera: WristCameraDevice = WristCameraDevice()
    microphones: MicrophoneDevice = MicrophoneDevice()
    av_offset_s: float = bounded(0.0, -1.0, 1.0)

    @property
    def given(self) -> bool:
        return self != RigDevicesConfig()

    def check_for_driver(self, driver_type: str) -> None:
        """Raises ConfigError when the section does not suit the driver (see the module docstring)."""
        if driver_type == "pybullet":
            if self.given:
                raise ConfigError("devices: the simulated rig (driver type pybullet) renders and synthesises its own "
                                  "sensors; remove the devices section or choose a real driver")
        elif self.wrist_camera.type == "none":
            raise ConfigError(f"devices.wrist_camera: the {driver_type!r} driver's rig needs its wrist camera "
                              "(e.g. {type: rtsp, ip: ..., T_flange_cam: ...}); see docs/real_robot.md")


__all__ = ["MicrophoneDevice", "RigDevicesConfig", "WristCameraDevice"]
