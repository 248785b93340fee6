"""The learned models: GCC-PHAT features against geometry, the authors' network's shapes and size, training,
checkpoints, the predictor's checked boundary, fine-tuning."""
from __future__ import annotations

import copy
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from perception.audio.gcc import PAIRS, GccConfig, gcc_features
from perception.data.observation import Observation, ObservationDataset, ObservationError
from perception.learning.checkpoint import CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint
from perception.learning.training import Recipe, TrainData, end_errors_cm, fit, reference_point
from perception.models import nets
from perception.models.networks import NETWORK_MODELS, MultimodalModel
from perception.predictor import Predictor
from tests.tolerances import assert_within_rounding, summation_bound

FS = 48000
SPEED_OF_SOUND = 343.0


def _impact_clip(delays_samples, onset: int = 40000, n: int = 144000, seed: int = 0) -> np.ndarray:
    """A decaying noise burst reaching channel c `delays_samples[c]` samples after `onset`, with faint noise."""
    rng = np.random.default_rng(seed)
    burst = rng.normal(size=2400) * np.exp(-np.arange(2400) / 400.0)
    x = rng.normal(scale=1e-4, size=(7, n))
    for c, d in enumerate(delays_samples):
        x[c, onset + d:onset + d + len(burst)] += burst
    return x.astype(np.float32)


def test_gcc_lags_match_the_array_geometry():
    """A far source in the table plane: each pair's GCC-PHAT peak is at the geometric delay (to a sample)."""
    from sim.audio.config import MicArrayConfig
    from rig.mic_array import mic_positions_m

    mics = mic_positions_m(MicArrayConfig())
    for azimuth_deg in (20.0, 135.0, 250.0):
        u = np.array([np.cos(np.radians(azimuth_deg)), np.sin(np.radians(azimuth_deg)), 0.0])  # towards the source
        arrival = -(mics @ u) / SPEED_OF_SOUND * FS           # samples, relative
        delays = np.round(arrival - arrival.min()).astype(int)
        f = gcc_features(_impact_clip(delays))
        cfg = GccConfig()
        gcc = f[:, :len(PAIRS) * cfg.n_lags].reshape(cfg.n_frames, len(PAIRS), cfg.n_lags)
        k = int(np.argmax(f[:, len(PAIRS) * cfg.n_lags:].mean(axis=1)))   # the loudest frame
        for p, (i, j) in enumerate(PAIRS):
            lag = int(np.argmax(gcc[k, p])) - cfg.max_lag
            assert lag == delays[i] - delays[j], (azimuth_deg, i, j)


def test_steered_response_peaks_at_the_source_azimuth():
    """SRP-PHAT from the GCC frames (the fixed map built from the microphone positions) points at the source,
    within the 3° grid and the whole-sample delays of the synthetic clip."""
    from sim.audio.config import MicArrayConfig
    from rig.mic_array import mic_positions_m

    from perception.audio.gcc import srp_matrix
    from perception.models.inputs import SRP_AZIMUTHS_RAD

    for yaw_deg in (0.0, 40.0):
        mics = mic_positions_m(MicArrayConfig(yaw_deg=yaw_deg, channel_order=(0, 2, 1, 3, 5, 4, 6)))
        W = srp_matrix(mics, GccConfig(), SRP_AZIMUTHS_RAD)
        for azimuth_deg in (37.0, 100.0, 211.0, 300.0):
            u = np.array([np.cos(np.radians(azimuth_deg)), np.sin(np.radians(azimuth_deg)), 0.0])
            arrival = -(mics @ u) / SPEED_OF_SOUND * FS
            f = gcc_features(_impact_clip(np.round(arrival - arrival.min()).astype(int)))
            n = W.shape[0]
            k = int(np.argmax(f[:, n:n + 7].mean(axis=1)))
            found = np.degrees(SRP_AZIMUTHS_RAD[int(np.argmax(f[k, :n] @ W))])
            assert abs((found - azimuth_deg + 180.0) % 360.0 - 180.0) <= 4.5, (yaw_deg, azimuth_deg, found)


