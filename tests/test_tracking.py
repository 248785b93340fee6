"""The colour tracker on rendered PyBullet frames: accuracy, missing frames, border rule, input checks."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from pybullet_utils import bullet_client

from perception.errors import TrackingError
from perception.vision.tracking import ColorTracker, silhouette_centroid, track_frames
from rig.cameras import Intrinsics, PinholeCamera, look_down_pose
from rig.charuco import MarkerConfig
from sim.markers import add_charuco_boards
from sim.rendering import render

CUBE_HALF_M = 0.015
CUBE_RGBA = (0.8, 0.05, 0.05, 1.0)
TABLE_RGBA = (0.76, 0.6, 0.42, 1.0)
WRIST_POSE = look_down_pose([0.5, 0.056, 0.43])
CEILING_POSE = look_down_pose([0.5, 0.0, 1.5])
WRIST_640 = Intrinsics(640, 480, 653.7, 653.7, 319.5, 239.5)
CEILING_640 = Intrinsics.from_hfov(640, 480, 2.0 * np.arctan(0.8 / 1.5))  # 1.6 m x 1.2 m of table at 1.5 m
FAR_AWAY = [50.0, 50.0, 0.015]
_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


class Scene:
    """A table (top at z = 0), the four ChArUco plates, a red cube and a grey lid that can hide it."""

    def __init__(self, cache_dir) -> None:
        self.client = bullet_client.BulletClient(pb.DIRECT)
        c = self.client
        half = [0.7, 0.5, 0.02]
        c.createMultiBody(0.0, c.createCollisionShape(pb.GEOM_BOX, halfExtents=half),
                          c.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_RGBA),
                          basePosition=[0.5, 0.0, -0.02])
        add_charuco_boards(c, MarkerConfig(), cache_dir=cache_dir)
        self.cube = c.createMultiBody(0.0, -1, c.createVisualShape(pb.GEOM_BOX, halfExtents=[CUBE_HALF_M] * 3,
                                                                    rgbaColor=CUBE_RGBA), basePosition=FAR_AWAY)
        self.lid = c.createMultiBody(0.0, -1, c.createVisualShape(pb.GEOM_BOX, halfExtents=[0.05, 0.05, 0.01],
                                                                   rgbaColor=[0.5, 0.5, 0.5, 1.0]),
                                     basePosition=[60.0, 60.0, 0.0])

    def place(self, body: int, pos, euler=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Move `body`; return the cube's (8, 3) world corners for that pose."""
        q = self.client.getQuaternionFromEuler(list(euler))
        self.client.resetBasePositionAndOrientation(body, list(pos), q)
        R = np.array(self.client.getMatrixFromQuaternion(q)).reshape(3, 3)
        return np.asarray(pos, dtype=float) + (_SIGNS * CUBE_HALF_M) @ R.T


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    s = Scene(tmp_path_factory.mktemp("charuco"))
    yield s
    s.client.disconnect()


CAMERAS = {
    "wrist_320": PinholeCamera(WRIST_640.scaled(320, 240), WRIST_POSE),
    "wrist_640": PinholeCamera(WRIST_640, WRIST_POSE),
    "ceiling_320": PinholeCamera(CEILING_640.scaled(320, 240), CEILING_POSE),
    "ceiling_640": PinholeCamera(CEILING_640, CEILING_POSE),
}


def _poses(camera: PinholeCamera, n: int, seed: int):
    """`n` seeded cube poses (resting and airborne, yawed and tumbled) fully inside the view with a 3 px margin."""
    rng = np.random.default_rng(seed)
    centre = camera.T_world_cam[:2, 3]
    span = 0.25 * camera.T_world_cam[2, 3] * camera.intrinsics.width / camera.intrinsics.fx  # half the view width / 2
    out = []
    while len(out) < n:
        xy = centre + rng.uniform(-1.0, 1.0, 2) * np.array([1.6 * span, 1.2 * span])
        k = len(out)
        z = CUBE_HALF_M if k % 2 == 0 else rng.uniform(0.03, 0.12)
        euler = (0.0, 0.0, rng.uniform(0, np.pi)) if k % 3 else tuple(rng.uniform(0, np.pi, 3))
        pos = (xy[0], xy[1], z)
        corners = (np.asarray(pos) + (_SIGNS * CUBE_HALF_M)
                   @ np.array(pb.getMatrixFromQuaternion(pb.getQuaternionFromEuler(list(euler)))).reshape(3, 3).T)
        if camera.in_view(corners, margin_px=3.0).all():
            out.append((pos, euler))
    return out


