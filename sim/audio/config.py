"""Configuration of the microphone array and of the drop-audio synthesis.

A scenario embeds `MicArrayConfig` as its `microphones:` section and `AudioConfig` as its `audio:` section; every field
has a default and a valid range, so a scenario only names what it changes. Units are in the field names (`_m`, `_s`,
`_hz`, `_db`, `_deg`, `_pa`); levels in dB SPL are re 20 µPa; dBFS follows AES17 (a full-scale sine reads 0 dBFS, so an
rms value x reads 20 log10(sqrt(2) x)).

Defaults and where they come from (shared/facts/sensors.md unless said otherwise):
- Array: Azure Kinect DK, centre microphone plus six on a 40 mm circle, 60° apart, first at +y of the array frame.
- Levels: -22 dBFS at 94 dB SPL (1 Pa rms reads 0.056 FS rms), overload 116 dB SPL (full scale), self-noise -87 dBFS.
- Wood: Rayleigh damping alpha 60 1/s, beta 2e-6 s; the block's own modes 9-15 kHz (orthotropic beech).
- Table: a simply supported MDF plate (E 4 GPa, 750 kg/m³, Poisson 0.25, 25 mm); its outline defaults to the world
  table of `sim.scenario.TableConfig` (1.4 x 1.0 m centred at (0.45, 0)); keep the two consistent.
- Room: 6 x 5 x 3 m, RT60 0.35 s (a measured lab spans 0.16-0.61 s); background noise ~45 dB falling 5 dB/octave.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from rig.config import bounded
from rig.mic_array import MicArrayConfig  # noqa: F401 - a scenario section, defined with its geometry
from sim.errors import ScenarioError


def _check_range_pair(key: str, pair: tuple[float, ...]) -> None:
    if pair[0] > pair[1]:
        raise ScenarioError(f"{key}: lower end {pair[0]!r} exceeds upper end {pair[1]!r}")


@dataclass(frozen=True)
class TablePlateConfig:
    """The table top as a simply supported rectangular plate (modes and the table-top reflection).

    Mode (m, n) has angular frequency w = pi² sqrt(D / (rho h)) ((m/Lx)² + (n/Ly)²), D = E h³ / (12 (1 - nu²)),
    and shape sin(m pi x/Lx) sin(n pi y/Ly) with (x, y) measured from the plate's corner. With the defaults the lowest
    mode is at 41 Hz (61 Hz for a 1.2 x 0.8 m top) and the modes are about 26 Hz apart (36 Hz for 1.2 x 0.8 m).

    Attributes:
        centre_xy_m: world (x, y) of the table top's centre (m).
        size_m: (Lx, Ly) along world x and y (m).
        thickness_m: plate thickness h (m).
        youngs_modulus_pa: E (Pa); MDF 3-4.5 GPa.
        density_kg_m3: rho (kg/m³).
        poisson_ratio: nu.
        max_frequency_hz: highest table mode synthesised (Hz).
        max_modes: cap on the number of table modes (the lowest ones are kept).
        damping_alpha_per_s, damping_beta_s: Rayleigh damping; mode decay rate (alpha + beta w²) / 2 (1/s).
        reflection_coefficient: pressure reflection factor of the table top for the table-image path.
    """

    centre_xy_m: tuple[float, ...] = bounded((0.45, 0.0), -10.0, 10.0, length=2)
    size_m: tuple[float, ...] = bounded((1.4, 1.0), 0.2, 10.0, length=2)
    thickness_m: float = bounded(0.025, 0.003, 0.2)
    youngs_modulus_pa: float = bounded(4.0e9, 1.0e8, 2.5e11)
    density_kg_m3: float = bounded(750.0, 100.0, 10000.0)
    poisson_ratio: float = bounded(0.25, 0.0, 0.49)
    max_frequency_hz: float = bounded(8000.0, 100.0, 20000.0)
    max_modes: int = bounded(256, 1, 2000)
    damping_alpha_per_s: float = bounded(40.0, 0.0, 5000.0)
    damping_beta_s: float = bounded(3.0e-6, 0.0, 1.0e-3)
    reflection_coefficient: float = bounded(0.9, 0.0, 1.0)


@dataclass(frozen=True)
class ImpactSoundConfig:
    """Impact sounds: a smooth contact-force pulse driving object, table (or hard-surface) modes.

    The radiated pressure at 1 m (free field) is p(t) = P J (q * h)(t), with J the impulse (N·s), q the unit-area
    force pulse and h(t) = sum_k w_k phi_k exp(-s_k t) sin(2 pi f_k t): mode weights w_k sum to 1 (object modes
    `object_share`, the surface's modes the rest), phi_k the surface mode shape at the contact point (1 for object
    and hard-surface modes), s_k = (alpha + beta (2 pi f_k)²) / 2. P is set so that a reference hit (one pulse of the
    mid-range duration at the reference mass, at 30 %/40 % of the table's size from its corner) peaks at
    `pressure_pa_at_1m_per_Ns` per N·s: 5 Pa/(N·s) makes the 0.09 N·s first impact of a 3 cm cube from 0.3 m about
    0.45 Pa (87 dB SPL peak) at 1 m, roughly 0.1-0.2 FS peak at the array 0.3-0.4 m away (the table image doubles it).

    Attributes:
        contact_duration_range_s: duration of the force pulse, drawn uniformly per hit, for the reference mass at the
            reference speed (s); Hertz contact scales it by (m/m_ref)^(2/5) (v/v_ref)^(-1/5). Corner and edge hits of
            wood on wood last 0.2-0.7 ms.
        contact_pulse: 'half_sine' or 'raised_cosine' force profile.
        reference_mass_kg, reference_speed_mps: where the ranges and object modes hold (a 20 g block from 0.30 m).
        object_mode_frequencies_hz: the block's own modes at the reference mass (Hz); they scale as (m_ref/m)^(1/3).
        object_mode_amplitudes: their relative amplitudes (same length).
        object_share: fraction of the mode weights given to the object's modes.
        object_damping_alpha_per_s, object_damping_beta_s: Rayleigh damping of the object (wood).
        table: the table plate (modes and reflection).
        hard_surface_mode_frequencies_hz, hard_surface_mode_amplitudes, hard_surface_damping_alpha_per_s,
            hard_surface_damping_beta_s: a generic, heavily damped response used for hits on the floor and the robot.
        pressure_pa_at_1m_per_Ns: peak free-field pressure at 1 m of the reference hit per N·s of impulse (Pa/(N·s)).
        min_approach_speed_mps: contact rows approaching slower than this are not impacts.
        micro_collision_probability: chance that one logged impact is a burst of corner/edge hits.
        micro_collision_max_hits: hits in a burst, drawn uniformly in 2..max; the impulse is split among them.
        micro_collision_spread_s: the hits of a burst fall within this time after the first one (s).
        max_ring_s: cap on the length of the modal response (s).
    """

    contact_duration_range_s: tuple[float, ...] = bounded((2.0e-4, 7.0e-4), 5.0e-6, 5.0e-3, length=2)
    contact_pulse: Literal["half_sine", "raised_cosine"] = "half_sine"
    reference_mass_kg: float = bounded(0.02, 1.0e-4, 10.0)
    reference_speed_mps: float = bounded(2.43, 0.01, 20.0)
    object_mode_frequencies_hz: tuple[float, ...] = bounded((9200.0, 10800.0, 12500.0, 14300.0), 50.0, 40000.0)
    object_mode_amplitudes: tuple[float, ...] = bounded((1.0, 0.8, 0.6, 0.4), 0.0, 100.0)
    object_share: float = bounded(0.3, 0.0, 1.0)
    object_damping_alpha_per_s: float = bounded(60.0, 0.0, 5000.0)
    object_damping_beta_s: float = bounded(2.0e-6, 0.0, 1.0e-3)
    table: TablePlateConfig = field(default_factory=TablePlateConfig)
    hard_surface_mode_frequencies_hz: tuple[float, ...] = bounded((180.0, 420.0, 950.0, 2100.0, 3900.0), 10.0, 20000.0)
    hard_surface_mode_amplitudes: tuple[float, ...] = bounded((1.0, 0.8, 0.6, 0.4, 0.3), 0.0, 100.0)
    hard_surface_damping_alpha_per_s: float = bounded(300.0, 0.0, 5000.0)
    hard_surface_damping_beta_s: float = bounded(1.0e-5, 0.0, 1.0e-3)
    pressure_pa_at_1m_per_Ns: float = bounded(5.0, 1.0e-3, 1.0e4)
    min_approach_speed_mps: float = bounded(0.05, 0.0, 10.0)
    micro_collision_probability: float = bounded(0.5, 0.0, 1.0)
    micro_collision_max_hits: int = bounded(3, 2, 8)
    micro_collision_spread_s: float = bounded(0.003, 0.0, 0.02)
    max_ring_s: float = bounded(0.5, 0.01, 3.0)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        _check_range_pair("contact_duration_range_s", self.contact_duration_range_s)
        if len(self.object_mode_frequencies_hz) != len(self.object_mode_amplitudes):
            raise ScenarioError(f"object_mode_amplitudes: {len(self.object_mode_amplitudes)} values for "
                                f"{len(self.object_mode_frequencies_hz)} object_mode_frequencies_hz")
        if len(self.hard_surface_mode_frequencies_hz) != len(self.hard_surface_mode_amplitudes):
            raise ScenarioError(f"hard_surface_mode_amplitudes: {len(self.hard_surface_mode_amplitudes)} "
                                f"values for {len(self.hard_surface_mode_frequencies_hz)} frequencies")


@dataclass(frozen=True)
class FrictionSoundConfig:
    """Sliding noise, after van den Doel et al. (FoleyAutomatic, 2001).

    Sliding rows are gathered into frames of about 5 ms. In each frame a roughness force noise is drawn: its spectrum
    is a log-normal band centred at f_c = v / `roughness_wavelength_m` (v the slip speed, clamped to
    `band_centre_range_hz`), `band_width_octaves` wide (standard deviation), times a first-order low-pass at
    `rolling_lowpass_hz` (the rolling filter: the contact patch smooths the profile). The force drives the same modal
    response as an impact on that surface. Its amplitude grows with the normal force N (impulse over time) and as
    (v / `reference_speed_mps`)^`speed_exponent`, scaled so that at the reference speed the radiated rms pressure at
    1 m is `pressure_pa_at_1m_per_N` N. No published values exist: the default makes a 20 g block sliding at
    0.2 m/s read about 51 dB SPL (-65 dBFS) at the array 0.3 m away, a faint scrape.

    Attributes:
        enabled: synthesise sliding noise at all.
        min_slip_speed_mps: rows slipping slower than this are ignored.
        roughness_wavelength_m: spatial period of the surface roughness (m).
        band_centre_range_hz: clamp of the band centre (Hz).
        band_width_octaves: standard deviation of the log-normal band (octaves).
        rolling_lowpass_hz: cutoff of the rolling low-pass (Hz).
        pressure_pa_at_1m_per_N: rms free-field pressure at 1 m per newton of normal force at the reference speed
            (Pa/N).
        reference_speed_mps, speed_exponent: how the sliding noise grows with slip speed.
    """

    enabled: bool = True
    min_slip_speed_mps: float = bounded(0.01, 0.0, 10.0)
    roughness_wavelength_m: float = bounded(1.0e-4, 1.0e-6, 1.0e-2)
    band_centre_range_hz: tuple[float, ...] = bounded((100.0, 12000.0), 10.0, 22000.0, length=2)
    band_width_octaves: float = bounded(1.0, 0.1, 5.0)
    rolling_lowpass_hz: float = bounded(5000.0, 100.0, 24000.0)
    pressure_pa_at_1m_per_N: float = bounded(0.004, 0.0, 10.0)
    reference_speed_mps: float = bounded(0.1, 0.001, 10.0)
    speed_exponent: float = bounded(0.5, 0.0, 3.0)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        _check_range_pair("band_centre_range_hz", self.band_centre_range_hz)


@dataclass(frozen=True)
class RoomConfig:
    """Room reverberation: image sources (pyroomacoustics ShoeBox) plus a statistical late tail.

    Sabine's formula turns RT60 and size into wall absorption and an image order; the order is capped
    at `max_image_order` for speed. The image sources are complete up to a time t_c set by the cap; beyond it a
    diffuse, exponentially decaying noise tail with the nominal RT60 takes over, level-matched to the image sources
    (t_c = 42 ms for order 8 in the default room). The table is not an obstacle in the room model: the floor's
    reflection under it is kept, and the table top's own reflection is rendered separately for every source.

    Attributes:
        enabled: add room reflections at all (the table-top reflection is always on).
        size_m: shoebox (L, W, H) along world x, y, z (m).
        world_origin_in_room_m: room coordinates of the world origin (m); its z is the table height above the floor.
        rt60_s: reverberation time (s).
        max_image_order: cap on the image-source order.
        late_tail: add the statistical tail after the capped image sources.
        image_jitter_m: random displacement of each image source, uniform in ±this per axis (randomised image
            method against sweeping echoes; 0 = off).
        rir_cell_m: room responses are cached on a grid of this pitch (m); contacts in one cell share one.
        randomize: draw the room per drop: RT60 uniform in `rt60_range_s`, each size scaled by 1 ± up to
            `size_jitter_fraction`, the origin moved by up to ±`origin_jitter_m` in x and y.
    """

    enabled: bool = True
    size_m: tuple[float, ...] = bounded((6.0, 5.0, 3.0), 2.0, 50.0, length=3)
    world_origin_in_room_m: tuple[float, ...] = bounded((2.0, 2.5, 0.75), 0.0, 50.0, length=3)
    rt60_s: float = bounded(0.35, 0.1, 1.0)
    max_image_order: int = bounded(8, 1, 30)
    late_tail: bool = True
    image_jitter_m: float = bounded(0.0, 0.0, 0.2)
    rir_cell_m: float = bounded(0.01, 0.001, 0.2)
    randomize: bool = False
    rt60_range_s: tuple[float, ...] = bounded((0.16, 0.61), 0.1, 1.0, length=2)
    size_jitter_fraction: float = bounded(0.15, 0.0, 0.5)
    origin_jitter_m: float = bounded(0.3, 0.0, 5.0)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        _check_range_pair("rt60_range_s", self.rt60_range_s)
        for i, (o, s) in enumerate(zip(self.world_origin_in_room_m, self.size_m)):
            if not 0.0 < o < s:
                raise ScenarioError(f"world_origin_in_room_m[{i}]: {o!r} lies outside the room (0, {s!r})")


@dataclass(frozen=True)
class NoiseConfig:
    """Background noise: diffuse ambient noise, the arm's motors, and the microphones' self-noise.

    Attributes:
        ambient_enabled: add diffuse ambient noise.
        ambient_level_db_spl: its unweighted level in `ambient_band_hz` (dB SPL); with the default slope 45 dB SPL
            reads about 39 dBA (A-weighting takes 6 dB off this spectrum).
        ambient_slope_db_per_octave: its spectral slope (dB per octave).
        ambient_band_hz: its band (Hz).
        motor_enabled: add the motors of the arm's joints as point sources.
        motor_level_db_spl_at_1m: level of each joint's noise at 1 m (dB SPL, free field).
        motor_hum_hz: hum fundamental (Hz).
        motor_harmonics: number of hum harmonics (fundamental included).
        motor_harmonic_rolloff_db: level drop per harmonic (dB).
        motor_whine_centre_hz, motor_whine_bandwidth_hz: centre and rms width of the broadband whine (Hz).
        motor_whine_to_hum_db: whine power relative to the hum power (dB).
        motor_detune_fraction: each joint's frequencies are scaled by 1 ± up to this, drawn per drop.
        self_noise_enabled: add the microphones' self-noise (white, independent per channel).
        self_noise_dbfs: its level (dBFS); 29 dB(A) SPL equivalent reads -87 dBFS.
    """

    ambient_enabled: bool = True
    ambient_level_db_spl: float = bounded(45.0, 0.0, 110.0)
    ambient_slope_db_per_octave: float = bounded(-5.0, -12.0, 6.0)
    ambient_band_hz: tuple[float, ...] = bounded((50.0, 20000.0), 10.0, 24000.0, length=2)
    motor_enabled: bool = True
    motor_level_db_spl_at_1m: float = bounded(30.0, 0.0, 100.0)
    motor_hum_hz: float = bounded(120.0, 10.0, 2000.0)
    motor_harmonics: int = bounded(8, 1, 64)
    motor_harmonic_rolloff_db: float = bounded(3.0, 0.0, 40.0)
    motor_whine_centre_hz: float = bounded(3500.0, 100.0, 20000.0)
    motor_whine_bandwidth_hz: float = bounded(800.0, 10.0, 10000.0)
    motor_whine_to_hum_db: float = bounded(-6.0, -60.0, 60.0)
    motor_detune_fraction: float = bounded(0.03, 0.0, 0.5)
    self_noise_enabled: bool = True
    self_noise_dbfs: float = bounded(-87.0, -150.0, -20.0)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        _check_range_pair("ambient_band_hz", self.ambient_band_hz)


@dataclass(frozen=True)
class ClockConfig:
    """The audio clock: the recording starts `lead` s before the release, lead ~ U(lead_range_s), drawn per drop.

    The paper's audio and video streams were not synchronised, so the clip's start is unknown to a model.
    """

    lead_range_s: tuple[float, ...] = bounded((0.0, 0.25), 0.0, 2.0, length=2)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        _check_range_pair("lead_range_s", self.lead_range_s)


@dataclass(frozen=True)
class AudioConfig:
    """The drop-audio synthesis (the `audio:` section of a scenario).

    Attributes:
        sample_rate_hz: sampling rate (Hz).
        duration_s: clip length (s).
        speed_of_sound_mps: c (m/s).
        sensitivity_dbfs_at_94db_spl: reading of 1 Pa rms (dBFS); -22 gives 0.0562 FS per Pa, full scale 116 dB SPL.
            Samples are clipped at ±1.0 (overload).
        impact, friction, room, noise, clock: the sections above.
    """

    sample_rate_hz: int = bounded(48000, 8000, 192000)
    duration_s: float = bounded(3.0, 0.05, 30.0)
    speed_of_sound_mps: float = bounded(343.0, 300.0, 360.0)
    sensitivity_dbfs_at_94db_spl: float = bounded(-22.0, -80.0, 0.0)
    impact: ImpactSoundConfig = field(default_factory=ImpactSoundConfig)
    friction: FrictionSoundConfig = field(default_factory=FrictionSoundConfig)
    room: RoomConfig = field(default_factory=RoomConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    clock: ClockConfig = field(default_factory=ClockConfig)
