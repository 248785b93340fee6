"""The rig of a scenario: the composition root that puts a driver and sensors together (`devices.rig.Rig`).

    rig = build_rig(scenario)                  # the simulated rig (`sim.rig.SimRig`): PyBullet arm, rendered cameras,
                                               # synthesised microphones, ground truth
    rig = build_real_rig(driver, wrist, mics, capture, ceiling_camera=None, av_offset_s=...)   # a real arm
    rig = build_scenario_rig(scenario)         # whichever the scenario's driver: and devices: sections describe

A real rig's devices come from `devices.rtsp_camera` (the Gen3 wrist camera's RTSP stream) and
`devices.sounddevice_mics` (the Azure Kinect's microphones), and its driver from `demo.drivers`; its `GroundTruth`
is None, so the trial reports which outcomes it could not verify.
"""
from __future__ import annotations

from devices.arm import ArmDriver
from devices.camera import Camera
from devices.microphones import MicArray
from devices.rig import CaptureWindow, Rig, capture_window_of


def build_rig(scenario, gui: bool = False, driver_factory=None) -> Rig:
    """The simulated rig of `scenario` (`sim.rig.build_sim_rig`); `driver_factory(world)` builds its driver."""
    from sim.rig import build_sim_rig

    return build_sim_rig(scenario, gui=gui, driver_factory=driver_factory)


def build_real_rig(driver: ArmDriver, wrist_camera: Camera, mics: MicArray | None, capture: CaptureWindow,
                   ceiling_camera: Camera | None = None, av_offset_s: float = 0.0) -> Rig:
    """A rig of real devices on the host's monotonic clock, without ground truth."""
    return Rig(driver, wrist_camera, mics, capture, ceiling_camera=ceiling_camera, ground_truth=None,
               av_offset_s=av_offset_s)


def real_sensors_from_config(devices, scenario, flange_pose):
    """The wrist camera and the microphone array of a real rig from the scenario's `devices:` section
    (`devices.rig_config.RigDevicesConfig`, checked when the scenario loaded; see docs/real_robot.md).

    `flange_pose()` returns the flange's world pose from the measured joints (forward kinematics); T_flange_cam is
    the hand-eye result (python -m demo.calibrate hand-eye). The wrist camera's lens is the robot description's at
    the scenario's wrist resolution. No device opens here; a `sounddevice` array is refused at once when the package
    is missing.

    Returns:
        (wrist_camera, mics or None, av_offset_s).

    Raises:
        devices.errors.DeviceError: no wrist camera in the section, or a missing optional package (MicrophoneError
            naming the install command).
    """
    from devices.camera import HandEyePose
    from devices.errors import DeviceError
    from devices.rtsp_camera import RtspCamera, rtsp_url
    from devices.sounddevice_mics import SoundDeviceMicArray, require_sounddevice
    from rig.cameras import Intrinsics
    from rig.mic_array import mic_positions_m
    from robots.description import load_robot_description

    cam = devices.wrist_camera
    if cam.type == "none":
        raise DeviceError("devices.wrist_camera: a real rig needs its wrist camera; see docs/real_robot.md")
    mics = None
    if devices.microphones.type == "sounddevice":
        require_sounddevice()
        mics = SoundDeviceMicArray(devices.microphones.device or None, mic_positions_m(scenario.microphones),
                                   devices.microphones.buffer_s)
    r = load_robot_description(scenario.robot)
    wc = scenario.wrist_camera
    k = Intrinsics(r.camera_width, r.camera_height, r.camera_fx, r.camera_fy, r.camera_cx,
                   r.camera_cy).scaled(wc.width, wc.height)
    camera = RtspCamera(rtsp_url(cam.ip), k, HandEyePose(flange_pose, cam.T_flange_cam), latency_s=cam.latency_s)
    return camera, mics, float(devices.av_offset_s)


def build_scenario_rig(scenario, gui: bool = False, driver_factory=None) -> Rig:
    """The rig the scenario describes: the simulated rig for `driver: {type: pybullet}` (`build_rig`), else the
    scenario's driver from the registry (`demo.drivers`) with the `devices:` section's wrist camera and microphones
    and no ground truth. Nothing connects here.

    Raises:
        devices.errors.DriverUnavailable / DeviceError: the driver's SDK or a sensor's package is missing.
    """
    if scenario.driver.type == "pybullet":
        return build_rig(scenario, gui=gui, driver_factory=driver_factory)
    from demo.drivers import driver_for_scenario
    from robots.kinematics import ArmKinematics

    camera_box: list = []

    def frame_source():
        frame = camera_box[0].latest_frame()
        return frame.image_rgb, frame.time_s

    driver = driver_for_scenario(scenario, frame_source=frame_source)
    kinematics = ArmKinematics(driver.robot)

    def flange_pose():
        return kinematics.frame_pose(driver.joint_state().positions_rad, driver.robot.end_effector_frame)

    camera, mics, offset = real_sensors_from_config(scenario.devices, scenario, flange_pose)
    camera_box.append(camera)
    return build_real_rig(driver, camera, mics, capture_window_of(scenario), av_offset_s=offset)


__all__ = ["build_real_rig", "build_rig", "build_scenario_rig", "real_sensors_from_config"]