@pytest.mark.parametrize("name", list(CAMERAS))
def test_tracked_centre_matches_projected_silhouette(scene, name):
    """Within 1.5 px of the centroid of the cube's projected silhouette (convex hull of its 8 projected corners)."""
    camera = CAMERAS[name]
    tracker = ColorTracker()
    errors, bias_explained = [], []
    for pos, euler in _poses(camera, 6, seed=sum(map(ord, name))):
        corners = scene.place(scene.cube, pos, euler)
        uv = tracker.locate(render(camera, scene.client))
        assert np.all(np.isfinite(uv)), f"{name}: cube at {pos} not found"
        truth = silhouette_centroid(camera, corners)
        centre = camera.project(np.array([pos]))[0]
        errors.append(np.linalg.norm(uv - truth))
        # Against the projection of the cube's 3-D centre the error is the perspective offset of the visible side
        # faces (up to ~2.5 px at 640x480 in the wrist view's corners), plus the small segmentation error.
        bias_explained.append(np.linalg.norm(uv - centre) <= np.linalg.norm(truth - centre) + 0.5)
    scene.place(scene.cube, FAR_AWAY)
    assert max(errors) <= 1.5, f"{name}: tracked centre errors {np.round(errors, 3)} px"
    assert all(bias_explained)


def test_ceiling_view_tracks_projected_centre_directly(scene):
    """From 1.5 m the perspective offset is tiny: the projected 3-D centre itself is within 1.5 px."""
    camera = CAMERAS["ceiling_640"]
    for pos, euler in _poses(camera, 4, seed=7):
        scene.place(scene.cube, pos, euler)
        uv = ColorTracker().locate(render(camera, scene.client))
        assert np.linalg.norm(uv - camera.project(np.array([pos]))[0]) <= 1.5
    scene.place(scene.cube, FAR_AWAY)


@pytest.mark.parametrize("name", ["wrist_320", "ceiling_320"])
def test_empty_table_gives_no_detection(scene, name):
    scene.place(scene.cube, FAR_AWAY)
    frame = render(CAMERAS[name], scene.client)
    tracker = ColorTracker()
    assert tracker.detect(frame) is None
    assert not tracker.mask(frame).any()
    assert np.all(np.isnan(tracker.locate(frame)))


def test_out_of_view_is_missing(scene):
    camera = CAMERAS["wrist_320"]
    scene.place(scene.cube, (0.5, 0.3, CUBE_HALF_M))  # beyond the view's far y edge (0.21 m)
    assert not camera.in_view(np.array([[0.5, 0.3, 0.0]]))[0]
    assert np.all(np.isnan(ColorTracker().locate(render(camera, scene.client))))
    scene.place(scene.cube, FAR_AWAY)


@pytest.mark.parametrize("name", ["wrist_320", "ceiling_320"])
def test_hidden_under_another_body_is_missing(scene, name):
    camera = CAMERAS[name]
    pos = (0.55, 0.08, CUBE_HALF_M)
    scene.place(scene.cube, pos)
    tracker = ColorTracker()
    assert np.all(np.isfinite(tracker.locate(render(camera, scene.client))))
    scene.place(scene.lid, (pos[0], pos[1], 0.06))
    assert np.all(np.isnan(tracker.locate(render(camera, scene.client))))
    scene.place(scene.lid, (60.0, 60.0, 0.0))
    scene.place(scene.cube, FAR_AWAY)


def test_partly_visible_at_border_is_missing_unless_allowed(scene):
    camera = CAMERAS["wrist_320"]
    edge_xy = camera.ray_plane(np.array([[camera.intrinsics.width - 0.5, 120.0]]), CUBE_HALF_M)[0, :2]
    scene.place(scene.cube, (edge_xy[0], edge_xy[1], CUBE_HALF_M))  # straddles the right image edge
    frame = render(camera, scene.client)
    scene.place(scene.cube, FAR_AWAY)
    det = ColorTracker().detect(frame)
    assert det is not None and det.touches_border
    assert np.all(np.isnan(ColorTracker().locate(frame)))
    biased = ColorTracker(reject_border_contact=False).locate(frame)
    assert np.all(np.isfinite(biased))
    assert biased[0] < camera.project(np.array([[edge_xy[0], edge_xy[1], CUBE_HALF_M]]))[0, 0] - 2.0  # pulled inwards


def test_track_frames_marks_missing_rows(scene):
    camera = CAMERAS["wrist_320"]
    frames = []
    for pos in [(0.45, 0.0, 0.1), FAR_AWAY, (0.55, 0.1, CUBE_HALF_M)]:
        scene.place(scene.cube, pos)
        frames.append(render(camera, scene.client))
    scene.place(scene.cube, FAR_AWAY)
    track = track_frames(np.stack(frames))
    assert track.shape == (3, 2) and track.dtype == float
    assert np.isfinite(track[[0, 2]]).all() and np.isnan(track[1]).all()


def test_bad_frames_raise_tracking_error():
    tracker = ColorTracker()
    with pytest.raises(TrackingError, match=r"\(T, H, W, 3\)"):
        tracker.track_frames(np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(TrackingError, match="uint8"):
        tracker.locate(np.zeros((4, 5, 3), np.float32))
    with pytest.raises(TrackingError, match=r"\(H, W, 3\)"):
        tracker.locate(np.zeros((4, 5), np.uint8))


def test_tracker_is_a_strict_config_section():
    from rig.config import from_mapping
    from rig.errors import ConfigError

    assert from_mapping(ColorTracker, {"min_area_px": 9.0}).min_area_px == 9.0
    with pytest.raises(ConfigError, match="hue_low_max"):
        from_mapping(ColorTracker, {"hue_low_max": 120})
