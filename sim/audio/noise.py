"""Background noise at the microphones: diffuse ambient noise, the arm's motors, and self-noise.

- Ambient: a spherically isotropic diffuse field. Per frequency, the channels' cross-spectral matrix is the diffuse
  coherence sinc(2 f d_ij / c) (d_ij the microphone spacing) times a power spectrum falling by
  `ambient_slope_db_per_octave`; independent complex Gaussian spectra are mixed by a square root of the coherence
  matrix (evaluated on 100 Hz bands). Its rms over all channels equals the configured level exactly.
- Motors: each joint is a point source at its position (direct path and table reflection, like every source): a hum
  (fundamental and harmonics, each `motor_harmonic_rolloff_db` below the previous, random phases) plus a Gaussian
  band of whine, detuned per joint, at `motor_level_db_spl_at_1m` each.
- Self-noise: white Gaussian noise, independent per channel, at `self_noise_dbfs`.
Ambient and motor noise are synthesised as periodic signals over the clip, in the frequency domain.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import fft as sfft

from sim.audio.calibration import db_spl_to_pa_rms, dbfs_to_rms_fs
from sim.audio.config import NoiseConfig, TablePlateConfig
from sim.audio.propagation import phase_ramp, table_image_paths

_COHERENCE_BAND_HZ = 100.0
_MAX_FRACTION_OF_FS = 0.45


def _power_of_spectrum(spec: np.ndarray, n: int, interior: bool = False) -> float:
    """Mean square (per sample, averaged over rows) of the real signals whose rfft (length n) is `spec` (C, F); with
    `interior`, `spec` holds only bins strictly between DC and Nyquist (zero elsewhere)."""
    w = np.full(spec.shape[-1], 2.0)
    if not interior:
        w[0] = 1.0
        if n % 2 == 0:
            w[-1] = 1.0
    return float(np.sum(w * (spec.real ** 2 + spec.imag ** 2)) / (n * n * spec.shape[0]))


def diffuse_spectrum(mics_m: np.ndarray, n: int, fs: int, speed_of_sound_mps: float, rng: np.random.Generator,
                     slope_db_per_octave: float, band_hz: tuple) -> np.ndarray:
    """(M, n//2 + 1) rfft of a diffuse-field noise at the microphones whose time signals have unit rms overall."""
    mics = np.asarray(mics_m, dtype=float)
    m = len(mics)
    n_bins = n // 2 + 1
    spec = np.zeros((m, n_bins), dtype=complex)
    lo, hi = band_hz[0], min(band_hz[1], _MAX_FRACTION_OF_FS * fs)
    k0 = max(1, int(math.ceil(lo * n / fs)))
    k1 = min(n_bins, int(math.floor(hi * n / fs)) + 1)
    if k1 <= k0:
        return spec
    per_band = max(1, int(round(_COHERENCE_BAND_HZ * n / fs)))  # bins per coherence band
    n_bands = -(-(k1 - k0) // per_band)
    width = n_bands * per_band
    f = (k0 + np.arange(width)) * fs / n
    shape = (f / 1000.0) ** (slope_db_per_octave / (20.0 * math.log10(2.0)))
    shape[k1 - k0:] = 0.0
    z = rng.standard_normal((2, m, width), dtype=np.float32)  # real and imaginary parts, independent per channel
    dist = np.linalg.norm(mics[:, None, :] - mics[None, :, :], axis=2)
    centres = f.reshape(n_bands, per_band).mean(axis=1)
    vals, vecs = np.linalg.eigh(np.sinc(2.0 * centres[:, None, None] * dist[None] / speed_of_sound_mps))
    mix = vecs * np.sqrt(np.clip(vals, 0.0, None))[:, None, :]  # (G, M, M): mix mix^T = coherence
    z = z.reshape(2, m, n_bands, per_band).transpose(2, 1, 0, 3).reshape(n_bands, m, 2 * per_band)
    # einsum's own loop, not BLAS: the sum order must not depend on the thread count (seed reproducibility).
    mixed = np.einsum("gij,gjk->gik", mix.astype(np.float32), z, optimize=False)
    mixed = mixed.reshape(n_bands, m, 2, per_band)  # (G, M, re/im, B)
    mixed = (mixed[:, :, 0] + 1j * mixed[:, :, 1]).transpose(1, 0, 2).reshape(m, width)
    spec[:, k0:k1] = mixed[:, : k1 - k0] * shape[: k1 - k0]
    power = _power_of_spectrum(spec[:, k0:k1], n, interior=True)
    return spec / math.sqrt(power) if power > 0 else spec


def diffuse_noise(mics_m: np.ndarray, n: int, fs: int, speed_of_sound_mps: float, rng: np.random.Generator,
                  slope_db_per_octave: float = 0.0, band_hz: tuple = (20.0, 20000.0)) -> np.ndarray:
    """(M, n) diffuse-field noise at the microphones, unit rms over all channels."""
    return sfft.irfft(diffuse_spectrum(mics_m, n, fs, speed_of_sound_mps, rng, slope_db_per_octave, band_hz), n=n,
                      axis=1)


def motor_spectrum(motor_positions_m: np.ndarray, mics_m: np.ndarray, config: NoiseConfig,
                   table: TablePlateConfig, n: int, fs: int, speed_of_sound_mps: float,
                   rng: np.random.Generator) -> np.ndarray:
    """(M, n//2 + 1) rfft of the pressure (Pa) at the microphones from motor noise at each of the K joints."""
    mics = np.asarray(mics_m, dtype=float)
    n_bins = n // 2 + 1
    spec = np.zeros((len(mics), n_bins), dtype=complex)
    f_max = _MAX_FRACTION_OF_FS * fs
    power = db_spl_to_pa_rms(config.motor_level_db_spl_at_1m) ** 2
    whine_ratio = 10.0 ** (config.motor_whine_to_hum_db / 10.0)
    hum_power, whine_power = power / (1.0 + whine_ratio), power * whine_ratio / (1.0 + whine_ratio)
    for pos in np.asarray(motor_positions_m, dtype=float).reshape(-1, 3):
        delays, gains = table_image_paths(pos, mics, table, speed_of_sound_mps)
        detune = 1.0 + rng.uniform(-config.motor_detune_fraction, config.motor_detune_fraction)
        harmonics = np.arange(1, config.motor_harmonics + 1)
        freqs = harmonics * config.motor_hum_hz * detune
        amps = 10.0 ** (-(harmonics - 1) * config.motor_harmonic_rolloff_db / 20.0)
        phases = rng.uniform(0.0, 2.0 * np.pi, len(harmonics))
        ok = freqs < f_max
        if ok.any():
            amps = amps[ok] * math.sqrt(2.0 * hum_power / np.sum(amps[ok] ** 2))
            bins = np.clip(np.round(freqs[ok] * n / fs).astype(int), 1, n_bins - 1)
            tones = amps * n / 2.0 * np.exp(1j * phases[ok])
            response = np.einsum("mp,mpk->mk", gains, np.exp(-2j * np.pi * (delays * fs)[..., None] * bins / n))
            np.add.at(spec, (slice(None), bins), response * tones)
        centre = config.motor_whine_centre_hz * detune
        width = config.motor_whine_bandwidth_hz
        b0 = max(1, int(math.floor((centre - 3.0 * width) * n / fs)))
        b1 = min(int(math.ceil(min(centre + 3.0 * width, f_max) * n / fs)), n_bins - 1)
        if b1 > b0 and whine_power > 0:
            fb = np.arange(b0, b1) * fs / n
            noise = rng.standard_normal((2, b1 - b0))
            whine = (noise[0] + 1j * noise[1]) * np.exp(-0.5 * ((fb - centre) / width) ** 2)
            whine *= math.sqrt(whine_power / _power_of_spectrum(whine[None], n, interior=True))
            response = np.einsum("mp,mpf->mf", gains, phase_ramp(delays * fs, n, b1 - b0, b0))
            spec[:, b0:b1] += response * whine
    return spec


def background_pressure(mics_m: np.ndarray, motor_positions_m: np.ndarray, config: NoiseConfig,
                        table: TablePlateConfig, n: int, fs: int, speed_of_sound_mps: float,
                        rng: np.random.Generator, mic_delay_offsets_s: np.ndarray | None = None) -> np.ndarray:
    """(M, n) ambient plus motor noise pressure (Pa) at the microphones, each channel optionally delayed by
    `mic_delay_offsets_s` (M,) s (the channels' delay mismatch)."""
    mics = np.asarray(mics_m, dtype=float)
    spec = np.zeros((len(mics), n // 2 + 1), dtype=complex)
    if config.ambient_enabled:
        spec += db_spl_to_pa_rms(config.ambient_level_db_spl) * diffuse_spectrum(
            mics, n, fs, speed_of_sound_mps, rng, config.ambient_slope_db_per_octave, config.ambient_band_hz)
    if config.motor_enabled and len(motor_positions_m):
        spec += motor_spectrum(motor_positions_m, mics, config, table, n, fs, speed_of_sound_mps, rng)
    if not (config.ambient_enabled or (config.motor_enabled and len(motor_positions_m))):
        return np.zeros((len(mics), n))
    if mic_delay_offsets_s is not None and np.any(mic_delay_offsets_s):
        spec *= phase_ramp(np.asarray(mic_delay_offsets_s, dtype=float) * fs, n, n // 2 + 1)
    return sfft.irfft(spec.astype(np.complex64), n=n, axis=1)  # single precision: rounding far below self-noise


def self_noise(n_channels: int, n: int, level_dbfs: float, rng: np.random.Generator) -> np.ndarray:
    """(n_channels, n) white Gaussian self-noise in FS units, rms `level_dbfs` (AES17)."""
    return dbfs_to_rms_fs(level_dbfs) * rng.standard_normal((n_channels, n), dtype=np.float32)