def test_gcc_features_do_not_depend_on_the_recording_lead():
    """The audio starts a random time before the release: the onset-aligned features must not move with it."""
    a = _impact_clip([0, 3, 5, 2, 0, 1, 4], onset=30000)
    b = _impact_clip([0, 3, 5, 2, 0, 1, 4], onset=30000 + 4800)      # 100 ms more lead
    fa, fb = gcc_features(a), gcc_features(b)
    gcc_cols = len(PAIRS) * GccConfig().n_lags
    np.testing.assert_allclose(fa[:, :gcc_cols], fb[:, :gcc_cols], atol=2e-2)
    active = fa[:, gcc_cols:].mean(axis=1) > 1.0
    assert active.sum() >= 3
    np.testing.assert_allclose(fa[active, gcc_cols:], fb[active, gcc_cols:], atol=0.1)


def test_one_drop_fast_paths_give_the_plain_forward_pass():
    """The dilated convolution as two undilated ones, the traced one-drop ensemble and the steered response of the
    ungated frames only: the plain computations' numbers, to float32 rounding (other kernels sum in other orders:
    on an AMD EPYC without AVX-512, 884 of the 22,320 steered-response values differed by up to 8.9e-8)."""
    from types import SimpleNamespace

    from perception.models import inputs as mi
    from perception.models.layers import _dilated_conv
    from rig.mic_array import mic_positions_from_mapping

    torch.manual_seed(0)
    model = MultimodalModel(ref_xy=(0.5, 0.0))
    cfg = model.gcc
    gcc = torch.randn(1, cfg.n_frames, cfg.n_features)
    gcc[:, ::3, :len(PAIRS) * cfg.n_lags] = 0.0                       # gated frames
    calibration = SimpleNamespace(mic_positions_m=mic_positions_from_mapping({"radius_m": 0.04}))
    W = mi.srp_matrix(calibration.mic_positions_m, cfg, mi.SRP_AZIMUTHS_RAD)
    srp = mi.srp_frames(gcc.numpy(), calibration, cfg)
    g = gcc.numpy()[..., :W.shape[0]]
    assert_within_rounding(srp, g @ W, summation_bound(W.shape[0], np.abs(g) @ np.abs(W)), "steered response")
    assert np.all(srp[:, ::3] == 0.0)                                  # gated frames are skipped, not multiplied
    inputs = [torch.cat([gcc, torch.from_numpy(srp)], dim=-1), torch.randn(1, 65, 7),
              torch.randn(1, model.localisation.n_inputs)]
    with torch.no_grad():
        conv = model.net.audio.conv3
        for T in (93, 94, 10):
            h = torch.randn(2, conv.in_channels, T)
            torch.testing.assert_close(_dilated_conv(conv, h), conv(h), rtol=1e-6, atol=1e-6)
        h = torch.randn(1, conv.in_channels, 93)
        magnitude = torch.nn.functional.conv1d(h.abs(), conv.weight.abs(), conv.bias.abs(), conv.stride,
                                               conv.padding, conv.dilation)
        assert_within_rounding(_dilated_conv(conv, h), conv(h),
                               summation_bound(conv.in_channels * conv.kernel_size[0] + 1, magnitude),
                               "one-drop dilated convolution")
        # the traced network runs the same operations; float32 tolerances (torch's defaults) for its fused kernels
        torch.testing.assert_close(model._traced(model.net, inputs)(*inputs), model.net(*inputs))


def test_paper_network_has_the_authors_shapes_and_size():
    net = nets.PaperMultimodalNet().eval()
    assert nets.count_parameters(net) == 1_505_764
    spec = torch.zeros(1, 559, 257, 14)
    with torch.no_grad():
        a = net.audio(spec)
        out = net(spec, torch.zeros(1, 65, 2))
    assert tuple(a.shape) == (1, 128, 555)
    assert tuple(out.shape) == (1, 135, 2)
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    with pytest.raises(ValueError, match="559, 257, 14"):
        with torch.no_grad():
            net.audio(torch.zeros(1, 559, 129, 14))


@pytest.mark.slow
def test_paper_configuration_trains_a_few_steps(tiny_dataset, tmp_path):
    """The `paper` configuration on its own features: two optimisation steps change the weights, loss finite."""
    ds = ObservationDataset(tiny_dataset, "train")
    model = MultimodalModel("paper", reference_point(ds.observed_px(), ds.calibration),
                            normalizer=ds.drops.normalizer)
    data = TrainData.load(ds, model, progress=False).subset(np.arange(2))
    assert data.audio.shape == (2, 559, 257, 14)
    before = [p.detach().clone() for p in model.net.parameters()]
    res = fit(model, data, None, Recipe(epochs=1, batch_size=2, lr=1e-4), progress=False)
    assert np.isfinite(res.log[0]["train_loss"])
    assert any(not torch.equal(a, b) for a, b in zip(before, model.net.parameters()))


