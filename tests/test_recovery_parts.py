"""Recovery parts without a simulated episode: events, reachability, search pattern, grasp yaw, observation, predictors."""
from __future__ import annotations

import io
import json

import numpy as np
import pytest

from recovery.drop_observation import ObservationUnavailable, observe_drop, pcm_round_trip
from recovery.errors import TargetUnreachable
from recovery.events import EventError, EventLog
from recovery.grasp import candidate_yaws, edge_yaw_rad
from recovery.moves import Kinematics
from recovery.prediction import SEARCH_ONLY, PredictorUnavailable, SearchOnlyPredictor, load_predictor
from recovery.reachability import (BASE_KEEPOUT, OFF_TABLE, OUT_OF_REACH, check_spot, grasp_height_m, require_spot,
                                   table_edge_distance_m)
from recovery.recentre import ring_spots
from robots.description import load_robot_description
from sim.scenario import RecoveryConfig, TableConfig


@pytest.fixture(scope="module")
def gen3_kin():
    return Kinematics(load_robot_description("gen3"))


# --- events -------------------------------------------------------------------------------------------------------
def test_events_are_json_lines_and_readable_lines():
    stream, lines = io.StringIO(), []
    log = EventLog(jsonl=stream, echo=lines.append, trial=7)
    log.emit("predict", 3.0, end_xy_m=np.array([0.61, 0.04]), predictor="multimodal", seconds=np.float32(0.01))
    log.emit("done", 9.5, outcome="grasped")
    rows = [json.loads(line) for line in stream.getvalue().splitlines()]
    assert [r["event"] for r in rows] == ["predict", "done"]
    assert rows[0]["trial"] == 7 and rows[0]["sim_time_s"] == 3.0 and rows[0]["end_xy_m"] == [0.61, 0.04]
    assert len(lines) == 2 and "\n" not in lines[0]
    assert "predict" in lines[0] and "(0.610, 0.040)" in lines[0] and "trial 7" in lines[0]
    assert log.names() == ["predict", "done"]


def test_unknown_event_and_unserialisable_data_raise():
    log = EventLog()
    with pytest.raises(EventError, match="valid steps are"):
        log.emit("teleport", 0.0)
    with pytest.raises(EventError, match="not JSON-serialisable"):
        log.emit("look", 0.0, thing=object())


# --- reachability -------------------------------------------------------------------------------------------------
def test_table_edge_distance():
    t = TableConfig()                      # x in [-0.25, 1.15], y in [-0.5, 0.5]
    assert table_edge_distance_m(t, [0.45, 0.0]) == pytest.approx(0.5)
    assert table_edge_distance_m(t, [0.45, 0.48]) == pytest.approx(0.02)
    assert table_edge_distance_m(t, [1.2, 0.0]) == pytest.approx(-0.05)


TOP_DOWN = RecoveryConfig(max_tilt_deg=0.0)


@pytest.mark.parametrize("xy, reason, config", [
    ([0.45, 0.49], OFF_TABLE, RecoveryConfig()), ([1.30, 0.0], OFF_TABLE, RecoveryConfig()),
    ([np.nan, 0.0], OFF_TABLE, RecoveryConfig()), ([0.06, 0.05], BASE_KEEPOUT, RecoveryConfig()),
    ([0.0, -0.09], BASE_KEEPOUT, RecoveryConfig()), ([0.76, 0.0], OUT_OF_REACH, TOP_DOWN),
    ([0.0, 0.80], OUT_OF_REACH, TOP_DOWN), ([1.0, 0.0], OUT_OF_REACH, RecoveryConfig()),
    ([0.3, -0.95], OUT_OF_REACH, RecoveryConfig())])
def test_spots_that_fail_and_why(gen3_kin, xy, reason, config):
    table = TableConfig(size_m=(2.4, 2.0)) if reason == OUT_OF_REACH else TableConfig()
    check = check_spot(xy, gen3_kin, table, config, 0.015)
    assert not check.ok and check.reason == reason
    assert str(round(xy[0], 3)) in check.message or reason == OFF_TABLE
    with pytest.raises(TargetUnreachable) as exc:
        require_spot(xy, gen3_kin, table, config, 0.015)
    assert exc.value.reason == reason


@pytest.mark.parametrize("xy", [[0.16, 0.05], [-0.05, -0.18]])
def test_a_lean_towards_the_base_reaches_spots_near_it(gen3_kin, xy):
    assert check_spot(xy, gen3_kin, TableConfig(), TOP_DOWN, 0.015).reason == OUT_OF_REACH
    check = check_spot(xy, gen3_kin, TableConfig(), RecoveryConfig(), 0.015)
    assert check.ok and check.grasp_tilt_rad < 0.0, check.message


