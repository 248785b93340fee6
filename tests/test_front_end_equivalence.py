"""The fast audio front end (windowed and shared high-pass filtering, batched GCC-PHAT, inverse DFTs at the searched
lags only) gives the features of the straightforward whole-clip computation it replaced, so the shipped checkpoints
and the feature caches stay valid: the impacts' onsets, peaks and levels identical, their delays, strengths and
energies within rounding; the GCC-PHAT frames within float32 rounding (crop start and levels identical).

The references below filter the whole 7-channel clip with scipy's sosfiltfilt / sosfilt and follow the features'
definitions step by step (perception.audio.localisation, perception.audio.gcc module docstrings)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.fft
from scipy import signal
from scipy.ndimage import uniform_filter1d

from perception.audio.features import PeakPickerConfig, detect_bounce_peaks
from perception.audio.gcc import GccConfig, gcc_features, onset_sample
from perception.audio.highpass import HighpassedClip
from perception.audio.localisation import PAIRS, LocaliserConfig, localise_impacts

FS = 48000
DATA_S = Path(__file__).resolve().parents[1] / "data" / "S"


# --- references: the whole clip, step by step ---------------------------------------------------------------------
def _sos(corner_hz: float, fs: float) -> np.ndarray:
    return signal.butter(4, corner_hz, "highpass", fs=fs, output="sos")


def _ref_peaks(audio: np.ndarray, fs: float, cfg: PeakPickerConfig) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(audio, dtype=np.float64).mean(axis=0)
    if 0.0 < cfg.highpass_hz < fs / 2:
        x = signal.sosfiltfilt(_sos(cfg.highpass_hz, fs), x)
    win, hop = max(1, int(round(cfg.window_s * fs))), max(1, int(round(cfg.hop_s * fs)))
    env = np.sqrt(np.maximum(uniform_filter1d(x * x, win, mode="nearest"), 0.0))[::hop]
    floor = float(np.percentile(env, cfg.floor_percentile))
    if not floor > 0.0:
        floor = float(env[env > 0].min()) if np.any(env > 0) else 1e-12
    db = 20.0 * np.log10(np.maximum(env, 1e-30) / floor)
    peaks, _ = signal.find_peaks(db, height=cfg.threshold_db, distance=max(1, int(round(cfg.min_separation_s /
                                                                                        cfg.hop_s))),
                                 prominence=cfg.prominence_db)
    return peaks * hop / fs, db[peaks]


def _ref_pair_delays(seg: np.ndarray, fs: float, cfg: LocaliserConfig) -> tuple[np.ndarray, np.ndarray]:
    L = seg.shape[1]
    nfft = 1 << int(np.ceil(np.log2(2 * L)))
    X = np.fft.rfft(seg * np.hanning(L + 2)[1:-1] ** 0.5, n=nfft, axis=1)
    freqs = np.fft.rfftfreq(nfft, 1.0 / fs)
    band = (freqs >= cfg.band_hz[0]) & (freqs <= cfg.band_hz[1])
    i, j = np.array(PAIRS).T
    cross = X[i] * np.conj(X[j])
    cross = np.where(band[None], cross / np.maximum(np.abs(cross), 1e-30), 0.0)
    n_up = nfft * cfg.upsample
    r = np.fft.irfft(cross, n=n_up, axis=1) * (n_up / max(1, int(band.sum())) / 2.0)
    max_lag = int(np.ceil(cfg.max_lag_s * fs * cfg.upsample))
    lags = np.concatenate([r[:, n_up - max_lag:], r[:, :max_lag + 1]], axis=1)
    k = np.argmax(lags, axis=1)
    rows = np.arange(len(PAIRS))
    y_m, y_0 = lags[rows, np.clip(k - 1, 0, lags.shape[1] - 1)], lags[rows, k]
    y_p = lags[rows, np.clip(k + 1, 0, lags.shape[1] - 1)]
    den = y_m - 2.0 * y_0 + y_p
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.clip(np.where(den < 0, 0.5 * (y_m - y_p) / den, 0.0), -0.5, 0.5)
    d = np.where((k == 0) | (k == lags.shape[1] - 1), 0.0, d)
    return (k - max_lag + d) / (fs * cfg.upsample), y_0


def _ref_impacts(audio: np.ndarray, fs: float, cfg: LocaliserConfig) -> np.ndarray:
    """(max_impacts, 47) like `ImpactSet.to_array`."""
    x = np.asarray(audio, dtype=np.float64)
    hp = signal.sosfiltfilt(_sos(cfg.highpass_hz, fs), x, axis=-1)
    peak_t, peak_db = _ref_peaks(x, fs, cfg.peak_picker)
    env = uniform_filter1d((hp * hp).sum(axis=0), max(1, int(round(cfg.onset_env_s * fs))), mode="nearest")
    n = x.shape[1]
    back, ahead = int(round(cfg.search_back_s * fs)), int(round(cfg.search_ahead_s * fs))
    rows = []
    for tp, lv in zip(peak_t, peak_db):
        ip = int(round(tp * fs))
        lo, hi = max(0, ip - back), min(n, ip + ahead + 1)
        if hi - lo < 3:
            continue
        seg = env[lo:hi]
        imax = int(np.argmax(seg))
        below = np.flatnonzero(seg[:imax + 1] < cfg.onset_fraction * seg[imax])
        i_on = lo + (int(below[-1]) + 1 if len(below) else 0)
        if rows and i_on <= rows[-1][0]:
            continue
        rows.append((i_on, tp, lv))
    rows = rows[:cfg.max_impacts]
    pre, win = int(round(cfg.pre_onset_s * fs)), int(round(cfg.window_s * fs))
    mono = hp.sum(axis=0)
    out = np.full((cfg.max_impacts, 5 + 2 * len(PAIRS)), np.nan)
    for m, (i_on, tp, lv) in enumerate(rows):
        i0 = min(max(0, i_on - pre), max(0, n - win))
        delays, strengths = _ref_pair_delays(hp[:, i0:i0 + win], fs, cfg)
        e_direct = max(float(np.mean(mono[i0:i0 + win] ** 2)), 1e-30)
        tail = mono[i0 + int(round(0.005 * fs)):i0 + int(round(0.030 * fs))]
        drr = 10.0 * np.log10(e_direct / max(float(np.mean(tail ** 2)), 1e-30)) if len(tail) else np.nan
        out[m, :5] = i_on / fs, tp, lv, 10.0 * np.log10(e_direct), drr
        out[m, 5:] = np.concatenate([delays, strengths])
    return out


def _ref_gcc(audio: np.ndarray, cfg: GccConfig) -> tuple[int, np.ndarray]:
    """(crop start, (frames, features) float32)."""
    x = np.asarray(audio, dtype=np.float64)
    sos = _sos(cfg.highpass_hz, cfg.sample_rate)
    hp_mono = signal.sosfilt(sos, x.mean(axis=0))
    step = cfg.sample_rate // 1000
    n1 = len(hp_mono) // step
    energy1 = np.mean(hp_mono[:n1 * step].reshape(n1, step) ** 2, axis=1) + 1e-30
    above = np.flatnonzero(10.0 * np.log10(energy1 / np.percentile(energy1, 20.0)) > cfg.onset_db)
    start = 0 if len(above) == 0 else int(np.clip(above[0] * step - round(cfg.pre_onset_s * cfg.sample_rate), 0,
                                                  max(0, x.shape[1] - cfg.window_samples)))
    seg = x[:, start:start + cfg.window_samples]
    seg = np.pad(seg, ((0, 0), (0, cfg.window_samples - seg.shape[1])))
    idx = np.arange(cfg.n_frames)[:, None] * cfg.hop + np.arange(cfg.frame)[None, :]
    hp = signal.sosfilt(sos, seg, axis=-1)[:, idx]
    energy = np.mean(hp * hp, axis=-1).T + 1e-20
    level = np.log10(energy / np.percentile(energy, 20.0, axis=0, keepdims=True))
    active = np.flatnonzero(10.0 * level.mean(axis=1) > cfg.gate_db)
    gcc = np.zeros((cfg.n_frames, len(PAIRS), cfg.n_lags), dtype=np.float32)
    if len(active):
        frames = (seg[:, idx[active]] * np.hanning(cfg.frame)).astype(np.float32)
        n_fft = 2 * cfg.frame
        spec = scipy.fft.rfft(frames, n=n_fft, axis=-1)[..., :int(cfg.max_freq_hz / cfg.sample_rate * n_fft) + 1]
        spec /= np.maximum(np.abs(spec), 1e-20)                                   # float32 throughout
        i, j = np.array(PAIRS).T
        cc = scipy.fft.irfft(spec[i] * np.conj(spec[j]), n=n_fft, axis=-1)
        lags = np.concatenate([cc[..., -cfg.max_lag:], cc[..., :cfg.max_lag + 1]], axis=-1)
        gcc[active] = np.transpose(lags, (1, 0, 2))
    return start, np.concatenate([gcc.reshape(cfg.n_frames, -1), level.astype(np.float32)], axis=1)


# --- clips ----------------------------------------------------------------------------------------------------------
def _drop_clip(n: int, impacts_s, seed: int) -> np.ndarray:
    """(7, n) float32 drop-like recording: impacts (a pulse and decaying 2-9 kHz modes, arriving a few samples apart
    at the microphones, with a weaker echo), falling in level; noise, a DC offset and mains hum underneath."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    x = rng.normal(0, 2e-4, (7, n)) + 0.01 + 0.03 * np.sin(2 * np.pi * 50 * t + rng.uniform(0, 6, (7, 1)))
    for k, t0 in enumerate(impacts_s):
        d = rng.integers(0, 8, 7)
        for c in range(7):
            for lag, gain in ((0, 1.0), (int(rng.integers(60, 200)), 0.3)):
                i0 = int(t0 * FS) + d[c] + lag
                if i0 >= n:
                    continue
                tt = np.arange(n - i0) / FS
                burst = np.where(tt < 3e-4, 1.0 - np.cos(2 * np.pi * tt / 3e-4), 0.0)
                burst = burst + 0.3 * sum(np.exp(-tt / 0.004) * np.sin(2 * np.pi * f * tt + c)
                                          for f in (2100, 3900, 6200, 8800))
                x[c, i0:] += gain * 0.6 ** k * burst
    return x.astype(np.float32)


