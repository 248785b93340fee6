"""The simulated rig: the PyBullet driver, the rendered cameras, the synthesised microphones and the ground truth.

`SimRig.drop` runs the dataset's seeded drop (`sim.episode_drop.run_episode_drop`: the release with the seed's
disturbances, both cameras rendered at the frame rate, the 7-channel clip synthesised from the contacts), serves its
frames and audio through the `devices.camera.Camera` and `devices.microphones.MicArray` interfaces (the cameras and
microphones record between `start_recording`/`start` and `stop_recording`/`stop` like real ones), then lets the
driver take the arm over and hold it until the audio clip is complete. The same seed therefore gives the same drop,
bit for bit, as `simulate_drop` and the dataset generator, and the same frames and samples as before the rig existed.

The rig's clock is the world's simulated time (s; the release at 0). `SimGroundTruth` answers the metrics' questions
from the simulator (`sim.episode_truth`); it is the only place a trial may learn the truth.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from devices.camera import Camera, CameraError, Frame, FrameClip, HandEyePose
from devices.ground_truth import DropTruth, GroundTruth, HeldTruth
from devices.microphones import AudioClip, MicArray, MicrophoneError
from devices.rig import DropCapture, Rig, capture_window_of
from rig.cameras import Intrinsics
from rig.mic_array import mic_positions_m
from sim.drop import CAMERAS, DropRecord
from sim.episode_drop import run_episode_drop
from sim.episode_truth import object_held, object_position_m
from sim.scenario import Scenario
from sim.world import DropWorld


class _Recording:
    """The frames or samples a simulated sensor keeps between start and stop."""

    def __init__(self):
        self.active = False
        self.items: list = []

    def start(self) -> None:
        self.active, self.items = True, []

    def stop(self, what: str) -> list:
        if not self.active:
            raise CameraError(f"{what}: stop without start")
        self.active = False
        items, self.items = self.items, []
        return items


class SimCamera(Camera):
    """A rendered camera of a `DropWorld`: "wrist" (its pose from the arm, as the world computes it) or "ceiling"."""

    def __init__(self, world: DropWorld, name: str):
        if name not in CAMERAS:
            raise CameraError(f"unknown camera {name!r}; valid cameras are {', '.join(CAMERAS)}")
        self.world, self.name = world, name
        self._rec = _Recording()
        self.hand_eye: HandEyePose | None = None
        if name == "wrist":
            # As on a real arm: the flange pose by forward kinematics times the camera mount (here the robot file's,
            # read off the world once; on a real arm the hand-eye calibration's).
            robot = world.robot
            flange = lambda: world.link_pose(robot.end_effector_frame)   # noqa: E731
            self.hand_eye = HandEyePose(flange, np.linalg.inv(flange()) @ world.link_pose(robot.camera_frame))

    def _now(self):
        return self.world.wrist_camera() if self.name == "wrist" else self.world.ceiling_camera

    @property
    def intrinsics(self) -> Intrinsics:
        return self.world.wrist_intrinsics if self.name == "wrist" else self.world.ceiling_camera.intrinsics

    def pose(self) -> np.ndarray:
        """T_world_cam now: the wrist camera's from the flange pose and the mount (`hand_eye`)."""
        if self.hand_eye is not None:
            return self.hand_eye()
        return np.array(self.world.ceiling_camera.T_world_cam, dtype=float)

    def start_recording(self) -> None:
        self._rec.start()

    def deliver(self, times_s: np.ndarray, images: np.ndarray) -> None:
        """Frames rendered by the simulation (its clock); kept when recording, as a real stream's would be."""
        if self._rec.active:
            self._rec.items.append(FrameClip(times_s, images))

    def stop_recording(self) -> FrameClip:
        clips = self._rec.stop(f"{self.name} camera")
        if not clips:
            raise CameraError(f"{self.name} camera: no frame arrived while recording")
        if len(clips) == 1:
            return clips[0]
        return FrameClip(np.concatenate([c.times_s for c in clips]), np.concatenate([c.images for c in clips]))

    def latest_frame(self) -> Frame:
        return Frame(float(self.world.time_s), self.world.render(self._now()))

    def still(self) -> tuple[Frame, Intrinsics]:
        """A still at the generator's calibration resolution (`datagen.generate.calibrate_dataset`'s: the wrist at
        640x480, the ceiling at `calibration_still_intrinsics`)."""
        from rig.cameras import PinholeCamera
        from rig.charuco import calibration_still_intrinsics

        cam = self._now()
        if self.name == "wrist":
            k = self.world.wrist_intrinsics.scaled(640, 480)
        else:
            k = calibration_still_intrinsics(cam.intrinsics, float(cam.T_world_cam[2, 3]), self.world.scenario.markers)
        return Frame(float(self.world.time_s), self.world.render(PinholeCamera(k, cam.T_world_cam))), k