@pytest.mark.parametrize("xy", [[0.76, 0.0], [0.0, 0.80], [0.82, 0.25], [0.88, -0.1]])
def test_a_lean_reaches_spots_beyond_the_top_down_reach(gen3_kin, xy):
    """Out of reach straight down, reachable leaning away from the base; the view looks at the spot from the view
    height along its tilted optical axis."""
    from robots.kinematics import forward_kinematics

    table = TableConfig(size_m=(2.4, 2.0))
    assert check_spot(xy, gen3_kin, table, TOP_DOWN, 0.015).reason == OUT_OF_REACH
    check = check_spot(xy, gen3_kin, table, RecoveryConfig(), 0.015)
    assert check.ok, check.message
    assert check.grasp_tilt_rad > 0.0 and check.grasp_tilt_rad in RecoveryConfig().tilts_rad()   # away from the base
    T = forward_kinematics(gen3_kin.robot, check.view_q, gen3_kin.robot.camera_frame)
    to_spot = np.array([xy[0], xy[1], 0.0]) - T[:3, 3]
    assert np.linalg.norm(to_spot) == pytest.approx(RecoveryConfig().view_height_m, abs=1e-3)
    assert np.degrees(np.arccos(np.clip(T[:3, 2] @ to_spot / np.linalg.norm(to_spot), -1, 1))) < 0.5
    assert np.degrees(np.arccos(-T[2, 2])) == pytest.approx(np.degrees(check.view_tilt_rad), abs=0.5)


def test_tilts_tried_run_from_straight_down_to_the_maximum():
    assert [round(np.degrees(t), 6) for t in RecoveryConfig().tilts_rad()] == [0, 15, -15, 30, -30, 45, -45, 60, -60]
    assert [round(np.degrees(t), 6) for t in RecoveryConfig(max_tilt_deg=50.0, tilt_step_deg=20.0).tilts_rad()] == \
        [0, 20, -20, 40, -40, 50, -50]
    assert [round(np.degrees(t), 6) for t in RecoveryConfig(max_tilt_deg=10.0, tilt_step_deg=20.0).tilts_rad()] == \
        [0, 10, -10]
    assert TOP_DOWN.tilts_rad() == (0.0,)


@pytest.mark.parametrize("xy", [[0.5, 0.0], [0.3, -0.2], [0.6, 0.3], [0.25, 0.1]])
def test_reachable_spots_give_a_view_pose_that_looks_at_them(gen3_kin, xy):
    from robots.kinematics import forward_kinematics

    check = check_spot(xy, gen3_kin, TableConfig(), RecoveryConfig(), 0.015)
    assert check.ok, check.message
    T = forward_kinematics(gen3_kin.robot, check.view_q, gen3_kin.robot.camera_frame)
    assert np.allclose(T[:2, 3], xy, atol=1e-3) and T[2, 3] == pytest.approx(RecoveryConfig().view_height_m, abs=1e-3)
    assert T[2, 2] == pytest.approx(-1.0, abs=1e-3)          # optical axis straight down


def test_reach_margin_moves_the_reach_boundary_inwards(gen3_kin):
    # 0.71 m: reachable at full stretch (top-down reach 0.734 m, pre-grasp 0.721 m) but not with a 2 cm margin.
    assert check_spot([0.71, 0.0], gen3_kin, TableConfig(), RecoveryConfig(reach_margin_m=0.0, max_tilt_deg=0.0),
                      0.015).ok
    check = check_spot([0.71, 0.0], gen3_kin, TableConfig(), RecoveryConfig(reach_margin_m=0.02, max_tilt_deg=0.0),
                       0.015)
    assert check.reason == OUT_OF_REACH and "reach margin" in check.message


def test_grasp_height_keeps_the_pads_above_the_table():
    robot = load_robot_description("gen3")
    z = grasp_height_m(robot, 0.015, 0.008)
    assert z - robot.pad_size_m[2] / 2 == pytest.approx(0.008)
    assert grasp_height_m(robot, 0.05, 0.008) == 0.05     # never below the object's centre
    # Leaned 45 deg about the closing axis: the pads' lowest corner (half the length down the approach axis, half
    # the width across it) is what keeps the clearance.
    t = np.radians(45.0)
    z = grasp_height_m(robot, 0.015, 0.008, t)
    width, _, length = robot.pad_size_m
    assert z - (length / 2 * np.cos(t) + width / 2 * np.sin(t)) == pytest.approx(0.008)