CLIPS = {
    "drop": (72000, [0.31, 0.52, 0.66, 0.74, 0.79, 0.82, 0.84], 1),
    "first impact at the start": (60000, [0.004, 0.2, 0.35], 2),
    "last impact at the end": (60000, [0.3, 0.6, 1.24], 3),
    "close impacts (windows merge)": (60000, [0.4, 0.425, 0.45, 0.475], 4),
    "shorter than the GCC window": (30000, [0.1, 0.3, 0.45], 5),
}


def _recorded(n: int = 3):
    from perception.data.observation import ObservationDataset

    ds = ObservationDataset(DATA_S, "test")
    return [ds.observation(i).audio for i in range(min(n, len(ds)))]


def _check_impacts(audio: np.ndarray, fast: np.ndarray):
    ref = _ref_impacts(audio, FS, LocaliserConfig())
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(ref))
    np.testing.assert_array_equal(fast[:, :2], ref[:, :2])                       # onsets, peak times (samples)
    ok = np.isfinite(ref)
    np.testing.assert_allclose(fast[:, 2][ok[:, 2]], ref[:, 2][ok[:, 2]], rtol=1e-9, atol=1e-9)   # levels (dB)
    np.testing.assert_allclose(fast[:, 3:5][ok[:, 3:5]], ref[:, 3:5][ok[:, 3:5]], rtol=1e-9, atol=1e-9)   # dB
    np.testing.assert_allclose(fast[:, 5:26][ok[:, 5:26]], ref[:, 5:26][ok[:, 5:26]], rtol=0, atol=1e-17)   # s
    np.testing.assert_allclose(fast[:, 26:][ok[:, 26:]], ref[:, 26:][ok[:, 26:]], rtol=1e-9, atol=1e-12)
    assert np.isfinite(ref[:, 0]).sum() >= 1


