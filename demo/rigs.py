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


__all__ = ["build_rig", "build_real_rig"]
