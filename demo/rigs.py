"""The rig of a scenario: the composition root that puts a driver and sensors together (`devices.rig.Rig`).

    rig = build_rig(scenario)                  # the simulated rig (`sim.rig.SimRig`): PyBullet arm, rendered cameras,
                                               # synthesised microphones, ground truth
    rig = build_real_rig(driver, wrist, mics, capture, ceiling_camera=None, av_offset_s=...)   # a real arm

A real rig's devices come from `devices.rtsp_camera` (the Gen3 wrist camera's RTSP stream) and
`devices.sounddevice_mics` (the Azure Kinect's microphones), and its driver from `demo.drivers`; its `GroundTruth`
is None, so the trial reports which outcomes it could not verify.
"""
from __future__ import annotations

from devices.arm import ArmDriver
from devices.camera import Camera
from devices.microphones import MicArray
from devices.rig import CaptureWindow, Rig


def build_rig(scenario, gui: bool = False, driver_factory=None) -> Rig:
    """The simulated rig of `scenario` (`sim.rig.build_sim_rig`); `driver_factory(world)` builds its driver."""
    from sim.rig import build_sim_rig

    return build_sim_rig(scenario, gui=gui, driver_factory=driver_factory)


def build_real_rig(driver: ArmDriver, wrist_camera: Camera, mics: MicArray | None, capture: CaptureWindow,
                   ceiling_camera: Camera | None = None, av_offset_s: float = 0.0) -> Rig:
    """A rig of real devices on the host's monotonic clock, without ground truth."""
    return Rig(driver, wrist_camera, mics, capture, ceiling_camera=ceiling_camera, ground_truth=None,
               av_offset_s=av_offset_s)


SENSOR_TYPES = {"wrist_camera": ("rtsp",), "microphones": ("sounddevice", "none")}
"""The real sensors a `sensors:` mapping may name, by section."""


def real_sensors_from_config(section: dict, scenario, flange_pose):
    """The wrist camera and the microphone array of a real rig from a `sensors:` mapping::

        sensors:
          wrist_camera: {type: rtsp, ip: 192.168.1.10, latency_s: 0.12, T_flange_cam: [[...4x4...]]}
          microphones: {type: sounddevice, device: "Azure Kinect", buffer_s: 10}
          av_offset_s: 0.0          # from python -m demo.calibrate sync

    `flange_pose()` returns the flange's world pose from the measured joints (forward kinematics); T_flange_cam is
    the hand-eye result (python -m demo.calibrate hand-eye). The wrist camera's lens is the robot description's at
    the scenario's wrist resolution. Checked before any device opens; a `sounddevice` array is refused at once when
    the package is missing.

    Returns:
        (wrist_camera, mics, av_offset_s).

    Raises:
        devices.errors.DeviceError: an unknown section, key or type (the message lists the valid ones), a bad value,
            or a missing optional package (MicrophoneError naming the install command).
    """
    import numpy as np

    from devices.errors import DeviceError
    from devices.camera import HandEyePose
    from devices.rtsp_camera import RtspCamera, rtsp_url
    from devices.sounddevice_mics import SoundDeviceMicArray, require_sounddevice
    from rig.mic_array import mic_positions_m
    from robots.description import load_robot_description
    from rig.cameras import Intrinsics

    if not isinstance(section, dict):
        raise DeviceError(f"sensors: expected a mapping, got {type(section).__name__}")
    unknown = set(section) - {"wrist_camera", "microphones", "av_offset_s"}
    if unknown:
        raise DeviceError(f"sensors: unknown key {sorted(unknown)[0]!r}; valid keys are av_offset_s, microphones, "
                          "wrist_camera")

    def typed(name: str, keys: tuple[str, ...]) -> dict:
        sub = section.get(name)
        if not isinstance(sub, dict) or "type" not in sub:
            raise DeviceError(f"sensors.{name}: expected a mapping with a type ({', '.join(SENSOR_TYPES[name])})")
        if sub["type"] not in SENSOR_TYPES[name]:
            raise DeviceError(f"sensors.{name}.type {sub['type']!r} is not known; valid types are "
                              f"{', '.join(SENSOR_TYPES[name])}")
        bad = set(sub) - {"type", *keys}
        if bad:
            raise DeviceError(f"sensors.{name}: unknown key {sorted(bad)[0]!r}; valid keys are "
                              f"{', '.join(sorted({'type', *keys}))}")
        return sub

    cam = typed("wrist_camera", ("ip", "latency_s", "T_flange_cam"))
    mic = typed("microphones", ("device", "buffer_s"))
    offset = section.get("av_offset_s", 0.0)
    if isinstance(offset, bool) or not isinstance(offset, (int, float)) or not np.isfinite(offset) or abs(offset) > 1:
        raise DeviceError(f"sensors.av_offset_s {offset!r} must be a number of seconds in [-1, 1]")
    if "ip" not in cam or "T_flange_cam" not in cam:
        raise DeviceError("sensors.wrist_camera: needs ip and T_flange_cam (python -m demo.calibrate hand-eye)")
    mics = None
    if mic["type"] == "sounddevice":
        require_sounddevice()
        mics = SoundDeviceMicArray(mic.get("device"), mic_positions_m(scenario.microphones),
                                   float(mic.get("buffer_s", 10.0)))
    r = load_robot_description(scenario.robot)
    wc = scenario.wrist_camera
    k = Intrinsics(r.camera_width, r.camera_height, r.camera_fx, r.camera_fy, r.camera_cx,
                   r.camera_cy).scaled(wc.width, wc.height)
    camera = RtspCamera(rtsp_url(str(cam["ip"])), k, HandEyePose(flange_pose, cam["T_flange_cam"]),
                        latency_s=float(cam.get("latency_s", 0.0)))
    return camera, mics, float(offset)


__all__ = ["SENSOR_TYPES", "build_rig", "build_real_rig", "real_sensors_from_config"]