@pytest.mark.parametrize("name", NETWORK_MODELS)
def test_every_network_trains_saves_and_reloads(name, tiny_dataset, tmp_path):
    """A seeded tiny training gives a finite loss, the best-epoch weights, and a checkpoint that reloads to the
    same predictions; training again with the same seed gives the same weights."""
    from perception.models.base import MODELS

    train_ds, val_ds = ObservationDataset(tiny_dataset, "train"), ObservationDataset(tiny_dataset, "val")
    recipe = Recipe(epochs=2, batch_size=4, seed=3)
    if name == "b2":   # the waveform CNN is the slowest network: one epoch is enough to check the loop
        recipe = Recipe(epochs=1, batch_size=4, seed=3)

    def train_once():
        torch.manual_seed(recipe.seed)
        model = MODELS[name](ref_xy=reference_point(train_ds.observed_px(), train_ds.calibration))
        train, val = TrainData.load(train_ds, model, False), TrainData.load(val_ds, model, False)
        result = fit(model, train, val, recipe, progress=False)
        return model, result, val

    model, result, val = train_once()
    assert len(result.log) == recipe.epochs and all(np.isfinite(r["train_loss"]) for r in result.log)
    assert result.best_val_tde_cm == min(r["val_tde_cm"] for r in result.log)
    assert result.best_val_tde_cm == pytest.approx(float(np.mean(end_errors_cm(model, val))), rel=1e-5)
    path = save_checkpoint(tmp_path / f"{name}.pt", model, {"seed": recipe.seed})
    loaded = load_checkpoint(path)
    test = ObservationDataset(tiny_dataset, "test")
    obs = [test.observation(i) for i in range(len(test))]
    a, b = model.predict_batch(obs, test.calibration), loaded.predict_batch(obs, test.calibration)
    for pa, pb in zip(a, b):
        np.testing.assert_allclose(pa.trajectory_px, pb.trajectory_px, atol=1e-9)
        np.testing.assert_allclose(pa.end_xy_m, pb.end_xy_m, atol=1e-12)
        assert pa.trajectory_px.shape == (135, 2)
        # the end location is the last trajectory point on the table plane
        np.testing.assert_allclose(test.calibration.wrist_px_to_xy(pa.trajectory_px[-1:])[0], pa.end_xy_m,
                                   atol=1e-6)
    again, _, _ = train_once()
    for p, q in zip(model.net.state_dict().values(), again.net.state_dict().values()):
        assert torch.equal(p, q)


def _one_epoch_multimodal(tiny_dataset) -> MultimodalModel:
    """A multimodal model after one seeded epoch on the tiny train split (its input statistics are fitted there)."""
    ds = ObservationDataset(tiny_dataset, "train")
    torch.manual_seed(0)
    model = MultimodalModel(ref_xy=reference_point(ds.observed_px(), ds.calibration))
    fit(model, TrainData.load(ds, model, False), None, Recipe(epochs=1, batch_size=4), progress=False)
    return model


def test_an_untrained_model_refuses_to_guess_its_input_statistics(tiny_dataset):
    ds = ObservationDataset(tiny_dataset, "test")
    with pytest.raises(ValueError, match="statistics not fitted"):
        MultimodalModel(ref_xy=(0.5, 0.0)).predict(ds.observation(0), ds.calibration)


def test_models_that_take_the_track_as_exact_return_it(tiny_dataset):
    ds = ObservationDataset(tiny_dataset, "test")
    model = _one_epoch_multimodal(tiny_dataset)
    pred = model.predict(ds.observation(0), ds.calibration)
    np.testing.assert_array_equal(pred.trajectory_px[:65], ds.observation(0).observed_px)


