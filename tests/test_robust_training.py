"""Robust training (issue 14 item 3): augmentation with the robustness perturbations, modality dropout, the
sensor-quality inputs, and that every shipped checkpoint still predicts as before they existed."""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from perception.data.observation import Observation, ObservationDataset
from perception.learning import augment as aug
from perception.learning.training import Recipe, TrainData, fit, reference_point
from perception.models import quality as mq
from perception.models.networks import MultimodalModel
from perception.robustness import perturbations as pt

FIXTURE = Path(__file__).parent / "fixtures" / "shipped_predictions.json"


def _recording(tiny_dataset, i=0):
    ds = ObservationDataset(tiny_dataset)
    return pt.recording_of(ds.drop(i)), ds


# --- augmentation ---------------------------------------------------------------------------------------------------
def test_augmentation_draws_are_seeded_and_reproducible(tiny_dataset):
    rec, ds = _recording(tiny_dataset)
    cfg = aug.AugmentConfig(p_noise=1.0, p_dead=0.5, p_mismatch=0.5, p_lost=0.5, p_track_noise=0.5, p_cut=0.5)
    pos = ds.calibration.mic_positions_m
    a, ia = aug.augment_recording(rec, aug.variant_rng(cfg, 70000, 1), cfg, pos)
    b, ib = aug.augment_recording(rec, aug.variant_rng(cfg, 70000, 1), cfg, pos)
    np.testing.assert_array_equal(a.audio, b.audio)
    np.testing.assert_array_equal(a.wrist_track_px, b.wrist_track_px)
    assert ia.keys() == ib.keys() and ia["noise_db"] == ib["noise_db"]
    others = [aug.augment_recording(rec, aug.variant_rng(cfg, s, k), cfg, pos)[1]["noise_db"]
              for s, k in ((70000, 2), (70001, 1))]
    other_seed = aug.augment_recording(rec, aug.variant_rng(aug.AugmentConfig(seed=1, p_noise=1.0), 70000, 1),
                                       cfg, pos)[1]["noise_db"]
    assert len({ia["noise_db"], *others, other_seed}) == 4      # another variant, drop or seed draws anew
    # The draws follow the configured probabilities and ranges (binomial tolerance over 400 variants).
    infos = [aug.augment_recording(rec, aug.variant_rng(cfg, 70000, k), cfg, None)[1] for k in range(400)]
    for key, p in (("dead_channel", 0.5), ("cut_fraction", 0.5), ("noise_db", 1.0)):
        n = sum(key in i for i in infos)
        assert abs(n - 400 * p) <= 4 * np.sqrt(400 * p * (1 - p)) + 1e-9, (key, n)
    levels = np.array([i["noise_db"] for i in infos])
    assert levels.min() >= 10.0 and levels.max() <= 60.0 and np.ptp(levels) > 40.0
    assert {i["noise_kind"] for i in infos} == {"white", "room"}


@pytest.mark.parametrize("kind", ["white", "room"])
def test_the_added_noise_is_at_the_drawn_level(tiny_dataset, kind):
    """20 log10(impact peak / rms of what was added) on every channel equals the drawn level to 0.1 dB."""
    rec, ds = _recording(tiny_dataset)
    cfg = aug.AugmentConfig(p_noise=1.0, noise_kinds=(kind,), p_dead=0, p_mismatch=0, p_lost=0, p_track_noise=0,
                            p_cut=0)
    peak = pt.impact_peak(rec.audio)
    for k in range(4):
        out, info = aug.augment_recording(rec, aug.variant_rng(cfg, 70000, k), cfg, ds.calibration.mic_positions_m)
        added = out.audio.astype(np.float64) - rec.audio.astype(np.float64)
        assert not np.any(np.abs(out.audio) >= 1.0)          # nothing clipped: the sum is the added noise
        level = 20 * np.log10(peak / np.sqrt(np.mean(added ** 2, axis=1)))
        np.testing.assert_allclose(level, info["noise_db"], atol=0.1)
        np.testing.assert_array_equal(out.wrist_track_px, rec.wrist_track_px)


def test_augment_config_refuses_bad_settings():
    with pytest.raises(aug.AugmentError, match="p_cut must be a probability"):
        aug.AugmentConfig(p_cut=1.5)
    with pytest.raises(aug.AugmentError, match="choose from white, room"):
        aug.AugmentConfig(noise_kinds=("pink",))
    with pytest.raises(aug.AugmentError, match="unknown augmentation settings"):
        aug.AugmentConfig.from_dict({"variants": 2, "bogus": 1})
    with pytest.raises(ValueError, match="modality_dropout must be a probability"):
        Recipe(modality_dropout=1.0)
    assert aug.AugmentConfig.from_dict(aug.AugmentConfig(variants=3).to_dict()) == aug.AugmentConfig(variants=3)


