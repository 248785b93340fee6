"""Metrics against geometry: footprints, task success at the image border, displacement error, paired t-tests."""
from __future__ import annotations

import numpy as np
import pytest

from perception.learning.metrics import (MetricError, displacement_error_cm, footprint_m, paired_p_value,
                                         release_yaw_rad, report_heights, task_success, task_success_by_height,
                                         viewing_camera)
from perception.data.observation import Calibration
from rig.cameras import Intrinsics, PinholeCamera, look_down_pose

W, H, HFOV = 320, 240, np.radians(52.0)
HALF = 0.015
REST = 0.015


def _calib(yaw=0.0) -> Calibration:
    cam = PinholeCamera(Intrinsics.from_hfov(W, H, HFOV), look_down_pose([0.5, 0.05, 0.45], yaw))
    return Calibration(cam, object_rest_height_m=REST)


def test_footprint_is_2h_tan_half_fov():
    c = _calib()
    k = c.wrist_camera.intrinsics
    vfov = 2 * np.arctan((H / 2) / k.fy)
    for h in (0.25, 0.30, 0.45):
        w, hh = footprint_m(c, h)
        assert w == pytest.approx(2 * h * np.tan(HFOV / 2), rel=1e-12)
        assert hh == pytest.approx(2 * h * np.tan(vfov / 2), rel=1e-12)
        # the projected image corners agree
        corners = viewing_camera(c, [0.3, -0.2], h).footprint_on_plane(0.0)
        assert np.ptp(corners[:, 0]) == pytest.approx(w, rel=1e-9)
        assert np.ptp(corners[:, 1]) == pytest.approx(hh, rel=1e-9)


def test_prediction_at_truth_succeeds_at_every_height():
    c = _calib()
    truth = np.array([[0.62, -0.11, REST], [0.31, 0.27, REST]])
    for h in report_heights(0.30):
        assert task_success(truth[:, :2], truth, c, h).all()
    assert set(task_success_by_height(truth[:, :2], truth, c)) == {"0.25", "0.30", "0.35", "0.45"}


@pytest.mark.parametrize("yaw", [0.0, np.radians(30.0)])
def test_success_boundary_is_half_footprint_minus_margin(yaw):
    """Offsets along the image x axis: success up to half the footprint at the object's centre depth, less the
    object's projected half-size (taken at its top), failure just beyond."""
    c = _calib(yaw)
    assert release_yaw_rad(c) == pytest.approx(yaw)
    k = c.wrist_camera.intrinsics
    axis = np.array([np.cos(yaw), np.sin(yaw)])          # image x in the world at this yaw
    truth = np.array([0.55, 0.0, REST])
    for h in (0.25, 0.30, 0.45):
        d_c, d_top = h - REST, h - REST - HALF
        margin_px = HALF * k.fx / d_top
        # u of the object's centre = cx + fx * dx / d_c must stay within [-0.5 + m, W - 0.5 - m]
        limit = (W - 0.5 - margin_px - k.cx) * d_c / k.fx
        inside = truth[:2] - (limit - 1e-4) * axis        # camera offset opposite: object appears at +u
        outside = truth[:2] - (limit + 1e-4) * axis
        assert task_success(inside, truth[None], c, h)[0]
        assert not task_success(outside, truth[None], c, h)[0]
        # a miss by more than half the footprint always fails
        w, _ = footprint_m(c, h, REST)
        assert not task_success(truth[:2] + 0.51 * w * axis, truth[None], c, h)[0]


def test_success_grows_with_height():
    c = _calib()
    rng = np.random.default_rng(0)
    truth = np.column_stack([rng.uniform(0.3, 0.7, 200), rng.uniform(-0.2, 0.3, 200), np.full(200, REST)])
    pred = truth[:, :2] + rng.normal(0, 0.07, (200, 2))
    rates = task_success_by_height(pred, truth, c, view_height_m=0.32)
    assert list(rates) == ["0.25", "0.30", "0.32", "0.35", "0.45"]
    vals = list(rates.values())
    assert all(a <= b for a, b in zip(vals, vals[1:])) and vals[0] < vals[-1]


def test_displacement_error_and_bad_input():
    e = displacement_error_cm([[0.0, 0.0], [0.1, 0.1]], [[0.03, 0.04], [0.1, 0.1]])
    np.testing.assert_allclose(e, [5.0, 0.0])
    with pytest.raises(MetricError, match="shape"):
        displacement_error_cm([[0.0, 0.0]], [[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(MetricError, match="NaN"):
        displacement_error_cm([[np.nan, 0.0]], [[0.0, 0.0]])
    with pytest.raises(MetricError, match="view_height_m"):
        task_success([[0.0, 0.0]], [[0.0, 0.0, 0.015]], _calib(), view_height_m=-1)


def test_paired_p_value_matches_scipy():
    from scipy import stats

    rng = np.random.default_rng(1)
    a = rng.normal(3, 1, 50)
    b = a + rng.normal(0.5, 0.5, 50)
    assert paired_p_value(a, b) == pytest.approx(stats.ttest_rel(a, b).pvalue)
    assert paired_p_value(a, b) < 1e-3
    assert paired_p_value(a, a) is None
    with pytest.raises(MetricError):
        paired_p_value(a, b[:10])
