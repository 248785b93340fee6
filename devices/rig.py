"""The rig: the arm driver, the wrist camera, the ceiling camera if any, the microphone array, and the drop command.

    rig = Rig(driver, wrist, mics, ceiling=None, capture=CaptureWindow(duration_s=4.0, fps=30.0))
    rig.prepare(seed)          # a real rig: the arm holds the object at the release pose (the operator set it up)
    capture = rig.drop()       # open the gripper while the cameras and microphones record the capture window
    ...                        # recovery through rig.driver; metrics through rig.ground_truth when it is not None

`Rig.drop` is the drop as a command over the interfaces: start every recording, let `pre_trigger_s` pass, note the
release instant on the rig's clock and open the gripper, let the capture window pass, stop the recordings, and cut
each stream to the window the dataset uses (frames from the release at the camera rate, audio from `audio_lead_s`
before the release for the clip's duration). Every time in the returned `DropCapture` counts from the release. The
simulated rig (`sim.rig.SimRig`) overrides `drop` to run the dataset's seeded drop underneath and serves its frames and
audio through the same camera and microphone interfaces.

Clocks: the cameras and microphones stamp on the rig's `clock` (host monotonic seconds for a real rig); the audio's
stamps are corrected by `av_offset_s` from the sync calibration (`demo.calibrate sync`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from devices.arm import ArmDriver
from devices.camera import Camera, CameraError, FrameClip
from devices.errors import DeviceError
from devices.ground_truth import GroundTruth
from devices.microphones import AudioClip, MicArray
from rig.cameras import PinholeCamera


@dataclass(frozen=True)
class CaptureWindow:
    """What one drop records (the dataset's layout: `docs/dataset_format.md`).

    Attributes:
        duration_s: video length from the release (s); n_frames = round(duration_s * fps).
        fps: camera frame rate (Hz).
        audio_duration_s: length of the audio clip (s).
        audio_lead_s: audio before the release kept in the clip (s; the clip starts at -audio_lead_s).
        pre_trigger_s: time the recordings run before the gripper opens (s), at least audio_lead_s.
    """

    duration_s: float
    fps: float
    audio_duration_s: float
    audio_lead_s: float = 0.0
    pre_trigger_s: float = 0.2

    def __post_init__(self) -> None:
        for name in ("duration_s", "fps", "audio_duration_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise DeviceError(f"capture window: {name} {v!r} must be a positive number")
        if not (0.0 <= self.audio_lead_s <= self.pre_trigger_s):
            raise DeviceError(f"capture window: audio_lead_s {self.audio_lead_s!r} must lie in [0, pre_trigger_s "
                              f"= {self.pre_trigger_s!r}] s (the ring buffer must hold the lead)")

    @property
    def n_frames(self) -> int:
        return int(round(self.duration_s * self.fps))

    @property
    def record_s(self) -> float:
        """How long the recordings must run after the release (s)."""
        return max(self.duration_s, self.audio_duration_s - self.audio_lead_s) + 1.0 / self.fps


def capture_window_of(scenario) -> CaptureWindow:
    """The scenario's capture window: video for `physics.duration_s` at the wrist camera's rate, the audio clip's
    length, the clip starting up to the largest of `audio.clock.lead_range_s` before the release (the simulated rig
    draws the lead per drop and uses the clip's own start; a real rig's ring buffer holds the lead)."""
    lead = float(max(scenario.audio.clock.lead_range_s))
    return CaptureWindow(scenario.physics.duration_s, scenario.wrist_camera.fps, scenario.audio.duration_s,
                         audio_lead_s=lead, pre_trigger_s=max(lead, 0.2))


@dataclass(frozen=True, eq=False)
class DropCapture:
    """What the rig's sensors recorded of one drop; times count from the release (s).

    Attributes:
        wrist: the wrist camera's frames, the first at the release.
        ceiling: the ceiling camera's frames, or None (no ceiling camera).
        audio: the microphones' clip, or None (no microphones).
        release_camera: the wrist camera (pose and lens) at the release.
        ceiling_camera: the ceiling camera model, or None.
        release_time_s: the release instant on the rig's clock (s).
    """

    wrist: FrameClip
    ceiling: FrameClip | None
    audio: AudioClip | None
    release_camera: PinholeCamera
    ceiling_camera: PinholeCamera | None
    release_time_s: float


class Rig:
    """The arm driver and the sensors of one setup.

    Args:
        driver: the arm (with its gripper).
        wrist_camera: the camera on the wrist.
        mics: the microphone array, or None.
        ceiling_camera: a fixed camera over the table, or None.
        ground_truth: the simulator's truth, or None (a real rig).
        capture: the capture window of a drop.
        clock: the rig's clock (s), that of the cameras' and microphones' stamps.
        av_offset_s: audio time minus video time of one event, from the sync calibration (s): the audio stamps are
            shifted by -av_offset_s onto the video's clock.
    """

    def __init__(self, driver: ArmDriver, wrist_camera: Camera, mics: MicArray | None, capture: CaptureWindow,
                 ceiling_camera: Camera | None = None, ground_truth: GroundTruth | None = None,
                 clock: Callable[[], float] = time.monotonic, av_offset_s: float = 0.0):
        self.driver = driver
        self.wrist_camera = wrist_camera
        self.ceiling_camera = ceiling_camera
        self.mics = mics
        self.capture = capture
        self.ground_truth = ground_truth
        self.clock = clock
        self.av_offset_s = float(av_offset_s)
        self._connected = False

    @property
    def cameras(self) -> list[Camera]:
        return [c for c in (self.wrist_camera, self.ceiling_camera) if c is not None]

    # --- lifecycle ---------------------------------------------------------------------------------------------
    def connect(self) -> None:
        """Connect the driver (once) and open the sensors."""
        if not self._connected:
            for cam in self.cameras:
                cam.open()
            self.driver.connect()
            self._connected = True

    def disconnect(self) -> None:
        """Disconnect the driver (it stops the arm holding its position); the sensors stay open."""
        self.driver.disconnect()
        self._connected = False

    def close(self) -> None:
        """Disconnect the driver and close the sensors. Safe to call twice."""
        try:
            self.disconnect()
        finally:
            self._connected = False
            for dev in (*self.cameras, self.mics):
                if dev is not None:
                    dev.close()

    def __enter__(self) -> "Rig":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- the drop ----------------------------------------------------------------------------------------------
    def prepare(self, seed: int | None = None) -> None:
        """Get ready for a drop. A real rig: connect; the arm must already hold the object at the release pose
        (`seed` only labels the drop). The simulated rig resets its world to episode `seed`."""
        self.connect()

    def drop(self) -> DropCapture:
        """Release the object while the cameras and microphones record the capture window (see the module
        docstring). Blocks until the window has passed.

        Raises:
            DeviceError: a device failed, or a recording does not cover the window.
        """
        win = self.capture
        release_camera = self.wrist_camera.model()
        ceiling_camera = None if self.ceiling_camera is None else self.ceiling_camera.model()
        for cam in self.cameras:
            cam.start_recording()
        if self.mics is not None:
            self.mics.start()
        try:
            self.driver.wait(win.pre_trigger_s)
            t_release = self.clock()
            self.driver.open_gripper()
            remaining = win.record_s - (self.clock() - t_release)
            if remaining > 0:
                self.driver.wait(remaining)
        except BaseException:
            self.stop_recordings_quietly()       # the error (or Ctrl-C) propagates, not a complaint about frames
            raise
        clips = [cam.stop_recording() for cam in self.cameras]
        audio = self.mics.stop() if self.mics is not None else None
        return self.cut(clips[0], clips[1] if len(clips) > 1 else None, audio, release_camera, ceiling_camera,
                        t_release)

    def stop_recordings_quietly(self) -> None:
        """Stop every recording after a failed drop, ignoring what they say (nothing of the drop is kept)."""
        stops = [c.stop_recording for c in self.cameras] + ([self.mics.stop] if self.mics is not None else [])
        for stop in stops:
            try:
                stop()
            except DeviceError:
                pass

    def cut(self, wrist: FrameClip, ceiling: FrameClip | None, audio: AudioClip | None,
            release_camera: PinholeCamera, ceiling_camera: PinholeCamera | None, t_release: float,
            audio_start_s: float | None = None) -> DropCapture:
        """The `DropCapture` of raw recordings stamped on the rig's clock, the release at `t_release`; the audio
        from `audio_start_s` after the release (default -capture.audio_lead_s) for the clip's duration."""
        win = self.capture
        try:
            w = wrist.relative_to(t_release).window(0.0, win.n_frames)
            c = None if ceiling is None else ceiling.relative_to(t_release).window(0.0, win.n_frames)
        except CameraError as exc:
            raise CameraError(f"drop capture: {exc}") from None
        a = None
        if audio is not None:
            start = -win.audio_lead_s if audio_start_s is None else float(audio_start_s)
            a = audio.relative_to(t_release + self.av_offset_s).window(start, win.audio_duration_s)
            a = AudioClip(start, a.samples, a.sample_rate)   # the exact start, not the nearest sample's
        return DropCapture(w, c, a, release_camera, ceiling_camera, float(t_release))


__all__ = ["CaptureWindow", "DropCapture", "Rig", "capture_window_of"]
