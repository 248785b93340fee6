"""perception.audio.highpass: the shared high-pass gives the whole-clip filters' samples (its compiled loops against
scipy's:
the same recurrence, equal to rounding; windowed: within rounding), wherever the windows lie and however they are
reused."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from perception.audio.highpass import HighpassedClip, highpass_sos, settle_samples, sosfilt, zero_phase
from tests.tolerances import assert_within_rounding, summation_bound

FS = 48000.0
CORNER = 1000.0


def _clip(n: int = 30000, seed: int = 0) -> np.ndarray:
    """(7, n) float32: noise, a DC offset, mains hum and a few decaying bursts (the filters' start-up states)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    x = rng.normal(0, 1e-3, (7, n)) + 0.02 + 0.05 * np.sin(2 * np.pi * 50 * t + rng.uniform(0, 6, (7, 1)))
    for start in rng.integers(0, n - 500, 4):
        x[:, start:start + 500] += rng.normal(0, 0.3, (7, 500)) * np.exp(-np.arange(500) / 80.0)
    return x.astype(np.float32)


def _same_recurrence(a: np.ndarray, b: np.ndarray, sections: int = 2) -> None:
    """Two compiled runs of the same float64 filter recurrence (ours and scipy's C loop): equal where both compilers
    evaluate it alike (x86-64 here: bit for bit), else within rounding: 5 multiply-adds per section and sample,
    carried over the filter's memory, 1 / (1 - r) = 20 samples for the slowest pole r = 0.951 of the filter at fs / 48.
    """
    assert_within_rounding(a, b, summation_bound(5 * sections * 20, np.max(np.abs(b)), np.float64), "filter")


def _close(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference relative to the largest magnitude of b."""
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_compiled_sosfilt_is_scipys_recurrence():
    sos = highpass_sos(CORNER, FS)
    x32 = _clip(4000, seed=3)
    for x in (x32, x32.astype(np.float64), x32[2], x32[:, ::-1], np.stack([x32, 2 * x32])):
        y = sosfilt(sos, x)
        assert y.dtype == np.float64 and y.shape == x.shape
        _same_recurrence(y, signal.sosfilt(sos, x, axis=-1))
        zi = signal.sosfilt_zi(sos).reshape((2,) + (1,) * (x.ndim - 1) + (2,)) * x[..., :1]
        y, zf = sosfilt(sos, x, zi=zi)
        y_ref, zf_ref = signal.sosfilt(sos, x, axis=-1, zi=zi)
        _same_recurrence(y, y_ref)
        _same_recurrence(zf, zf_ref)
    # another filter order runs scipy's own loop, with the same result
    sos6 = signal.butter(6, CORNER, "highpass", fs=FS, output="sos")
    np.testing.assert_array_equal(sosfilt(sos6, x32), signal.sosfilt(sos6, x32, axis=-1))


def test_zero_phase_is_scipys_sosfiltfilt():
    sos = highpass_sos(CORNER, FS)
    x = _clip(5000).astype(np.float64)
    _same_recurrence(zero_phase(sos, x), signal.sosfiltfilt(sos, x, axis=-1))
    _same_recurrence(zero_phase(sos, x[3]), signal.sosfiltfilt(sos, x[3]))
    with pytest.raises(ValueError):
        zero_phase(sos, x[:, :15])                       # not longer than the odd extension, as sosfiltfilt


def test_mono_filters_match_the_whole_clip_filters():
    x = _clip()
    clip = HighpassedClip(x, FS)
    mono = x.astype(np.float64).mean(axis=0)
    np.testing.assert_array_equal(clip.mono, mono)
    sos = signal.butter(4, CORNER, "highpass", fs=FS, output="sos")
    _same_recurrence(clip.mono_zero_phase(CORNER), signal.sosfiltfilt(sos, mono))
    causal = clip.mono_causal(CORNER)                    # from the zero-phase filter's forward pass
    ref = signal.sosfilt(sos, mono)
    _same_recurrence(causal[:settle_samples(CORNER, FS)], ref[:settle_samples(CORNER, FS)])
    assert _close(causal, ref) < 1e-13
    fresh = HighpassedClip(x, FS)                        # the causal filter first, then the zero-phase one
    assert _close(fresh.mono_causal(CORNER), ref) < 1e-13
    _same_recurrence(fresh.mono_zero_phase(CORNER), signal.sosfiltfilt(sos, mono))
    np.testing.assert_array_equal(HighpassedClip(x, FS).mono_zero_phase(30000.0), mono)   # corner out of range


@pytest.mark.parametrize("with_causal_run", [False, True])
def test_windows_match_the_whole_clip_zero_phase_filter(with_causal_run):
    x = _clip()
    n = x.shape[1]
    full = signal.sosfiltfilt(highpass_sos(CORNER, FS), x.astype(np.float64), axis=-1)
    clip = HighpassedClip(x, FS)
    if with_causal_run:                                  # windows inside it reuse it as their forward pass
        run = clip.channels_causal(CORNER, 2000, 26000)
        _same_recurrence(run, signal.sosfilt(highpass_sos(CORNER, FS), x[:, 2000:26000].astype(float), axis=-1))
    spans = [(0, 300), (40, 900), (5000, 6200), (6300, 6900), (15000, 16000), (n - 700, n), (n - 2000, n - 1500)]
    clip.prepare_channels(CORNER, spans)
    for a, b in spans + [(7000, 7100), (100, 29000)]:    # the last two are filtered when asked for
        got = clip.channels_zero_phase(CORNER, a, b)
        assert got.shape == (7, b - a)
        assert _close(got, full[:, a:b]) < 1e-13, (a, b)
    settle = settle_samples(CORNER, FS)
    assert 1000 < settle < 1200                          # 4th-order Butterworth at fs / 48: slowest pole r = 0.951


def test_a_one_channel_clip_and_bad_corners():
    x = _clip(4000)[0]
    clip = HighpassedClip(x, FS)
    np.testing.assert_array_equal(clip.mono, x.astype(np.float64))
    assert clip.channels_zero_phase(CORNER, 100, 200).shape == (100,)
    with pytest.raises(ValueError):
        clip.mono_causal(30000.0)
    with pytest.raises(ValueError):
        HighpassedClip(np.zeros((2, 3, 4)), FS)
