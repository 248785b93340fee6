"""ChArUco plates in the world and the ceiling -> wrist table-plane calibration against the true camera models."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from pybullet_utils import bullet_client

from perception.vision.calibration import (TablePlaneMapping, apply_homography, calibrate_from_detections,
                                           calibrate_table_plane, detect_charuco_corners)
from perception.errors import CalibrationError
from rig.cameras import Intrinsics, PinholeCamera, look_down_pose
from rig.charuco import MarkerConfig, calibration_still_intrinsics
from rig.config import from_mapping
from rig.errors import ConfigError
from sim.markers import add_charuco_boards
from sim.rendering import render

WRIST_640 = PinholeCamera(Intrinsics(640, 480, 653.7, 653.7, 319.5, 239.5), look_down_pose([0.5, 0.056, 0.43]))
CEILING_640 = PinholeCamera(Intrinsics.from_hfov(640, 480, 2.0 * np.arctan(0.8 / 1.5)), look_down_pose([0.5, 0.0, 1.5]))
CONFIG = MarkerConfig()


def at(camera: PinholeCamera, width: int, height: int) -> PinholeCamera:
    return PinholeCamera(camera.intrinsics.scaled(width, height), camera.T_world_cam)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    client = bullet_client.BulletClient(pb.DIRECT)
    half = [0.7, 0.5, 0.02]
    client.createMultiBody(0.0, client.createCollisionShape(pb.GEOM_BOX, halfExtents=half),
                           client.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.76, 0.6, 0.42, 1.0]),
                           basePosition=[0.5, 0.0, -0.02])
    placements = add_charuco_boards(client, CONFIG, cache_dir=tmp_path_factory.mktemp("charuco"))
    yield client, placements
    client.disconnect()


def true_error_grid(mapping: TablePlaneMapping, wrist: PinholeCamera, ceiling: PinholeCamera) -> np.ndarray:
    """Distances (wrist px) between the calibrated and the true mapping over a 33 x 25 grid spanning the wrist image."""
    w, h = wrist.intrinsics.width, wrist.intrinsics.height
    uu, vv = np.meshgrid(np.linspace(-0.5, w - 0.5, 33), np.linspace(-0.5, h - 0.5, 25))
    wrist_px = np.column_stack([uu.ravel(), vv.ravel()])
    H_true = wrist.table_homography() @ np.linalg.inv(ceiling.table_homography())
    ceiling_px = apply_homography(np.linalg.inv(H_true), wrist_px)
    return np.linalg.norm(mapping.ceiling_to_wrist(ceiling_px) - wrist_px, axis=1)


def test_plates_render_upright_unmirrored_where_placed(world):
    client, placements = world
    assert len(placements) == 4
    ids = np.concatenate([p.marker_ids for p in placements])
    assert len(np.unique(ids)) == len(ids) == 4 * CONFIG.markers_per_board  # every board its own markers
    for camera in (WRIST_640, at(CEILING_640, 1280, 960)):
        det = detect_charuco_corners(render(camera, client), CONFIG)
        assert len(det) == 4 * CONFIG.corners_per_board and det.boards == (0, 1, 2, 3)
        by_id = {int(i): p.corners_world[k] for p in placements for k, i in enumerate(p.corner_ids)}
        truth = camera.project(np.array([by_id[int(i)] for i in det.ids]))
        # A mirrored texture would not decode; a rotated one would put the ids at the wrong corners (>= 1 square off).
        assert np.abs(det.uv - truth).max() < 1.0


def test_plates_do_not_collide(world):
    client, placements = world
    for p in placements:
        assert client.getCollisionShapeData(p.body_id, -1) == ()
    cube = client.createMultiBody(0.03, client.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.015] * 3),
                                  basePosition=[*placements[0].centre_xy_m, 0.05])
    client.setGravity(0.0, 0.0, -9.81)
    for _ in range(240):
        client.stepSimulation()
    z = client.getBasePositionAndOrientation(cube)[0][2]
    client.removeBody(cube)
    assert abs(z - 0.015) < 1e-3  # resting on the table top, not on the plate


def test_mapping_matches_camera_models_from_high_res_stills(world):
    """Stills: wrist 640x480 (native), ceiling 1280x960; checked at both tracking resolutions."""
    client, _ = world
    wrist, ceiling = WRIST_640, at(CEILING_640, 1280, 960)
    mapping = calibrate_table_plane(render(wrist, client), render(ceiling, client), CONFIG)
    assert mapping.n_corners == 4 * CONFIG.corners_per_board
    assert mapping.rms_px < 1.0
    for size in ((640, 480), (320, 240)):
        err = true_error_grid(mapping.rescaled(size, size), at(WRIST_640, *size), at(CEILING_640, *size))
        assert err.max() <= 2.0 * size[0] / 640, f"{size}: max {err.max():.3f} px, median {np.median(err):.3f} px"


def test_fitting_from_detections_equals_calibrating_from_the_images(world):
    """The dataset generator detects the corners once (it stores the counts) and fits from those detections."""
    client, _ = world
    w_img, c_img = render(WRIST_640, client), render(at(CEILING_640, 1280, 960), client)
    direct = calibrate_table_plane(w_img, c_img, CONFIG)
    fitted = calibrate_from_detections(detect_charuco_corners(w_img, CONFIG), detect_charuco_corners(c_img, CONFIG))
    assert fitted.to_dict() == direct.to_dict()


def test_mapping_from_video_resolution_frames(world):
    """Rendered frames are sharp enough to calibrate from a 320x240 wrist and a 640x480 ceiling frame directly."""
    client, _ = world
    wrist, ceiling = at(WRIST_640, 320, 240), CEILING_640
    mapping = calibrate_table_plane(render(wrist, client), render(ceiling, client), CONFIG, method="least_squares")
    assert mapping.n_corners >= 4
    assert true_error_grid(mapping, wrist, ceiling).max() <= 2.0


def test_too_few_common_corners_names_the_counts(world):
    client, _ = world
    wrist_img = render(WRIST_640, client)
    blank = np.full((480, 640, 3), 200, np.uint8)
    with pytest.raises(CalibrationError, match=r"found 0 ChArUco corners common.*24 corners.*wrist.*0 corners"):
        calibrate_table_plane(wrist_img, blank, CONFIG)
    with pytest.raises(CalibrationError, match=r"\(H, W, 3\)"):
        calibrate_table_plane(wrist_img, np.zeros((4, 4, 4), np.uint8), CONFIG)


def test_rescale_and_serialisation_round_trip():
    H = np.array([[1.1, 0.02, 5.0], [-0.01, 0.95, -3.0], [1e-5, 2e-5, 1.0]])
    m = TablePlaneMapping(H, 12, 0.3, 0.6, (640, 480), (1280, 960), np.arange(12))
    back = m.rescaled((320, 240), (640, 480)).rescaled((640, 480), (1280, 960))
    np.testing.assert_allclose(back.H_wrist_from_ceiling, H, rtol=1e-9, atol=1e-12)
    again = TablePlaneMapping.from_dict(m.to_dict())
    np.testing.assert_allclose(again.H_wrist_from_ceiling, H)
    assert again.wrist_size == (640, 480) and again.n_corners == 12
    uv = np.array([[10.0, 20.0], [np.nan, np.nan], [600.0, 400.0]])
    round_trip = m.wrist_to_ceiling(m.ceiling_to_wrist(uv))
    assert np.isnan(round_trip[1]).all()
    np.testing.assert_allclose(round_trip[[0, 2]], uv[[0, 2]], atol=1e-9)
    with pytest.raises(CalibrationError, match="missing key"):
        TablePlaneMapping.from_dict({"n_corners": 3})


def test_rescaled_matches_rendering_at_the_other_resolution(world):
    """A 640x480 calibration rescaled to 320x240 agrees with the true 320x240 camera models."""
    client, _ = world
    m = calibrate_table_plane(render(WRIST_640, client), render(CEILING_640, client), CONFIG)
    err = true_error_grid(m.rescaled((320, 240), (320, 240)), at(WRIST_640, 320, 240), at(CEILING_640, 320, 240))
    assert err.max() <= 1.0


def test_marker_config_rules():
    assert from_mapping(MarkerConfig, {}) == MarkerConfig()
    with pytest.raises(ConfigError, match="dictionary"):
        from_mapping(MarkerConfig, {"squares_x": 8, "squares_y": 6})  # 4 x 24 markers > 50
    with pytest.raises(ConfigError, match="overlap"):
        from_mapping(MarkerConfig, {"centres_xy_m": [[0.4, 0.0], [0.45, 0.0], [0.4, 0.2], [0.6, 0.2]]})
    with pytest.raises(ConfigError, match="DICT_4X4_50"):
        from_mapping(MarkerConfig, {"dictionary": "DICT_ARUCO_ORIGINAL"})
    with pytest.raises(ConfigError, match="expected 4 elements"):
        from_mapping(MarkerConfig, {"centres_xy_m": [[0.4, 0.0]]})


def test_disabled_boards_add_nothing():
    client = bullet_client.BulletClient(pb.DIRECT)
    try:
        assert add_charuco_boards(client, MarkerConfig(enabled=False)) == []
        assert client.getNumBodies() == 0
    finally:
        client.disconnect()


def test_default_boards_lie_in_both_views_and_clear_of_the_drop_point():
    for camera in (WRIST_640, CEILING_640):
        w, h = CONFIG.plate_size_m
        for cx, cy in CONFIG.centres_xy_m:
            plate = np.array([[cx + sx * w / 2, cy + sy * h / 2, CONFIG.top_z_m] for sx in (-1, 1) for sy in (-1, 1)])
            assert camera.in_view(plate, margin_px=5.0).all()
            assert max(abs(cx - 0.5) - w / 2, abs(cy) - h / 2) >= 0.05  # >= 5 cm between plate and drop point


def test_calibration_still_resolution():
    assert calibration_still_intrinsics(WRIST_640.intrinsics, 0.43, CONFIG) == WRIST_640.intrinsics
    still = calibration_still_intrinsics(CEILING_640.intrinsics.scaled(320, 240), 1.5, CONFIG)
    assert (still.width, still.height) == (1280, 960)
    assert still.fx / 1.5 >= CONFIG.min_px_per_m_for_detection(3.0)
    with pytest.raises(ConfigError, match="positive"):
        calibration_still_intrinsics(WRIST_640.intrinsics, 0.0, CONFIG)
