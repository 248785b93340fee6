"""Sensor faults and noise applied to a drop's recording at evaluation time, each seeded per drop.

A perturbation acts on a `Recording`: what a robot records of one drop, the 7-channel 48 kHz audio and the wrist
camera's raw track (the colour tracker's per-frame detection, NaN where it found nothing). The observed trajectory
the models read is then rebuilt from the perturbed track exactly as the dataset builds it
(`perception.vision.trajectory.observed_trajectory`: the detections up to the last one, missing frames dropped, the
last 65, front-padded with the first), so a lost frame or a cut track changes the observation the way a real tracker
would. Nothing here reads a drop's truth: the wrist track is a recording, not an answer.

    rec = recording_of(drop)                                   # from a perception.data.format.Drop
    out, info = CONDITIONS["white_noise_40dB"].apply(rec, calibration, drop_seed)
    obs = out.observation()                                    # an Observation for predict_batch

**Levels.** The *impact peak* of a recording is the largest absolute sample over its 7 channels and its whole clip
(full-scale units): the direct sound of its loudest impact. Noise "L dB below the impact peak" has, on every channel,
a root-mean-square over the whole clip of exactly `peak * 10 ** (-L / 20)` (the drawn noise is rescaled per channel
to that value), so 20 log10(peak / rms(added noise)) = L. The sum is clipped at full scale (+-1), as the ADC would.

- **White noise**: independent Gaussian samples on every channel (the microphones' and amplifiers' own noise).
- **Room-like noise**: a diffuse ventilation / room spectrum. Its octave-band level falls 5 dB per octave above
  63 Hz (occupied labs, NC 40-55: `shared/facts/sensors.md`), i.e. a power spectral density proportional to
  f ** -(1 + 5 / (10 log10 2)) = f ** -2.66, flat from 20 to 63 Hz, nothing below 20 Hz; and spatially coherent
  across the array as an ideal diffuse field: the coherence of microphones i, j at frequency f is
  sinc(2 pi f d_ij / c) (d_ij their distance, c = 343 m/s), from the calibration's microphone positions
  (independent channels when the calibration has none).

**Microphone faults.** A dead microphone records zeros. The centre microphone is the channel nearest the array's
centroid; the ring microphone is the first other channel in channel order. Gain and phase mismatch at k times the
spec: every channel gets a gain drawn uniformly within +-k dB and a phase error drawn uniformly within +-2k degrees at
1 kHz, realised as a delay of phase / (360 * 1 kHz) (at most 5.6 us at 1x: 0.27 samples). The spec is the Microsoft
Speech SDK's microphone array recommendation for the 7-microphone circular array the Azure Kinect follows
("Amplitude Matching +-1 dB @ 1 kHz, Phase Matching +-2 deg @ 1 kHz", learn.microsoft.com/azure/ai-services/
speech-service/speech-sdk-microphone; `shared/facts/sensors.md` quotes the same figures as Microsoft's array
tolerances).

**Audio-video offset** of +t ms: the audio lags the video by t ms: every channel is delayed by round(t * 48) samples,
the first samples filled with the time-reversed start of the clip (background, at its level); -t ms advances it
(the end filled with the reversed tail). The clip keeps its length.

**Track faults.** Lost frames: a fraction f of the frames with a detection, round(f * n) of the n of them chosen
uniformly without replacement, lose it (at least one detection is kept). Track noise of s px: independent Gaussian
noise of standard deviation s px on both coordinates of every detection. Cut track: the tracker loses the object at
half its track: only the first ceil(n / 2) detections remain (the models have no input that says so: reported as is).

**Seeds.** Each (condition, drop) pair draws from its own generator: `numpy.random.default_rng` seeded with the first
8 bytes of sha256("<condition name>/<drop seed>"), so a condition's perturbation of a drop is the same on every run,
in any order and any subset of drops or conditions.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from perception.data.observation import SAMPLE_RATE_HZ, Calibration, Observation, check_audio
from perception.errors import PerceptionError
from perception.vision.trajectory import OBSERVED_LEN, observed_trajectory

SPEED_OF_SOUND_M_S = 343.0
GAIN_SPEC_DB = 1.0
PHASE_SPEC_DEG = 2.0
PHASE_SPEC_AT_HZ = 1000.0
ROOM_SLOPE_DB_PER_OCTAVE = 5.0
ROOM_KNEE_HZ = 63.0
ROOM_LOW_CUT_HZ = 20.0
NOISE_LEVELS_DB = (60, 50, 40, 30, 20, 10)


class PerturbationError(PerceptionError, ValueError):
    """A perturbation was given a bad recording or parameter (a level, fraction or channel out of range)."""


@dataclass(frozen=True)
class Recording:
    """What the robot records of one drop.

    Attributes:
        audio: (7, N) float32 full-scale samples, channel order of the calibration.
        wrist_track_px: (T, 2) the wrist camera's raw track (wrist px at the release pose), NaN rows where the tracker
            found nothing.
        sample_rate: Hz (48000).
    """

    audio: np.ndarray
    wrist_track_px: np.ndarray
    sample_rate: int = SAMPLE_RATE_HZ

    def __post_init__(self) -> None:
        object.__setattr__(self, "audio", check_audio(self.audio, self.sample_rate))
        t = np.asarray(self.wrist_track_px, dtype=float)
        if t.ndim != 2 or t.shape[1] != 2 or not np.isfinite(t).all(axis=1).any():
            raise PerturbationError(f"wrist_track_px must be (T, 2) with at least one detection, got shape "
                                    f"{t.shape}")
        object.__setattr__(self, "wrist_track_px", t)

    def observation(self) -> Observation:
        """The models' input: the audio and the observed trajectory rebuilt from the track."""
        return Observation(self.audio, observed_trajectory(self.wrist_track_px, OBSERVED_LEN), self.sample_rate)

    @property
    def detections(self) -> np.ndarray:
        """(T,) bool: the frames with a detection."""
        return np.isfinite(self.wrist_track_px).all(axis=1)


