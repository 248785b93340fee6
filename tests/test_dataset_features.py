"""Audio features (the paper's spectrograms and the cheap variant) and the bounce-duration peak picker, on synthetic
clips (no simulation)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from perception.audio.features import (AudioFeatureConfig, PeakPickerConfig, audio_features, config_hash,
                                       detect_bounce_peaks)

FS = 48000


def _clip(impact_times_s, start_time_s=-0.1, n=144000, seed=0, level=0.3):
    """Noise at about -80 dBFS plus decaying 3 kHz / 5 kHz rings at the given sim times, on 7 channels."""
    rng = np.random.default_rng(seed)
    t = start_time_s + np.arange(n) / FS
    x = rng.normal(0.0, 1e-4, size=(7, n))
    for k, ti in enumerate(impact_times_s):
        tau = t - ti
        ring = np.where(tau >= 0, np.exp(-np.clip(tau, 0, None) / 0.004), 0.0) * \
            (np.sin(2 * np.pi * 3000 * tau) + 0.5 * np.sin(2 * np.pi * 5100 * tau))
        x += level * 0.7 ** k * ring[None]
    return x.astype(np.float32)


def test_paper_features_match_scipy_per_channel():
    x = _clip([0.25, 0.4])
    feat = audio_features(x, AudioFeatureConfig())
    assert feat.shape == (559, 257, 14) and feat.dtype == np.float32
    for ch in (0, 6):
        _, _, mag = signal.spectrogram(x[ch].astype(np.float64), nperseg=512, noverlap=256, mode="magnitude")
        _, _, ph = signal.spectrogram(x[ch].astype(np.float64), nperseg=512, noverlap=256, mode="phase")
        assert mag.shape == (257, 561)
        np.testing.assert_allclose(feat[:, :, ch], mag.T[:559], rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(feat[:, :, 7 + ch], ph.T[:559], rtol=1e-5, atol=1e-5)


def test_cheap_features_shape_and_padding():
    cfg = AudioFeatureConfig.cheap()
    feat = audio_features(_clip([0.25]), cfg)
    assert feat.shape == (280, 96, 13) == (cfg.n_frames, cfg.n_bins, cfg.n_channels)
    short = audio_features(_clip([0.1], n=48000), cfg)  # 1 s: zero-padded to 280 frames
    assert short.shape == (280, 96, 13) and np.all(short[-10:] == 0)
    # phase differences lie in [-pi, pi]
    assert np.abs(feat[..., 7:]).max() <= np.pi + 1e-6


def test_config_hash_and_validation():
    assert config_hash(AudioFeatureConfig()) == config_hash(AudioFeatureConfig.paper())
    assert config_hash(AudioFeatureConfig()) != config_hash(AudioFeatureConfig.cheap())
    assert AudioFeatureConfig.from_dict(AudioFeatureConfig.cheap().to_dict()) == AudioFeatureConfig.cheap()
    with pytest.raises(ValueError, match="kind"):
        AudioFeatureConfig(kind="mel")
    with pytest.raises(ValueError, match="noverlap"):
        AudioFeatureConfig(noverlap=512)
    with pytest.raises(ValueError, match="unknown key"):
        AudioFeatureConfig.from_dict({"nfft": 3})
    with pytest.raises(ValueError, match="7, samples"):
        audio_features(np.zeros((2, 1000)))


def test_bounce_peaks_find_first_and_last_impact():
    times = [0.25, 0.39, 0.47, 0.52, 0.60]
    peaks = detect_bounce_peaks(_clip(times, start_time_s=-0.1), FS, start_time_s=-0.1)
    assert len(peaks.times_s) == len(times)
    np.testing.assert_allclose(peaks.times_s, times, atol=0.004)
    assert abs(peaks.duration_s - (times[-1] - times[0])) < 0.005
    assert peaks.levels_db[0] > PeakPickerConfig().threshold_db


def test_bounce_peaks_noise_only_and_single_impact():
    quiet = detect_bounce_peaks(_clip([]), FS)
    assert len(quiet.times_s) == 0 and np.isnan(quiet.duration_s)
    one = detect_bounce_peaks(_clip([0.3], start_time_s=0.0), FS)
    assert len(one.times_s) == 1 and one.duration_s == 0.0
