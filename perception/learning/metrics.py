"""The paper's metrics: target displacement error, task success from the wrist camera's model, paired t-tests.

**Target displacement error** (`displacement_error_cm`): the distance in cm between the predicted and the true end
location, world xy on the table.

**Task success** (`task_success`), as `shared/DESIGN.md` defines it: the robot places its wrist camera over the
predicted end point, looking straight down from `view_height_m` above the table top (world z = view_height_m), the
camera's yaw as at the release pose (`Calibration.wrist_camera`), with the wrist camera's intrinsics at the tracking
resolution. The prediction succeeds when the object, at its true end position, is inside that image. "Inside" is
decided for the whole object: the object's centre must project inside the image at least the object's projected
half-size away from every border, where the half-size is `object_half_size_m` (half the edge of the 3 cm cube by
default) seen at the depth of the object's top (`true z + object_half_size_m`, nearer the camera than the centre, so
the margin is the larger, conservative one). For a cube lying face-down with its edges along the image axes this is
exactly "the whole top face is visible"; a cube yawed by 45° can stick out by up to 0.2 of its edge (0.6 cm).

The metric saturates as the camera rises (the footprint on the table is 2 h tan(fov / 2) per axis, `footprint_m`), so
`task_success_by_height` reports it at 0.25, 0.30, 0.35 and 0.45 m and at the scenario's `recovery.view_height_m`.

**Paired t-test** (`paired_p_value`): two-tailed `scipy.stats.ttest_rel` of two models' per-drop errors on the same
drops, as the paper compares every baseline against the multimodal model.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from perception.data.observation import Calibration
from perception.errors import PerceptionError
from rig.cameras import PinholeCamera, look_down_pose

REPORT_HEIGHTS_M = (0.25, 0.30, 0.35, 0.45)
DEFAULT_VIEW_HEIGHT_M = 0.30
CUBE_HALF_SIZE_M = 0.015


class MetricError(PerceptionError, ValueError):
    """Predictions and truths given to a metric have mismatched shapes or non-finite values, or a bad height."""


def _xy(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise MetricError(f"{name} must be (n, 2) world xy in metres, got shape {np.shape(a)}")
    if not np.all(np.isfinite(arr)):
        raise MetricError(f"{name} holds {int(np.count_nonzero(~np.isfinite(arr).all(1)))} NaN or infinite rows")
    return arr


def displacement_error_cm(pred_xy_m, true_xy_m) -> np.ndarray:
    """(n,) target displacement error (cm) between (n, 2) predicted and true end xy (m)."""
    p, t = _xy(pred_xy_m, "pred_xy_m"), _xy(true_xy_m, "true_xy_m")
    if p.shape != t.shape:
        raise MetricError(f"pred_xy_m {p.shape} and true_xy_m {t.shape} differ in shape")
    return np.linalg.norm(p - t, axis=1) * 100.0


def release_yaw_rad(calibration: Calibration) -> float:
    """Yaw (rad) of the wrist camera at the release pose about world z, as `rig.cameras.look_down_pose` defines it
    (0: image x along world +x): the azimuth of the image x axis in the world."""
    R = np.asarray(calibration.wrist_camera.T_world_cam, dtype=float)[:3, :3]
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _check_height(view_height_m: float) -> float:
    h = float(view_height_m)
    if not (np.isfinite(h) and 0.0 < h <= 5.0):
        raise MetricError(f"view_height_m {view_height_m!r} must be a height above the table in (0, 5] m")
    return h


def viewing_camera(calibration: Calibration, target_xy_m, view_height_m: float = DEFAULT_VIEW_HEIGHT_M
                   ) -> PinholeCamera:
    """The wrist camera looking straight down from `view_height_m` above the table over `target_xy_m` (2,)."""
    h = _check_height(view_height_m)
    xy = _xy(target_xy_m, "target_xy_m")[0]
    pose = look_down_pose([xy[0], xy[1], h], release_yaw_rad(calibration))
    return PinholeCamera(calibration.wrist_camera.intrinsics, pose)


def footprint_m(calibration: Calibration, view_height_m: float, plane_z_m: float = 0.0) -> tuple[float, float]:
    """(width, height) of the looking-down camera's image on the plane z = plane_z_m (m): 2 d tan(fov / 2) per axis
    with d = view_height_m - plane_z_m."""
    h = _check_height(view_height_m)
    k = calibration.wrist_camera.intrinsics
    d = h - plane_z_m
    return float(d * k.width / k.fx), float(d * k.height / k.fy)


def task_success(pred_xy_m, true_position_m, calibration: Calibration,
                 view_height_m: float = DEFAULT_VIEW_HEIGHT_M, object_half_size_m: float = CUBE_HALF_SIZE_M
                 ) -> np.ndarray:
    """(n,) bool: the object at its true end position is inside the wrist image with the camera over the prediction.

    Args:
        pred_xy_m: (n, 2) predicted end xy (m).
        true_position_m: (n, 3) true end position of the object's centre (m), or (n, 2) xy (the centre is then put
            at the calibration's rest height).
        calibration: the setup (wrist intrinsics, release-pose yaw).
        view_height_m: camera height above the table top (m).
        object_half_size_m: the object's half-size for the visibility margin (m; see the module docstring).
    """
    p = _xy(pred_xy_m, "pred_xy_m")
    t = np.asarray(true_position_m, dtype=float)
    if t.ndim == 1:
        t = t[None]
    if t.ndim == 2 and t.shape[1] == 2:
        t = np.column_stack([t, np.full(len(t), calibration.object_rest_height_m)])
    if t.shape != (len(p), 3) or not np.all(np.isfinite(t)):
        raise MetricError(f"true_position_m must be finite (n, 3) or (n, 2) with n = {len(p)}, got {t.shape}")
    h = _check_height(view_height_m)
    half = float(object_half_size_m)
    if not (np.isfinite(half) and half >= 0):
        raise MetricError(f"object_half_size_m {object_half_size_m!r} must be >= 0")
    k = calibration.wrist_camera.intrinsics
    out = np.zeros(len(p), dtype=bool)
    for i in range(len(p)):
        cam = viewing_camera(calibration, p[i], h)
        depth_top = h - (t[i, 2] + half)
        if depth_top <= 0:
            continue  # the object reaches the camera: not a valid view
        margin = half * min(k.fx, k.fy) / depth_top
        out[i] = bool(cam.in_view(t[i][None], margin_px=margin)[0])
    return out


def height_key(h: float) -> str:
    """The report key of a viewing height: '0.25', '0.30', ..."""
    return f"{float(h):.2f}"


def report_heights(view_height_m: float = DEFAULT_VIEW_HEIGHT_M) -> list[float]:
    """The reported viewing heights: 0.25, 0.30, 0.35, 0.45 m plus `view_height_m`, sorted, without repeats."""
    hs = {height_key(h): float(h) for h in (*REPORT_HEIGHTS_M, float(view_height_m))}
    return sorted(hs.values())


def task_success_by_height(pred_xy_m, true_position_m, calibration: Calibration,
                           view_height_m: float = DEFAULT_VIEW_HEIGHT_M,
                           object_half_size_m: float = CUBE_HALF_SIZE_M,
                           heights: Sequence[float] | None = None) -> dict[str, float]:
    """Task success rate at each reported height: {'0.25': rate, '0.30': rate, ...} (rates in [0, 1])."""
    hs = report_heights(view_height_m) if heights is None else [float(h) for h in heights]
    return {height_key(h): float(task_success(pred_xy_m, true_position_m, calibration, h, object_half_size_m).mean())
            for h in hs}


def paired_p_value(errors_a, errors_b) -> float | None:
    """Two-tailed paired t-test p-value (`scipy.stats.ttest_rel`) of two models' per-drop errors on the same drops.

    Returns None with fewer than 2 pairs or when the differences are all equal (the test is undefined).

    Raises:
        MetricError: the two error arrays differ in length.
    """
    from scipy import stats

    a = np.asarray(errors_a, dtype=float).reshape(-1)
    b = np.asarray(errors_b, dtype=float).reshape(-1)
    if a.shape != b.shape:
        raise MetricError(f"paired t-test needs errors of the same drops: {a.shape} vs {b.shape}")
    diff = a - b
    if len(a) < 2 or np.allclose(diff, diff[0], rtol=0.0, atol=1e-12):
        return None
    return float(stats.ttest_rel(a, b).pvalue)


def summarise(errors_cm, success_by_height: dict[str, float], view_height_m: float) -> dict:
    """One model's report entry (without the p-value): task success at the view height and per height, the
    displacement error's mean, standard deviation (ddof 0) and median (cm), and n."""
    e = np.asarray(errors_cm, dtype=float)
    return {"task_success_rate": float(success_by_height[height_key(view_height_m)]),
            "task_success_by_height": dict(success_by_height),
            "tde_cm_mean": float(e.mean()), "tde_cm_std": float(e.std()), "tde_cm_median": float(np.median(e)),
            "n": int(len(e))}
