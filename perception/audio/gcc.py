"""The default multimodal model's audio representation: onset-aligned, frame-wise GCC-PHAT over the 21 microphone pairs.

Why this and not the paper's spectrograms: where the object ends is written in the direction each impact comes from,
and that direction is in the time differences between microphones (at most about 11 samples at 48 kHz over the
80 mm of the array), which a magnitude spectrogram does not carry and a phase spectrogram carries only implicitly.
GCC-PHAT per frame and pair turns them into a small image of lags over time that a small network reads cheaply.

Input (7, N) float32 full-scale audio at 48 kHz (an `Observation`'s audio). Steps:

1. Alignment: the microphones are not synchronised with the cameras and the recording starts a random time before
   the release, so the clip is cropped to `window_s` starting `pre_onset_s` before the first impact found in the
   audio itself (`onset_sample`; the clip start when none is found), not counting the gripper's release click
   (`reject_release_click`, `perception.audio.release_click`).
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

Cost (a few ms per clip): the high-passed channel mean of step 1 and the crop's high-passed channels come from a
`perception.audio.highpass.HighpassedClip` that the classical localiser of the same drop shares; frames are formed from
whole hops; the inverse FFT of step 4 is evaluated at the 2 * max_lag + 1 lags only (a matrix product; equal to the
full inverse FFT within float32 rounding: about 1e-6 at most, a last-digit change in 0.05 % of the float16 values the
training cache stores).
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from dataclasses import dataclass
from itertools import combinations

import numpy as np
import scipy.fft

from perception.audio.highpass import HighpassedClip, highpass_sos, sosfilt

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
    reject_release_click: bool = True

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
        data = dict(data)
        data.setdefault("reject_release_click", False)     # saved before the rule existed
        return cls(**data)

    def hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:12]


def _clip_for(audio: np.ndarray, config: GccConfig, clip: HighpassedClip | None) -> HighpassedClip:
    if clip is not None and clip.sample_rate == float(config.sample_rate):
        return clip
    return HighpassedClip(audio, config.sample_rate)


def onset_sample(audio: np.ndarray, config: GccConfig, clip: HighpassedClip | None = None) -> int:
    """Index of the crop's first sample: `pre_onset_s` before the first impact found in the audio (>= 0).

    The first impact is the first 1 ms frame of the high-passed channel mean whose energy is `onset_db` above the
    clip's noise floor (its 20th-percentile frame); the clip start when no frame is. With `reject_release_click`, when
    the bounce peak picker's leading peaks are a release click (`perception.audio.release_click`), the search starts
    `pre_onset_s` before the first peak after them. `clip`: the clip's `HighpassedClip` (shares the filtered mean with
    other features), or None.
    """
    n_total = np.shape(audio)[-1]
    hp = _clip_for(audio, config, clip).mono_causal(config.highpass_hz)
    step = config.sample_rate // 1000
    n = len(hp) // step
    frames = hp[:n * step].reshape(n, step)
    energy = np.einsum("ij,ij->i", frames, frames) / step + 1e-30
    floor = np.percentile(energy, 20.0)
    above = np.flatnonzero(10.0 * np.log10(energy / floor) > config.onset_db)
    if config.reject_release_click and len(above):
        above = above[above >= _first_impact_frame(audio, config, clip)]
    if len(above) == 0:
        return 0
    start = int(above[0] * step - round(config.pre_onset_s * config.sample_rate))
    return int(np.clip(start, 0, max(0, n_total - config.window_samples)))


def _first_impact_frame(audio: np.ndarray, config: GccConfig, clip: HighpassedClip | None) -> int:
    """The first 1 ms frame `onset_sample` may take: 0, or `pre_onset_s` before the first bounce peak after the
    leading release clicks."""
    from perception.audio.release_click import bounce_peaks, leading_release_clicks

    peaks = bounce_peaks(audio, config.sample_rate, clip=_clip_for(audio, config, clip))
    n = leading_release_clicks(peaks.times_s, peaks.levels_db)
    if n == 0:
        return 0
    step = config.sample_rate // 1000                  # onset_sample's frame length (samples)
    return max(0, int((peaks.times_s[n] - config.pre_onset_s) * config.sample_rate) // step)


def _frame_energy(hp: np.ndarray, config: GccConfig) -> np.ndarray:
    """(frames, C) mean square of each `frame`-sample frame (every `hop` samples) of a (C, window) signal.

    When frames are whole numbers of hops, per-hop sums are added instead of gathering every frame (a frame's sum
    then groups its additions differently: equal within rounding).
    """
    cfg = config
    per = cfg.frame // cfg.hop
    if cfg.frame % cfg.hop == 0 and per >= 1:
        n_blocks = cfg.n_frames + per - 1
        h = hp[:, :n_blocks * cfg.hop].reshape(hp.shape[0], n_blocks, cfg.hop)
        blocks = np.einsum("cbk,cbk->cb", h, h)                                  # (C, blocks) sums of squares
        total = blocks[:, :cfg.n_frames].copy()
        for k in range(1, per):
            total += blocks[:, k:k + cfg.n_frames]
        return (total / cfg.frame).T
    idx = np.arange(cfg.n_frames)[:, None] * cfg.hop + np.arange(cfg.frame)[None, :]
    frames = hp[:, idx]
    return np.mean(frames * frames, axis=-1).T


def _windowed_frames(seg: np.ndarray, active: np.ndarray, config: GccConfig, out: np.ndarray) -> None:
    """Write the Hann-windowed frames `active` of a (C, window) segment into `out` (C, len(active), frame): the
    product in float64 (float32 samples convert exactly), rounded once to float32 as `astype` would."""
    cfg = config
    w = _frame_window(cfg.frame)
    per = cfg.frame // cfg.hop
    if cfg.frame % cfg.hop == 0:            # a frame is `per` consecutive hops: index whole hops, not every sample
        blocks = seg[:, :(cfg.n_frames + per - 1) * cfg.hop].reshape(seg.shape[0], -1, cfg.hop)
        for k in range(per):
            part = slice(k * cfg.hop, (k + 1) * cfg.hop)
            np.multiply(blocks[:, active + k], w[part], out=out[..., part], casting="same_kind")
    else:
        idx = active[:, None] * cfg.hop + np.arange(cfg.frame)[None, :]
        out[...] = seg[:, idx] * w


def inverse_dft_at_lags(bins: np.ndarray, lags: np.ndarray, n: int, scale: float = 1.0) -> np.ndarray:
    """(2 * len(bins), len(lags)) float64 matrix M: for the one-sided spectrum values C_k at rfft `bins` of an
    n-point signal (every other bin zero), stored as interleaved (re, im) pairs, C @ M is `scale` times
    `numpy.fft.irfft(C, n)` at `lags` (lag -l at index n - l): scale * sum_k w_k / n (Re C_k cos(2 pi k l / n) -
    Im C_k sin(2 pi k l / n)), w_k = 2 except 1 at DC and Nyquist (whose imaginary parts the inverse FFT ignores).
    Evaluating a few lags this way costs a fraction of the whole inverse FFT."""
    k = np.asarray(bins)
    phase = 2.0 * np.pi * np.outer(k, lags) / n
    edge = (k == 0) | (2 * k == n)
    w = np.where(edge, 1.0, 2.0)[:, None] / n * scale
    m = np.empty((2 * len(k), len(lags)))
    m[0::2] = w * np.cos(phase)
    m[1::2] = np.where(edge[:, None], 0.0, -w * np.sin(phase))
    return m


@functools.lru_cache(maxsize=8)
def _lag_idft(n_fft: int, n_bins: int, max_lag: int) -> np.ndarray:
    """`inverse_dft_at_lags` of the first n_bins bins at lags -max_lag..max_lag, float32 (read-only); its values
    agree with the full inverse FFT within float32 rounding."""
    m = inverse_dft_at_lags(np.arange(n_bins), np.arange(-max_lag, max_lag + 1), n_fft).astype(np.float32)
    m.flags.writeable = False
    return m


@functools.lru_cache(maxsize=8)
def _frame_window(frame: int) -> np.ndarray:
    w = np.hanning(frame)
    w.flags.writeable = False
    return w


def gcc_features(audio: np.ndarray, config: GccConfig | None = None, clip: HighpassedClip | None = None
                 ) -> np.ndarray:
    """(frames, features) float32 GCC-PHAT + level features of one (7, N) clip (see the module docstring).

    `clip`: the clip's `perception.audio.highpass.HighpassedClip` (shares the filtered channel mean with other
    features),
    or None.
    """
    cfg = config or GccConfig()
    a = np.asarray(audio)
    if a.ndim != 2 or a.shape[0] != N_CHANNELS:
        raise ValueError(f"audio must be ({N_CHANNELS}, samples), got shape {a.shape}")
    clip = _clip_for(a, cfg, clip)
    start = onset_sample(a, cfg, clip)
    stop = start + cfg.window_samples
    seg = a[:, start:stop]              # the frames are windowed in float64, so float32 samples need no copy here
    if seg.shape[1] < cfg.window_samples:                      # a short clip: zero-pad its end
        seg = np.pad(np.asarray(seg, dtype=np.float64), ((0, 0), (0, cfg.window_samples - seg.shape[1])))
        hp = sosfilt(highpass_sos(cfg.highpass_hz, cfg.sample_rate), seg)
    else:                                                      # kept in the clip for the localiser's windows
        hp = clip.channels_causal(cfg.highpass_hz, start, stop)
    energy = _frame_energy(hp, cfg) + 1e-20                                            # (frames, 7)
    floor = np.percentile(energy, 20.0, axis=0, keepdims=True)
    level = np.log10(energy / floor)                                                   # decades above the floor
    # Frames of background only carry noise lags: GCC-PHAT only where the channel mean is gate_db above the floor.
    active = np.flatnonzero(10.0 * level.mean(axis=1) > cfg.gate_db)
    gcc = np.zeros((cfg.n_frames, len(PAIRS), cfg.n_lags), dtype=np.float32)
    if len(active):
        n_fft = 2 * cfg.frame
        # The zero padding is written here rather than left to the FFT (which would copy every frame once more).
        frames = np.zeros((N_CHANNELS, len(active), n_fft), dtype=np.float32)
        _windowed_frames(seg, active, cfg, frames[..., :cfg.frame])                  # (7, active, frame) float32
        n_bins = int(cfg.max_freq_hz / cfg.sample_rate * n_fft) + 1
        spec = scipy.fft.rfft(frames, axis=-1)[..., :n_bins]                          # (7, active, bins)
        # PHAT: X_i conj(X_j) / |X_i X_j| = (X_i / |X_i|) conj(X_j / |X_j|); bins above max_freq_hz left out.
        # Dividing a complex number by a real one c is computed as (re * (1 / c), im * (1 / c)) by numpy: the same
        # products, written out on the float32 parts, skip its general complex division.
        inv = np.float32(1.0) / np.maximum(np.abs(spec), np.float32(1e-20))
        parts = spec.view(np.float32)
        parts[..., 0::2] *= inv
        parts[..., 1::2] *= inv
        conj = np.conj(spec)
        idft = _lag_idft(n_fft, n_bins, cfg.max_lag)                                # (2 bins, lags) float32
        p = 0
        for i in range(N_CHANNELS - 1):                      # the pairs (i, i+1..6) of each i, in `PAIRS` order
            m = N_CHANNELS - 1 - i
            cross = spec[i][None] * conj[i + 1:]                                      # (m, active, bins) complex64
            # The inverse FFT at lags -L..L only: (re, im) pairs times the inverse-DFT matrix (`_lag_idft`).
            gcc[active, p:p + m] = np.transpose(cross.view(np.float32) @ idft, (1, 0, 2))
            p += m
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