# --- modality dropout -----------------------------------------------------------------------------------------------
def _fitted_multimodal(tiny_dataset, quality=True):
    ds = ObservationDataset(tiny_dataset, "train")
    torch.manual_seed(0)
    model = MultimodalModel(ref_xy=reference_point(ds.observed_px(), ds.calibration), quality=quality,
                            net_kwargs={"width": 64, "fusion": 64})
    data = TrainData.load(ds, model, False)
    model.localisation.fit(data.localisation, data.localisation_names)
    return model, data


def test_modality_dropout_replaces_exactly_the_audio_inputs(tiny_dataset):
    model, data = _fitted_multimodal(tiny_dataset)
    idx = np.arange(len(data))
    mask = np.zeros(len(data), dtype=bool)
    mask[[1, 4, 5]] = True
    audio, obs, loc, q = data.batch(idx)
    a2, l2, q2 = model.without_audio(mask, audio, loc, q)
    before = model.make_inputs(audio, obs, data.calibration, loc, q)
    after = model.make_inputs(a2, obs, data.calibration, l2, q2)
    assert torch.equal(before[1], after[1])                                       # the track: untouched
    assert not after[0][mask].any() and before[0][mask].any()                    # audio (+ its SRP): zero
    d = audio.shape[-1]
    assert torch.equal(before[0][~mask][..., :d], after[0][~mask][..., :d])
    # The steered response of the kept rows is the same product over fewer rows: equal within its rounding.
    from perception.models import inputs as mi
    from tests.tolerances import assert_within_rounding, summation_bound

    (w,) = mi._SRP_CACHE.values()
    g = np.abs(audio[~mask].astype(np.float32))[..., :w.shape[0]]
    assert_within_rounding(after[0][~mask][..., d:].numpy(), before[0][~mask][..., d:].numpy(),
                           summation_bound(w.shape[0], g @ np.abs(w)), "steered response")
    silent = model.localisation.standardise(np.full((1, loc.shape[1]), np.nan))[0]
    assert torch.equal(before[2][~mask], after[2][~mask])
    np.testing.assert_array_equal(after[2][mask].numpy(), np.broadcast_to(silent, (3, len(silent))))
    assert torch.equal(before[3][~mask], after[3][~mask])
    np.testing.assert_allclose(after[3][mask][:, :2].numpy(), [[0.0, 1.0]] * 3)   # SNR 0 dB, 7 of 7 dead
    assert torch.equal(before[3][:, 2:], after[3][:, 2:])                        # the track-cut part stays
    # What a silent recording gives is that encoding.
    zero = np.zeros((7, 48000), dtype=np.float32)
    np.testing.assert_array_equal(mq.audio_quality(zero), mq.SILENT_AUDIO_QUALITY)
    np.testing.assert_array_equal(audio[0] * 0, a2[1])


def test_modality_dropout_hides_the_requested_fraction_during_fit(tiny_dataset, monkeypatch):
    model, data = _fitted_multimodal(tiny_dataset, quality=False)
    masks = []
    original = model.without_audio

    def recording(mask, *arrays):
        masks.append(np.asarray(mask).copy())
        return original(mask, *arrays)

    monkeypatch.setattr(model, "without_audio", recording)
    p = 0.3
    fit(model, data, None, Recipe(epochs=40, batch_size=4, modality_dropout=p), progress=False, log=lambda *_: None)
    m = np.concatenate(masks)
    assert len(m) == 40 * len(data)
    assert abs(m.sum() - p * len(m)) <= 4 * np.sqrt(len(m) * p * (1 - p)), (m.sum(), len(m))


# --- quality inputs -------------------------------------------------------------------------------------------------
def _synthetic_clip(noise_rms: float, peak: float = 0.3, seed: int = 0) -> np.ndarray:
    """(7, 144000) three decaying 4 kHz bursts of peak `peak` plus white noise of rms `noise_rms`."""
    rng = np.random.default_rng(seed)
    t = np.arange(144000) / 48000
    s = np.zeros_like(t)
    for t0 in (0.8, 1.1, 1.3):
        dt = np.clip(t - t0, 0, None)
        s += np.where(t >= t0, np.sin(2 * np.pi * 4000 * dt) * np.exp(-dt / 0.004), 0.0)
    s *= peak / np.abs(s).max()
    return (s[None] + noise_rms * rng.standard_normal((7, len(t)))).astype(np.float32)


