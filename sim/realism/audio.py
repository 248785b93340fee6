"""Audio realism: the room, noise, microphone and converter of one `realistic` drop.

`realistic_configs` turns the scenario's audio and microphone sections into this drop's (the drawn room, the table's
material, the motors' level; the synthesis's own ambient noise and channel mismatches off, because this module draws
them instead). `AudioEffects` is what `sim.audio.synth.synthesize_drop_audio` applies on top:

- diffuse room noise at a drawn A-weighted level, mixed from four spectra (`room_noise`): ventilation (broadband,
  falling 5 dB/octave above 100 Hz), fans (a broadband hump with blade-pass tones), babble (the long-term speech
  spectrum, modulated at the syllable rate) and machinery (mains-harmonic hum and a servo whine), spatially
  coherent across the array as a diffuse field;
- the gripper's opening click at the release, radiated from the pads;
- part of the table's response radiated from fixed points spread over the top, besides the contact point;
- per-channel gain and phase errors: the gain multiplies the channel; the phase error is the channel delay that
  shifts the phase by the drawn angle at PHASE_REFERENCE_HZ (causal, as a capsule's response is; `delay_channels`
  delays the whole channel's pressure, reflections and noise included), an extra pre-converter
  gain, an audio-video offset, and clipping at full scale (the synthesis clips).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft

from sim.audio.config import AudioConfig, MicArrayConfig
from sim.audio.noise import diffuse_spectrum
from sim.realism.draw import SensorDraw

P_REF_PA = 20e-6
NOISE_COMPONENTS = ("ventilation", "fans", "babble", "machinery")
_BAND_HZ = (20.0, 20000.0)
PHASE_REFERENCE_HZ = 1000.0   # where a phase tolerance is specified (the delay that gives the angle there)
_SYLLABLE_RATE_HZ = 4.0     # babble's envelope modulation (the syllable rate of running speech)
_BABBLE_MODULATION = 0.5    # its depth


def a_weighting(f_hz: np.ndarray) -> np.ndarray:
    """Amplitude gain of the A-weighting curve (IEC 61672-1: the analytic form with its four pole frequencies,
    normalised to 1 at 1 kHz)."""
    f2 = np.asarray(f_hz, dtype=float) ** 2
    ra = (12194.0 ** 2 * f2 ** 2) / ((f2 + 20.6 ** 2) * np.sqrt((f2 + 107.7 ** 2) * (f2 + 737.9 ** 2))
                                    * (f2 + 12194.0 ** 2))
    return ra * 10.0 ** (2.0 / 20.0)


def _bump(f: np.ndarray, centre: float, width: float) -> np.ndarray:
    return np.exp(-0.5 * ((f - centre) / width) ** 2)


def component_psd(name: str, f_hz: np.ndarray, fan_blade_pass_hz: float) -> np.ndarray:
    """Power spectral shape (arbitrary scale) of one noise component at frequencies `f_hz`."""
    f = np.maximum(np.asarray(f_hz, dtype=float), 1.0)
    if name == "ventilation":
        return np.where(f < 100.0, 1.0, (f / 100.0) ** (-5.0 / (10 * math.log10(2))))
    if name == "fans":
        broadband = _bump(np.log2(f), math.log2(1200.0), 1.2) + 0.05
        tones = sum(10.0 ** (-(k - 1) * 6.0 / 10) * 200.0 * _bump(f, k * fan_blade_pass_hz, 3.0) for k in (1, 2, 3))
        return broadband + tones
    if name == "babble":
        return np.where(f < 500.0, 1.0, (f / 500.0) ** (-9.0 / (10 * math.log10(2)))) \
            * (f > 100.0)
    if name == "machinery":
        hum = sum(10.0 ** (-(k - 1) * 3.0 / 10) * 100.0 * _bump(f, 100.0 * k, 2.0) for k in range(1, 9))
        return hum + 0.5 * _bump(f, 3500.0, 800.0) + 1e-3
    raise ValueError(f"unknown noise component {name!r}; valid components are {', '.join(NOISE_COMPONENTS)}")


def a_weighted_power(spec: np.ndarray, n: int, fs: int) -> float:
    """Mean square (Pa², averaged over channels) of the A-weighted real signals whose rfft (length n) is `spec`."""
    f = np.arange(spec.shape[-1]) * fs / n
    w = np.full(spec.shape[-1], 2.0)
    w[0] = 1.0
    if n % 2 == 0:
        w[-1] = 1.0
    p = np.abs(spec * a_weighting(f)) ** 2
    return float((w * p).sum() / (n * n * spec.shape[0]))


def room_noise(mics_m: np.ndarray, n: int, fs: int, speed_of_sound_mps: float, level_dba: float,
               weights, fan_blade_pass_hz: float, rng: np.random.Generator) -> np.ndarray:
    """(M, n) diffuse room noise (Pa) whose A-weighted level, averaged over the channels, is `level_dba` dB(A).

    Each component is a diffuse field (`sim.audio.noise.diffuse_spectrum`: coherence sinc(k d) between microphones)
    shaped by its spectrum and scaled to the share `weights[i]` of the A-weighted power; babble is then modulated at
    the syllable rate. The sum is rescaled so that its A-weighted mean square equals the target exactly.
    """
    f = np.arange(n // 2 + 1) * fs / n
    total = np.zeros((len(mics_m), n))
    for name, weight in zip(NOISE_COMPONENTS, weights):
        if weight <= 0:
            continue
        spec = diffuse_spectrum(mics_m, n, fs, speed_of_sound_mps, rng, 0.0, _BAND_HZ)
        spec = spec * np.sqrt(component_psd(name, f, fan_blade_pass_hz))
        x = sfft.irfft(spec, n=n, axis=1)
        if name == "babble":
            t = np.arange(n) / fs
            env = 1.0 + _BABBLE_MODULATION * np.sin(2 * np.pi * _SYLLABLE_RATE_HZ * t + rng.uniform(0, 2 * np.pi))
            x = x * env
        power = a_weighted_power(sfft.rfft(x, axis=1), n, fs)
        if power > 0:
            total += x * math.sqrt(weight / power)
    power = a_weighted_power(sfft.rfft(total, axis=1), n, fs)
    target = (P_REF_PA * 10.0 ** (level_dba / 20.0)) ** 2
    return total * math.sqrt(target / power) if power > 0 else total


def gripper_click(fs: int, peak_pa_at_1m: float, rng: np.random.Generator) -> np.ndarray:
    """(L,) pressure at 1 m (Pa) of the gripper's opening click: a few ms of damped metallic modes (2-7 kHz) struck
    by a short noise transient, peaking at `peak_pa_at_1m`."""
    t = np.arange(int(0.02 * fs)) / fs
    freqs = rng.uniform([1800.0, 3500.0, 6000.0], [2600.0, 4500.0, 7500.0])
    x = sum(a * np.exp(-t / 0.003) * np.sin(2 * np.pi * fr * t + rng.uniform(0, 2 * np.pi))
            for a, fr in zip((1.0, 0.7, 0.4), freqs))
    burst = int(0.0005 * fs)
    x[:burst] += rng.standard_normal(burst) * 0.5
    return x * (peak_pa_at_1m / np.abs(x).max())


def phase_delays_s(phase_deg: np.ndarray) -> np.ndarray:
    """(M,) channel delays (s) whose phase lag at PHASE_REFERENCE_HZ is `phase_deg` (deg)."""
    return np.asarray(phase_deg, dtype=float) / (360.0 * PHASE_REFERENCE_HZ)


def delay_channels(x: np.ndarray, delays_s: np.ndarray, fs: int) -> np.ndarray:
    """(M, N) signals with channel m delayed by delays_s[m] (s): a fractional delay by FFT phase ramp. It is
    circular, which is harmless for delays of a fraction of a sample on clips that start and end in noise."""
    n = x.shape[1]
    f = np.arange(n // 2 + 1) * fs / n
    spec = sfft.rfft(x, axis=1) * np.exp(-2j * np.pi * f[None, :] * np.asarray(delays_s)[:, None])
    return sfft.irfft(spec, n=n, axis=1)


@dataclass(frozen=True)
class AudioEffects:
    """What `synthesize_drop_audio` adds for a `realistic` drop (see the module docstring).

    Attributes:
        draw: the drop's audio draw (levels, gains, phases, room values, radiators).
        av_offset_s: the audio lags the video by this (s): an event at sim time t appears at clip time t + offset.
        click_position_m: (3,) world position of the gripper's pads at the release (the click's source).
        table_top_z_m: height of the table top (world, m) for the radiator points.
    """

    draw: SensorDraw
    av_offset_s: float
    click_position_m: np.ndarray
    table_top_z_m: float = 0.0

    @property
    def delays_s(self) -> np.ndarray:
        """(M,) channel delays of the phase errors (s)."""
        return phase_delays_s(self.draw.audio.mic_phase_deg)

    @property
    def gain_db(self) -> np.ndarray:
        """(M,) channel gains (dB): each microphone's error plus the common pre-converter gain."""
        return self.draw.audio.mic_gain_db + self.draw.audio.gain_boost_db

    def radiators_m(self) -> np.ndarray:
        """(K, 3) world points on the table top that also radiate the table's response."""
        xy = self.draw.audio.radiator_xy_m
        return np.column_stack([xy, np.full(len(xy), self.table_top_z_m)])

    def noise_pressure(self, mics_m: np.ndarray, n: int, fs: int, speed_of_sound_mps: float) -> np.ndarray:
        """(M, n) the drop's diffuse room noise (Pa)."""
        a = self.draw.audio
        rng = np.random.default_rng(a.noise_seed)
        return room_noise(mics_m, n, fs, speed_of_sound_mps, a.noise_level_dba, a.noise_weights, a.fan_blade_pass_hz,
                          rng)

    def click(self, fs: int) -> np.ndarray:
        a = self.draw.audio
        peak = P_REF_PA * 10.0 ** (a.click_level_db_spl_at_1m / 20.0)
        return gripper_click(fs, peak, np.random.default_rng(a.noise_seed + 1))


