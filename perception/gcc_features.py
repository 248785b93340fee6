"""The default multimodal model's audio representation: onset-aligned, frame-wise GCC-PHAT over the 21 microphone pairs.

Why this and not the paper's spectrograms: where the object ends is written in the direction each impact comes from,
and that direction is in the time differences between microphones (at most about 11 samples at 48 kHz over the
80 mm of the array), which a magnitude spectrogram does not carry and a phase spectrogram carries only implicitly.
GCC-PHAT per frame and pair turns them into a small image of lags over time that a small network reads cheaply.

Input (7, N) float32 full-scale audio at 48 kHz (an `Observation`'s audio). Steps:

1. Alignment: the microphones are not synchronised with the cameras and the recording starts a random time before
   the release, so the clip is cropped to `window_s` starting `pre_onset_s` before the first impact found in the
   audio itself (`onset_sample`; the clip start when none is found).
2. Frames of `frame` samples every `hop` samples. Per frame and channel: log10 of the frame's energy after a 1 kHz
   high-pass (the impacts; the room's low modes and the motor hum removed), relative to the window's noise floor
   (its 20th-percentile frame), in decades.
3. Frames whose channel-mean level is below `gate_db` carry only noise lags: their GCC is left at zero (this also
   makes the features about five times cheaper).
4. Per active frame (Hann window, zero-padded to 2 * frame: no circular wrap), for each of the 21 pairs (i < j):
   the PHAT-weighted cross-power spectrum X_i conj(X_j) / |.| up to `max_freq_hz`, its inverse FFT, lags
   -max_lag..+max_lag samples: (frames, 21, 2 * max_lag + 1). Positive lag = the sound reached microphone j first.

Output (frames, 21 * (2 * max_lag + 1) + 7) float32; with the defaults (1.0 s, 512 / 256 samples, max_lag 12):
(186, 532).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from itertools import combinations

import numpy as np
import scipy.fft

N_CHANNELS = 7
PAIRS = tuple(combinations(range(N_CHANNELS), 2))   # 21 (i, j), i < j


@dataclass(frozen=True)
class GccConfig:
    """Settings of the frame-wise GCC-PHAT features (samples at `sample_rate`)."""

    sample_rate: int = 48000
    window_s: float = 1.0
    pre_onset_s: float = 0.03
    frame: int = 512
    hop: int = 256
    max_lag: int = 12
    highpass_hz: float = 1000.0
    onset_db: float = 15.0
    gate_db: float = 10.0
    max_freq_hz: float = 16000.0

    def __post_init__(self) -> None:
        if self.frame < 2 * self.max_lag + 2 or self.hop < 1 or self.window_s * self.sample_rate < self.frame:
            raise ValueError(f"GccConfig: frame {self.frame}, hop {self.hop}, max_lag {self.max_lag}, window "
                             f"{self.window_s} s do not fit together (frame > 2 max_lag, window >= one frame)")

    @property
    def window_samples(self) -> int:
        return int(round(self.window_s * self.sample_rate))

    @property
    def n_frames(self) -> int:
        return 1 + (self.window_samples - self.frame) // self.hop

    @property
    def n_lags(self) -> int:
        return 2 * self.max_lag + 1

    @property
    def n_features(self) -> int:
        return len(PAIRS) * self.n_lags + N_CHANNELS

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "GccConfig":
        return cls(**data)

    def hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:12]


def onset_sample(audio: np.ndarray, config: GccConfig) -> int:
    """Index of the crop's first sample: `pre_onset_s` before the first impact found in the audio (>= 0).

    The first impact is the first 1 ms frame of the high-passed channel mean whose energy is `onset_db` above the
    clip's noise floor (its 20th-percentile frame); the clip start when no frame is.
    """
    from scipy import signal

    x = np.asarray(audio, dtype=np.float64).mean(axis=0)
    sos = signal.butter(4, config.highpass_hz, "highpass", fs=config.sample_rate, output="sos")
    hp = signal.sosfilt(sos, x)
    step = config.sample_rate // 1000
    n = len(hp) // step
    energy = np.mean(hp[:n * step].reshape(n, step) ** 2, axis=1) + 1e-30
    floor = np.percentile(energy, 20.0)
    above = np.flatnonzero(10.0 * np.log10(energy / floor) > config.onset_db)
    if len(above) == 0:
        return 0
    start = int(above[0] * step - round(config.pre_onset_s * config.sample_rate))
    return int(np.clip(start, 0, max(0, len(x) - config.window_samples)))


def _highpass(audio: np.ndarray, config: GccConfig) -> np.ndarray:
    from scipy import signal

    sos = signal.butter(4, config.highpass_hz, "highpass", fs=config.sample_rate, output="sos")
    return signal.sosfilt(sos, audio, axis=-1)


def gcc_features(audio: np.ndarray, config: GccConfig | None = None) -> np.ndarray:
    """(frames, features) float32 GCC-PHAT + level features of one (7, N) clip (see the module docstring)."""
    cfg = config or GccConfig()
    x = np.asarray(audio, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] != N_CHANNELS:
        raise ValueError(f"audio must be ({N_CHANNELS}, samples), got shape {x.shape}")
    start = onset_sample(x, cfg)
    seg = x[:, start:start + cfg.window_samples]
    if seg.shape[1] < cfg.window_samples:                      # a short clip: zero-pad its end
        seg = np.pad(seg, ((0, 0), (0, cfg.window_samples - seg.shape[1])))
    idx = np.arange(cfg.n_frames)[:, None] * cfg.hop + np.arange(cfg.frame)[None, :]   # (frames, frame)
    hp = _highpass(seg, cfg)[:, idx]                                                   # (7, frames, frame)
    energy = np.mean(hp * hp, axis=-1).T + 1e-20                                       # (frames, 7)
    floor = np.percentile(energy, 20.0, axis=0, keepdims=True)
    level = np.log10(energy / floor)                                                   # decades above the floor
    # Frames of background only carry noise lags: GCC-PHAT only where the channel mean is gate_db above the floor.
    active = np.flatnonzero(10.0 * level.mean(axis=1) > cfg.gate_db)
    gcc = np.zeros((cfg.n_frames, len(PAIRS), cfg.n_lags), dtype=np.float32)
    if len(active):
        frames = (seg[:, idx[active]] * np.hanning(cfg.frame)).astype(np.float32)     # (7, active, frame)
        n_fft = 2 * cfg.frame
        n_bins = int(cfg.max_freq_hz / cfg.sample_rate * n_fft) + 1
        spec = scipy.fft.rfft(frames, n=n_fft, axis=-1)[..., :n_bins]                 # (7, active, bins)
        # PHAT: X_i conj(X_j) / |X_i X_j| = (X_i / |X_i|) conj(X_j / |X_j|); bins above max_freq_hz left out.
        spec /= np.maximum(np.abs(spec), 1e-20)
        i, j = np.array(PAIRS).T
        cc = scipy.fft.irfft(spec[i] * np.conj(spec[j]), n=n_fft, axis=-1)            # (21, active, n_fft)
        # Lags -L..L; cc peaks at lag d when x_i(t) = x_j(t - d), so positive d = the sound reached j first.
        lags = np.concatenate([cc[..., -cfg.max_lag:], cc[..., :cfg.max_lag + 1]], axis=-1)
        gcc[active] = np.transpose(lags, (1, 0, 2))
    return np.concatenate([gcc.reshape(cfg.n_frames, -1), level.astype(np.float32)], axis=1)


SPEED_OF_SOUND_MPS = 343.0


def srp_matrix(mic_positions_m: np.ndarray, config: GccConfig, azimuths_rad: np.ndarray,
               speed_of_sound_mps: float = SPEED_OF_SOUND_MPS) -> np.ndarray:
    """(21 * lags, A) matrix that turns one frame's GCC-PHAT lags into its steered response power over azimuths.

    SRP-PHAT for a far-field source in the table plane at azimuth a (world frame, seen from the array centre): the
    mean over the 21 pairs of each pair's GCC at the pair's expected lag t_i - t_j = (m_j - m_i) . u(a) fs / c
    (samples; the lag convention of `gcc_features`), linearly interpolated between the integer lags and clipped to
    +-max_lag. A fixed linear map of the GCC features, built from the calibrated microphone positions.

    Args:
        mic_positions_m: (7, 3) microphone positions in channel order (world m).
        config: the GCC settings (sample rate, max_lag).
        azimuths_rad: (A,) steering directions (rad, counter-clockwise from world +x).
    """
    m = np.asarray(mic_positions_m, dtype=float)[:, :2]
    u = np.stack([np.cos(azimuths_rad), np.sin(azimuths_rad)], axis=1)            # (A, 2)
    W = np.zeros((len(PAIRS), config.n_lags, len(azimuths_rad)))
    for p, (i, j) in enumerate(PAIRS):
        lag = np.clip((u @ (m[j] - m[i])) * config.sample_rate / speed_of_sound_mps, -config.max_lag,
                      config.max_lag) + config.max_lag                            # (A,) index into -L..L
        lo = np.floor(lag).astype(int)
        frac = lag - lo
        hi = np.minimum(lo + 1, config.n_lags - 1)
        cols = np.arange(len(azimuths_rad))
        W[p, lo, cols] += 1.0 - frac
        W[p, hi, cols] += frac
    return (W / len(PAIRS)).reshape(len(PAIRS) * config.n_lags, len(azimuths_rad)).astype(np.float32)
