"""The demo's MP4: wrist and ceiling cameras side by side, the predicted spot drawn, one trial after another.

During the drop the frames are the drop's own (rendered at the scenario's frame rate from the release pose), taken
every few to match the video's rate. During the recovery a `RecordingDriver` (the PyBullet driver, plus a render of
both cameras every 1 / fps of simulated time) captures what the cameras see while the arm moves. Each trial's
frames are annotated (predicted end: blue circle; true end in the ceiling view: green cross; a caption with seed,
predictor, time and the current step) and streamed to `cv2.VideoWriter` (mp4v) when the trial ends, so memory holds
one trial at a time. Rendering while the arm moves costs two full renders per video frame (about 40 ms at 320x240).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recovery.errors import RecoveryError
from sim.pybullet_arm import PyBulletDriver

DEFAULT_FPS = 10.0


class VideoError(RecoveryError, OSError):
    """The video file cannot be opened for writing."""


@dataclass(frozen=True, eq=False)
class Capture:
    """What the cameras saw at one instant, and where the arm and the object were (for videos and the Rerun log).

    Attributes:
        time_s: simulated time since the release (s).
        wrist, ceiling: (H, W, 3) uint8 RGB images. wrist_camera: the wrist camera's model at capture.
        arm_points_m: (8, 3) world positions of the arm's joint axes and of its grasp frame (m).
        object_position_m: (3,). object_quaternion_xyzw: (4,).
    """

    time_s: float
    wrist: np.ndarray
    wrist_camera: object
    ceiling: np.ndarray
    arm_points_m: np.ndarray
    object_position_m: np.ndarray
    object_quaternion_xyzw: np.ndarray


class FrameRecorder:
    """Collects `Capture`s while a trial runs.

    Args:
        world: the world whose cameras are rendered.
        fps: captures per second of simulated time.
    """

    def __init__(self, world, fps: float = DEFAULT_FPS):
        self.world = world
        self.fps = float(fps)
        self.every_steps = max(1, int(round(1.0 / (fps * world.scenario.physics.time_step_s))))
        self.frames: list[Capture] = []
        self.active = False

    def _arm_points(self) -> np.ndarray:
        w = self.world
        return np.vstack([w.arm.motor_positions_m(), w.link_pose(w.robot.grasp_frame)[:3, 3]])

    def capture(self) -> None:
        cam, wrist = self.world.sensors.wrist_image()
        ceiling = self.world.sensors.ceiling_image()
        st = self.world.object_state()
        self.frames.append(Capture(float(self.world.time_s), wrist, cam, ceiling, self._arm_points(),
                                   np.array(st.position_m), np.array(st.quaternion_xyzw)))

    def add_drop(self, record) -> None:
        """The drop's frames (taken every k-th to match the rate); the arm held the release pose throughout."""
        k = max(1, int(round(self.world.scenario.wrist_camera.fps / self.fps)))
        arm = self._arm_points()
        dt = self.world.scenario.physics.time_step_s
        for i in range(0, len(record.frame_times_s), k):
            t = float(record.frame_times_s[i])
            n = min(int(round(t / dt)), len(record.t_s) - 1)
            self.frames.append(Capture(t, record.wrist_frames[i], record.release_camera, record.ceiling_frames[i],
                                       arm, record.position_m[n].copy(), record.quaternion_xyzw[n].copy()))

    def take(self) -> list:
        out, self.frames = self.frames, []
        return out


class RecordingDriver(PyBulletDriver):
    """The PyBullet driver, rendering both cameras into its `recorder` every `recorder.every_steps` steps while
    `recorder.active`."""

    def __init__(self, world, fps: float = DEFAULT_FPS, **kwargs):
        super().__init__(world, **kwargs)
        self.recorder = FrameRecorder(world, fps)

    def _step(self) -> bool:
        touching = super()._step()
        rec = self.recorder
        if rec is not None and rec.active and self.steps % rec.every_steps == 0:
            rec.capture()
        return touching


def _draw_spot(img: np.ndarray, camera, xy_m, z_m: float, colour, marker: str) -> None:
    import cv2

    if xy_m is None:
        return
    uv = camera.project(np.array([[xy_m[0], xy_m[1], z_m]]))[0]
    if not np.all(np.isfinite(uv)):
        return
    u, v = int(round(uv[0])), int(round(uv[1]))
    h, w = img.shape[:2]
    if not (-20 <= u < w + 20 and -20 <= v < h + 20):
        return
    if marker == "circle":
        cv2.circle(img, (u, v), 9, colour, 2, lineType=cv2.LINE_AA)
    else:
        cv2.drawMarker(img, (u, v), colour, cv2.MARKER_CROSS, 12, 2)


class EpisodeVideo:
    """An MP4 of trials (wrist | ceiling side by side).

    Args:
        path: the .mp4 file to write.
        wrist_size, ceiling_size: (width, height) of the two streams (px); the ceiling view is scaled to the wrist
            view's height.
        fps: frames per second.

    Raises:
        VideoError: OpenCV cannot open the file for writing.
    """

    def __init__(self, path, wrist_size: tuple[int, int], ceiling_size: tuple[int, int], fps: float = DEFAULT_FPS):
        import cv2

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.wrist_size = tuple(int(v) for v in wrist_size)
        h = self.wrist_size[1]
        self.ceiling_size = (int(round(ceiling_size[0] * h / ceiling_size[1])), h)
        self.size = (self.wrist_size[0] + self.ceiling_size[0], h)
        self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), self.size)
        if not self.writer.isOpened():
            raise VideoError(f"{self.path}: OpenCV cannot open an mp4v video for writing there")
        self.frames_written = 0

    def add_trial(self, frames, ceiling_camera, caption: str, predicted_xy_m, true_xy_m, rest_height_m: float,
                  events=()) -> None:
        """Annotate and write one trial's frames (from `FrameRecorder.take`)."""
        import cv2

        steps = sorted(((e.sim_time_s, e.name) for e in events), key=lambda x: x[0])
        for cap in frames:
            t, cam = cap.time_s, cap.wrist_camera
            w_img = np.ascontiguousarray(cap.wrist[:, :, ::-1])       # RGB -> BGR
            c_img = np.ascontiguousarray(cap.ceiling[:, :, ::-1])
            _draw_spot(w_img, cam, predicted_xy_m, rest_height_m, (255, 120, 0), "circle")
            _draw_spot(c_img, ceiling_camera, predicted_xy_m, rest_height_m, (255, 120, 0), "circle")
            _draw_spot(c_img, ceiling_camera, true_xy_m, rest_height_m, (0, 200, 0), "cross")
            c_img = cv2.resize(c_img, self.ceiling_size, interpolation=cv2.INTER_AREA)
            frame = np.concatenate([w_img, c_img], axis=1)
            step = next((name for ts, name in reversed(steps) if ts <= t + 1e-9), "drop")
            text = f"{caption}  t={t:5.2f} s  {step}"
            cv2.putText(frame, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(frame, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
            self.writer.write(frame)
            self.frames_written += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None


__all__ = ["DEFAULT_FPS", "Capture", "FrameRecorder", "RecordingDriver", "EpisodeVideo", "VideoError"]