# --- search pattern and grasp yaw ----------------------------------------------------------------------------------
def test_ring_spots_start_towards_the_base_and_are_evenly_spaced():
    spots = ring_spots([0.5, 0.0], 0.25, 6)
    assert spots.shape == (6, 2)
    assert np.allclose(np.hypot(*(spots - [0.5, 0.0]).T), 0.25)
    assert np.allclose(spots[0], [0.25, 0.0])
    d = np.linalg.norm(np.diff(np.vstack([spots, spots[:1]]), axis=0), axis=1)
    assert np.allclose(d, d[0])
    assert ring_spots([0.5, 0.0], 0.25, 0).shape == (0, 2)


def test_candidate_yaws_prefer_the_nearer_turn():
    yaws = candidate_yaws(np.radians(10.0), np.radians(95.0))
    assert np.degrees(yaws[0]) == pytest.approx(100.0) and np.degrees(yaws[1]) == pytest.approx(10.0)


@pytest.mark.parametrize("yaw_deg", [-40.0, -12.0, 0.0, 23.0, 44.0])
@pytest.mark.parametrize("camera_yaw_deg, tilt_deg", [(0.0, 0.0), (70.0, 0.0), (20.0, 45.0), (-60.0, 60.0)])
def test_edge_yaw_from_the_image_matches_a_rendered_square(yaw_deg, camera_yaw_deg, tilt_deg):
    """A red square of known world yaw, drawn by projecting its corners through a camera looking down at it,
    straight or leaned away from the base (where a looking-down reading of the image axes would be wrong)."""
    import cv2

    from perception.vision.tracking import ColorTracker
    from recovery.context import Sighting
    from devices.arm import WristFrame
    from robots.kinematics import tilt_towards
    from rig.cameras import Intrinsics, PinholeCamera, look_down_pose

    T = look_down_pose([0.5, 0.1, 0.3], np.radians(camera_yaw_deg))
    T[:3, :3] = tilt_towards(T[:3, :3], [0.5, 0.1], np.radians(tilt_deg))
    T[:3, 3] = np.array([0.5, 0.1, 0.03]) - 0.27 * T[:3, 2]          # the square's centre on the optical axis
    cam = PinholeCamera(Intrinsics(320, 240, 326.85, 326.85, 159.5, 119.5), T)
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    corners = (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * 0.015) @ R.T + [0.5, 0.1]
    uv = cam.project(np.column_stack([corners, np.full(4, 0.03)]))
    img = np.full((240, 320, 3), 180, np.uint8)
    cv2.fillConvexPoly(img, np.round(uv).astype(np.int32), (204, 13, 13))
    det = ColorTracker().detect(img)
    s = Sighting(WristFrame(0.0, img, cam), det, np.array([0.5, 0.1]), 0.0)
    got = edge_yaw_rad(s, ColorTracker(), 0.03)
    diff = (got - a + np.pi / 4) % (np.pi / 2) - np.pi / 4       # edges are defined modulo 90 degrees
    assert abs(np.degrees(diff)) < 2.0


# --- observation and predictors ------------------------------------------------------------------------------------
def _frames(visible_until: int, n: int = 20) -> np.ndarray:
    frames = np.full((n, 120, 160, 3), 170, np.uint8)
    for k in range(visible_until):
        frames[k, 50:60, 30 + 2 * k:40 + 2 * k] = (204, 13, 13)
    return frames


def _calibration():
    from perception.data.observation import Calibration
    from rig.cameras import Intrinsics, PinholeCamera, look_down_pose

    return Calibration(PinholeCamera(Intrinsics(160, 120, 163.4, 163.4, 79.5, 59.5), look_down_pose([0.5, 0, 0.45])))


def test_observation_of_a_lost_object_uses_the_dataset_track_and_pcm_audio():
    audio = np.random.default_rng(0).normal(0, 0.1, (7, 4800))
    audio[0, 0] = 1.7                                             # clipped at full scale, as the stored PCM is
    obs = observe_drop(_frames(8), np.arange(20) / 30.0, audio, 48000, _calibration(), [0.5, 0.0])
    assert obs.lost and obs.last_seen_frame == 7
    assert obs.observed_px.shape == (65, 2)
    assert np.allclose(obs.observed_px[:58], obs.observed_px[0])  # front-padded with the first detection
    assert obs.observed_px[-1] == pytest.approx(obs.last_seen_px)
    assert obs.audio.dtype == np.float32 and obs.audio[0, 0] == pytest.approx(1.0)
    assert np.abs(obs.audio - pcm_round_trip(audio)).max() == 0.0
    assert np.abs(obs.audio[1:] - audio[1:]).max() < 1.0 / 32767


