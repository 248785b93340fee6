"""The entry point: synthesise a drop's 7-channel clip from its contact log.

Signal chain per sound event (an impact, or the sliding frames on one surface in one 5 cm grid cell):

    force f (N·s per sample) -> [direct + table-image paths per microphone, fractional delays, 1/r]
                              + [f * room reflections RIR of the contact's cell]   -> "force at the microphones"
                             -> * modal response h of the struck surface and the object (Pa at 1 m per N·s)

Propagation and the room are linear and time-invariant per event, so they commute with the modal filter, and the
cheap operations run on the short force signal. The late reverberation tail is one per drop, applied to the sum of all
events' radiated pressure at 1 m. Ambient and motor noise are added in pascals, everything is scaled by the
sensitivity and each channel's gain mismatch, self-noise is added, and samples are clipped at ±1.0 FS (overload).

Timing: sim time t (release at 0) maps to clip sample (t - start_time_s) fs with start_time_s = -lead; a contact
logged at t radiates from t (a contact's sound starts at its logged step) and reaches microphone m at
t + |p - m| / c.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import signal as ssig

from rig.mic_array import N_MICS, mic_positions_m
from sim.audio.calibration import fs_per_pa
from sim.audio.config import AudioConfig, MicArrayConfig
from sim.audio.friction import friction_force, friction_frames, modal_rms_gain
from sim.audio.modal import draw_hits, force_train, modal_response
from sim.audio.noise import background_pressure, self_noise
from sim.audio.propagation import PAD, render_batch, table_image_paths
from sim.audio.room import RoomReverb
from sim.contacts import ContactLog

if TYPE_CHECKING:
    from sim.realism.audio import AudioEffects

FRICTION_GROUP_M = 0.05  # sliding frames in one grid cell of this size share one modal response


@dataclass(frozen=True)
class AudioClip:
    """A synthesised recording.

    Attributes:
        samples: (7, N) float32 in full-scale units, within [-1, 1].
        sample_rate: Hz.
        start_time_s: sim time of the first sample (s; the release is at 0, so this is -lead).
        mic_positions_m: (7, 3) world positions of the channels (m).
    """

    samples: np.ndarray
    sample_rate: int
    start_time_s: float
    mic_positions_m: np.ndarray

    @property
    def duration_s(self) -> float:
        return self.samples.shape[1] / self.sample_rate

    def times_s(self) -> np.ndarray:
        """(N,) sim time of each sample (s)."""
        return self.start_time_s + np.arange(self.samples.shape[1]) / self.sample_rate


def _convolve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Full linear convolution along the last axis (broadcasting rows), by FFT in single precision: its rounding
    (~1e-7 of the peak) lies 50 dB below the microphones' self-noise and halves the cost."""
    return ssig.fftconvolve(a.astype(np.float32), b.astype(np.float32), axes=1)


def _add_clipped(out: np.ndarray, block: np.ndarray, offset: int) -> None:
    """out[..., offset:offset + L] += block, dropping what falls outside out."""
    n = out.shape[-1]
    a, b = max(offset, 0), min(offset + block.shape[-1], n)
    if a < b:
        out[..., a:b] += block[..., a - offset: b - offset]


