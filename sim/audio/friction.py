"""Sliding noise from the contact log's sliding rows (van den Doel et al., FoleyAutomatic, 2001, in spirit).

Sliding rows are binned into frames on a fixed grid of `hop` samples (5 ms, or one physics step if that is longer),
per surface. A frame's normal force is its summed normal impulse over the frame's duration; its slip speed and
position are impulse-weighted means. Each frame gets a roughness force: white noise filtered to a log-normal band at
f_c = v / roughness wavelength and by the rolling low-pass, normalised to rms N (v / v_ref)^gamma, and windowed by
a sine window of 2 hop samples (the squared windows of consecutive frames sum to 1, so overlapping independent
noises keep a constant power). The caller drives the surface's
modal response with it, scaled by `modal_rms_gain` to the configured pressure, and propagates each frame from its own
position.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft

from sim.audio.config import FrictionSoundConfig
from sim.contacts import SURFACES, ContactLog

FRAME_S = 0.005


@dataclass(frozen=True)
class FrictionFrames:
    """Sliding contact aggregated into R frames.

    Attributes:
        hop: frame spacing (samples); each frame's signal spans 2 hop samples.
        start_samples: (R,) clip sample index (float) of each frame signal's first sample: frame j covers
            [j hop, (j + 1) hop) and its 2 hop window starts at (j - 1/2) hop.
        normal_force_N: (R,) mean normal force over the frame (N).
        slip_speed_mps: (R,) impulse-weighted slip speed (m/s).
        position_m: (R, 3) impulse-weighted contact point (world, m).
        surface: (R,) surface names.
    """

    hop: int
    start_samples: np.ndarray
    normal_force_N: np.ndarray
    slip_speed_mps: np.ndarray
    position_m: np.ndarray
    surface: np.ndarray

    def __len__(self) -> int:
        return len(self.start_samples)


def friction_frames(contacts: ContactLog, config: FrictionSoundConfig, clip_start_s: float, n_samples: int,
                    fs: int, impact_speed_mps: float = np.inf) -> FrictionFrames:
    """Bin the log's sliding rows (slip >= `min_slip_speed_mps`, normal impulse > 0, approaching slower than
    `impact_speed_mps`: rows of impacts carry the collision's impulse, not a sliding load) into frames within the
    clip."""
    hop = max(int(round(FRAME_S * fs)), int(round(contacts.time_step_s * fs)), 1)
    rows = contacts.sliding(config.min_slip_speed_mps)
    arr = contacts.arrays()
    if len(rows):
        rows = rows[(arr["normal_impulse_Ns"][rows] > 0.0) & (arr["approach_speed_mps"][rows] < impact_speed_mps)]
    empty = FrictionFrames(hop, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((0, 3)),
                           np.zeros(0, dtype=object))
    if len(rows) == 0:
        return empty
    t_mid = arr["t_s"][rows] - 0.5 * contacts.time_step_s
    # Frame j gathers the rows whose step midpoint falls in clip samples [j hop, (j + 1) hop) (ties go up).
    frame = np.floor((t_mid - clip_start_s) * fs / hop + 1e-6).astype(np.int64)
    code = np.array([SURFACES.index(s) for s in arr["surface"][rows]], dtype=np.int64)
    inside = (frame * hop >= 0) & (frame * hop < n_samples)
    if not inside.any():
        return empty
    rows, frame, code = rows[inside], frame[inside], code[inside]
    keys, inverse = np.unique(frame * len(SURFACES) + code, return_inverse=True)
    imp = arr["normal_impulse_Ns"][rows]
    total = np.bincount(inverse, weights=imp)
    speed = np.bincount(inverse, weights=imp * arr["slip_speed_mps"][rows]) / total
    pos = np.stack([np.bincount(inverse, weights=imp * arr["position_m"][rows, k]) for k in range(3)], axis=1)
    pos /= total[:, None]
    frame_of_key = keys // len(SURFACES)
    surface = np.array([SURFACES[k % len(SURFACES)] for k in keys], dtype=object)
    return FrictionFrames(hop, (frame_of_key - 0.5) * hop, total / (hop / fs), speed, pos, surface)


def band_gain(freq_hz: np.ndarray, slip_speed_mps: np.ndarray, config: FrictionSoundConfig) -> np.ndarray:
    """(R, F) amplitude response of the roughness band for R slip speeds at frequencies `freq_hz` (F,)."""
    lo, hi = config.band_centre_range_hz
    centre = np.clip(np.asarray(slip_speed_mps, dtype=float).reshape(-1) / config.roughness_wavelength_m, lo, hi)
    f = np.asarray(freq_hz, dtype=float)
    octaves = np.log2(np.maximum(f, 1e-9)[None, :] / centre[:, None])
    rolling = 1.0 / np.sqrt(1.0 + (f / config.rolling_lowpass_hz) ** 2)
    gain = np.exp(-0.5 * (octaves / config.band_width_octaves) ** 2) * rolling
    gain[:, f <= 0] = 0.0
    return gain


def friction_force(frames: FrictionFrames, config: FrictionSoundConfig, fs: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(R, 2 hop) windowed roughness force of each frame, as impulse per sample (the unit of `modal.force_train`),
    with rms N (v / v_ref)^gamma / fs: a unit force noise per newton of normal force, to be scaled by
    `pressure_pa_at_1m_per_N / modal_rms_gain(h, ...)` for the surface's modal response h."""
    r, w = len(frames), 2 * frames.hop
    if r == 0:
        return np.zeros((0, w))
    noise = rng.standard_normal((r, w))
    gain = band_gain(np.arange(w // 2 + 1) * fs / w, frames.slip_speed_mps, config)
    shaped = sfft.irfft(sfft.rfft(noise, axis=1) * gain, n=w, axis=1)
    rms = np.sqrt(np.mean(shaped ** 2, axis=1))
    target = frames.normal_force_N * (frames.slip_speed_mps / config.reference_speed_mps) ** config.speed_exponent
    scale = np.divide(target, rms, out=np.zeros_like(rms), where=rms > 0)
    window = np.sin(np.pi * (np.arange(w) + 0.5) / w)  # power-complementary: independent frames keep the power
    return shaped * (scale / fs)[:, None] * window[None, :]


def modal_rms_gain(h: np.ndarray, config: FrictionSoundConfig, fs: int) -> float:
    """Rms pressure (Pa) that h (Pa per N·s, per sample) radiates for a roughness force of 1 N rms at the reference
    slip speed: sqrt(mean |H|² |B|² / mean |B|²) / fs over the rfft bins."""
    n = sfft.next_fast_len(len(h), real=True)
    spec = np.abs(sfft.rfft(h, n=n)) ** 2
    band = band_gain(np.arange(n // 2 + 1) * fs / n, np.array([config.reference_speed_mps]), config)[0] ** 2
    denom = float(band.sum())
    return float(np.sqrt(np.sum(spec * band) / denom)) / fs if denom > 0 else 0.0