def realistic_configs(audio: AudioConfig, mics: MicArrayConfig, draw: SensorDraw,
                      table_height_m: float) -> tuple[AudioConfig, MicArrayConfig]:
    """This drop's audio and microphone sections: the drawn room and motor level, the table material's plate values;
    the synthesis's ambient noise and its normal-distributed channel mismatches off (`AudioEffects` replaces them)."""
    a, m = draw.audio, draw.physics.material
    room = dataclasses.replace(audio.room, enabled=True, randomize=False, size_m=tuple(a.room_size_m), rt60_s=a.rt60_s,
                               world_origin_in_room_m=(*a.table_origin_xy_in_room_m, table_height_m))
    noise = dataclasses.replace(audio.noise, ambient_enabled=False, motor_level_db_spl_at_1m=a.motor_level_db_spl_at_1m)
    plate = audio.impact.table
    plate = dataclasses.replace(plate, youngs_modulus_pa=m.youngs_modulus_pa, density_kg_m3=m.density_kg_m3,
                                damping_alpha_per_s=plate.damping_alpha_per_s * m.damping_factor,
                                damping_beta_s=plate.damping_beta_s * m.damping_factor)
    impact = dataclasses.replace(audio.impact, table=plate)
    audio = dataclasses.replace(audio, room=room, noise=noise, impact=impact)
    mics = dataclasses.replace(mics, gain_mismatch_db_std=0.0, delay_mismatch_std_s=0.0)
    return audio, mics


__all__ = ["AudioEffects", "NOISE_COMPONENTS", "PHASE_REFERENCE_HZ", "a_weighted_power", "a_weighting",
           "component_psd", "delay_channels", "gripper_click", "phase_delays_s", "realistic_configs", "room_noise"]