def recording_of(drop) -> Recording:
    """The `Recording` of a `perception.data.format.Drop`: its audio and raw wrist track. Datasets without a raw
    track (imported ones: T = 0) give the observed points after their front padding as the track."""
    track = np.asarray(drop.wrist_track_px, dtype=float).reshape(-1, 2)
    if not np.isfinite(track).all(axis=1).any():
        track = _real_points(np.asarray(drop.observed_px, dtype=float))
    return Recording(drop.audio, track, int(drop.sample_rate))


def _real_points(observed: np.ndarray) -> np.ndarray:
    """The points of a front-padded observed track from its last padding row on."""
    differs = np.flatnonzero(np.any(observed != observed[0], axis=1))
    return observed[differs[0] - 1:] if len(differs) else observed[-1:]


def drop_rng(condition: str, drop_seed: int) -> np.random.Generator:
    """The generator of one (condition, drop) pair (see the module docstring)."""
    digest = hashlib.sha256(f"{condition}/{int(drop_seed)}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


# --- audio ----------------------------------------------------------------------------------------------------------
def impact_peak(audio: np.ndarray) -> float:
    """The impact peak: the largest absolute sample over all channels and the whole clip (full-scale units)."""
    return float(np.max(np.abs(np.asarray(audio, dtype=np.float64))))


def _scaled_to_rms(noise: np.ndarray, rms: float) -> np.ndarray:
    now = np.sqrt(np.mean(noise ** 2, axis=1, keepdims=True))
    return noise * (rms / np.where(now > 0, now, 1.0))


def _add_noise(rec: Recording, noise: np.ndarray, level_db: float) -> tuple[Recording, dict]:
    if not (np.isfinite(level_db) and 0.0 <= level_db <= 120.0):
        raise PerturbationError(f"noise level {level_db!r} dB below the impact peak must be in [0, 120]")
    peak = impact_peak(rec.audio)
    rms = peak * 10.0 ** (-level_db / 20.0)
    added = _scaled_to_rms(noise, rms)
    out = np.clip(rec.audio.astype(np.float64) + added, -1.0, 1.0).astype(np.float32)
    return replace(rec, audio=out), {"impact_peak": peak, "noise_rms": rms, "clipped_samples":
                                     int(np.count_nonzero(np.abs(rec.audio + added) > 1.0))}


def white_noise(rec: Recording, rng: np.random.Generator, level_db: float) -> tuple[Recording, dict]:
    """Independent white Gaussian noise on every channel, `level_db` below the impact peak (rms, per channel)."""
    return _add_noise(rec, rng.standard_normal(rec.audio.shape), level_db)


def room_spectrum(freqs_hz: np.ndarray) -> np.ndarray:
    """Amplitude (sqrt of the power spectral density, 1 at the knee) of the room-like noise at `freqs_hz`."""
    f = np.asarray(freqs_hz, dtype=float)
    alpha = 1.0 + ROOM_SLOPE_DB_PER_OCTAVE / (10.0 * math.log10(2.0))
    psd = np.where(f >= ROOM_KNEE_HZ, (np.maximum(f, ROOM_KNEE_HZ) / ROOM_KNEE_HZ) ** -alpha, 1.0)
    psd = np.where(f < ROOM_LOW_CUT_HZ, 0.0, psd)
    return np.sqrt(psd)


_MIXING: dict = {}


def diffuse_mixing(mic_positions_m: np.ndarray, n_samples: int, sample_rate: int = SAMPLE_RATE_HZ) -> np.ndarray:
    """(n_samples // 2 + 1, 7, 7) per-frequency factors L with L L^T = the diffuse-field coherence matrix
    sinc(2 pi f d_ij / c) (kept for the last few arrays and lengths)."""
    pos = np.asarray(mic_positions_m, dtype=float)
    key = (pos.round(9).tobytes(), int(n_samples), int(sample_rate))
    if key not in _MIXING:
        f = np.fft.rfftfreq(int(n_samples), 1.0 / sample_rate)
        d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        gamma = np.sinc(2.0 * f[:, None, None] * d[None] / SPEED_OF_SOUND_M_S)      # np.sinc(x) = sin(pi x) / (pi x)
        w, v = np.linalg.eigh(gamma)
        if len(_MIXING) >= 4:
            _MIXING.pop(next(iter(_MIXING)))
        _MIXING[key] = v * np.sqrt(np.clip(w, 0.0, None))[:, None, :]
    return _MIXING[key]


def room_noise(rec: Recording, rng: np.random.Generator, level_db: float,
               mic_positions_m: np.ndarray | None = None) -> tuple[Recording, dict]:
    """Room-like noise (the module docstring's spectrum and diffuse coherence), `level_db` below the impact peak."""
    c, n = rec.audio.shape
    f = np.fft.rfftfreq(n, 1.0 / rec.sample_rate)
    z = (rng.standard_normal((c, len(f))) + 1j * rng.standard_normal((c, len(f)))) / np.sqrt(2.0)
    if mic_positions_m is not None:
        z = np.einsum("kij,jk->ik", diffuse_mixing(mic_positions_m, n, rec.sample_rate), z)
    noise = np.fft.irfft(z * room_spectrum(f)[None], n=n, axis=1)
    return _add_noise(rec, noise, level_db)


def centre_channel(calibration: Calibration | None) -> int:
    """The centre microphone's channel: the one nearest the array's centroid (channel 0 without positions)."""
    pos = None if calibration is None else calibration.mic_positions_m
    if pos is None:
        return 0
    return int(np.argmin(np.linalg.norm(pos - pos.mean(axis=0), axis=1)))


def ring_channel(calibration: Calibration | None) -> int:
    """The first ring microphone in channel order (the first channel that is not the centre)."""
    return 1 if centre_channel(calibration) == 0 else 0


def dead_channel(rec: Recording, channel: int) -> tuple[Recording, dict]:
    """Channel `channel` records zeros."""
    if not (0 <= int(channel) < rec.audio.shape[0]):
        raise PerturbationError(f"channel {channel!r} is not one of 0..{rec.audio.shape[0] - 1}")
    out = rec.audio.copy()
    out[int(channel)] = 0.0
    return replace(rec, audio=out), {"channel": int(channel)}


def fractional_delay(audio: np.ndarray, delays_s: np.ndarray, gains: np.ndarray, sample_rate: int) -> np.ndarray:
    """Each channel scaled by `gains[i]` and delayed by `delays_s[i]` (any real value, s) through the FFT, with
    64 samples of zero padding against wrap-around."""
    c, n = audio.shape
    m = n + 64
    spec = np.fft.rfft(audio.astype(np.float64), n=m, axis=1)
    f = np.fft.rfftfreq(m, 1.0 / sample_rate)
    spec *= np.asarray(gains, dtype=float)[:, None] * np.exp(-2j * np.pi * f[None] * np.asarray(delays_s)[:, None])
    return np.fft.irfft(spec, n=m, axis=1)[:, :n]


def mic_mismatch(rec: Recording, rng: np.random.Generator, times_spec: float) -> tuple[Recording, dict]:
    """Per-channel gain within +-times_spec * 1 dB and phase within +-times_spec * 2 deg at 1 kHz (as a delay)."""
    if not (np.isfinite(times_spec) and times_spec >= 0):
        raise PerturbationError(f"mismatch multiple {times_spec!r} must be >= 0")
    c = rec.audio.shape[0]
    gain_db = rng.uniform(-1.0, 1.0, c) * GAIN_SPEC_DB * times_spec
    phase_deg = rng.uniform(-1.0, 1.0, c) * PHASE_SPEC_DEG * times_spec
    delays = phase_deg / (360.0 * PHASE_SPEC_AT_HZ)
    out = fractional_delay(rec.audio, delays, 10.0 ** (gain_db / 20.0), rec.sample_rate)
    out = np.clip(out, -1.0, 1.0).astype(np.float32)
    return replace(rec, audio=out), {"gain_db": gain_db, "phase_deg_at_1khz": phase_deg, "delay_s": delays}


def av_offset(rec: Recording, offset_ms: float) -> tuple[Recording, dict]:
    """The audio delayed by `offset_ms` relative to the video (negative: advanced), by whole samples."""
    k = int(round(float(offset_ms) * rec.sample_rate / 1000.0))
    a = rec.audio
    n = a.shape[1]
    if abs(k) >= n:
        raise PerturbationError(f"offset {offset_ms} ms is longer than the {n / rec.sample_rate:.3f} s clip")
    out = a.copy()
    if k > 0:
        out[:, k:] = a[:, :-k]
        out[:, :k] = a[:, k - 1::-1]
    elif k < 0:
        k = -k
        out[:, :-k] = a[:, k:]
        out[:, -k:] = a[:, :n - k - 1:-1]
    return replace(rec, audio=out), {"offset_samples": int(round(float(offset_ms) * rec.sample_rate / 1000.0))}


# --- track ----------------------------------------------------------------------------------------------------------
def lose_frames(rec: Recording, rng: np.random.Generator, fraction: float) -> tuple[Recording, dict]:
    """round(fraction * n) of the n detections removed, chosen uniformly (at least one kept)."""
    if not (np.isfinite(fraction) and 0.0 <= fraction <= 1.0):
        raise PerturbationError(f"lost-frame fraction {fraction!r} must be in [0, 1]")
    idx = np.flatnonzero(rec.detections)
    k = min(int(round(fraction * len(idx))), len(idx) - 1)
    lost = np.sort(rng.choice(idx, size=k, replace=False)) if k else np.zeros(0, dtype=int)
    track = rec.wrist_track_px.copy()
    track[lost] = np.nan
    return replace(rec, wrist_track_px=track), {"lost_frames": lost, "detections": len(idx)}


def track_noise(rec: Recording, rng: np.random.Generator, std_px: float) -> tuple[Recording, dict]:
    """Gaussian noise of `std_px` on both coordinates of every detection."""
    if not (np.isfinite(std_px) and std_px >= 0):
        raise PerturbationError(f"track noise {std_px!r} px must be >= 0")
    ok = rec.detections
    track = rec.wrist_track_px.copy()
    noise = rng.standard_normal((int(ok.sum()), 2)) * std_px
    track[ok] += noise
    return replace(rec, wrist_track_px=track), {"noise_px": noise}


def cut_track(rec: Recording, fraction: float = 0.5) -> tuple[Recording, dict]:
    """Only the first ceil(fraction * n) of the n detections remain (the tracker loses the object there)."""
    if not (np.isfinite(fraction) and 0.0 < fraction <= 1.0):
        raise PerturbationError(f"cut fraction {fraction!r} must be in (0, 1]")
    idx = np.flatnonzero(rec.detections)
    keep = int(math.ceil(fraction * len(idx)))
    track = rec.wrist_track_px.copy()
    track[idx[keep:]] = np.nan
    return replace(rec, wrist_track_px=track), {"kept": keep, "detections": len(idx)}


# --- the conditions -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Condition:
    """A named perturbation. `perturb(rec, rng, calibration) -> (Recording, info)`; `kind`: audio, track or none."""

    name: str
    description: str
    kind: str
    perturb: Callable = field(repr=False)

    def apply(self, rec: Recording, calibration: Calibration | None, drop_seed: int) -> tuple[Recording, dict]:
        """This condition applied to one drop's recording, with the drop's own generator."""
        return self.perturb(rec, drop_rng(self.name, drop_seed), calibration)


def _conditions() -> dict[str, Condition]:
    c: list[Condition] = [Condition("clean", "the recording as it is", "none", lambda r, g, k: (r, {}))]
    for lv in NOISE_LEVELS_DB:
        c.append(Condition(f"white_noise_{lv}dB", f"white noise {lv} dB below the impact peak", "audio",
                           lambda r, g, k, lv=lv: white_noise(r, g, lv)))
    for lv in NOISE_LEVELS_DB:
        c.append(Condition(f"room_noise_{lv}dB", f"room-like (diffuse, -5 dB/octave) noise {lv} dB below the peak",
                           "audio", lambda r, g, k, lv=lv: room_noise(r, g, lv, None if k is None
                                                                      else k.mic_positions_m)))
    c += [Condition("dead_mic_centre", "the centre microphone records zeros", "audio",
                    lambda r, g, k: dead_channel(r, centre_channel(k))),
          Condition("dead_mic_ring", "the first ring microphone records zeros", "audio",
                    lambda r, g, k: dead_channel(r, ring_channel(k)))]
    for x in (1, 3):
        c.append(Condition(f"mic_mismatch_{x}x", f"gain within +-{x * GAIN_SPEC_DB:g} dB, phase within "
                           f"+-{x * PHASE_SPEC_DEG:g} deg at 1 kHz per channel ({x}x the spec)", "audio",
                           lambda r, g, k, x=x: mic_mismatch(r, g, x)))
    for ms in (20, -20):
        c.append(Condition(f"av_offset_{ms:+d}ms", f"audio {'behind' if ms > 0 else 'ahead of'} the video by "
                           f"{abs(ms)} ms", "audio", lambda r, g, k, ms=ms: av_offset(r, ms)))
    for pct in (10, 30):
        c.append(Condition(f"frames_lost_{pct}pct", f"{pct} % of the wrist detections lost", "track",
                           lambda r, g, k, pct=pct: lose_frames(r, g, pct / 100.0)))
    for px in (1, 3):
        c.append(Condition(f"track_noise_{px}px", f"{px} px Gaussian noise on every wrist detection", "track",
                           lambda r, g, k, px=px: track_noise(r, g, float(px))))
    c.append(Condition("track_cut_half", "the track cut at half its detections (as is; --quality-inputs models read "
                       "a cut flag)", "track", lambda r, g, k: cut_track(r, 0.5)))
    return {x.name: x for x in c}


CONDITIONS: dict[str, Condition] = _conditions()
"""Every built-in condition by name, in report order ('clean' first)."""


__all__ = ["CONDITIONS", "Condition", "PerturbationError", "Recording", "av_offset", "centre_channel", "cut_track",
           "dead_channel", "diffuse_mixing", "drop_rng", "fractional_delay", "impact_peak", "lose_frames",
           "mic_mismatch", "recording_of", "ring_channel", "room_noise", "room_spectrum", "track_noise",
           "white_noise"]
