"""The Kinova Gen3 wrist camera's colour stream over RTSP (rtsp://<ip>/color), read with OpenCV.

A reader thread pulls frames from `cv2.VideoCapture` as fast as they come, converts them to RGB and stamps each on
arrival with the host's monotonic clock minus `latency_s` (the delay from exposure to arrival: measure it with
`measure_latency_s`, or configure it). The stream's own timestamps are not used: RTSP gives no clock shared with the
host. Frames are kept while recording; the newest is always available.

The capture object is injectable (`capture_factory`), so tests run without a network: anything with `read() ->
(ok, bgr)`, `isOpened()` and `release()` will do.

Not verified here (no camera): the Gen3's actual stream latency and jitter, and that its RTSP URL and 1280x720 /
30 fps default match a given firmware (Kinova's Vision module documents rtsp://<ip>/color).
"""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from devices.camera import Camera, CameraError, Frame, FrameClip
from rig.cameras import Intrinsics


def rtsp_url(ip: str, stream: str = "color") -> str:
    """The Gen3 vision module's stream URL."""
    return f"rtsp://{ip}/{stream}"


def _opencv_capture(url: str):
    import cv2

    cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG)
    cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)        # the newest frame, not a queue of old ones
    return cap


class RtspCamera(Camera):
    """A camera read from an RTSP stream by a reader thread.

    Args:
        url: the stream (`rtsp_url(ip)`).
        intrinsics: the lens at the stream's resolution (from the camera's calibration).
        pose: returns T_world_cam now (`devices.camera.HandEyePose` for the wrist camera).
        latency_s: exposure-to-arrival delay subtracted from every arrival stamp (s).
        clock: the host clock (s).
        capture_factory: url -> capture object (default: OpenCV's FFmpeg backend).
        keep_s: the longest recording kept (s); older frames are dropped.
        name: what the rig calls it.
    """

    def __init__(self, url: str, intrinsics: Intrinsics, pose: Callable[[], np.ndarray], latency_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic, capture_factory: Callable = _opencv_capture,
                 keep_s: float = 30.0, name: str = "wrist"):
        if not (np.isfinite(latency_s) and 0.0 <= latency_s < 5.0):
            raise CameraError(f"latency_s {latency_s!r} must lie in [0, 5) s")
        self.url, self._intrinsics, self._pose = url, intrinsics, pose
        self.latency_s, self.clock, self.capture_factory = float(latency_s), clock, capture_factory
        self.name = name
        self._frames: deque = deque(maxlen=max(2, int(keep_s * 120)))
        self._latest: Frame | None = None
        self._recording = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cap = None
        self.error: str | None = None

    @property
    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    def pose(self) -> np.ndarray:
        return self._pose()

    def open(self) -> None:
        """Open the stream and start the reader thread.

        Raises:
            CameraError: the stream cannot be opened.
        """
        if self._thread is not None:
            return
        self._cap = self.capture_factory(self.url)
        if not self._cap.isOpened():
            raise CameraError(f"cannot open the camera stream {self.url} (is the arm reachable, the vision module "
                              "on?)")
        self._stop.clear()
        self._thread = threading.Thread(target=self._read_loop, name=f"rtsp-{self.name}", daemon=True)
        self._thread.start()

    def _read_loop(self) -> None:
        k = self._intrinsics
        while not self._stop.is_set():
            ok, bgr = self._cap.read()
            t = self.clock() - self.latency_s
            if not ok or bgr is None:
                self.error = f"the stream {self.url} stopped delivering frames"
                break
            if bgr.shape[:2] != (k.height, k.width):
                self.error = (f"the stream delivers {bgr.shape[1]}x{bgr.shape[0]} frames, the intrinsics are for "
                              f"{k.width}x{k.height}")
                break
            frame = Frame(t, np.ascontiguousarray(bgr[..., ::-1]))
            with self._lock:
                self._latest = frame
                if self._recording:
                    self._frames.append(frame)

    def _check(self) -> None:
        if self.error is not None:
            raise CameraError(f"{self.name} camera: {self.error}")
        if self._thread is None:
            raise CameraError(f"{self.name} camera: not open; call open() (the rig does on connect)")

    def start_recording(self) -> None:
        self._check()
        with self._lock:
            self._frames.clear()
            self._recording = True

    def stop_recording(self) -> FrameClip:
        with self._lock:
            was, self._recording = self._recording, False
            frames = list(self._frames)
            self._frames.clear()
        if not was:
            raise CameraError(f"{self.name} camera: stop_recording without start_recording")
        self._check()
        if not frames:
            raise CameraError(f"{self.name} camera: no frame arrived while recording")
        return FrameClip(np.array([f.time_s for f in frames]), np.stack([f.image_rgb for f in frames]))

    def latest_frame(self) -> Frame:
        self._check()
        with self._lock:
            frame = self._latest
        if frame is None:
            raise CameraError(f"{self.name} camera: no frame has arrived yet")
        return frame

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def measure_latency_s(camera: Camera, show: Callable[[bool], None], trials: int = 10, settle_s: float = 0.5,
                      timeout_s: float = 2.0, clock: Callable[[], float] = time.monotonic,
                      threshold: float = 60.0) -> float:
    """The camera's exposure-to-arrival latency (s): the median, over `trials`, of the time from switching a light
    in view (`show(True)`: e.g. a full-screen white window on a monitor the camera looks at, or an LED) to the first
    arriving frame whose mean brightness rose by `threshold` grey levels. Stamps must be on `clock` without latency
    correction (create the camera with latency_s=0). The result includes the display's own lag (a few ms for an LED,
    one or two refreshes for a monitor): subtract it if known.

    Raises:
        CameraError: no change seen within `timeout_s` in some trial.
    """
    delays = []
    for _ in range(trials):
        show(False)
        time.sleep(settle_s)
        dark = float(camera.latest_frame().image_rgb.mean())
        t_on = clock()
        show(True)
        while True:
            f = camera.latest_frame()
            if f.time_s > t_on and float(f.image_rgb.mean()) > dark + threshold:
                delays.append(f.time_s - t_on)
                break
            if clock() - t_on > timeout_s:
                show(False)
                raise CameraError(f"no brightness change seen within {timeout_s} s: is the light in view?")
            time.sleep(0.001)
    show(False)
    return float(np.median(delays))


__all__ = ["rtsp_url", "RtspCamera", "measure_latency_s"]