def _check_gcc(audio: np.ndarray, fast: np.ndarray, start: int):
    ref_start, ref = _ref_gcc(audio, GccConfig())
    assert start == ref_start
    np.testing.assert_array_equal(fast[:, -7:] != 0, ref[:, -7:] != 0)
    np.testing.assert_allclose(fast[:, -7:], ref[:, -7:], rtol=1e-6, atol=1e-6)   # levels (decades)
    np.testing.assert_allclose(fast[:, :-7], ref[:, :-7], rtol=0, atol=2e-6)      # correlations, |.| <= 1
    assert np.mean(fast.astype(np.float16) != ref.astype(np.float16)) < 0.01     # as cached: a last digit at most


@pytest.mark.parametrize("name", list(CLIPS))
def test_impacts_and_gcc_match_the_whole_clip_reference(name):
    n, impacts, seed = CLIPS[name]
    audio = _drop_clip(n, impacts, seed)
    _check_impacts(audio, localise_impacts(audio, FS).to_array(24))
    _check_gcc(audio, gcc_features(audio), onset_sample(audio, GccConfig()))
    # Shared: the GCC crop's causal filter first, then the localiser's windows reuse it as their forward pass.
    clip = HighpassedClip(audio, FS)
    shared_gcc = gcc_features(audio, GccConfig(), clip)
    _check_gcc(audio, shared_gcc, onset_sample(audio, GccConfig(), clip))
    _check_impacts(audio, localise_impacts(audio, FS, LocaliserConfig(), clip).to_array(24))
    ref_t, ref_db = _ref_peaks(audio, FS, PeakPickerConfig())
    peaks = detect_bounce_peaks(audio, FS, clip=clip)
    np.testing.assert_array_equal(peaks.times_s, ref_t)
    np.testing.assert_allclose(peaks.levels_db, ref_db, rtol=1e-9, atol=1e-9)   # filtered on another path


@pytest.mark.skipif(not (DATA_S / "split.json").is_file(), reason="needs the generated dataset data/S")
def test_recorded_drops_match_the_whole_clip_reference():
    for audio in _recorded():
        clip = HighpassedClip(audio, FS)
        _check_gcc(audio, gcc_features(audio, GccConfig(), clip), onset_sample(audio, GccConfig(), clip))
        _check_impacts(audio, localise_impacts(audio, FS, LocaliserConfig(), clip).to_array(24))
