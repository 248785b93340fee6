"""Trajectory processing (65 + 70 = 135), relative step, normalisers and exclusion rules on hand-made tracks."""
from __future__ import annotations

import numpy as np
import pytest

from perception.errors import TrajectoryError
from perception.vision import trajectory as tj
from perception.vision.calibration import TablePlaneMapping
from rig.cameras import Intrinsics, PinholeCamera, look_down_pose

NAN = np.nan
IDENTITY = np.eye(3)


def ramp(n: int, start: float = 0.0) -> np.ndarray:
    """(n, 2) track whose row i is (start + i, 10 * (start + i)): every point tells its own index."""
    i = start + np.arange(n, dtype=float)
    return np.column_stack([i, 10.0 * i])


def drop(n_wrist: int, n_total: int, overlap: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Wrist sees frames [0, n_wrist); the ceiling sees frames [n_wrist - overlap, n_total) at x + 1000."""
    t = ramp(n_total)
    wrist = t.copy()
    wrist[n_wrist:] = NAN
    ceiling = t + np.array([1000.0, 0.0])
    ceiling[:n_wrist - overlap] = NAN
    return wrist, ceiling


SHIFT_BACK = np.array([[1.0, 0.0, -1000.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # "calibration": ceiling x - 1000


def test_short_observed_is_padded_at_the_front_with_its_first_point():
    obs = tj.observed_trajectory(ramp(20))
    assert obs.shape == (65, 2)
    np.testing.assert_array_equal(obs[:46], np.repeat(ramp(1), 46, axis=0))
    np.testing.assert_array_equal(obs[45:], ramp(20))


def test_long_observed_keeps_its_last_65_points():
    obs = tj.observed_trajectory(ramp(100))
    np.testing.assert_array_equal(obs, ramp(65, start=35))


def test_observed_drops_missing_frames_and_stops_at_the_last_wrist_frame():
    w, c = drop(30, 90)
    w[5] = NAN  # a missed detection mid-flight
    d = tj.build_trajectory(w, c, SHIFT_BACK)
    assert d.last_wrist_frame == 29 and d.n_observed == 29
    valid = np.delete(ramp(30), 5, axis=0)
    np.testing.assert_array_equal(d.observed[-29:], valid)
    np.testing.assert_array_equal(d.observed[:36], np.repeat(valid[:1], 36, axis=0))


def test_post_removes_the_overlap_and_is_padded_at_the_end():
    w, c = drop(30, 90, overlap=5)  # the ceiling also saw frames 25..29, which the wrist still saw
    d = tj.build_trajectory(w, c, SHIFT_BACK)
    assert d.n_post == 60
    np.testing.assert_allclose(d.post[:60], ramp(60, start=30))  # starts right after the last wrist frame
    np.testing.assert_allclose(d.post[60:], np.repeat(ramp(1, start=89), 10, axis=0))


def test_long_post_keeps_its_first_70_points_and_complete_has_135_rows():
    w, c = drop(80, 200)
    d = tj.build_trajectory(w, c, SHIFT_BACK)
    np.testing.assert_allclose(d.post, ramp(70, start=80))
    np.testing.assert_array_equal(d.observed, ramp(65, start=15))
    assert d.complete.shape == (135, 2) == (tj.COMPLETE_LEN, 2)
    np.testing.assert_allclose(d.complete, np.concatenate([ramp(65, start=15), ramp(70, start=80)]))


def test_post_uses_a_table_plane_mapping_and_skips_missing_ceiling_frames():
    w, c = drop(30, 90)
    c[40:45] = NAN
    mapping = TablePlaneMapping(SHIFT_BACK, 8, 0.0, 0.0, (640, 480), (640, 480))
    d = tj.build_trajectory(w, c, mapping)
    expected = np.concatenate([ramp(10, start=30), ramp(45, start=45)])
    np.testing.assert_allclose(d.post[:55], expected)
    np.testing.assert_allclose(d.post[55:], np.repeat(expected[-1:], 15, axis=0))


def test_build_errors_are_typed():
    w, c = drop(30, 90)
    with pytest.raises(TrajectoryError, match="same frame clock|share the frame clock"):
        tj.build_trajectory(w, c[:-1], IDENTITY)
    with pytest.raises(TrajectoryError, match="none of its 90 frames"):
        tj.build_trajectory(np.full((90, 2), NAN), c, IDENTITY)
    c_after = c.copy()
    c_after[30:] = NAN
    with pytest.raises(TrajectoryError, match="no detection after frame 29"):
        tj.build_trajectory(w, c_after, IDENTITY)
    with pytest.raises(TrajectoryError, match=r"\(T, 2\)"):
        tj.observed_trajectory(np.zeros((10, 3)))
    with pytest.raises(TrajectoryError, match="homography"):
        tj.build_trajectory(w, c, np.eye(2))


def test_relative_step_is_first_minus_each():
    traj = np.array([[100.0, 50.0], [110.0, 45.0], [130.0, 20.0]])
    rel = tj.make_relative(traj)
    np.testing.assert_array_equal(rel, [[0.0, 0.0], [-10.0, 5.0], [-30.0, 30.0]])
    batch = np.stack([traj, traj + 7.0])
    np.testing.assert_array_equal(tj.make_relative(batch)[1], rel)
    np.testing.assert_array_equal(tj.from_relative(rel, traj[0]), traj)
    np.testing.assert_array_equal(tj.from_relative(tj.make_relative(batch), batch[:, 0]), batch)


def test_paper_normaliser_ranges_and_round_trip():
    n = tj.TrackNormalizer.paper()
    np.testing.assert_allclose(n.transform(np.array([[-1476.0, -678.0], [1758.0, 1785.0]])), [[0, 0], [1, 1]])
    half = tj.TrackNormalizer.paper(frame_width_px=320)
    assert half.x_range_px == (-738.0, 879.0)
    x = np.random.default_rng(3).uniform(-500, 500, (4, 135, 2))
    np.testing.assert_allclose(n.inverse_transform(n.transform(x)), x)


def test_fitted_normaliser_round_trip_and_serialisation():
    rng = np.random.default_rng(0)
    train = tj.make_relative(rng.normal(0.0, 80.0, (16, 135, 2)).cumsum(axis=1))
    n = tj.TrackNormalizer.fit(train)
    z = n.transform(train)
    assert z.min() == pytest.approx(0.0) and z.max() == pytest.approx(1.0)
    np.testing.assert_allclose(z.reshape(-1, 2).min(axis=0), [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(z.reshape(-1, 2).max(axis=0), [1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(n.inverse_transform(z), train, atol=1e-9)
    back = tj.TrackNormalizer.from_dict(n.to_dict())
    assert back == n
    flat = tj.TrackNormalizer.fit([np.zeros((5, 2))])  # no spread: a 1 px span keeps transform finite
    assert np.isfinite(flat.transform(np.zeros((1, 2)))).all()
    with pytest.raises(TrajectoryError, match="hi > lo"):
        tj.TrackNormalizer((1.0, 1.0), (0.0, 1.0))
    with pytest.raises(TrajectoryError, match="x_range_px"):
        tj.TrackNormalizer.from_dict({"y_range_px": [0, 1]})


def test_a_clean_drop_is_kept():
    w, c = drop(30, 90)
    assert tj.exclusion_reasons(w, c, left_table=False, at_rest=True, hit_robot=False) == ()


@pytest.mark.parametrize("reason", list(tj.EXCLUSION_REASONS))
def test_each_exclusion_reason(reason):
    w, c = drop(30, 90)
    c[60:] = c[59]  # at rest from frame 59 on
    flags = {"left_table": False, "at_rest": True, "hit_robot": False}
    if reason == tj.NOT_SEEN_BY_WRIST_CAMERA:
        w[:] = NAN
    elif reason == tj.NEVER_LEFT_WRIST_VIEW:
        w[70:] = c[70:] - np.array([1000.0, 0.0])  # it came back into the wrist view and stopped there
    elif reason == tj.LOST_BY_CEILING_CAMERA:
        c[-1] = NAN
    elif reason == tj.LEFT_TABLE:
        flags["left_table"] = True
    elif reason == tj.NOT_AT_REST:
        flags["at_rest"] = False
    elif reason == tj.HIT_ROBOT:
        flags["hit_robot"] = True
    assert tj.exclusion_reasons(w, c, **flags) == (reason,)


def test_ceiling_exclusions_by_the_post_gap_rule():
    w, c = drop(30, 90)
    c[60:] = c[59]
    gap = c.copy()
    gap[40:56] = NAN  # 16 missing frames > 15
    assert tj.exclusion_reasons(w, gap, at_rest=True) == (tj.LOST_BY_CEILING_CAMERA,)
    assert tj.exclusion_reasons(w, gap, at_rest=True, max_post_gap_frames=None) == ()
    gap[41] = c[41]  # two runs of 1 and 14 frames
    assert tj.exclusion_reasons(w, gap, at_rest=True) == ()
    only_last = c.copy()
    only_last[30:-1] = NAN  # only the last frame: allowed by the end test, but a 59-frame gap
    assert tj.exclusion_reasons(w, only_last, at_rest=True) == (tj.LOST_BY_CEILING_CAMERA,)
    assert tj.exclusion_reasons(w, only_last, at_rest=True, max_post_gap_frames=59) == ()
    assert tj.exclusion_reasons(w, only_last, at_rest=True, max_post_gap_frames=58) == (tj.LOST_BY_CEILING_CAMERA,)


def test_pixels_to_table_xy_inverts_the_plane_homography():
    camera = PinholeCamera(Intrinsics(640, 480, 653.7, 653.7, 319.5, 239.5), look_down_pose([0.5, 0.056, 0.43]))
    xy = np.array([[0.5, 0.0], [0.62, -0.3], [0.3, 0.2]])
    uv = camera.project(np.column_stack([xy, np.zeros(3)]))
    np.testing.assert_allclose(tj.pixels_to_table_xy(uv, camera.table_homography(0.0)), xy, atol=1e-9)
    assert np.isnan(tj.pixels_to_table_xy(np.array([[NAN, NAN]]), camera.table_homography(0.0))).all()


def test_rest_inferred_from_the_ceiling_track_when_no_flag():
    w, c = drop(30, 90)
    assert tj.exclusion_reasons(w, c) == (tj.NOT_AT_REST,)  # still moving 1 px/frame at the end
    c[75:] = c[75]
    assert tj.exclusion_reasons(w, c) == ()
    c[-1] += 3.0  # a last-frame jump of 3 px > 2 px
    assert tj.exclusion_reasons(w, c) == (tj.NOT_AT_REST,)


def test_several_reasons_come_in_canonical_order():
    w, c = drop(30, 90)
    c[-1] = NAN
    got = tj.exclusion_reasons(w, c, hit_robot=True, left_table=True, at_rest=False)
    assert got == (tj.LOST_BY_CEILING_CAMERA, tj.LEFT_TABLE, tj.NOT_AT_REST, tj.HIT_ROBOT)
    assert all(isinstance(tj.EXCLUSION_REASONS[r], str) for r in got)


def test_end_point_in_pixels_and_on_the_table():
    camera = PinholeCamera(Intrinsics(640, 480, 653.7, 653.7, 319.5, 239.5), look_down_pose([0.5, 0.056, 0.43]))
    end_world = np.array([0.62, -0.3, 0.015])
    uv = camera.project(end_world[None])[0]
    complete = np.concatenate([np.zeros((134, 2)), uv[None]])
    np.testing.assert_array_equal(tj.end_point_px(complete), uv)
    np.testing.assert_allclose(tj.end_point_world(complete, camera, plane_z_m=0.015), end_world[:2], atol=1e-9)
    on_table = tj.end_point_world(complete, camera)  # table plane: the 1.5 cm parallax pushes it outwards
    assert np.linalg.norm(on_table - [0.5, 0.056]) > np.linalg.norm(end_world[:2] - [0.5, 0.056])
