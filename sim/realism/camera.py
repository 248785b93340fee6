"""Camera realism: lighting and shadows, motion blur over the exposure, sensor noise, JPEG compression, lost frames,
timestamp jitter, and the hand-eye calibration the robot believes.

`RealisticCameras` replaces the drop loop's plain renders for a `realistic` drop. Each frame is the mean of
`blur_subframes` renders spread over the exposure that ends at the frame's time (the scene as the physics had it at
each of those steps: motion blur); each render is lit from the drawn direction with PyBullet's shadow flag on for the
scene (the arm, boards and table shadow each other), and the object's own shadow on the table top is its silhouette
cast along the light onto z = 0 (exact for a convex object on a plane), darkening the table where no other surface is
in front. Then Gaussian sensor noise, 8-bit quantisation and a JPEG round trip (cv2) at the drawn quality, as a
compressed stream delivers them. Lost frames are left out of the record; the others keep their own (jittered)
timestamps.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from rig.cameras import Intrinsics, PinholeCamera
from sim.bullet import pb
from sim.realism.config import CameraRealismConfig
from sim.realism.draw import CameraDraw

FINGER_STEP_PX = 4.0      # the background shows the opening fingers in steps that move them about this far (px)
OVERLAY_MARGIN_PX = 3     # the object's render window: its projected bounding box grown by this on every side
SHADOW_DARKENING = 0.55   # the table's brightness inside the object's shadow (ambient light only)
_AMBIENT, _DIFFUSE, _SPECULAR = 0.6, 0.35, 0.05


def believed_camera(true_camera: PinholeCamera, draw: CameraDraw) -> PinholeCamera:
    """The wrist camera the robot's hand-eye calibration describes: the true one rotated by the drawn error, about
    an axis in the image plane (camera x-y) at `calibration_axis_rad`, by the angle that moves the image centre by
    `calibration_error_px` (atan(px / f), f the mean focal length)."""
    k = true_camera.intrinsics
    angle = math.atan(draw.calibration_error_px / (0.5 * (k.fx + k.fy)))
    axis = np.array([math.cos(draw.calibration_axis_rad), math.sin(draw.calibration_axis_rad), 0.0])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    T = np.eye(4)
    T[:3, :3] = R
    return PinholeCamera(k, np.asarray(true_camera.T_world_cam, dtype=float) @ T)


def add_sensor_noise(image: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8: the float image plus Gaussian noise of `std` levels, rounded and clipped to 0..255.
    Single precision: the levels are integers, so float32 loses nothing and halves the cost of the draw."""
    noisy = np.asarray(image, dtype=np.float32) + np.float32(std) * rng.standard_normal(image.shape, dtype=np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def jpeg_round_trip(image: np.ndarray, quality: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB after JPEG encoding at `quality` (0-100) and decoding."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("cv2.imencode failed to encode a frame as JPEG")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio of two uint8 images (dB, peak 255)."""
    mse = float(np.mean((np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(255.0 ** 2 / mse)


def _render_lit(camera: PinholeCamera, client, light, shadow: bool) -> tuple[np.ndarray, np.ndarray]:
    k = camera.intrinsics
    _, _, rgba, depth, _ = client.getCameraImage(
        k.width, k.height, viewMatrix=camera.view_matrix_gl(), projectionMatrix=camera.projection_matrix_gl(0.01, 10.0),
        shadow=int(shadow), lightDirection=list(light), lightAmbientCoeff=_AMBIENT, lightDiffuseCoeff=_DIFFUSE,
        lightSpecularCoeff=_SPECULAR, renderer=pb.ER_TINY_RENDERER, flags=pb.ER_NO_SEGMENTATION_MASK)
    img = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)[:, :, :3]
    return np.ascontiguousarray(img), np.asarray(depth, dtype=np.float32).reshape(k.height, k.width)


def window_camera(camera: PinholeCamera, u0: int, v0: int, width: int, height: int) -> PinholeCamera:
    """The camera that renders only pixels [u0, u0 + width) x [v0, v0 + height) of `camera`'s image: the same pose
    and focal lengths, the principal point moved by the window's integer corner, so its pixel (u, v) samples the
    same ray as `camera`'s pixel (u0 + u, v0 + v)."""
    k = camera.intrinsics
    return PinholeCamera(Intrinsics(width=int(width), height=int(height), fx=k.fx, fy=k.fy, cx=k.cx - u0,
                                    cy=k.cy - v0), camera.T_world_cam)


def finger_step_m(camera: PinholeCamera, pads_world_m) -> float:
    """Finger travel (m) that moves the pads about FINGER_STEP_PX in `camera`'s image: FINGER_STEP_PX x distance / f."""
    k = camera.intrinsics
    distance = float(np.linalg.norm(np.asarray(pads_world_m) - np.asarray(camera.T_world_cam)[:3, 3]))
    return FINGER_STEP_PX * max(distance, 1e-3) / (0.5 * (k.fx + k.fy))


class LitRenderer:
    """Renders the world under the drop's light: the scene's background (cached per camera and arm state) with the
    shadow flag, the object from the compositing renderer's overlay client in a window around it, and the object's
    cast shadow."""

    def __init__(self, world, draw: CameraDraw, shadows: bool):
        self.world, self.draw, self.shadows = world, draw, shadows
        self.light = np.asarray(draw.light_direction, dtype=float)
        self._cache: dict = {}
        self._finger_steps: dict = {}

    def _background(self, camera: PinholeCamera):
        # Keyed by the arm's joints and the fingers to a step that moves them ~FINGER_STEP_PX in this camera's image
        # (1.8 mm for the wrist camera, 16 mm for the ceiling one): while the gripper opens (seconds at the 2F-85's
        # slowest speed) a full shadowed render per subframe would cost ~70 ms each.
        state = self.world.arm.state_vector()
        n_arm = len(self.world.arm.arm_joints)
        pose_key = camera.T_world_cam.tobytes()
        arm_key = np.round(state[:n_arm], 5).tobytes()
        if (pose_key, arm_key) not in self._finger_steps:
            pads = self.world.link_pose(self.world.robot.grasp_frame)[:3, 3]
            self._finger_steps[(pose_key, arm_key)] = finger_step_m(camera, pads)
        step = self._finger_steps[(pose_key, arm_key)]
        key = (pose_key, arm_key, np.floor(state[n_arm:] / step).astype(np.int64).tobytes())
        if key not in self._cache:
            if len(self._cache) > 8:
                self._cache.clear()
            self._cache[key] = _render_lit(camera, self.world.scene.client, self.light, self.shadows)
        return self._cache[key]

    def _shadow_mask(self, camera: PinholeCamera, position, quaternion) -> np.ndarray | None:
        """(H, W) bool: pixels of the table plane z = 0 inside the object's shadow, or None when it casts none."""
        L = self.light
        if L[2] <= 1e-3:
            return None
        R = np.asarray(pb.getMatrixFromQuaternion(list(quaternion))).reshape(3, 3)
        verts = self.world.geometry.vertices_m @ R.T + np.asarray(position)
        on_plane = verts - np.outer(verts[:, 2] / L[2], L)         # along -L down to z = 0
        on_plane[:, 2] = 0.0
        px = camera.project(on_plane)
        if not np.all(np.isfinite(px)):
            return None
        k = camera.intrinsics
        hull = cv2.convexHull(np.round(px).astype(np.int32))
        mask = np.zeros((k.height, k.width), np.uint8)
        cv2.fillConvexPoly(mask, hull, 1)
        return mask.astype(bool)

    def _object_window(self, camera: PinholeCamera, position, quaternion) -> tuple[int, int, int, int] | None:
        """(u0, v0, u1, v1): the image window holding the object's pixels (its projected vertices' bounding box grown
        by OVERLAY_MARGIN_PX, clipped to the image), or None when the object is behind the camera or off the image."""
        R = np.asarray(pb.getMatrixFromQuaternion(list(quaternion))).reshape(3, 3)
        verts = self.world.geometry.vertices_m @ R.T + np.asarray(position)
        px = camera.project(verts)
        if not np.all(np.isfinite(px)):
            return None
        k = camera.intrinsics
        u0 = max(int(np.floor(px[:, 0].min())) - OVERLAY_MARGIN_PX, 0)
        v0 = max(int(np.floor(px[:, 1].min())) - OVERLAY_MARGIN_PX, 0)
        u1 = min(int(np.ceil(px[:, 0].max())) + OVERLAY_MARGIN_PX + 1, k.width)
        v1 = min(int(np.ceil(px[:, 1].max())) + OVERLAY_MARGIN_PX + 1, k.height)
        if u1 <= u0 or v1 <= v0:
            return None
        return u0, v0, u1, v1

    def render(self, camera: PinholeCamera) -> np.ndarray:
        """(H, W, 3) float64 image of the world now under the drop's light (before noise and compression)."""
        st = self.world.scene.object_state()
        bg_rgb, bg_depth = self._background(camera)
        out = bg_rgb.astype(np.float64)
        if self.shadows:
            mask = self._shadow_mask(camera, st.position_m, st.quaternion_xyzw)
            if mask is not None:   # the object's own pixels are laid over it below
                out[mask] *= SHADOW_DARKENING
        overlay = self.world.sensors.renderer
        overlay.overlay_client.resetBasePositionAndOrientation(overlay.overlay_body, list(map(float, st.position_m)),
                                                               list(map(float, st.quaternion_xyzw)))
        window = self._object_window(camera, st.position_m, st.quaternion_xyzw)
        if window is not None:
            u0, v0, u1, v1 = window
            obj_rgb, obj_depth = _render_lit(window_camera(camera, u0, v0, u1 - u0, v1 - v0),
                                             overlay.overlay_client, self.light, False)
            front = obj_depth < bg_depth[v0:v1, u0:u1]
            out[v0:v1, u0:u1][front] = obj_rgb[front]
        return np.clip(out * self.draw.light_gain, 0.0, 255.0)


class RealisticCameras:
    """The frames of one `realistic` drop, rendered from inside the drop loop.

    Args:
        world: the drop's world. cameras: {name: PinholeCamera} to render (the true cameras).
        draw: the drop's camera draw. config: the scenario's camera ranges (blur_subframes, shadows).
        frame_steps: physics step of each frame's end of exposure. time_step_s: the physics step (s).
    """

    def __init__(self, world, cameras: dict, draw: CameraDraw, config: CameraRealismConfig, frame_steps,
                 time_step_s: float):
        self.cameras, self.draw = cameras, draw
        self.renderer = LitRenderer(world, draw, config.shadows)
        self.frame_steps = list(frame_steps)
        s = max(1, int(config.blur_subframes))
        span = int(round(draw.exposure_s / time_step_s))
        self.schedule: dict[int, list[int]] = {}
        for k, step in enumerate(self.frame_steps):
            offsets = sorted({int(round(i * span / (s - 1))) for i in range(s)} if s > 1 else {0})
            for o in offsets:
                self.schedule.setdefault(max(step - o, 0), []).append(k)
        self.counts = np.zeros(len(self.frame_steps), dtype=int)
        for ks in self.schedule.values():
            for k in ks:
                self.counts[k] += 1
        self.sums = {name: [None] * len(self.frame_steps) for name in cameras}
        self._seen = {name: np.zeros(len(self.frame_steps), dtype=int) for name in cameras}
        self._done: dict[str, set] = {name: set() for name in cameras}
        self.time_step_s = time_step_s

    def at_step(self, n: int, settled: bool) -> None:
        """Render the subframes that fall on physics step `n`. Once the scene has settled, a frame whose exposure
        has not begun is its predecessor's mean image (nothing moves any more)."""
        for k in self.schedule.get(n, ()):
            for name, cam in self.cameras.items():
                sums, done = self.sums[name], self._done[name]
                if k in done:
                    continue
                if settled and sums[k] is None and k > 0 and k - 1 in done:
                    sums[k] = sums[k - 1] / self.counts[k - 1] * self.counts[k]
                    done.add(k)
                    continue
                img = self.renderer.render(cam)
                sums[k] = img if sums[k] is None else sums[k] + img
                self._seen[name][k] += 1
                if self._seen[name][k] == self.counts[k]:
                    done.add(k)

    def finish(self) -> tuple[dict, np.ndarray, np.ndarray]:
        """(frames {name: (T', H, W, 3) uint8}, reported frame times (T',) s, indices of the lost frames)."""
        rng = np.random.default_rng(self.draw.frame_seed)
        n = len(self.frame_steps)
        lost = rng.random(n) < self.draw.frame_drop_probability
        lost[0] = False   # the release frame always arrives (the tracker starts from it)
        true_t = np.asarray(self.frame_steps, dtype=float) * self.time_step_s
        period = (true_t[1] - true_t[0]) if n > 1 else 1.0
        jitter = np.clip(rng.normal(0.0, self.draw.frame_jitter_std_s, n), -0.4 * period, 0.4 * period)
        frames = {}
        for name, sums in self.sums.items():
            out = []
            for k in range(n):
                if lost[k]:
                    continue
                mean = sums[k] / self.counts[k]
                out.append(jpeg_round_trip(add_sensor_noise(mean, self.draw.noise_std, rng), self.draw.jpeg_quality))
            frames[name] = np.stack(out)
        keep = ~lost
        return frames, true_t[keep] + jitter[keep], np.flatnonzero(lost)


__all__ = ["LitRenderer", "RealisticCameras", "add_sensor_noise", "believed_camera", "finger_step_m", "jpeg_round_trip",
           "psnr_db", "window_camera"]