def test_bad_checkpoints_fail_with_one_clear_error(tmp_path):
    model = MultimodalModel(ref_xy=(0.5, 0.0))
    good = save_checkpoint(tmp_path / "good.pt", model)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        read_checkpoint(tmp_path / "missing.pt")
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated or not a torch file"):
        load_checkpoint(trunc)
    text = tmp_path / "notes.pt"
    text.write_text("hello")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(text)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a dropfind checkpoint"):
        load_checkpoint(foreign)
    payload = read_checkpoint(good)
    payload["model"] = "b9"
    unknown = tmp_path / "unknown.pt"
    torch.save(payload, unknown)
    with pytest.raises(CheckpointError, match="unknown model 'b9'; models are"):
        load_checkpoint(unknown)
    payload = read_checkpoint(good)
    payload["state"]["state_dict"] = {"bogus": torch.zeros(1)}
    broken = tmp_path / "broken.pt"
    torch.save(payload, broken)
    with pytest.raises(CheckpointError, match="does not load"):
        load_checkpoint(broken)
    with pytest.raises(CheckpointError, match="expected 'b3'"):
        load_checkpoint(good, expect_model="b3")


def test_predictor_checks_its_inputs(tiny_dataset, tmp_path):
    ds = ObservationDataset(tiny_dataset, "test")
    path = save_checkpoint(tmp_path / "m.pt", _one_epoch_multimodal(tiny_dataset))
    p = Predictor.load(path)
    obs = ds.observation(0)
    pred = p.predict(obs.audio, obs.observed_px, ds.calibration)
    assert pred.trajectory_px.shape == (135, 2) and pred.end_xy_m.shape == (2,)
    with pytest.raises(ObservationError, match=r"audio must be \(7, samples\)"):
        p.predict(obs.audio[:6], obs.observed_px, ds.calibration)
    bad = obs.audio.copy()
    bad[3, 100] = np.nan
    with pytest.raises(ObservationError, match="1 NaN or infinite samples"):
        p.predict(bad, obs.observed_px, ds.calibration)
    with pytest.raises(ObservationError, match=r"observed_px must be \(65, 2\)"):
        p.predict(obs.audio, obs.observed_px[:60], ds.calibration)
    track = obs.observed_px.copy()
    track[10] = np.nan
    with pytest.raises(ObservationError, match="NaN or infinite rows"):
        p.predict(obs.audio, track, ds.calibration)
    with pytest.raises(ObservationError, match="sample_rate 44100"):
        p.predict(obs.audio, obs.observed_px, ds.calibration, sample_rate=44100)
    with pytest.raises(ObservationError, match="calibration must be"):
        p.predict(obs.audio, obs.observed_px, {"K": 1})
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        Predictor.load(tmp_path / "nope.pt")


def _run(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=600)


def test_train_cli_user_errors_exit_2(tiny_dataset, tmp_path):
    for args, msg in ((["--model", "b9"], "--model 'b9' is not valid"),
                      (["--model", "b3", "--config", "paper"], "--config paper exists for --model multimodal only"),
                      (["--model", "b3", "--config", "search"], "--config 'search' is not valid; choose default or "
                                                                "paper"),
                      (["--model", "b6", "--config", "paper"], "--config 'paper' is not valid for b6; choose default "
                                                               "or search"),
                      (["--model", "b3", "--epochs", "0"], "--epochs must be at least 1")):
        r = _run("perception.train", "--data", str(tiny_dataset), "--out", str(tmp_path / "x.pt"), *args)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    r = _run("perception.train", "--data", str(tmp_path / "none"), "--model", "b3", "--out", str(tmp_path / "x.pt"))
    assert r.returncode == 2 and "no such dataset folder" in r.stderr


def test_train_and_finetune_clis(tiny_dataset, tmp_path):
    ckpt = tmp_path / "b3.pt"
    r = _run("perception.train", "--data", str(tiny_dataset), "--model", "b3", "--out", str(ckpt), "--epochs", "2",
             "--no-progress")
    assert r.returncode == 0, r.stderr
    assert ckpt.is_file() and ckpt.with_suffix(".csv").read_text().count("\n") == 3   # header + 2 epochs
    report = tmp_path / "ft.json"
    r = _run("perception.finetune", "--data", str(tiny_dataset), "--checkpoint", str(ckpt), "--folds", "2",
             "--report", str(report), "--no-progress")
    assert r.returncode == 0, r.stderr
    import json

    rep = json.loads(report.read_text())
    assert rep["zero_shot"]["n"] == rep["fine_tuned"]["n"] == rep["shift_corrected"]["n"] == 10
    assert rep["zero_shot"]["tde_cm_mean"] != rep["fine_tuned"]["tde_cm_mean"]
    r = _run("perception.finetune", "--data", str(tiny_dataset), "--checkpoint", str(tmp_path / "none.pt"))
    assert r.returncode == 2 and "no such checkpoint file" in r.stderr
    r = _run("perception.finetune", "--data", str(tiny_dataset), "--checkpoint", str(ckpt), "--folds", "2",
             "--train-only", "decoder.nope", "--no-progress")
    assert r.returncode == 2 and "'decoder.nope' is not a module of the b3 network" in r.stderr


