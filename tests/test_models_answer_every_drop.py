"""Every shipped model answers every drop: degenerate audio and tracks give a finite prediction, or one typed
`PredictionError` with a reason; a batch gives each drop the answer it gets alone, whatever the order.

The cases are built from a real generated drop and checked to be what they claim (the localiser finds no impact in
silence and noise, exactly one in the one-impact clip), so that a case cannot silently turn into an easy one.
"""
from __future__ import annotations

import numpy as np
import pytest

from perception.audio.localisation import localise_impacts
from perception.data.observation import Observation, ObservationDataset, ObservationError
from perception.errors import PREDICTION_FAILURES, PredictionError
from perception.models.b6 import FEATURE_NAMES, design_matrix, drop_features, feature_names, impact_array
from perception.models.base import MIN_AUDIO_SAMPLES
from perception.models.networks import LocalisationInput
from perception.predictor import Predictor
from perception.vision.track_features import n_real_points
from perception.vision.trajectory import observed_trajectory

TRAINED = ("b2", "b3", "b4", "b5", "b6", "multimodal")
SHIPPED = ("b1",) + TRAINED + tuple(f"ideal/{name}" for name in TRAINED)
"""Every shipped model: B1, the default (realistic-sensor) set and the ideal-sensor set."""
FS = 48000


def _keep_real(track: np.ndarray, n: int) -> np.ndarray:
    """The track with only its last `n` points real (front-padded with the first of them, as the tracker pads)."""
    out = track.copy()
    out[:-n] = track[-n]
    return out


def _lose_frames(track: np.ndarray, every: int) -> np.ndarray:
    """The observed track rebuilt after the tracker lost every `every`-th frame (NaN detections)."""
    frames = track.copy()
    frames[::every] = np.nan
    return observed_trajectory(frames)


