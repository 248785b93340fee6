"""B1 against its closed form on synthetic observations; B6 fitted tiny on the tiny dataset: checkpoint round trip,
trajectory geometry, configuration errors."""
from __future__ import annotations

import numpy as np
import pytest

from perception.audio.features import detect_bounce_peaks
from perception.data.observation import Calibration, Observation, ObservationDataset, ObservationError
from perception.learning.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from perception.models import MODELS, load_all
from perception.models.b1 import B1
from perception.vision.track_features import end_velocity, n_real_points
from rig.cameras import Intrinsics, PinholeCamera, look_down_pose

FS = 48000


def _audio(impact_times_s, n=144000, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    x = rng.normal(0.0, 1e-4, size=(7, n))
    for k, ti in enumerate(impact_times_s):
        tau = t - ti
        ring = np.where(tau >= 0, np.exp(-np.clip(tau, 0, None) / 0.004), 0.0) * np.sin(2 * np.pi * 3000 * tau)
        x += 0.3 * 0.7 ** k * ring[None]
    return x.astype(np.float32)


def _calib() -> Calibration:
    return Calibration(PinholeCamera(Intrinsics.from_hfov(320, 240, 0.9), look_down_pose([0.5, 0.0, 0.45])))


def _track(n_real=10, v=(3.0, -2.0), start=(100.0, 150.0)) -> np.ndarray:
    pts = np.asarray(start) + np.arange(n_real)[:, None] * np.asarray(v)
    return np.concatenate([np.repeat(pts[:1], 65 - n_real, axis=0), pts])


def test_track_helpers():
    tr = _track(10, (3.0, -2.0))
    assert n_real_points(tr) == 10
    np.testing.assert_allclose(end_velocity(tr, 2), [3.0, -2.0])
    np.testing.assert_allclose(end_velocity(tr, 5, 10), [3.0, -2.0])
    assert n_real_points(np.zeros((65, 2))) == 1
    np.testing.assert_allclose(end_velocity(np.zeros((65, 2)), 2, 1), [0.0, 0.0])


def test_b1_matches_the_closed_form():
    times = [0.25, 0.31, 0.40, 0.55]
    audio = _audio(times)
    T = detect_bounce_peaks(audio, FS).duration_s
    assert T == pytest.approx(0.30, abs=0.003)
    obs = Observation(audio, _track())
    calib = _calib()
    pred = B1().predict(obs, calib)
    v = np.array([3.0, -2.0]) * 30.0                             # px/s
    p_f = obs.observed_px[-1]
    np.testing.assert_allclose(pred.trajectory_px[:65], obs.observed_px)
    np.testing.assert_allclose(pred.trajectory_px[-1], p_f + v * T / 2, atol=1e-9)
    k = 4                                                         # a post point before rest: P_f + v t - v t²/(2T)
    t = k / 30.0
    np.testing.assert_allclose(pred.trajectory_px[64 + k], p_f + v * t - v * t * t / (2 * T), atol=1e-9)
    np.testing.assert_allclose(pred.end_xy_m, calib.wrist_px_to_xy(pred.trajectory_px[-1:])[0])
    # the table-plane variant agrees for a camera looking straight down (an affine image of the plane)
    table = B1(space="table").predict(obs, calib)
    np.testing.assert_allclose(table.end_xy_m, pred.end_xy_m, atol=1e-9)


def test_b1_without_peaks_stays_at_the_last_point():
    obs = Observation(_audio([]), _track())
    pred = B1().predict(obs, _calib())
    np.testing.assert_allclose(pred.trajectory_px[65:], np.repeat(obs.observed_px[-1:], 70, axis=0))


def test_b1_state_and_errors(tmp_path):
    m = B1(velocity_points=3, space="table")
    path = save_checkpoint(tmp_path / "b1.pt", m)
    back = load_checkpoint(path, expect_model="b1")
    assert back.state() == m.state()
    with pytest.raises(ObservationError, match="space"):
        B1(space="image")
    with pytest.raises(ObservationError, match="velocity_points"):
        B1(velocity_points=1)


@pytest.fixture(scope="module")
def tiny_b6(tiny_dataset):
    from perception.models import b6

    train = ObservationDataset(tiny_dataset, "train")
    val = ObservationDataset(tiny_dataset, "val")
    model, info = b6.fit(train, val, config="tiny", seed=0, log=lambda *a: None, progress=False)
    return model, info


def test_b6_fit_predict_and_checkpoint(tiny_dataset, tiny_b6, tmp_path):
    model, info = tiny_b6
    assert load_all()["b6"] is type(model) and MODELS["b6"].name == "b6"
    assert info["n_train"] == 8 and info["n_val"] == 1 and np.isfinite(info["val_tde_cm_mean"])
    ds = ObservationDataset(tiny_dataset, "test")
    obs = [ds.observation(i) for i in range(len(ds))]
    preds = model.predict_batch(obs, ds.calibration)
    for o, p in zip(obs, preds):
        np.testing.assert_array_equal(p.trajectory_px[:65], o.observed_px)
        # the trajectory ends at the predicted end point
        np.testing.assert_allclose(ds.calibration.wrist_px_to_xy(p.trajectory_px[-1:])[0], p.end_xy_m, atol=1e-9)
        assert np.all(np.isfinite(p.trajectory_px))
    path = save_checkpoint(tmp_path / "b6.pt", model, info)
    payload = read_checkpoint(path)                       # torch.load(weights_only=True) accepts it
    assert isinstance(payload["state"]["estimators"], bytes)
    back = load_checkpoint(path, expect_model="b6")
    again = back.predict_batch(obs, ds.calibration)
    for a, b in zip(preds, again):
        np.testing.assert_array_equal(a.end_xy_m, b.end_xy_m)
        np.testing.assert_array_equal(a.trajectory_px, b.trajectory_px)


def test_b6_features_come_from_the_cache(tiny_dataset, tmp_path):
    from perception.models import b6

    ds = ObservationDataset(tiny_dataset, "val")
    cfg = b6.B6Config()
    first = b6.dataset_impacts(ds, cfg.localiser, progress=False, cache_dir=tmp_path)
    again = b6.dataset_impacts(ds, cfg.localiser, progress=False, cache_dir=tmp_path)
    np.testing.assert_array_equal(first, again)
    direct = b6.impact_array(ds.observation(0), cfg.localiser)
    np.testing.assert_array_equal(first[0], direct)


def test_b6_errors(tiny_dataset, tiny_b6):
    from perception.models import b6

    with pytest.raises(b6.B6Error, match="config 'huge' is not valid; choose one of default, search, tiny"):
        b6.fit(ObservationDataset(tiny_dataset, "train"), None, config="huge")
    model, _ = tiny_b6
    obs = Observation(_audio([0.3, 0.5]), _track())
    with pytest.raises(b6.B6Error, match="microphone"):
        model.predict(obs, _calib())
    state = model.state()
    state["sklearn_version"] = "0.0"
    with pytest.raises(b6.B6Error, match="scikit-learn"):
        type(model).from_state(state)
    with pytest.raises(b6.B6Error, match="target_frame"):
        b6.B6Config(target_frame="polar")
