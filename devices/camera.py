"""The camera interface: timestamped frames, recording windows, intrinsics and the camera's pose.

A `Camera` delivers RGB frames stamped on the rig's clock (s; for a real camera the host's monotonic clock at arrival
minus the measured latency, `devices.rtsp_camera`), records every frame between `start_recording` and
`stop_recording`, and knows its lens (`intrinsics`) and where it is (`pose`): a wrist camera from the arm's forward
kinematics and the hand-eye calibration (`HandEyePose`), a fixed camera from its extrinsic calibration (`FixedPose`).

Camera frames follow OpenCV (x right, y down, z along the optical axis); poses are (4, 4) T_world_cam in metres.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Callable

import numpy as np

from devices.errors import DeviceError
from rig.cameras import Intrinsics, PinholeCamera


class CameraError(DeviceError):
    """A camera could not deliver what was asked (not recording, no frame yet, a lost stream, a bad pose)."""


def check_pose(T, what: str) -> np.ndarray:
    """(4, 4) float copy of a rigid transform `T`, checked (finite, orthonormal rotation, last row 0 0 0 1).

    Raises:
        CameraError: another shape, non-finite values, or not a rigid transform.
    """
    T = np.array(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise CameraError(f"{what}: expected a finite (4, 4) transform, got shape {T.shape}")
    R = T[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and abs(np.linalg.det(R) - 1.0) < 1e-6
            and np.allclose(T[3], [0, 0, 0, 1])):
        raise CameraError(f"{what}: not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
    return T


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB image.

    Attributes:
        time_s: capture time on the rig's clock (s).
        image_rgb: (H, W, 3) uint8.
    """

    time_s: float
    image_rgb: np.ndarray


@dataclass(frozen=True, eq=False)
class FrameClip:
    """The frames of one recording window.

    Attributes:
        times_s: (T,) capture times (s), increasing; after `relative_to(t0)` seconds since t0.
        images: (T, H, W, 3) uint8 RGB.
    """

    times_s: np.ndarray
    images: np.ndarray

    def __post_init__(self) -> None:
        times = np.asarray(self.times_s, dtype=float)
        images = np.asarray(self.images)
        if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
            raise CameraError(f"frames: expected (T, H, W, 3) uint8 RGB, got shape {images.shape} {images.dtype}")
        if times.shape != (len(images),):
            raise CameraError(f"frame times: expected ({len(images)},), got shape {times.shape}")
        if len(times) > 1 and not np.all(np.diff(times) > 0):
            raise CameraError("frame times must increase strictly")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "images", images)

    def __len__(self) -> int:
        return len(self.times_s)

    def relative_to(self, t0_s: float) -> "FrameClip":
        """The same frames with times counted from `t0_s` (e.g. the release)."""
        return FrameClip(self.times_s - float(t0_s), self.images)

    MAX_TRAILING_GAP = 5
    """`window` refuses a recording whose last frame comes more than this many frame periods before the window's
    end (it stopped early); fewer missing frames are lost frames, as a real stream loses them."""

    def window(self, start_s: float, n_frames: int) -> "FrameClip":
        """The frames of the `n_frames` frame periods from `start_s` (half a period of slack at each end): times in
        [start - dt/2, start + (n_frames - 1/2) dt), dt the mean frame period. Frames the stream lost stay
        missing (the times say where); at most `n_frames` frames.

        Raises:
            CameraError: no frame in the window, fewer than half of them, or the recording stopped more than
                `MAX_TRAILING_GAP` periods before the window's end.
        """
        dt = 0.0
        if len(self) > 1:     # the mean period, lost frames' gaps left out (a median rounds to the stamps' grid)
            gaps = np.diff(self.times_s)
            dt = float(np.mean(gaps[gaps < 1.5 * np.median(gaps)]))
        lo, hi = start_s - 0.5 * dt, start_s + (n_frames - 0.5) * dt
        first, stop = int(np.searchsorted(self.times_s, lo)), int(np.searchsorted(self.times_s, hi))
        stop = min(stop, first + n_frames)
        got = stop - first
        if got == 0 or 2 * got < n_frames or \
                self.times_s[stop - 1] < start_s + (n_frames - 1 - self.MAX_TRAILING_GAP) * dt:
            raise CameraError(f"the recording holds {got} frames from t = {start_s:.3f} s, {n_frames} are needed "
                              f"(a few lost on the way are accepted)")
        return FrameClip(self.times_s[first:stop], self.images[first:stop])


class Camera(abc.ABC):
    """One RGB camera of the rig.

    Attributes:
        name: "wrist" or "ceiling" (what the rig calls it).
    """

    name: str = "camera"

    @property
    @abc.abstractmethod
    def intrinsics(self) -> Intrinsics:
        """The lens at the resolution of the delivered frames (px)."""

    @abc.abstractmethod
    def pose(self) -> np.ndarray:
        """(4, 4) T_world_cam now (m)."""

    def model(self) -> PinholeCamera:
        """The posed pinhole model now (what perception projects through)."""
        return PinholeCamera(self.intrinsics, self.pose())

    @abc.abstractmethod
    def start_recording(self) -> None:
        """Start keeping every frame (frames before this call are dropped)."""

    @abc.abstractmethod
    def stop_recording(self) -> FrameClip:
        """Stop keeping frames; returns those kept since `start_recording`.

        Raises:
            CameraError: not recording, or no frame arrived.
        """

    @abc.abstractmethod
    def latest_frame(self) -> Frame:
        """The newest frame.

        Raises:
            CameraError: no frame has arrived yet.
        """

    def still(self) -> tuple[Frame, Intrinsics]:
        """One image for calibration and its lens, at the camera's best resolution (default: the newest frame at the
        stream's resolution). The ChArUco markers need about 3 px per bit (`rig.charuco`)."""
        return self.latest_frame(), self.intrinsics

    def open(self) -> None:
        """Open the device (default: nothing to open)."""

    def close(self) -> None:
        """Release the device. Safe to call twice."""


class HandEyePose:
    """A wrist camera's pose: T_world_cam = T_world_flange(q) @ T_flange_cam.

    Args:
        flange_pose: returns the (4, 4) world pose of the arm's flange (or any arm frame the hand-eye calibration was
            solved for) from the measured joints, by forward kinematics.
        T_flange_cam: (4, 4) the hand-eye calibration X (camera in that frame; `perception.vision.hand_eye`).
    """

    def __init__(self, flange_pose: Callable[[], np.ndarray], T_flange_cam):
        self.flange_pose = flange_pose
        self.T_flange_cam = check_pose(T_flange_cam, "T_flange_cam")

    def __call__(self) -> np.ndarray:
        return check_pose(self.flange_pose(), "flange pose") @ self.T_flange_cam


class FixedPose:
    """A fixed camera's pose from its extrinsic calibration (4, 4) T_world_cam."""

    def __init__(self, T_world_cam):
        self.T_world_cam = check_pose(T_world_cam, "T_world_cam")

    def __call__(self) -> np.ndarray:
        return self.T_world_cam.copy()


__all__ = ["CameraError", "Frame", "FrameClip", "Camera", "HandEyePose", "FixedPose", "check_pose"]