def _one_impact(audio: np.ndarray) -> np.ndarray:
    """The first impact alone: from half-way to the second onset on, the clip's own background before the first
    onset, repeated (digital silence there would leave the onset detector no noise floor)."""
    t = localise_impacts(audio, FS).onsets.times_s
    cut, quiet = int(0.5 * (t[0] + t[1]) * FS), audio[:, :int(t[0] * FS) - 480]
    out = audio.copy()
    out[:, cut:] = np.tile(quiet, (1, -(-(audio.shape[1] - cut) // quiet.shape[1])))[:, :audio.shape[1] - cut]
    return out


@pytest.fixture(scope="module")
def drop(tiny_dataset):
    ds = ObservationDataset(tiny_dataset, "train")
    return ds.observation(0), ds.calibration


@pytest.fixture(scope="module")
def cases(drop) -> dict[str, Observation]:
    obs, _ = drop
    a, t = obs.audio, obs.observed_px
    rng = np.random.default_rng(0)
    dead_centre, dead_ring = a.copy(), a.copy()
    dead_centre[0] = 0.0
    dead_ring[3] = 0.0
    audio = {
        "clean": a,
        "silence": np.zeros_like(a),
        "no_impact_noise": rng.normal(0.0, 1e-3, a.shape).astype(np.float32),
        "one_impact": _one_impact(a),
        "clipped": np.clip(a * 1000.0, -1.0, 1.0),
        "dead_centre_mic": dead_centre,
        "dead_ring_mic": dead_ring,
        "dc_offset": np.full_like(a, 0.5),
        "shortest_clip": a[:, :MIN_AUDIO_SAMPLES],
    }
    out = {name: Observation(x, t) for name, x in audio.items()}
    out["track_2_real_points"] = Observation(a, _keep_real(t, 2))
    out["track_1_real_point"] = Observation(a, _keep_real(t, 1))
    out["frames_lost"] = Observation(a, _lose_frames(t, 3))
    out["silence_and_2_points"] = Observation(np.zeros_like(a), _keep_real(t, 2))
    return out


def test_the_cases_are_what_they_claim(cases):
    count = {name: len(localise_impacts(cases[name].audio, FS)) for name in
             ("clean", "silence", "no_impact_noise", "one_impact")}
    assert count["silence"] == 0 and count["no_impact_noise"] == 0
    assert count["one_impact"] == 1
    assert count["clean"] >= 2
    assert n_real_points(cases["track_2_real_points"].observed_px) == 2
    assert n_real_points(cases["track_1_real_point"].observed_px) == 1
    assert n_real_points(cases["frames_lost"].observed_px) < n_real_points(cases["clean"].observed_px)


@pytest.fixture(scope="module", params=SHIPPED)
def model(request):
    return Predictor.load(request.param).model


def _check(pred) -> None:
    assert pred.trajectory_px.shape == (135, 2) and pred.end_xy_m.shape == (2,)
    assert np.all(np.isfinite(pred.trajectory_px)) and np.all(np.isfinite(pred.end_xy_m))


def test_every_model_answers_every_case_alone(model, cases, drop):
    _, calib = drop
    for name, obs in cases.items():
        _check(model.predict(obs, calib))


def test_a_batch_gives_each_drop_its_own_answer_in_either_order(model, cases, drop):
    """The reported crash: a drop without a well-localised impact first in a batch changed the feature order."""
    _, calib = drop
    names = [n for n in cases if n != "shortest_clip"]     # one clip length per batch: the others are 3 s
    alone = {n: model.predict(cases[n], calib).end_xy_m for n in names}
    for order in (names, names[::-1]):
        batch = model.predict_batch([cases[n] for n in order], calib)
        for n, pred in zip(order, batch):
            _check(pred)
            # float32 networks: batched and single products differ by a few ulp of O(1 m) values
            np.testing.assert_allclose(pred.end_xy_m, alone[n], rtol=0, atol=1e-5, err_msg=f"{model.name}, {n}")


def test_too_short_a_clip_is_a_typed_refusal_for_audio_models_only(model, cases, drop):
    obs, calib = drop
    short = Observation(obs.audio[:, :MIN_AUDIO_SAMPLES - 1], obs.observed_px)
    if not model.uses_audio:
        _check(model.predict(short, calib))
        return
    with pytest.raises(PredictionError) as info:
        model.predict(short, calib)
    assert info.value.reason == "audio_too_short"
    with pytest.raises(PredictionError) as info:                 # in a batch too, naming the drop
        model.predict_batch([cases["clean"], short], calib)
    assert info.value.reason == "audio_too_short" and "drop 1" in str(info.value)


def test_a_malformed_observation_is_a_prediction_error_with_its_reason():
    with pytest.raises(PredictionError) as info:
        Observation(np.zeros((6, 1000), np.float32), np.zeros((65, 2)))
    assert isinstance(info.value, ObservationError) and info.value.reason == "invalid_observation"
    assert set(PREDICTION_FAILURES) >= {"invalid_observation", "audio_too_short", "non_finite_output"}
    with pytest.raises(ValueError, match="unknown prediction failure"):
        PredictionError("x", "nope")


def test_b6_features_have_one_order_and_length_whatever_the_drop(cases, drop):
    _, calib = drop
    from perception.models.b6 import B6Config

    cfg = B6Config()
    for obs in cases.values():
        _, _, _, f = drop_features(impact_array(obs, cfg.localiser), obs.observed_px, calib, cfg)
        assert tuple(f) == feature_names(cfg)
    silent, clean = cases["silence"], cases["clean"]
    imps = np.stack([impact_array(o, cfg.localiser) for o in (silent, clean)])
    X, names, *_ = design_matrix(imps, np.stack([silent.observed_px, clean.observed_px]), calib, cfg)
    X2, *_ = design_matrix(imps[::-1], np.stack([clean.observed_px, silent.observed_px]), calib, cfg)
    assert names == list(feature_names(cfg)) and X.shape == (2, len(feature_names(cfg)))
    np.testing.assert_array_equal(X, X2[::-1])                    # same code path: bit for bit
    assert np.isnan(X[0, names.index("az_good_last")]) and np.isfinite(X[1, names.index("az_good_last")])
    assert LocalisationInput().n_features == len(feature_names(cfg)) == len(FEATURE_NAMES) + 24
    legacy = B6Config.from_dict({k: v for k, v in cfg.to_dict().items() if k != "timbre"})   # saved before timbre
    assert legacy.timbre is False and feature_names(legacy) == FEATURE_NAMES
    assert LocalisationInput(legacy.to_dict()).n_features == len(FEATURE_NAMES)


def test_a_model_fitted_on_other_features_is_refused_when_it_predicts(drop):
    """Refused with the reason, not answered with columns in the wrong places (B6 and LocalisationInput also serve
    synthetic design matrices, so the check is at prediction from observations)."""
    from perception.models.b6 import B6, B6Config, B6Error

    obs, calib = drop
    cfg = B6Config()
    impacts = impact_array(obs, cfg.localiser)[None]
    with pytest.raises(B6Error, match="refit B6"):
        B6(cfg, [None, None], list(FEATURE_NAMES[::-1])).predict_from_impacts(impacts, obs.observed_px[None], calib)
    with pytest.raises(ValueError, match="retrain"):
        LocalisationInput(names=list(FEATURE_NAMES[1:])).raw(impacts, obs.observed_px[None], calib)
