"""What a model may see, enforced: altering every truth field of every drop changes no model's prediction, and the
model-input types refuse bad shapes and non-finite values with messages that name the problem.

Every registered model is checked (`perception.models.load_all()`): a model is built from its shipped checkpoint
(`checkpoints/<name>.pt`) when there is one, else by its module's `fit(train, val, config="tiny", seed=0, log=...)`
on the tiny dataset's train split (B6), else, for the networks, by one seeded epoch of
`perception.learning.training.fit`, else
from its class with no arguments (models without training, e.g. B1).
"""
from __future__ import annotations

import inspect
import shutil
import sys

import numpy as np
import pytest

from perception.data.format import DROPS_DIR, read_drop_file, write_drop_file
from perception.learning.checkpoint import checkpoints_dir, load_checkpoint
from perception.models import load_all
from perception.data.observation import (TRUTH_FIELDS, Calibration, Observation, ObservationDataset, ObservationError)
from rig.cameras import Intrinsics, PinholeCamera, look_down_pose


def _alter(key: str, arr: np.ndarray, rng) -> np.ndarray:
    """The same dtype and shape, every value different."""
    if arr.dtype == np.bool_:
        return ~arr
    if arr.dtype.kind in "iu":
        return (arr + 7).astype(arr.dtype)
    if arr.dtype.kind == "f":
        out = np.where(np.isfinite(arr), arr * 1.37 + 0.11, 0.5) + rng.normal(0.0, 0.05, arr.shape)
        return out.astype(arr.dtype)
    raise AssertionError(f"truth field {key} of dtype {arr.dtype}: no alteration defined")


@pytest.fixture(scope="module")
def altered_dataset(tiny_dataset, tmp_path_factory):
    """A copy of the tiny dataset whose drop files have every TRUTH_FIELDS entry altered (checksums rewritten)."""
    out = tmp_path_factory.mktemp("altered") / "ds"
    shutil.copytree(tiny_dataset, out, ignore=shutil.ignore_patterns("features"))
    rng = np.random.default_rng(0)
    for path in sorted((out / DROPS_DIR).glob("drop_*.npz")):
        data = read_drop_file(path)
        data.pop("checksum")
        for key in TRUTH_FIELDS:
            data[key] = _alter(key, data[key], rng)
        write_drop_file(path, data)
    return out


def _build(name: str, cls, train, val):
    """A fitted instance of a registered model class: its shipped checkpoint, else a tiny fit."""
    shipped = checkpoints_dir() / f"{name}.pt"
    if shipped.is_file():
        return load_checkpoint(shipped, expect_model=name)
    module = sys.modules[cls.__module__]
    fit = getattr(module, "fit", None)
    if callable(fit):                                   # module-level fit (B6)
        model, _ = fit(train, val, config="tiny", seed=0, log=lambda *a, **k: None, **(
            {"progress": False} if "progress" in inspect.signature(fit).parameters else {}))
        return model
    try:
        from perception.models.networks import NetworkModel
    except ImportError:
        NetworkModel = None
    if NetworkModel is not None and issubclass(cls, NetworkModel):   # the networks: one seeded epoch
        import torch

        from perception.learning.training import Recipe, TrainData, fit as fit_net, reference_point

        torch.manual_seed(0)
        model = cls(ref_xy=reference_point(train.observed_px(), train.calibration))
        fit_net(model, TrainData.load(train, model, False), None, Recipe(epochs=1, batch_size=4, seed=0),
                progress=False)
        return model
    return cls()                                        # models without training (B1)


def test_truth_fields_change_no_prediction(tiny_dataset, altered_dataset):
    orig = ObservationDataset(tiny_dataset)
    alt = ObservationDataset(altered_dataset)
    assert orig.seeds == alt.seeds
    # the alteration really happened, and the observations did not change
    assert not np.allclose(orig.end_xy_m(), alt.end_xy_m())
    assert not np.allclose(orig.complete_px(), alt.complete_px())
    obs_o = [orig.observation(i) for i in range(len(orig))]
    obs_a = [alt.observation(i) for i in range(len(alt))]
    for a, b in zip(obs_o, obs_a):
        np.testing.assert_array_equal(a.audio, b.audio)
        np.testing.assert_array_equal(a.observed_px, b.observed_px)
    models = load_all()
    assert {"b1", "b6"} <= set(models)
    train = ObservationDataset(tiny_dataset, "train")
    val = ObservationDataset(tiny_dataset, "val")
    for name, cls in sorted(models.items()):
        model = _build(name, cls, train, val)
        p_o = model.predict_batch(obs_o, orig.calibration)
        p_a = model.predict_batch(obs_a, alt.calibration)
        for x, y in zip(p_o, p_a):
            np.testing.assert_array_equal(x.trajectory_px, y.trajectory_px, err_msg=f"model {name}")
            np.testing.assert_array_equal(x.end_xy_m, y.end_xy_m, err_msg=f"model {name}")


def _calib() -> Calibration:
    return Calibration(PinholeCamera(Intrinsics.from_hfov(320, 240, 0.9), look_down_pose([0.5, 0.0, 0.45])))


def test_observation_rejects_bad_input_with_clear_messages():
    good_audio = np.zeros((7, 1000), np.float32)
    good_track = np.zeros((65, 2))
    Observation(good_audio, good_track)
    with pytest.raises(ObservationError, match=r"audio must be \(7, samples\).*\(1000, 7\)"):
        Observation(good_audio.T, good_track)
    with pytest.raises(ObservationError, match="audio must be"):
        Observation(np.zeros(1000), good_track)
    bad = good_audio.copy()
    bad[3, 10] = np.nan
    with pytest.raises(ObservationError, match="1 NaN or infinite samples"):
        Observation(bad, good_track)
    with pytest.raises(ObservationError, match="sample_rate 44100"):
        Observation(good_audio, good_track, 44100)
    with pytest.raises(ObservationError, match=r"observed_px must be \(65, 2\).*\(64, 2\)"):
        Observation(good_audio, np.zeros((64, 2)))
    t = good_track.copy()
    t[5] = np.inf
    with pytest.raises(ObservationError, match="1 NaN or infinite rows"):
        Observation(good_audio, t)
    with pytest.raises(ObservationError, match="numeric"):
        Observation(np.full((7, 10), "a"), good_track)


def test_calibration_rejects_bad_input_with_clear_messages():
    cam = _calib().wrist_camera
    with pytest.raises(ObservationError, match="PinholeCamera"):
        Calibration("camera")
    with pytest.raises(ObservationError, match="T_world_cam"):
        Calibration(PinholeCamera(cam.intrinsics, np.full((4, 4), np.nan)))
    with pytest.raises(ObservationError, match=r"mic_positions_m must be finite \(7, 3\).*\(6, 3\)"):
        Calibration(cam, mic_positions_m=np.zeros((6, 3)))
    with pytest.raises(ObservationError, match="mic_positions_m"):
        Calibration(cam, mic_positions_m=np.full((7, 3), np.nan))
    with pytest.raises(ObservationError, match="object_rest_height_m"):
        Calibration(cam, object_rest_height_m=float("nan"))
    with pytest.raises(ObservationError, match="object_rest_height_m"):
        Calibration(cam, object_rest_height_m=-0.1)
