"""Audio of a drop: the paper's spectrogram features, a cheaper variant, and the bounce-duration peak picker.

Model features (`AudioFeatureConfig`, `audio_features`), input (7, N) float32 full-scale samples (as
`perception.dataset` returns them), output (T, F, C) float32:

- `kind="paper"` (default): the authors' features. Per channel `scipy.signal.spectrogram(x, nperseg=512, noverlap=256,
  mode="magnitude")` and the same with `mode="phase"` (scipy's defaults otherwise: fs = 1, Tukey(0.25) window, constant
  detrend, one-sided), stacked as 7 magnitude then 7 phase channels and transposed to (time, frequency, channel):
  (559, 257, 14) for 3 s at 48 kHz. No log, no normalisation. scipy gives 561 frames for our 144000-sample clips; the
  authors' recordings were a few ms shorter and gave 559, which their network's layer sizes (555 after the convolutions)
  depend on, so `n_frames=559` crops the time axis to 559 frames (the last ~10 ms of a 3 s clip, long after the object
  came to rest) or zero-pads a shorter clip. Samples are in full-scale units (the authors read WAV files whose sample
  type is not known); `input_scale` multiplies them first (32768 gives int16 units, whose magnitudes can exceed the
  float16 range of the feature cache: use `cache_dtype="float32"` then). scipy's "phase" mode unwraps the phase along
  the frequency axis, so phase values reach a few hundred radians; the float16 cache stores them to 0.03-0.25 rad
  above |phase| = 32 rad (magnitudes to 3 significant digits), well below the phase's variation between bins.
- `kind="logmag_ipd"`: a cheaper variant. The clip is decimated by `decimate` (scipy.signal.decimate, FIR, zero phase),
  then per channel the STFT (`nperseg`, `noverlap`) gives log-magnitude `log(|X| + log_eps)` for all 7 channels and
  inter-channel phase differences `angle(X_m conj(X_ref))` of the other 6 against channel `ref_channel`: 13 channels.
  `cheap()` gives decimate 4 (12 kHz), nperseg 256, noverlap 128, the first 96 bins (up to 4.5 kHz): (280, 96, 13),
  about 14 times fewer values than the paper's features.

`config_hash` names a configuration for the on-disk cache (`perception.data.torch_dataset`).

Bounce duration (`detect_bounce_peaks`), as the paper measures it, "the difference between the first peak and last peak
in audio wave data": the channels are mixed down (mean), high-passed (4th-order Butterworth, `highpass_hz`, zero
phase: removes the room's low modes and the motor hum, whose reflections would otherwise add peaks between impacts),
the envelope is the RMS over `window_s` sampled every `hop_s`, the noise floor is the envelope's `floor_percentile`-th
percentile over the clip (most of a 3 s clip is background after the object came to rest), and peaks are local maxima
of the envelope at least `threshold_db` above that floor, at least `min_separation_s` apart and at least
`prominence_db` above their surroundings (`scipy.signal.find_peaks` on the envelope in dB). The bounce duration is the
time from the first to the last peak (0 for a single peak, NaN when none).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Literal

import numpy as np

FEATURE_KINDS = ("paper", "logmag_ipd")


@dataclass(frozen=True)
class AudioFeatureConfig:
    """Which audio features a model gets (see the module docstring).

    Attributes:
        kind: 'paper' (7 magnitude + 7 phase spectrograms) or 'logmag_ipd' (7 log-magnitude + 6 phase differences).
        nperseg, noverlap: STFT segment length and overlap (samples, after decimation).
        decimate: integer decimation of the clip before the STFT (1 = none).
        n_frames: crop or zero-pad the time axis to this many frames (None: keep what the clip gives).
        max_bins: keep only the lowest `max_bins` frequency bins (None: all nperseg // 2 + 1).
        input_scale: factor applied to the full-scale samples first.
        log_eps: added to the magnitude before the log ('logmag_ipd').
        ref_channel: the reference channel of the phase differences ('logmag_ipd').
        cache_dtype: dtype of the on-disk feature cache.
    """

    kind: Literal["paper", "logmag_ipd"] = "paper"
    nperseg: int = 512
    noverlap: int = 256
    decimate: int = 1
    n_frames: int | None = 559
    max_bins: int | None = None
    input_scale: float = 1.0
    log_eps: float = 1e-6
    ref_channel: int = 0
    cache_dtype: Literal["float16", "float32"] = "float16"

    def __post_init__(self) -> None:
        if self.kind not in FEATURE_KINDS:
            raise ValueError(f"kind {self.kind!r} is not valid; choose one of {', '.join(FEATURE_KINDS)}")
        if not (isinstance(self.nperseg, int) and self.nperseg >= 16):
            raise ValueError(f"nperseg must be an integer >= 16, got {self.nperseg!r}")
        if not (isinstance(self.noverlap, int) and 0 <= self.noverlap < self.nperseg):
            raise ValueError(f"noverlap must be an integer in [0, nperseg), got {self.noverlap!r}")
        if not (isinstance(self.decimate, int) and 1 <= self.decimate <= 16):
            raise ValueError(f"decimate must be an integer in 1..16, got {self.decimate!r}")
        if self.n_frames is not None and self.n_frames < 1:
            raise ValueError(f"n_frames must be positive or None, got {self.n_frames!r}")
        if self.max_bins is not None and not 1 <= self.max_bins <= self.nperseg // 2 + 1:
            raise ValueError(f"max_bins must lie in 1..{self.nperseg // 2 + 1} or be None, got {self.max_bins!r}")
        if self.cache_dtype not in ("float16", "float32"):
            raise ValueError(f"cache_dtype {self.cache_dtype!r} is not valid; choose 'float16' or 'float32'")
        if not 0 <= self.ref_channel < 7:
            raise ValueError(f"ref_channel must lie in 0..6, got {self.ref_channel!r}")

    @classmethod
    def paper(cls) -> "AudioFeatureConfig":
        """The authors' features: (559, 257, 14)."""
        return cls()

    @classmethod
    def cheap(cls) -> "AudioFeatureConfig":
        """Log-magnitude + inter-channel phase differences at 12 kHz: (280, 96, 13)."""
        return cls(kind="logmag_ipd", nperseg=256, noverlap=128, decimate=4, n_frames=280, max_bins=96)

    @property
    def n_channels(self) -> int:
        return 14 if self.kind == "paper" else 13

    @property
    def n_bins(self) -> int:
        return self.max_bins if self.max_bins is not None else self.nperseg // 2 + 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "AudioFeatureConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"audio feature config: unknown key {unknown[0]!r}; valid keys are "
                             f"{', '.join(sorted(names))}")
        return cls(**data)


