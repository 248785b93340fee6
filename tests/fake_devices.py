"""Fake devices for the rig's tests: an arm, a camera and a microphone array on a shared fake clock.

The fake world: a clock advanced only by the driver's `wait` (and the gripper's opening time), a camera that makes one
frame per 1/fps at the clock's times whose pixel value encodes the frame's true capture time, and microphones whose
samples carry one impulse at a known true time (an "event" the test places).
"""
from __future__ import annotations

import numpy as np

from devices.arm import ArmDriver, GripperState, JointState, WristFrame
from devices.camera import Camera, CameraError, Frame, FrameClip
from devices.microphones import AudioClip, MicArray, MicrophoneError
from rig.cameras import Intrinsics, look_down_pose


class FakeClock:
    def __init__(self):
        self.t = 100.0
        self.listeners = []

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        t0, self.t = self.t, self.t + dt
        for f in self.listeners:
            f(t0, self.t)


class FakeDriver(ArmDriver):
    """Holds still; `wait` advances the clock; opening the gripper takes `open_s` and is logged with its time."""

    def __init__(self, robot, clock: FakeClock, open_s: float = 0.05):
        self.robot, self.envelope = robot, None
        self.clock, self.open_s = clock, open_s
        self.opened_at: list[float] = []
        self.connected = 0

    def connect(self):
        self.connected += 1

    def disconnect(self):
        self.connected = 0

    def joint_state(self):
        return JointState(self.clock.t, np.zeros(7), np.zeros(7))

    def _execute(self, trajectory, on_state):
        raise NotImplementedError

    def wait(self, duration_s):
        self.clock.advance(duration_s)

    def open_gripper(self):
        self.opened_at.append(self.clock.t)
        self.clock.advance(self.open_s)
        return GripperState(0.085, False)

    def close_gripper(self, force_n=None):
        return GripperState(0.0, False)

    def gripper_state(self):
        return GripperState(0.085, False)

    def wrist_frame(self):
        return WristFrame(self.clock.t, np.zeros((4, 4, 3), np.uint8), None)


class FakeCamera(Camera):
    """Frames at `fps` from the clock's start; pixel [0, 0, 0] is frame index % 256 (the test decodes the time)."""

    def __init__(self, clock: FakeClock, fps: float = 30.0, latency_s: float = 0.0, name: str = "wrist"):
        self.clock, self.fps, self.latency_s, self.name = clock, fps, latency_s, name
        self.t0 = clock.t
        self._frames: list | None = None
        clock.listeners.append(self._on_advance)

    @property
    def intrinsics(self):
        return Intrinsics.from_hfov(32, 24, np.radians(60))

    def pose(self):
        return look_down_pose([0.5, 0.0, 0.45])

    def _on_advance(self, t0, t1):
        if self._frames is None:
            return
        k0 = int(np.ceil((t0 - self.t0) * self.fps - 1e-9))
        k1 = int(np.floor((t1 - self.t0) * self.fps - 1e-9))
        for k in range(max(k0, 0), k1 + 1):
            img = np.zeros((24, 32, 3), np.uint8)
            img[0, 0, 0] = k % 256
            self._frames.append((self.t0 + k / self.fps, img))

    def start_recording(self):
        self._frames = []

    def stop_recording(self):
        if self._frames is None:
            raise CameraError("not recording")
        frames, self._frames = self._frames, None
        if not frames:
            raise CameraError("no frame")
        return FrameClip(np.array([t for t, _ in frames]), np.stack([f for _, f in frames]))

    def latest_frame(self):
        return Frame(self.clock.t, np.zeros((24, 32, 3), np.uint8))


class FakeMics(MicArray):
    """Captures from start to stop; an impulse of 0.5 full scale on every channel at true time `event_s` (if set),
    stamped `offset_s` late (the audio clock runs ahead of the video by offset_s)."""

    def __init__(self, clock: FakeClock, offset_s: float = 0.0):
        self.clock, self.offset_s = clock, offset_s
        self.event_s: float | None = None
        self._start: float | None = None

    def start(self):
        self._start = self.clock.t

    def stop(self):
        if self._start is None:
            raise MicrophoneError("not started")
        n = int(round((self.clock.t - self._start) * self.sample_rate))
        x = np.zeros((7, n), np.float32)
        if self.event_s is not None:
            k = int(round((self.event_s - self._start) * self.sample_rate))
            if 0 <= k < n:
                x[:, k] = 0.5
        start, self._start = self._start, None
        return AudioClip(start + self.offset_s, x, self.sample_rate)
