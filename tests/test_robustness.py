"""perception.robustness: each perturbation against its definition (levels in dB, spectra, coherence, dead channels,
gain and phase within the drawn spec, offsets in samples, lost-frame fractions, track noise), seeding, the CLI's bad
input, and a small end-to-end run on the tiny dataset with the shipped checkpoints."""
from __future__ import annotations

import json
import math
import types
from pathlib import Path

import numpy as np
import pytest

from perception.robustness import perturbations as pt
from perception.robustness.perturbations import CONDITIONS, Recording

ROOT = Path(__file__).resolve().parents[1]
FS = 48000
# the Azure Kinect layout of rig.mic_array (40 mm radius), in an order whose centre microphone is channel 3
_RING = [(0.0, 0.04), (0.03464, 0.02), (0.03464, -0.02), (0.0, -0.04), (-0.03464, -0.02), (-0.03464, 0.02)]
MICS = np.array([[*xy, 0.04] for xy in _RING[:3]] + [[0.0, 0.0, 0.04]] + [[*xy, 0.04] for xy in _RING[3:]])


def _recording(n_samples=FS, seed=0, n_frames=90, n_detections=12) -> Recording:
    """Decaying 2 kHz bursts on a quiet floor (peak 0.05) and a wrist track of `n_detections` detections."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_samples) / FS
    audio = 1e-4 * rng.standard_normal((7, n_samples))
    for onset in (0.2, 0.45):
        env = np.where(t >= onset, np.exp(-(t - onset) / 0.01), 0.0)
        audio += (0.05 if onset == 0.2 else 0.02) * env * np.sin(2 * np.pi * 2000 * (t - onset))
    track = np.full((n_frames, 2), np.nan)
    start = 10
    k = np.arange(n_detections)
    track[start:start + n_detections] = np.column_stack([160 + 4.0 * k, 120 - 3.0 * k + 0.2 * k ** 2])
    return Recording(audio.astype(np.float32), track)


def _db_below_peak(clean: Recording, out: Recording) -> np.ndarray:
    added = out.audio.astype(np.float64) - clean.audio
    return 20 * np.log10(pt.impact_peak(clean.audio) / np.sqrt(np.mean(added ** 2, axis=1)))


# --- audio ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("level", pt.NOISE_LEVELS_DB)
def test_white_and_room_noise_are_at_their_level_below_the_impact_peak(level):
    rec = _recording()
    assert pt.impact_peak(rec.audio) == pytest.approx(float(np.abs(rec.audio).max()))
    for fn in (lambda r, g: pt.white_noise(r, g, level), lambda r, g: pt.room_noise(r, g, level, MICS)):
        out, info = fn(rec, np.random.default_rng(1))
        assert info["clipped_samples"] == 0
        np.testing.assert_allclose(_db_below_peak(rec, out), level, atol=0.01)     # per channel, to 0.01 dB


def _band_power(x: np.ndarray, lo: float, hi: float) -> float:
    spec = np.abs(np.fft.rfft(x, axis=-1)) ** 2
    f = np.fft.rfftfreq(x.shape[-1], 1 / FS)
    return float(spec[..., (f >= lo) & (f < hi)].sum())


def test_white_noise_is_flat_and_room_noise_falls_5_db_per_octave():
    silent = Recording(np.zeros((7, 3 * FS), np.float32) + np.float32(0.05) * (np.arange(3 * FS) == 100),
                       _recording().wrist_track_px)
    white, _ = pt.white_noise(silent, np.random.default_rng(2), 40)
    room, _ = pt.room_noise(silent, np.random.default_rng(2), 40, MICS)
    w = white.audio.astype(np.float64) - silent.audio
    r = room.audio.astype(np.float64) - silent.audio
    assert _band_power(w, 1000, 2000) / _band_power(w, 10000, 11000) == pytest.approx(1.0, rel=0.05)
    for f0 in (125, 250, 500, 1000, 2000, 4000):            # octave bands: 5 dB less per octave
        drop = 10 * math.log10(_band_power(r, f0, 2 * f0) / _band_power(r, 2 * f0, 4 * f0))
        assert drop == pytest.approx(5.0, abs=0.3), f0
    assert _band_power(r, 0, 19) < 1e-6 * _band_power(r, 20, 63)                   # nothing below 20 Hz


def test_room_noise_has_the_diffuse_field_coherence_of_the_array():
    n = 64
    mix = pt.diffuse_mixing(MICS, 2 * (n - 1))
    f = np.fft.rfftfreq(2 * (n - 1), 1 / FS)
    d = np.linalg.norm(MICS[:, None] - MICS[None], axis=-1)
    expected = np.sin(2 * np.pi * f[:, None, None] * d / 343.0) / (2 * np.pi * f[:, None, None] * d / 343.0 + 1e-300)
    expected = np.where(d[None] == 0, 1.0, expected)
    expected[0] = 1.0
    np.testing.assert_allclose(mix @ np.swapaxes(mix, 1, 2), expected, atol=1e-9)
    # and in a drawn clip: the centre (3) and the first ring microphone (0), 40 mm apart, around 1 kHz
    silent = Recording(np.full((7, 3 * FS), 1e-3, np.float32), _recording().wrist_track_px)
    room, _ = pt.room_noise(silent, np.random.default_rng(3), 20, MICS)
    x = room.audio.astype(np.float64) - silent.audio
    seg = x[:, : (x.shape[1] // 1024) * 1024].reshape(7, -1, 1024) * np.hanning(1024)
    spec = np.fft.rfft(seg, axis=-1)
    fs = np.fft.rfftfreq(1024, 1 / FS)
    band = (fs >= 800) & (fs <= 1200)
    sxy = np.mean(spec[3] * np.conj(spec[0]), axis=0)[band]
    coh = np.real(sxy) / np.sqrt(np.mean(np.abs(spec[3]) ** 2, axis=0)[band] * np.mean(np.abs(spec[0]) ** 2,
                                                                                       axis=0)[band])
    assert float(coh.mean()) == pytest.approx(float(np.mean(np.sinc(2 * fs[band] * 0.04 / 343.0))), abs=0.05)
    white, _ = pt.white_noise(silent, np.random.default_rng(3), 20)
    wspec = np.fft.rfft((white.audio.astype(np.float64) - silent.audio)[:, :seg.shape[1] * 1024]
                        .reshape(7, -1, 1024) * np.hanning(1024), axis=-1)
    wc = np.real(np.mean(wspec[3] * np.conj(wspec[0]), axis=0)[band])
    assert abs(float(wc.mean())) / float(np.mean(np.abs(wspec[3]) ** 2, axis=0)[band].mean()) < 0.05


def test_dead_microphones_are_zeros_and_found_from_the_positions():
    rec = _recording()
    calib = types.SimpleNamespace(mic_positions_m=MICS + np.array([0.45, -0.35, 0.0]))
    assert pt.centre_channel(calib) == 3 and pt.ring_channel(calib) == 0
    assert pt.centre_channel(None) == 0 and pt.ring_channel(None) == 1
    for cond, ch in (("dead_mic_centre", 3), ("dead_mic_ring", 0)):
        out, info = CONDITIONS[cond].apply(rec, calib, 7)
        assert info["channel"] == ch and np.all(out.audio[ch] == 0.0)
        others = [c for c in range(7) if c != ch]
        np.testing.assert_array_equal(out.audio[others], rec.audio[others])
    with pytest.raises(pt.PerturbationError, match="channel 7"):
        pt.dead_channel(rec, 7)


@pytest.mark.parametrize("times", [1, 3])
def test_gain_and_phase_mismatch_within_the_drawn_spec(times):
    t = np.arange(FS) / FS
    tone = np.tile(0.1 * np.sin(2 * np.pi * 1000 * t), (7, 1)).astype(np.float32)
    rec = Recording(tone, _recording().wrist_track_px)
    out, info = CONDITIONS[f"mic_mismatch_{times}x"].apply(rec, None, 11)
    assert np.all(np.abs(info["gain_db"]) <= times * 1.0) and np.all(np.abs(info["phase_deg_at_1khz"]) <= times * 2.0)
    assert np.ptp(info["gain_db"]) > 0.5 * times and np.ptp(info["phase_deg_at_1khz"]) > 1.0 * times   # drawn, used
    core = slice(FS // 10, FS - FS // 10)                                     # away from the clip's ends
    ref = np.exp(-2j * np.pi * 1000 * t[core])
    z_in = (rec.audio[:, core] * ref).mean(axis=1)
    z_out = (out.audio[:, core].astype(np.float64) * ref).mean(axis=1)
    np.testing.assert_allclose(20 * np.log10(np.abs(z_out / z_in)), info["gain_db"], atol=0.01)
    lag_deg = -np.degrees(np.angle(z_out / z_in))                               # a delay lags the phase
    np.testing.assert_allclose(lag_deg, info["phase_deg_at_1khz"], atol=0.05)


@pytest.mark.parametrize("ms", [20, -20])
def test_audio_video_offset_shifts_by_whole_samples(ms):
    rec = _recording()
    out, info = CONDITIONS[f"av_offset_{ms:+d}ms"].apply(rec, None, 1)
    k = 960
    assert info["offset_samples"] == (k if ms > 0 else -k) and out.audio.shape == rec.audio.shape
    if ms > 0:
        np.testing.assert_array_equal(out.audio[:, k:], rec.audio[:, :-k])
    else:
        np.testing.assert_array_equal(out.audio[:, :-k], rec.audio[:, k:])
    np.testing.assert_array_equal(out.wrist_track_px, rec.wrist_track_px)


# --- track ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("pct", [10, 30])
def test_lost_frames_are_the_stated_fraction_of_the_detections(pct):
    rec = _recording(n_frames=300, n_detections=150)
    out, info = CONDITIONS[f"frames_lost_{pct}pct"].apply(rec, None, 5)
    lost = rec.detections & ~out.detections
    assert int(lost.sum()) == round(pct / 100 * 150) and not np.any(out.detections & ~rec.detections)
    np.testing.assert_array_equal(np.flatnonzero(lost), info["lost_frames"])
    kept = rec.wrist_track_px[out.detections]
    np.testing.assert_array_equal(out.observation().observed_px, kept[-65:])      # the tracker's output, rebuilt
    assert pt.lose_frames(_recording(n_detections=1), np.random.default_rng(0), 1.0)[0].detections.sum() == 1


@pytest.mark.parametrize("px", [1, 3])
def test_track_noise_has_the_stated_standard_deviation(px):
    rec = _recording(n_frames=3000, n_detections=2500)
    out, _ = CONDITIONS[f"track_noise_{px}px"].apply(rec, None, 9)
    np.testing.assert_array_equal(out.detections, rec.detections)
    d = (out.wrist_track_px - rec.wrist_track_px)[rec.detections]
    assert d.std(axis=0) == pytest.approx([px, px], rel=0.04) and np.abs(d.mean(axis=0)).max() < 0.1 * px


def test_the_cut_track_keeps_the_first_half_of_the_detections():
    rec = _recording(n_detections=13)
    out, info = CONDITIONS["track_cut_half"].apply(rec, None, 0)
    idx = np.flatnonzero(rec.detections)
    assert info["kept"] == 7 and out.detections.sum() == 7 and np.all(out.detections[idx[:7]])
    obs = out.observation().observed_px
    np.testing.assert_array_equal(obs[-1], rec.wrist_track_px[idx[6]])
    np.testing.assert_array_equal(obs[-7:], rec.wrist_track_px[idx[:7]])
    assert np.all(obs[:-7] == obs[-7])                                              # front-padded with the first


# --- seeds, names -----------------------------------------------------------------------------------------------------
def test_perturbations_are_seeded_per_condition_and_drop():
    rec = _recording()
    calib = types.SimpleNamespace(mic_positions_m=MICS)
    for name in ("white_noise_30dB", "room_noise_30dB", "mic_mismatch_3x", "frames_lost_30pct", "track_noise_3px"):
        a, _ = CONDITIONS[name].apply(rec, calib, 1234)
        CONDITIONS["white_noise_10dB"].apply(rec, calib, 99)                       # other draws between: no effect
        b, _ = CONDITIONS[name].apply(rec, calib, 1234)
        c, _ = CONDITIONS[name].apply(rec, calib, 1235)
        np.testing.assert_array_equal(a.audio, b.audio)
        np.testing.assert_array_equal(a.wrist_track_px, b.wrist_track_px)
        assert not (np.array_equal(a.audio, c.audio) and np.array_equal(a.wrist_track_px, c.wrist_track_px, True))
    assert pt.drop_rng("x", 1).integers(1 << 30) != pt.drop_rng("y", 1).integers(1 << 30)


def test_the_cli_lists_exactly_the_built_in_conditions():
    from perception.robustness.__main__ import CONDITION_NAMES

    assert list(CONDITION_NAMES) == list(CONDITIONS) and CONDITION_NAMES[0] == "clean"


def test_perturbation_modules_do_not_import_the_simulator():
    import ast

    for f in (ROOT / "perception" / "robustness").glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.split(".")[0] in ("sim", "pybullet", "datagen") for n in names), (f, names)


# --- the CLI ------------------------------------------------------------------------------------------------------
def _main(args):
    from perception.robustness.__main__ import main

    return main(args)


def _bad(args, capsys, match):
    try:
        rc = _main(args)
    except SystemExit as exc:                   # argparse's errors (rig.cli.Parser: one line, status 2)
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err


def test_cli_bad_input(tiny_dataset, tmp_path, capsys):
    ck = str(ROOT / "checkpoints")
    data = str(tiny_dataset)
    _bad(["--data", str(tmp_path / "nope"), "--checkpoints", ck], capsys, "no such folder")
    _bad(["--data", data, "--checkpoints", str(tmp_path / "nope")], capsys, "--checkpoints")
    _bad(["--data", data, "--checkpoints", ck, "--conditions", "white_noise_45dB"], capsys,
         "unknown 'white_noise_45dB'; valid: clean, white_noise_60dB")
    _bad(["--data", data, "--checkpoints", ck, "--models", "b9", "--count", "1", "--quiet"], capsys,
         "no checkpoint for b9")
    _bad(["--data", data, "--checkpoints", ck, "--shift", "room"], capsys, "expected NAME=DIR")
    _bad(["--data", data, "--checkpoints", ck, "--shift", "clean=" + data], capsys, "already a condition")
    _bad(["--data", data, "--checkpoints", ck, "--shift", "room=" + str(tmp_path / "x")], capsys, "no such folder")
    _bad(["--data", data, "--checkpoints", ck, "--report", str(tmp_path / "r.txt")], capsys, "must end in .json")
    _bad(["--data", str(tmp_path), "--checkpoints", ck, "--count", "1"], capsys, str(tmp_path))   # not a dataset
    _bad(["--data", data, "--checkpoints", ck, "--count", "0"], capsys, "positive integer")
    assert not list(tmp_path.glob("*.json")) and not list(tmp_path.glob("*.md"))


def test_end_to_end_on_the_tiny_dataset(tiny_dataset, tmp_path, capsys):
    from perception.data.observation import ObservationDataset
    from perception.evaluate import find_checkpoints, load_models
    from perception.learning.metrics import displacement_error_cm

    report, md = tmp_path / "out" / "r.json", tmp_path / "out" / "r.md"
    args = ["--data", str(tiny_dataset), "--checkpoints", str(ROOT / "checkpoints"), "--models", "multimodal", "b3",
            "b6", "--count", "4", "--conditions", "white_noise_20dB", "dead_mic_ring", "track_cut_half",
            "--shift", f"again={tiny_dataset}", "--report", str(report), "--markdown", str(md), "--quiet"]
    assert _main(args) == 0
    rep = json.loads(report.read_text())
    assert list(rep["conditions"]) == ["clean", "white_noise_20dB", "dead_mic_ring", "track_cut_half", "again"]
    assert rep["models"] == ["multimodal", "b3", "b6"] and rep["count"] == 4
    for row in rep["conditions"].values():
        for name, e in row["models"].items():
            assert e["n_drops"] == 4 and e["n_answered"] + e["n_refused"] == 4
            assert sum(e["refusals"].values()) == e["n_refused"]
            assert 0.0 <= e["task_success_rate"] <= e["n_answered"] / 4
    c = rep["conditions"]
    # the clean row is the models' own answers on the first 4 drops
    ds = ObservationDataset(tiny_dataset)
    models = load_models(find_checkpoints(ROOT / "checkpoints"), ["b3"])
    preds = models["b3"].predict_batch([ds.observation(i) for i in range(4)], ds.calibration)
    err = displacement_error_cm(np.array([p.end_xy_m for p in preds]), ds.end_xy_m()[:4])
    assert c["clean"]["models"]["b3"]["tde_cm_mean"] == pytest.approx(err.mean(), rel=1e-9)
    # b3 sees no audio: audio faults leave it as it was; the cut track changes it; the shift to the same set is clean
    for row in ("white_noise_20dB", "dead_mic_ring"):
        assert c[row]["models"]["b3"]["tde_cm_mean"] == c["clean"]["models"]["b3"]["tde_cm_mean"]
    assert c["track_cut_half"]["models"]["b3"]["tde_cm_mean"] != c["clean"]["models"]["b3"]["tde_cm_mean"]
    assert c["white_noise_20dB"]["models"]["multimodal"] != c["clean"]["models"]["multimodal"]
    assert c["again"]["models"] == c["clean"]["models"] and c["again"]["kind"] == "shift"
    text = md.read_text()
    assert "| white_noise_20dB |" in text and "| again |" in text and text in capsys.readouterr().out
    # a rerun gives the same report (seeded perturbations)
    assert _main(args) == 0 and json.loads(report.read_text()) == rep


def test_split_perturbs_only_that_split(tiny_dataset, tmp_path):
    """`--split val` scores exactly the val drops (the clean row equals the model's own answers on them)."""
    from perception.data.observation import ObservationDataset
    from perception.evaluate import find_checkpoints, load_models
    from perception.learning.metrics import displacement_error_cm

    report = tmp_path / "r.json"
    assert _main(["--data", str(tiny_dataset), "--checkpoints", str(ROOT / "checkpoints"), "--models", "b3",
                  "--split", "val", "--conditions", "clean", "--report", str(report), "--quiet"]) == 0
    rep = json.loads(report.read_text())
    val = ObservationDataset(tiny_dataset, "val")
    assert rep["split"] == "val" and rep["count"] == len(val) < len(ObservationDataset(tiny_dataset))
    model = load_models(find_checkpoints(ROOT / "checkpoints"), ["b3"])["b3"]
    preds = model.predict_batch([val.observation(i) for i in range(len(val))], val.calibration)
    err = displacement_error_cm(np.array([p.end_xy_m for p in preds]), val.end_xy_m())
    assert rep["conditions"]["clean"]["models"]["b3"]["tde_cm_mean"] == pytest.approx(err.mean(), rel=1e-9)
