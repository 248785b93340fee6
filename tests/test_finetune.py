"""Adapting trained models to a new dataset (`perception.finetune`, the paper's Table 2 protocol): B6's boosting on,
against a known shift; the Table 2 mode's folds, against `perception.evaluate` on the same drops; its user errors."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from perception.data.observation import ObservationDataset
from perception.learning.checkpoint import load_checkpoint, save_checkpoint
from perception.models import b6


def _synthetic_b6(rng, n=200):
    """A tiny B6 fitted on random features whose end point (world frame) is a known function of them."""
    X = rng.normal(size=(n, 6))
    last = rng.uniform(-0.1, 0.1, size=(n, 2))
    d = np.tile([1.0, 0.0], (n, 1))
    offset = np.column_stack([0.05 * X[:, 0], 0.03 * np.tanh(X[:, 1])])
    regs = b6.fit_regressors(X, offset, dict(b6.TINY_REGRESSOR), seed=0)
    model = b6.B6(b6.B6Config(regressor=dict(b6.TINY_REGRESSOR), target_frame="world"), regs,
                  [f"f{k}" for k in range(X.shape[1])])
    return model, X, last, d, last + offset


def test_boosting_on_learns_a_new_datasets_shift_and_keeps_the_fitted_trees(tmp_path):
    rng = np.random.default_rng(3)
    model, X, last, d, end = _synthetic_b6(rng)
    before = model.predict_features(X, last, d)
    shift = np.array([0.05, -0.02])                     # the new drops all end 5 cm further in x, 2 cm less in y
    params = dict(b6.CONTINUE_BOOSTING, learning_rate=0.2, max_iter=60)
    tuned = b6.continue_boosting(model, X, last, d, end + shift, params)
    after = tuned.predict_features(X, last, d)
    np.testing.assert_allclose((after - before).mean(axis=0), shift, atol=1e-3)
    # the new trees fit the new residuals, not the old targets again: on the new drops it is as good as before
    assert np.abs(after - (end + shift)).mean() <= np.abs(before - end).mean() + 1e-3
    # the fitted model is untouched, and its trees are the first part of the new model's sums
    np.testing.assert_array_equal(model.predict_features(X, last, d), before)
    assert all(isinstance(e, b6.AdditiveRegressor) and e.parts[0] is o
               for e, o in zip(tuned.estimators, model.estimators))
    assert tuned.training["continued_boosting"]["n_drops"] == len(X)
    # boosting on twice keeps one flat sum; a checkpoint round trip predicts the same
    twice = b6.continue_boosting(tuned, X, last, d, end + shift, params)
    assert [len(e.parts) for e in twice.estimators] == [3, 3]
    loaded = load_checkpoint(save_checkpoint(tmp_path / "b6_tuned.pt", twice))
    np.testing.assert_array_equal(loaded.predict_features(X, last, d), twice.predict_features(X, last, d))


def test_boosting_on_without_a_shift_moves_little():
    rng = np.random.default_rng(4)
    model, X, last, d, end = _synthetic_b6(rng)
    tuned = b6.continue_boosting(model, X, last, d, model.predict_features(X, last, d))   # nothing left to learn
    np.testing.assert_allclose(tuned.predict_features(X, last, d), model.predict_features(X, last, d), atol=1e-9)


def _run(*args):
    return subprocess.run([sys.executable, "-m", "perception.finetune", *args], capture_output=True, text=True,
                          timeout=600)


@pytest.fixture(scope="module")
def tiny_checkpoints(tiny_dataset, tmp_path_factory):
    """A folder with a one-epoch multimodal model, a one-epoch B3 and a tiny B6, all trained on the tiny train split."""
    from perception.models.networks import B3Model, MultimodalModel
    from perception.learning.training import Recipe, TrainData, fit, reference_point

    folder = tmp_path_factory.mktemp("ft_ckpts")
    ds = ObservationDataset(tiny_dataset, "train")
    ref = reference_point(ds.observed_px(), ds.calibration)
    for name, cls in (("multimodal", MultimodalModel), ("b3", B3Model)):
        torch.manual_seed(0)
        model = cls(ref_xy=ref)
        fit(model, TrainData.load(ds, model, False), None, Recipe(epochs=1, batch_size=4), progress=False)
        save_checkpoint(folder / f"{name}.pt", model)
    model, _ = b6.fit(ds, None, config="tiny", seed=0, log=lambda *a: None, progress=False)
    save_checkpoint(folder / "b6.pt", model)
    return folder


def test_table2_mode_adapts_every_model_on_the_same_folds(tiny_dataset, tiny_checkpoints, tmp_path):
    from perception.evaluate import evaluate, find_checkpoints, load_models

    report, table = tmp_path / "t2.json", tmp_path / "t2.md"
    r = _run("--data", str(tiny_dataset), "--checkpoints", str(tiny_checkpoints), "--folds", "2", "--lr", "1e-3",
             "--b6-trees", "5", "--report", str(report), "--markdown", str(table), "--no-progress")
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    assert list(rep["models"]) == ["multimodal", "b1", "b3", "b6"] and rep["n_drops"] == 10 and rep["folds"] == 2
    # zero-shot, each fold's model is the checkpoint itself: the same figures as evaluate on all drops
    ev = evaluate(ObservationDataset(tiny_dataset, None), load_models(find_checkpoints(tiny_checkpoints)), 0.30,
                  0.015, progress=False)["report"]["models"]
    for name, m in rep["models"].items():
        # float32 networks, run in two processes that may use other thread counts: equal to a few float32 ulps
        assert m["zero_shot"]["tde_cm_mean"] == pytest.approx(ev[name]["tde_cm_mean"], rel=1e-6, abs=1e-6)
        assert m["zero_shot"]["task_success_rate"] == pytest.approx(ev[name]["task_success_rate"])
        if name != "multimodal":
            assert m["p_value_vs_multimodal"]["zero_shot"] == pytest.approx(ev[name]["p_value_vs_multimodal"],
                                                                             rel=1e-6)
    truth = np.array(rep["true_end_xy_m"])
    assert sorted(i for fold in rep["fold_indices"] for i in fold) == list(range(10)) and len(rep["seeds"]) == 10
    for m in rep["models"].values():                    # the per-drop end points behind each summary
        for key in ("zero_shot", "fine_tuned"):
            err = 100 * np.linalg.norm(np.array(m["end_xy_m"][key]) - truth, axis=1)
            assert err.mean() == pytest.approx(m[key]["tde_cm_mean"], abs=1e-3)
    b1 = rep["models"]["b1"]
    assert b1["fine_tuned"] == b1["zero_shot"] and b1["p_value_paired"] is None and b1["recipe"] is None
    for name in ("multimodal", "b3", "b6"):
        assert rep["models"][name]["fine_tuned"]["tde_cm_mean"] != rep["models"][name]["zero_shot"]["tde_cm_mean"]
    assert rep["models"]["b6"]["recipe"]["max_iter"] == 5 and rep["models"]["b3"]["recipe"]["lr"] == 1e-3
    assert rep["models"]["b3"]["recipe"]["momentum"] == 0.0       # the paper fine-tunes with 0 momentum
    assert rep["models"]["multimodal"]["p_value_vs_multimodal"] == {"zero_shot": None, "fine_tuned": None}
    text = table.read_text()
    assert text.count("\n| ") == 5 and "boosted on (5 trees per axis" in text and "none (no trained parameters)" in text


def test_one_b6_checkpoint_is_boosted_on_and_written(tiny_dataset, tiny_checkpoints, tmp_path):
    out = tmp_path / "b6_H.pt"
    r = _run("--data", str(tiny_dataset), "--checkpoint", str(tiny_checkpoints / "b6.pt"), "--folds", "2",
             "--report", str(tmp_path / "b6.json"), "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "b6.json").read_text())
    assert rep["model"] == "b6" and rep["recipe"] == b6.CONTINUE_BOOSTING and rep["zero_shot"]["n"] == 10
    tuned, base = load_checkpoint(out), load_checkpoint(tiny_checkpoints / "b6.pt")
    assert tuned.training["fine_tuned_on"] == str(tiny_dataset)
    obs = ObservationDataset(tiny_dataset, "test")
    assert not np.allclose(tuned.predict(obs.observation(0), obs.calibration).end_xy_m,
                           base.predict(obs.observation(0), obs.calibration).end_xy_m)


@pytest.fixture(scope="module")
def heldout_dataset(tmp_path_factory):
    """Four more cube_30cm drops, from seeds the tiny dataset does not have."""
    from datagen.generate import generate

    out = tmp_path_factory.mktemp("heldout") / "heldout"
    assert generate("cube_30cm_ideal", 4, 71000, out, workers=1, progress=False, log=lambda msg: None).accepted == 4
    return out


@pytest.mark.parametrize("name", ["multimodal", "b6"])
def test_heldout_set_scores_each_folds_model_and_the_model_adapted_to_all_drops(name, tiny_dataset, tiny_checkpoints,
                                                                                 heldout_dataset, tmp_path):
    from perception.evaluate import evaluate, load_models

    report, out = tmp_path / "r.json", tmp_path / f"{name}_adapted.pt"
    r = _run("--data", str(tiny_dataset), "--checkpoint", str(tiny_checkpoints / f"{name}.pt"), "--folds", "2",
             "--lr", "1e-3", "--b6-trees", "5", "--heldout", str(heldout_dataset), "--report", str(report),
             "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    h = json.loads(report.read_text())["heldout"]
    assert h["dataset"] == str(heldout_dataset) and h["n_drops"] == 4 and len(h["folds"]) == 2
    # against perception.evaluate on the same drops: the model as it is, and the written model adapted to all drops
    ev = evaluate(ObservationDataset(heldout_dataset, None), load_models([tiny_checkpoints / f"{name}.pt"]),
                  0.30, 0.015, progress=False)["report"]["models"]
    assert h["zero_shot"]["tde_cm_mean"] == pytest.approx(ev[name]["tde_cm_mean"], abs=1e-6)
    assert h["zero_shot"]["task_success_rate"] == pytest.approx(ev[name]["task_success_rate"])
    assert "p_value_paired" not in h["zero_shot"]
    for entry in (*h["folds"], h["all_drops"]):
        assert entry["n"] == 4 and entry["tde_cm_mean"] != h["zero_shot"]["tde_cm_mean"]
        assert entry["p_value_paired"] is None or 0 < entry["p_value_paired"] <= 1
    written = load_checkpoint(out)
    obs = ObservationDataset(heldout_dataset, None)
    truth = obs.end_xy_m()
    ends = np.stack([written.predict(obs.observation(i), obs.calibration).end_xy_m for i in range(len(obs))])
    assert h["all_drops"]["tde_cm_mean"] == pytest.approx(100 * np.linalg.norm(ends - truth, axis=1).mean(),
                                                          abs=1e-4)
    assert f"held out, 4 drops of {heldout_dataset}" in r.stdout


@pytest.mark.parametrize("args, message", [
    (["--checkpoints", "{ck}", "--train-only", "decoder"], "--train-only goes with --checkpoint"),
    (["--checkpoints", "{ck}", "--models", "b7"], "--models: no checkpoint for b7"),
    (["--checkpoint", "{ck}/b6.pt", "--markdown", "x.md"], "--models and --markdown go with --checkpoints"),
    (["--checkpoint", "{ck}/b6.pt", "--train-only", "decoder"], "--train-only applies to networks, not to b6"),
    (["--checkpoint", "{ck}/b6.pt", "--b6-trees", "0"], "--b6-trees must be at least 1"),
    (["--checkpoint", "{ck}/b6.pt", "--b6-learning-rate", "nan"], "--b6-learning-rate must be in (0, 1]"),
    (["--checkpoint", "{ck}/b6.pt", "--folds", "11"], "10 drops cannot make 11 folds"),
    (["--checkpoint", "{ck}/multimodal.pt", "--momentum", "1"], "--momentum (Adam's beta1) must be in [0, 1)"),
    (["--checkpoints", "{ck}", "--heldout", "{data}"], "--heldout goes with --checkpoint"),
    (["--checkpoint", "{ck}/b6.pt", "--heldout", "{data}"], "10 of its drop seeds are also in --data"),
    (["--checkpoint", "{ck}/b6.pt", "--heldout", "{data}/nope"], "--heldout {data}/nope: no such dataset folder"),
    (["--checkpoint", "{ck}/multimodal.pt", "--momentum", "nan"], "--momentum (Adam's beta1) must be in [0, 1)"),
])
def test_user_errors_exit_2_with_one_line(tiny_dataset, tiny_checkpoints, args, message):
    r = _run("--data", str(tiny_dataset), *[a.format(ck=tiny_checkpoints, data=tiny_dataset) for a in args],
             "--no-progress")
    assert r.returncode == 2, r.stdout + r.stderr
    assert message.format(data=tiny_dataset) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