def test_an_ensemble_averages_its_members(tiny_dataset, tmp_path):
    """The ensemble's table-plane outputs are the mean of its members'; it survives a checkpoint round trip; the
    combine CLI refuses a non-network checkpoint."""
    from perception.models.networks import NetworkModel

    ds = ObservationDataset(tiny_dataset, "train")
    members = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        m = MultimodalModel(ref_xy=reference_point(ds.observed_px(), ds.calibration))
        fit(m, TrainData.load(ds, m, False), None, Recipe(epochs=1, batch_size=4, seed=seed), progress=False)
        members.append(m)
    ens = NetworkModel.ensemble(members)
    paths = [save_checkpoint(tmp_path / f"m{k}.pt", m) for k, m in enumerate(members)]
    r = _run("perception.ensemble", *map(str, paths), "--out", str(tmp_path / "ens.pt"))
    assert r.returncode == 0, r.stderr
    loaded = load_checkpoint(tmp_path / "ens.pt")
    assert "ensemble of 2" in loaded.describe()
    test = ObservationDataset(tiny_dataset, "test")
    obs = test.observation(0)
    mean_end = np.mean([m.predict(obs, test.calibration).end_xy_m for m in members], axis=0)
    np.testing.assert_allclose(ens.predict(obs, test.calibration).end_xy_m, mean_end, atol=1e-12)
    np.testing.assert_allclose(loaded.predict(obs, test.calibration).end_xy_m, mean_end, atol=1e-12)
    from perception.models.b1 import B1

    b1 = save_checkpoint(tmp_path / "b1.pt", B1())
    r = _run("perception.ensemble", str(paths[0]), str(b1), "--out", str(tmp_path / "bad.pt"))
    assert r.returncode == 2 and "only networks can be averaged" in r.stderr


def test_shift_correction_moves_each_fold_by_the_other_folds_mean_residual():
    from perception.finetune import shift_corrected

    truth = np.zeros((6, 2))
    before = np.array([[1.0, 0], [1, 0], [1, 0], [3, 0], [3, 0], [3, 0]])
    out = shift_corrected(before, truth, [np.array([0, 1, 2]), np.array([3, 4, 5])])
    np.testing.assert_allclose(out[:3], [[-2.0, 0]] * 3)     # moved by the other fold's mean residual, -3
    np.testing.assert_allclose(out[3:], [[2.0, 0]] * 3)      # by -1
    np.testing.assert_allclose(before[0], [1.0, 0])          # the input is kept


def test_the_recipes_momentum_is_adams_beta1(tiny_dataset, monkeypatch):
    """The paper trains with momentum 0.9 and fine-tunes with 0: Recipe.momentum reaches Adam as beta1."""
    seen = []

    class SpyAdam(torch.optim.Adam):
        def __init__(self, params, **kwargs):
            seen.append(kwargs["betas"])
            super().__init__(params, **kwargs)

    base = _one_epoch_multimodal(tiny_dataset)
    monkeypatch.setattr(torch.optim, "Adam", SpyAdam)
    data = TrainData.load(ObservationDataset(tiny_dataset, "train"), base, False)
    for momentum in (0.0, 0.9):
        fit(copy.deepcopy(base), data, None, Recipe(epochs=1, batch_size=4, momentum=momentum), progress=False)
    assert seen == [(0.0, 0.999), (0.9, 0.999)] and Recipe().momentum == Recipe.paper().momentum == 0.9