class SimMicArray(MicArray):
    """The synthesised 7-microphone array of a `DropWorld` (positions from the scenario's `microphones:`)."""

    def __init__(self, scenario: Scenario):
        self.positions_m = mic_positions_m(scenario.microphones)
        self.sample_rate = int(scenario.audio.sample_rate_hz)
        self._rec = _Recording()

    def start(self) -> None:
        self._rec.start()

    def deliver(self, clip: AudioClip) -> None:
        if self._rec.active:
            self._rec.items.append(clip)

    def stop(self) -> AudioClip:
        try:
            clips = self._rec.stop("microphones")
        except CameraError as exc:
            raise MicrophoneError(str(exc)) from None
        if len(clips) != 1:
            raise MicrophoneError(f"microphones: expected one synthesised clip while recording, got {len(clips)}")
        return clips[0]


class SimGroundTruth(GroundTruth):
    """The simulator's answers for the metrics (`sim.episode_truth`)."""

    def __init__(self, rig: "SimRig"):
        self.rig = rig

    def object_position_m(self) -> np.ndarray:
        return object_position_m(self.rig.world)

    def object_held(self, rest_height_m: float, min_lift_m: float) -> HeldTruth:
        return object_held(self.rig.world, rest_height_m, min_lift_m)

    def last_drop(self) -> DropTruth:
        r = self.rig.last_record
        if r is None:
            raise RuntimeError("no drop has run yet")
        return DropTruth(r.t_s, r.position_m, r.quaternion_xyzw, r.rest_time_s, bool(r.left_table),
                         bool(r.hit_robot), tuple(r.impacts))

    def arm_table_contact_steps(self) -> int:
        return int(getattr(self.rig.driver, "table_contact_steps", 0))


class SimRig(Rig):
    """The rig of one `DropWorld`.

    Args:
        world: the closed-loop world (reused across episodes).
        driver_factory: builds the driver from the world (default `sim.pybullet_arm.PyBulletDriver`).

    Attributes:
        world: the world. last_record: the last drop's `sim.drop.DropRecord` (videos, plots), or None.
        on_drop: called with each drop's record before the driver takes the arm over (e.g. a video recorder), or
            None.
    """

    def __init__(self, world: DropWorld, driver_factory: Callable | None = None):
        from sim.pybullet_arm import PyBulletDriver

        self.world = world
        driver = (driver_factory or PyBulletDriver)(world)
        super().__init__(driver, SimCamera(world, "wrist"), SimMicArray(world.scenario),
                         capture_window_of(world.scenario),
                         ceiling_camera=SimCamera(world, "ceiling"), clock=lambda: float(world.time_s))
        self.ground_truth = SimGroundTruth(self)
        self.last_record: DropRecord | None = None
        self.on_drop: Callable[[DropRecord], None] | None = None
        self._seed: int | None = None

    def connect(self) -> None:
        """Nothing to open before a drop: the world is reset under the driver, which takes over after it."""

    def prepare(self, seed: int | None = None) -> None:
        """The next drop is episode `seed` (the world is reset when it drops)."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self._seed = int(seed)

    def drop(self) -> DropCapture:
        """Run episode `seed`'s drop (see the module docstring); returns when the audio clip is complete."""
        if self._seed is None:
            raise RuntimeError("call prepare(seed) before drop()")
        seed, self._seed = self._seed, None
        self.last_record = None
        for cam in self.cameras:
            cam.start_recording()
        self.mics.start()
        try:
            record = run_episode_drop(self.world, seed)
            self.last_record = record
            self.wrist_camera.deliver(record.frame_times_s, record.wrist_frames)
            self.ceiling_camera.deliver(record.frame_times_s, record.ceiling_frames)
            clip = record.audio
            self.mics.deliver(AudioClip(clip.start_time_s, clip.samples, clip.sample_rate))
            if self.on_drop is not None:
                self.on_drop(record)
            # The world was reset under the driver: it takes the arm over where the drop left it, and holds it until
            # the clip is complete (the robot predicts only then).
            self.driver.connect()
            self._connected = True
            wait = self.world.scenario.audio.duration_s - self.world.time_s
            if wait > 0:
                self.driver.wait(wait)
        except BaseException:
            self.stop_recordings_quietly()       # the error (or Ctrl-C) propagates, not a complaint about frames
            raise
        wrist, ceiling = self.wrist_camera.stop_recording(), self.ceiling_camera.stop_recording()
        audio = self.mics.stop()
        return self.cut(wrist, ceiling, audio, record.release_camera, record.ceiling_camera, 0.0,
                        audio_start_s=audio.start_time_s)

    def close(self) -> None:
        """Disconnect the driver and close the world. Safe to call twice."""
        self.disconnect()
        self.world.close()


def build_sim_rig(scenario: Scenario, gui: bool = False, driver_factory: Callable | None = None) -> SimRig:
    """A `SimRig` in a new world of `scenario` (the world is closed again if the driver cannot be built)."""
    world = DropWorld(scenario, gui=gui)
    try:
        return SimRig(world, driver_factory)
    except BaseException:
        world.close()
        raise


__all__ = ["SimCamera", "SimMicArray", "SimGroundTruth", "SimRig", "build_sim_rig"]