def test_audio_quality_falls_with_the_noise_and_reads_the_snr():
    levels = [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2]
    snr = [mq.audio_quality(_synthetic_clip(r))[0] for r in levels]
    assert all(a > b for a, b in itertools.pairwise(snr)), snr
    for r, v in zip(levels, snr):
        # The floor is the 10th-percentile 10 ms frame rms: the noise rms within 0.5 dB (480-sample frames: the
        # frame rms spreads by 1 / sqrt(960) = 3 %, its 10th percentile lies 0.36 dB below the rms).
        peaks = np.abs(_synthetic_clip(r)).max(axis=1)
        assert abs(v - np.median(20 * np.log10(peaks / r))) < 0.5, (r, v)
    clip = _synthetic_clip(1e-3)
    clip[2] = 0.0
    clip[5] = 0.0
    q = mq.audio_quality(clip)
    assert q[1] == 2 and abs(q[0] - snr[2]) < 0.5
    assert np.isfinite(mq.audio_quality(np.zeros((7, 30), dtype=np.float32))).all()


def test_track_cut_flag(tiny_dataset):
    ds = ObservationDataset(tiny_dataset)
    calib = ds.calibration
    full = mq.track_quality(ds.observed_px(), calib)
    assert not full[:, 0].any(), full                          # every full track ends at the view's border
    cut = np.stack([pt.cut_track(pt.recording_of(ds.drop(i)), 0.3)[0].observation().observed_px
                    for i in range(len(ds))])
    flags = mq.track_quality(cut, calib)[:, 0]
    assert flags.mean() >= 0.8, flags
    # Geometry: a track ending at the image centre is cut; one ending 5 px from the border is not.
    w, h = calib.wrist_camera.intrinsics.width, calib.wrist_camera.intrinsics.height
    centre = np.tile([w / 2, h / 2], (1, 65, 1))
    edge = np.tile([w / 2, h - 5.0], (1, 65, 1))
    np.testing.assert_allclose(mq.track_quality(np.concatenate([centre, edge]), calib), [[1, h / 2], [0, 5.0]])
    # the quality vector of one observation is the batch's row
    o = ds.observation(0)
    np.testing.assert_allclose(mq.quality_vector(o, calib),
                               mq.quality_array(mq.audio_quality(o.audio)[None], o.observed_px[None], calib)[0])


# --- old checkpoints, the full option set ---------------------------------------------------------------------------
def test_shipped_checkpoints_predict_as_before_the_options(tiny_dataset):
    """Predictions of the shipped ideal-sensor networks (`checkpoints/ideal/`, the checkpoints shipped before the
    options) on the tiny dataset equal those the code before the robust-training options gave
    (tests/fixtures/shipped_predictions.json, written by that code), to 1 um.

    Where the tiny dataset's drops are no longer those the fixture was written from (a simulator edit, or newer
    numeric libraries: on 2026-12-21 the same code gave drops whose checksums differ, and predictions that moved by
    at most 59 um, B4's), the bound is 0.5 mm: still far below what a change of the models' inputs or code moves
    (centimetres)."""
    from perception.data.feature_cache import stored_checksum
    from perception.learning.checkpoint import load_checkpoint, shipped_checkpoint

    ref = json.loads(FIXTURE.read_text())
    ds = ObservationDataset(tiny_dataset)
    assert [int(s) for s in ds.seeds] == ref["seeds"]
    same_drops = [stored_checksum(ds.subset.drop_path(s)) for s in ds.seeds] == ref["checksums"]
    tolerance_m = 1e-6 if same_drops else 5e-4
    obs = [ds.observation(i) for i in range(len(ds))]
    for name, ends in ref["end_xy_m"].items():
        model = load_checkpoint(shipped_checkpoint(f"ideal/{name}"))
        assert getattr(model, "quality", False) is False
        got = np.array([p.end_xy_m for p in model.predict_batch(obs, ds.calibration)])
        np.testing.assert_allclose(got, np.array(ends), atol=tolerance_m, err_msg=name)


