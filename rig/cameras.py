"""Pinhole camera models: intrinsics, poses, projection, and the OpenGL matrices a renderer needs.

Camera frames follow OpenCV: x right, y down, z along the optical axis. `T_world_cam` (4, 4) maps camera-frame points
to the world frame. Pixel (0, 0) is the centre of the top-left pixel, as in OpenCV. Rendering through a camera is the
simulator's (`sim.rendering.render`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# OpenGL cameras look along -z with y up; OpenCV cameras look along +z with y down.
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics at one resolution (px)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """(3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The same lens at another render resolution (pixel-centre convention kept)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy,
                          (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    @staticmethod
    def from_hfov(width: int, height: int, hfov_rad: float) -> "Intrinsics":
        """Square pixels, centred principal point, horizontal field of view `hfov_rad`."""
        f = (width / 2.0) / np.tan(hfov_rad / 2.0)
        return Intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True)
class PinholeCamera:
    """A posed pinhole camera.

    Attributes:
        intrinsics: lens and resolution.
        T_world_cam: (4, 4) pose of the OpenCV camera frame in the world.
    """

    intrinsics: Intrinsics
    T_world_cam: np.ndarray

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Project (N, 3) world points to (N, 2) pixels; points behind the camera give NaN."""
        pts = np.atleast_2d(np.asarray(points_world, dtype=float))
        T_cam_world = np.linalg.inv(self.T_world_cam)
        pc = pts @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.intrinsics.fx * pc[:, 0] / z + self.intrinsics.cx
            v = self.intrinsics.fy * pc[:, 1] / z + self.intrinsics.cy
        uv = np.stack([u, v], axis=1)
        uv[z <= 1e-9] = np.nan
        return uv

    def in_view(self, points_world: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """(N,) bool: the point projects inside the image, at least `margin_px` from its border."""
        uv = self.project(points_world)
        w, h = self.intrinsics.width, self.intrinsics.height
        with np.errstate(invalid="ignore"):
            return ((uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= w - 0.5 - margin_px)
                    & (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= h - 0.5 - margin_px))

    def ray_plane(self, uv: np.ndarray, plane_z_m: float = 0.0) -> np.ndarray:
        """Back-project (N, 2) pixels onto the horizontal plane z = plane_z_m: (N, 3) world points."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        k = self.intrinsics
        d_cam = np.stack([(uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy, np.ones(len(uv))], axis=1)
        R, o = self.T_world_cam[:3, :3], self.T_world_cam[:3, 3]
        d = d_cam @ R.T
        s = (plane_z_m - o[2]) / d[:, 2]
        return o + s[:, None] * d

    def table_homography(self, plane_z_m: float = 0.0) -> np.ndarray:
        """(3, 3) homography mapping world (x, y, 1) on plane z = plane_z_m to homogeneous pixels."""
        T_cam_world = np.linalg.inv(self.T_world_cam)
        R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
        H = self.intrinsics.K @ np.column_stack([R[:, 0], R[:, 1], R[:, 2] * plane_z_m + t])
        return H / H[2, 2]

    def footprint_on_plane(self, plane_z_m: float = 0.0) -> np.ndarray:
        """(4, 2) world xy of the image corners projected onto the plane (for plots)."""
        w, h = self.intrinsics.width, self.intrinsics.height
        corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
        return self.ray_plane(corners, plane_z_m)[:, :2]

    # --- PyBullet rendering -------------------------------------------------------------------------------------
    def view_matrix_gl(self) -> list[float]:
        """PyBullet's 16-element column-major view matrix."""
        T_world_gl = self.T_world_cam @ _CV_TO_GL
        return list(np.linalg.inv(T_world_gl).T.reshape(-1))

    def projection_matrix_gl(self, near_m: float = 0.01, far_m: float = 10.0) -> list[float]:
        """PyBullet's 16-element column-major projection matrix for these intrinsics."""
        k = self.intrinsics
        w, h = k.width, k.height
        P = np.zeros((4, 4))
        P[0, 0] = 2.0 * k.fx / w
        P[1, 1] = 2.0 * k.fy / h
        # Measured on the tiny renderer: columns are sampled at integer GL x, rows at integer GL y = h - 1 - v.
        P[0, 2] = 1.0 - 2.0 * k.cx / w
        P[1, 2] = 2.0 * (k.cy + 1.0) / h - 1.0
        P[2, 2] = -(far_m + near_m) / (far_m - near_m)
        P[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
        P[3, 2] = -1.0
        return list(P.T.reshape(-1))


def look_down_pose(position_m, yaw_rad: float = 0.0) -> np.ndarray:
    """T_world_cam of a camera at `position_m` looking straight down (optical axis = world -z).

    With yaw 0 the image x axis points along world +x and image y along world -y.
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(position_m, dtype=float)
    return T