def test_observation_of_an_object_still_in_view_and_of_one_never_seen():
    calib = _calibration()
    seen = observe_drop(_frames(20), np.arange(20) / 30.0, None, 48000, calib, [0.5, 0.0])
    assert not seen.lost and seen.last_seen_frame == 19 and seen.audio is None
    xy = seen.last_seen_xy_m
    assert xy.shape == (2,) and np.all(np.isfinite(xy))
    never = observe_drop(_frames(0), np.arange(20) / 30.0, None, 48000, calib, [0.5, 0.0])
    assert never.lost and never.observed_px is None and never.last_seen_px is None
    # No observed track: every predictor falls back to the release point.
    assert np.allclose(SearchOnlyPredictor().predict(never).end_xy_m, [0.5, 0.0])


def test_observation_rejects_malformed_streams():
    with pytest.raises(ObservationUnavailable, match="wrist_frames"):
        observe_drop(np.zeros((5, 10, 10)), np.zeros(5), None, 48000, _calibration(), [0.5, 0.0])
    with pytest.raises(ObservationUnavailable, match="frame_times_s"):
        observe_drop(_frames(3), np.zeros(4), None, 48000, _calibration(), [0.5, 0.0])
    with pytest.raises(ObservationUnavailable, match="audio"):
        observe_drop(_frames(3), np.arange(20) / 30.0, np.zeros((6, 100)), 48000, _calibration(), [0.5, 0.0])


def test_search_only_predicts_the_release_point_and_unknown_predictors_are_named():
    p = load_predictor(SEARCH_ONLY)
    assert p.name == SEARCH_ONLY
    with pytest.raises(PredictorUnavailable, match="/no/such/model.pt"):
        load_predictor("/no/such/model.pt")


def test_a_drop_the_model_declines_is_searched_from_the_last_observed_point():
    """A `PredictionError` (here a clip shorter than any model's window) is no traceback: the shipped model's
    predictor answers with the last observed point and says why."""
    obs = observe_drop(_frames(8), np.arange(20) / 30.0, np.zeros((7, 32)), 48000, _calibration(), [0.5, 0.0])
    pred = load_predictor("multimodal").predict(obs)
    assert pred.source == "last_observed_point" and pred.trajectory_px is None
    assert pred.fallback_reason.startswith("audio_too_short: ")
    np.testing.assert_allclose(pred.end_xy_m, obs.last_seen_xy_m, rtol=0, atol=1e-12)


def test_a_grasp_chain_whose_descent_leaves_the_vertical_is_refused(gen3_kin):
    """`check_vertical_path` plans the descent as the mover will: a straight chain over the object passes; a chain
    whose grasp answer lies 5 cm aside (as answers on different IK branches sweep the fingers) is refused with a
    keep_out IKFailed, so the next grasp candidate is tried (demo seed 1000120 swept a fingertip to 4 mm above the
    table before)."""
    from types import SimpleNamespace

    from devices.envelope import SafetyEnvelope
    from recovery.errors import IKFailed
    from recovery.grasp import DESCENT_MAX_DRIFT_M, check_vertical_path
    from recovery.motion import MotionPlanner

    robot = gen3_kin.robot
    envelope = SafetyEnvelope(robot)
    ctx = SimpleNamespace(mover=SimpleNamespace(planner=MotionPlanner(robot, envelope)),
                          driver=SimpleNamespace(envelope=envelope, robot=robot), kinematics=gen3_kin)
    xy = np.array([0.45, 0.05])
    z = grasp_height_m(robot, 0.015, 0.008)
    q_pre, q_grasp, q_lift = gen3_kin.solve_grasp_chain(xy, (z + 0.08, z, z + 0.10), 0.3)
    check_vertical_path(ctx, q_pre, q_grasp, xy, "descent")          # straight down: passes
    check_vertical_path(ctx, q_grasp, q_lift, xy, "lift")
    q_aside = gen3_kin.solve_grasp(np.array([xy[0], xy[1] + 0.05, z]), 0.3, current_q=q_grasp)
    with pytest.raises(IKFailed, match="away from the vertical") as err:
        check_vertical_path(ctx, q_pre, q_aside, xy, "descent")
    assert err.value.reason == "keep_out" and DESCENT_MAX_DRIFT_M == 0.01