def test_training_with_every_option_completes_and_round_trips(tiny_dataset, tmp_path):
    from perception.learning.checkpoint import load_checkpoint
    from perception.train import main

    out = tmp_path / "robust.pt"
    rc = main(["--data", str(tiny_dataset), "--model", "multimodal", "--out", str(out), "--epochs", "2",
               "--augment", "--augment-variants", "2", "--modality-dropout", "0.3", "--quality-inputs",
               "--threads", "1", "--no-progress"])
    assert rc == 0
    model = load_checkpoint(out)
    assert model.quality is True and model.net.n_quality == mq.N_QUALITY
    recipe = model.training["recipe"]
    assert recipe["modality_dropout"] == 0.3 and recipe["augment"]["variants"] == 2
    assert Recipe(**{k: tuple(v) if k == "milestones" else v for k, v in recipe.items()}).augment_config() == \
        aug.AugmentConfig(variants=2)
    test = ObservationDataset(tiny_dataset, "test")
    obs = [test.observation(i) for i in range(len(test))]
    rec = pt.recording_of(test.drop(0))
    obs.append(pt.cut_track(pt.white_noise(rec, np.random.default_rng(0), 20.0)[0], 0.5)[0].observation())
    obs.append(Observation(np.zeros((7, 48000), dtype=np.float32), obs[0].observed_px))
    again = load_checkpoint(out)
    for a, b in zip(model.predict_batch(obs, test.calibration), again.predict_batch(obs, test.calibration)):
        np.testing.assert_allclose(a.end_xy_m, b.end_xy_m, atol=1e-12)
    # fine-tuning rebuilds the same inputs (the quality rows among them)
    from perception.finetune import main as finetune_main

    report = tmp_path / "ft.json"
    assert finetune_main(["--data", str(tiny_dataset), "--checkpoint", str(out), "--folds", "2", "--report",
                          str(report), "--no-progress"]) == 0
    assert json.loads(report.read_text())["fine_tuned"]["n"] == 10
    # the augmented variants were cached: a second load reads them
    from perception.learning.augment import dataset_variants

    train = ObservationDataset(tiny_dataset, "train")
    v1 = dataset_variants(train, model, aug.AugmentConfig(variants=2), progress=False)
    assert v1.observed_px.shape == (len(train), 2, 65, 2) and v1.audio.shape[:2] == (len(train), 2)


def test_train_cli_refuses_bad_robust_options(tiny_dataset, tmp_path, capsys):
    from perception.train import main

    base = ["--data", str(tiny_dataset), "--out", str(tmp_path / "x.pt")]
    for args, msg in ((["--model", "b3", "--modality-dropout", "0.2"], "--modality-dropout needs a model"),
                      (["--model", "multimodal", "--modality-dropout", "1"], "--modality-dropout must be"),
                      (["--model", "b4", "--quality-inputs"], "--quality-inputs exists for"),
                      (["--model", "b6", "--augment"], "not b6"),
                      (["--model", "b3", "--augment", "--augment-variants", "0"], "--augment-variants must be")):
        assert main(base + args) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err


def test_b5_reads_the_quality_inputs_when_trained_with_them(tiny_dataset, tmp_path):
    """B5 gets the multimodal model's sensor-quality inputs as an option (a baseline tuned as honestly): trained
    with them, it round-trips and its output moves when only the quality inputs change."""
    import torch

    from perception.learning.checkpoint import load_checkpoint, shipped_checkpoint
    from perception.models.quality import audio_quality
    from perception.train import main

    out = tmp_path / "b5q.pt"
    assert main(["--data", str(tiny_dataset), "--model", "b5", "--out", str(out), "--epochs", "2", "--augment",
                 "--augment-variants", "2", "--quality-inputs", "--threads", "1", "--no-progress"]) == 0
    model = load_checkpoint(out)
    assert model.quality is True and model.net.n_quality == mq.N_QUALITY
    test = ObservationDataset(tiny_dataset, "test")
    obs = [test.observation(i) for i in range(len(test))]
    again = load_checkpoint(out)
    for a, b in zip(model.predict_batch(obs, test.calibration), again.predict_batch(obs, test.calibration)):
        np.testing.assert_allclose(a.end_xy_m, b.end_xy_m, atol=1e-12)
    o = obs[0]
    feat = model.audio_feature(o)[None]
    aq = audio_quality(o.audio, o.sample_rate)[None]
    inputs = model.make_inputs(feat, o.observed_px[None], test.calibration, audio_quality=aq)
    silent = model.make_inputs(feat, o.observed_px[None], test.calibration,
                               audio_quality=np.asarray(mq.SILENT_AUDIO_QUALITY, dtype=float)[None])
    assert len(inputs) == 3 and not torch.equal(inputs[2], silent[2])
    with torch.no_grad():
        moved = (model.net(*inputs) - model.net(*silent)).abs().max()
    assert float(moved) > 1e-5
    assert load_checkpoint(shipped_checkpoint("ideal/b5")).net.n_quality == 0        # trained before the option
    assert load_checkpoint(shipped_checkpoint("b5")).net.n_quality == mq.N_QUALITY   # chosen on SR val, 2026-12-22