def _check_inputs(contacts, config, mic_config, object_mass_kg, motor_positions_m, rng) -> np.ndarray:
    if not isinstance(contacts, ContactLog):
        raise ValueError(f"contacts must be a ContactLog, got {type(contacts).__name__}")
    if not isinstance(config, AudioConfig):
        raise ValueError(f"config must be an AudioConfig, got {type(config).__name__}")
    if not isinstance(mic_config, MicArrayConfig):
        raise ValueError(f"mic_config must be a MicArrayConfig, got {type(mic_config).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if isinstance(object_mass_kg, bool) or not isinstance(object_mass_kg, (int, float, np.floating, np.integer)) \
            or not math.isfinite(float(object_mass_kg)) or float(object_mass_kg) <= 0.0:
        raise ValueError(f"object_mass_kg must be a finite positive number, got {object_mass_kg!r}")
    motors = np.asarray(motor_positions_m, dtype=float)
    if motors.size == 0:
        motors = motors.reshape(0, 3)
    if motors.ndim != 2 or motors.shape[1] != 3:
        raise ValueError(f"motor_positions_m must have shape (K, 3), got {motors.shape}")
    if not np.all(np.isfinite(motors)):
        raise ValueError("motor_positions_m contains NaN or inf")
    if not math.isfinite(contacts.time_step_s) or contacts.time_step_s <= 0:
        raise ValueError(f"contacts.time_step_s must be a finite positive number, got {contacts.time_step_s!r}")
    arr = contacts.arrays()
    for key in ("t_s", "position_m", "normal_impulse_Ns", "approach_speed_mps", "slip_speed_mps"):
        bad = ~np.isfinite(arr[key])
        if bad.any():
            row = int(np.flatnonzero(bad.reshape(len(arr["t_s"]), -1).any(axis=1))[0])
            raise ValueError(f"contacts.{key} row {row} is not finite: {arr[key][row]!r}")
    if np.any(arr["normal_impulse_Ns"] < 0):
        row = int(np.flatnonzero(arr["normal_impulse_Ns"] < 0)[0])
        raise ValueError(f"contacts.normal_impulse_Ns row {row} is negative: {arr['normal_impulse_Ns'][row]!r}")
    return motors


class _Mixer:
    """Accumulates events into the acoustic buffer (7, N) Pa and the dry buffer (N,) Pa at 1 m."""

    def __init__(self, n: int, fs: int, mics: np.ndarray, delay_offsets_s: np.ndarray, config: AudioConfig,
                 room: RoomReverb | None):
        self.n, self.fs, self.mics, self.config, self.room = n, fs, mics, config, room
        self.delay_offsets_s = delay_offsets_s
        self.acoustic = np.zeros((N_MICS, n))
        self.dry = np.zeros(n)

    def paths(self, positions_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Delays (R, 7, 2) s, with the channels' delay mismatch, and gains (R, 7, 2) from R positions (R, 3)."""
        delays, gains = table_image_paths(positions_m, self.mics, self.config.impact.table,
                                          self.config.speed_of_sound_mps)
        return delays + self.delay_offsets_s[None, :, None], gains

    def add_event(self, h: np.ndarray, signals: np.ndarray, starts: np.ndarray, positions: np.ndarray) -> None:
        """One event: R force pieces (R, W) emitted at clip samples `starts` (R,) from `positions` (R, 3), all
        radiating through the modal response h."""
        starts = np.asarray(starts, dtype=float)
        origin = int(math.floor(starts.min())) - PAD
        rel = starts - origin
        delays, gains = self.paths(np.asarray(positions, dtype=float).reshape(-1, 3))
        rirs = {}
        if self.room is not None:
            for i, p in enumerate(positions):
                rirs.setdefault(self.room.cell_of(p), (self.room.early_rir(p), []))[1].append(i)
        width = signals.shape[1]
        reach = max(int(np.ceil(delays.max() * self.fs)) + 2 * PAD,
                    max((r.shape[1] for r, _ in rirs.values()), default=0))
        length = int(np.ceil(rel.max())) + width + reach + 2
        block = np.zeros((N_MICS + 1, length))
        render_batch(block[:N_MICS], signals, rel, delays, gains, self.fs)
        whole = np.round(rel).astype(np.int64)
        for i in range(len(signals)):
            block[N_MICS, whole[i]: whole[i] + width] += signals[i]
        for rir, members in rirs.values():
            lo = int(whole[members].min())
            seg = np.zeros(int(whole[members].max()) - lo + width)
            for i in members:
                seg[whole[i] - lo: whole[i] - lo + width] += signals[i]
            _add_clipped(block[:N_MICS], _convolve(seg[None, :], rir), lo)
        out = _convolve(block, h[None, :])
        _add_clipped(self.acoustic, out[:N_MICS], origin)
        _add_clipped(self.dry, out[N_MICS], origin)

    def add_tail(self) -> None:
        tail = self.room.tail() if self.room is not None else None
        if tail is None:
            return
        start, rir = tail
        live = np.flatnonzero(self.dry)
        if len(live) == 0 or live[0] + start >= self.n:
            return
        k0 = int(live[0])
        seg = self.dry[k0: self.n - start]
        _add_clipped(self.acoustic, _convolve(seg[None, :], rir), k0 + start)


def synthesize_drop_audio(contacts: ContactLog, config: AudioConfig, mic_config: MicArrayConfig,
                          object_mass_kg: float, motor_positions_m: np.ndarray,
                          rng: np.random.Generator, effects: AudioEffects | None = None) -> AudioClip:
    """Synthesise the array's clip of one drop from its contact events.

    Args:
        contacts: the drop's contact log (sim times, release at t = 0).
        config: the audio section of the scenario.
        mic_config: the microphones section of the scenario.
        object_mass_kg: mass of the dropped object (kg); scales the object's modes and contact durations.
        motor_positions_m: (K, 3) world positions of the arm's joints, the motor-noise sources (K may be 0).
        rng: the drop's audio generator; the same state gives a bitwise identical clip.
        effects: a `realistic` drop's additions (`sim.realism.audio.AudioEffects`: room noise, the gripper click,
            distributed table radiation, channel gain and phase errors, an audio-video offset); None (`ideal`) leaves
            the clip as it always was, and `rng` is drawn from the same way either way.

    Returns:
        An AudioClip of config.duration_s covering sim times [start_time_s, start_time_s + duration_s).

    Raises:
        ValueError: wrong types, shapes, NaN/inf inputs, or microphones outside the room.
    """
    motors = _check_inputs(contacts, config, mic_config, object_mass_kg, motor_positions_m, rng)
    mass = float(object_mass_kg)
    fs = int(config.sample_rate_hz)
    n = int(round(config.duration_s * fs))
    mics = mic_positions_m(mic_config)
    seeds = rng.integers(0, np.iinfo(np.int64).max, size=6)
    rng_clock, rng_array, rng_room, rng_impact, rng_friction, rng_noise = (np.random.default_rng(s) for s in seeds)

    lead = float(rng_clock.uniform(*config.clock.lead_range_s))
    start_time = -lead
    # The clip claims to start at start_time; with an audio-video offset its content was recorded from another time.
    t0 = start_time if effects is None else start_time - effects.av_offset_s
    gain_db = rng_array.normal(0.0, mic_config.gain_mismatch_db_std, N_MICS)
    delay_offsets = rng_array.normal(0.0, mic_config.delay_mismatch_std_s, N_MICS)
    if effects is not None:   # the drawn channel gains replace the normal-distributed ones (drawn all the same)
        gain_db = effects.gain_db
    room = RoomReverb(config.room, mics, fs, config.speed_of_sound_mps, rng_room) if config.room.enabled else None
    mixer = _Mixer(n, fs, mics, delay_offsets, config, room)

    imp_cfg = config.impact
    for impact in contacts.impacts(imp_cfg.min_approach_speed_mps):
        start = (impact.t_s - t0) * fs
        offsets, impulses, durations = draw_hits(impact.impulse_Ns, impact.approach_speed_mps, mass, imp_cfg,
                                                 rng_impact)
        if start >= n:
            continue
        force = force_train(offsets, impulses, durations, fs, imp_cfg.contact_pulse)
        h = modal_response(impact.surface, impact.position_m, mass, imp_cfg, fs)
        position = np.asarray(impact.position_m, dtype=float)[None, :]
        if effects is None or impact.surface != "table" or len(effects.draw.audio.radiator_xy_m) == 0:
            mixer.add_event(h, force[None, :], np.array([start]), position)
        else:   # the plate's response also leaves from points spread over the top, not only the contact point
            share, radiators = effects.draw.audio.radiator_share, effects.radiators_m()
            pieces = np.vstack([force[None, :] * (1.0 - share),
                                np.repeat(force[None, :] * (share / len(radiators)), len(radiators), axis=0)])
            mixer.add_event(h, pieces, np.full(len(pieces), start), np.vstack([position, radiators]))

    if effects is not None:   # the gripper's opening click at the release (t = 0), from the pads
        click = effects.click(fs)
        mixer.add_event(np.ones(1), click[None, :], np.array([(0.0 - t0) * fs]),
                        np.asarray(effects.click_position_m, dtype=float)[None, :])

    if config.friction.enabled:
        frames = friction_frames(contacts, config.friction, t0, n, fs, imp_cfg.min_approach_speed_mps)
        forces = friction_force(frames, config.friction, fs, rng_friction)
        if len(frames):
            cells = np.floor(frames.position_m / FRICTION_GROUP_M).astype(np.int64)
            groups: dict[tuple, list[int]] = {}
            for i in range(len(frames)):
                groups.setdefault((frames.surface[i], *cells[i].tolist()), []).append(i)
            for key in sorted(groups, key=lambda k: (groups[k][0], k[0])):
                idx = np.asarray(groups[key])
                weights = frames.normal_force_N[idx]
                centre = (weights[:, None] * frames.position_m[idx]).sum(0) / max(weights.sum(), 1e-12)
                h = modal_response(key[0], centre, mass, imp_cfg, fs)
                gain = modal_rms_gain(h, config.friction, fs)
                scale = config.friction.pressure_pa_at_1m_per_N / gain if gain > 0 else 0.0
                mixer.add_event(h, forces[idx] * scale, frames.start_samples[idx].astype(float), frames.position_m[idx])

    mixer.add_tail()
    acoustic = mixer.acoustic
    acoustic += background_pressure(mics, motors, config.noise, imp_cfg.table, n, fs, config.speed_of_sound_mps,
                                    rng_noise, delay_offsets)
    if effects is not None:   # room noise, then each channel's phase error as a delay of everything it picks up
        from sim.realism.audio import delay_channels

        acoustic += effects.noise_pressure(mics, n, fs, config.speed_of_sound_mps)
        acoustic = delay_channels(acoustic, effects.delays_s, fs)
    samples = acoustic * (fs_per_pa(config.sensitivity_dbfs_at_94db_spl) * 10.0 ** (gain_db / 20.0))[:, None]
    if config.noise.self_noise_enabled:
        samples += self_noise(N_MICS, n, config.noise.self_noise_dbfs, rng_noise)
    np.clip(samples, -1.0, 1.0, out=samples)
    samples = samples.astype(np.float32)
    samples.setflags(write=False)
    mics = mics.copy()
    mics.setflags(write=False)
    return AudioClip(samples, fs, start_time, mics)