def test_fine_tuning_only_some_parts_leaves_the_others_as_they_were(tiny_dataset):
    from perception.finetune import fine_tune, trainable_parts

    base = _one_epoch_multimodal(tiny_dataset)
    assert {"audio", "track", "fusion", "decoder"} <= set(trainable_parts(base))
    data = TrainData.load(ObservationDataset(tiny_dataset, "train"), base, False)
    tuned = fine_tune(base, data, Recipe(epochs=1, batch_size=4, lr=1e-3, milestones=(), weight_decay=0.0,
                                         grad_clip=0.0), train_only=("decoder",))
    before, after = base.net.state_dict(), tuned.net.state_dict()
    moved = {name.split(".")[0] for name in before if not torch.equal(before[name], after[name])}
    assert moved == {"decoder"}
    assert all(p.requires_grad for p in tuned.net.parameters())       # nothing left frozen for later training
    # a module inside a part: only the decoder's output layer moves
    tuned = fine_tune(base, data, Recipe(epochs=1, batch_size=4, lr=1e-3, milestones=(), weight_decay=0.0,
                                         grad_clip=0.0), train_only=("decoder.mlp.5",))
    after = tuned.net.state_dict()
    assert {name for name in before if not torch.equal(before[name], after[name])} == \
        {"decoder.mlp.5.weight", "decoder.mlp.5.bias"}


def test_localisation_input_encodes_each_feature_piecewise_linearly_between_training_quantiles():
    from perception.models.networks import LocalisationInput

    F = LocalisationInput().n_features
    X = np.tile(np.arange(9.0)[:, None], (1, F))        # each feature 0..8: quartile edges 0, 2, 4, 6, 8
    X[:, 1] = 5.0                                         # a constant feature: every interval empty
    X[0, 2] = np.nan                                      # a missing value
    enc = LocalisationInput(bins=4)
    enc.fit(X, [f"f{k}" for k in range(F)])
    np.testing.assert_array_equal(enc.edges[0], [0, 2, 4, 6, 8])
    test = np.full((4, F), 3.0)
    test[:, 0] = [-1.0, 3.0, 6.0, 9.5]                    # below, inside the 2nd interval, on an edge, above
    test[0, 2] = np.nan
    Z = enc.standardise(test)
    assert Z.shape == (4, 6 * F) and enc.n_inputs == 6 * F
    ramps = Z[:, 2 * F:].reshape(4, F, 4)
    np.testing.assert_allclose(ramps[:, 0], [[0, 0, 0, 0], [1, 0.5, 0, 0], [1, 1, 1, 0], [1, 1, 1, 1]])
    np.testing.assert_array_equal(ramps[:, 1], np.zeros((4, 4)))   # 3 < 5: below the step of the constant feature
    np.testing.assert_array_equal(ramps[0, 2], np.zeros(4))        # missing: no encoding, and its flag is set
    assert Z[0, F + 2] == 1.0 and Z[0, 2] == 0.0
    np.testing.assert_allclose(Z[1, 0], (3.0 - 4.0) / np.std(np.arange(9.0)), rtol=1e-6)   # the z-score is kept
    counts = X.copy()
    counts[:, 3] = [1, 2, 2, 2, 2, 3, 3, 4, 5]            # a count: quartile edges 1, 2, 2, 3, 5 (one empty interval)
    enc_counts = LocalisationInput(bins=4)
    enc_counts.fit(counts, [f"f{k}" for k in range(F)])
    np.testing.assert_array_equal(enc_counts.edges[3], [1, 2, 2, 3, 5])
    probe = np.full((3, F), 3.0)
    probe[:, 3] = [2.0, 3.0, 4.0]
    np.testing.assert_allclose(enc_counts.standardise(probe)[:, 2 * F:].reshape(3, F, 4)[:, 3],
                               [[1, 0, 0, 0], [1, 1, 1, 0], [1, 1, 1, 0.5]])   # the empty interval: 1 above 2
    # a round trip keeps the encoding; a model saved before the encoding existed reads back without it
    again = LocalisationInput.from_dict(enc.to_dict())
    np.testing.assert_array_equal(again.standardise(test), Z)
    old = {k: v for k, v in enc.to_dict().items() if k not in ("bins", "edges")}
    assert LocalisationInput.from_dict(old).bins == 0 and LocalisationInput.from_dict(old).n_inputs == 2 * F
    assert LocalisationInput.from_dict(None).bins == LocalisationInput.DEFAULT_BINS
    with pytest.raises(ValueError, match="not fitted"):
        LocalisationInput(bins=4, mean=enc.mean, std=enc.std).standardise(test)