def config_hash(config: AudioFeatureConfig) -> str:
    """12 hex digits naming `config` (sha256 of its sorted JSON form)."""
    text = json.dumps(config.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _fit_frames(feat: np.ndarray, n_frames: int | None) -> np.ndarray:
    if n_frames is None:
        return feat
    T = feat.shape[0]
    if T >= n_frames:
        return feat[:n_frames]
    pad = np.zeros((n_frames - T,) + feat.shape[1:], dtype=feat.dtype)
    return np.concatenate([feat, pad], axis=0)


def audio_features(audio: np.ndarray, config: AudioFeatureConfig | None = None) -> np.ndarray:
    """(T, F, C) float32 features of a (7, N) full-scale clip (see the module docstring).

    Raises:
        ValueError: the clip is not (7, N) with N >= nperseg after decimation.
    """
    from scipy import signal

    cfg = config or AudioFeatureConfig()
    x = np.asarray(audio, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] != 7:
        raise ValueError(f"audio: expected a (7, samples) clip, got shape {x.shape}")
    x = x * cfg.input_scale
    if cfg.decimate > 1:
        x = signal.decimate(x, cfg.decimate, ftype="fir", axis=1, zero_phase=True)
    if x.shape[1] < cfg.nperseg:
        raise ValueError(f"audio: {x.shape[1]} samples after decimation is shorter than nperseg {cfg.nperseg}")
    if cfg.kind == "paper":
        _, _, mag = signal.spectrogram(x, nperseg=cfg.nperseg, noverlap=cfg.noverlap, mode="magnitude", axis=-1)
        _, _, phase = signal.spectrogram(x, nperseg=cfg.nperseg, noverlap=cfg.noverlap, mode="phase", axis=-1)
        feat = np.concatenate([mag, phase], axis=0)  # (14, F, T)
    else:
        _, _, Z = signal.spectrogram(x, nperseg=cfg.nperseg, noverlap=cfg.noverlap, mode="complex", axis=-1)
        logmag = np.log(np.abs(Z) + cfg.log_eps)
        others = [m for m in range(7) if m != cfg.ref_channel]
        ipd = np.angle(Z[others] * np.conj(Z[cfg.ref_channel])[None])
        feat = np.concatenate([logmag, ipd], axis=0)  # (13, F, T)
    feat = feat[:, :cfg.n_bins, :]
    feat = np.transpose(feat, (2, 1, 0))  # (T, F, C)
    return np.ascontiguousarray(_fit_frames(feat, cfg.n_frames), dtype=np.float32)


# --- bounce duration from the audio ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class PeakPickerConfig:
    """The bounce peak picker's settings (see the module docstring)."""

    highpass_hz: float = 1000.0
    window_s: float = 0.002
    hop_s: float = 0.001
    floor_percentile: float = 20.0
    threshold_db: float = 15.0
    prominence_db: float = 6.0
    min_separation_s: float = 0.02

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class BouncePeaks:
    """Peaks found in one clip.

    Attributes:
        times_s: (P,) peak times in the clip's sim time (s; release at 0 when `start_time_s` is given).
        levels_db: (P,) envelope level of each peak above the noise floor (dB).
        noise_floor: the envelope's noise floor (full-scale RMS).
    """

    times_s: np.ndarray
    levels_db: np.ndarray
    noise_floor: float

    @property
    def duration_s(self) -> float:
        """First to last peak (s); 0 for one peak, NaN when there is none."""
        if len(self.times_s) == 0:
            return float("nan")
        return float(self.times_s[-1] - self.times_s[0])


def detect_bounce_peaks(audio: np.ndarray, sample_rate: int, start_time_s: float = 0.0,
                        config: PeakPickerConfig | None = None, clip=None) -> BouncePeaks:
    """Impact peaks of a (7, N) or (N,) clip: mixed down, high-passed RMS envelope above a noise-floor threshold.

    `clip`: the clip's `perception.audio.highpass.HighpassedClip`, to share its filtered mean with other features (None:
    made here).
    """
    from scipy import signal
    from scipy.ndimage import uniform_filter1d

    from perception.audio.highpass import HighpassedClip

    cfg = config or PeakPickerConfig()
    shape = np.shape(audio)
    if len(shape) not in (1, 2) or shape[-1] < 64:
        raise ValueError(f"audio: expected a (channels, samples) or (samples,) clip, got shape {shape}")
    fs = float(sample_rate)
    if clip is None:
        clip = HighpassedClip(audio, fs)
    x = clip.mono_zero_phase(cfg.highpass_hz)       # the channel mean itself when the corner is out of range
    win = max(1, int(round(cfg.window_s * fs)))
    hop = max(1, int(round(cfg.hop_s * fs)))
    env = np.sqrt(np.maximum(uniform_filter1d(x * x, win, mode="nearest")[::hop], 0.0))
    floor = float(np.percentile(env, cfg.floor_percentile))
    if not floor > 0.0:
        floor = float(env[env > 0].min()) if np.any(env > 0) else 1e-12
    db = 20.0 * np.log10(np.maximum(env, 1e-30) / floor)
    distance = max(1, int(round(cfg.min_separation_s / cfg.hop_s)))
    peaks, _ = signal.find_peaks(db, height=cfg.threshold_db, distance=distance, prominence=cfg.prominence_db)
    times = start_time_s + peaks * hop / fs
    return BouncePeaks(times.astype(np.float64), db[peaks].astype(np.float64), floor)
