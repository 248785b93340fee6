"""One drop's realism values, drawn from the scenario's `sensors:` ranges with the drop's own realism stream.

The stream is `realism_rng(seed)`: a SeedSequence of the drop seed and a tag of its own, independent of
`sim.world.drop_seeds` (release and audio). The realism code never touches those two generators, so under `ideal`
(nothing drawn) and `realistic` alike the release disturbances are the seed's, and under `ideal` every array of a
drop is what it was before this package existed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.mic_array import N_MICS
from sim.realism.config import SensorsConfig
from sim.realism.materials import MATERIALS, TableMaterial

REALISM_STREAM_TAG = 0x5E45  # distinct from drop_seeds' 0x0D20


def realism_rng(seed: int) -> np.random.Generator:
    """The realism generator of drop `seed` (independent of the release and audio generators)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), REALISM_STREAM_TAG]))


@dataclass(frozen=True)
class AudioDraw:
    """Audio values of one drop (see `AudioRealismConfig` for the meaning and units)."""

    noise_level_dba: float
    noise_weights: tuple[float, float, float, float]   # ventilation, fans, babble, motors; sum 1
    fan_blade_pass_hz: float
    motor_level_db_spl_at_1m: float
    mic_gain_db: np.ndarray         # (7,)
    mic_phase_deg: np.ndarray       # (7,)
    room_size_m: tuple[float, float, float]
    rt60_s: float
    table_origin_xy_in_room_m: tuple[float, float]   # room (x, y) of the world origin
    click_level_db_spl_at_1m: float
    radiator_xy_m: np.ndarray       # (K, 2) world points on the table top
    radiator_share: float
    gain_boost_db: float
    noise_seed: int


@dataclass(frozen=True)
class CameraDraw:
    """Camera values of one drop (see `CameraRealismConfig`)."""

    noise_std: float
    exposure_s: float
    jpeg_quality: int
    light_direction: tuple[float, float, float]   # unit vector towards the light (world)
    light_gain: float
    frame_drop_probability: float
    av_offset_s: float
    frame_jitter_std_s: float
    calibration_error_px: float
    calibration_axis_rad: float     # direction of the error's image-plane rotation axis
    frame_seed: int


@dataclass(frozen=True)
class PhysicsDraw:
    finger_opening_speed_mps: float
    table_material: str

    @property
    def material(self) -> TableMaterial:
        return MATERIALS[self.table_material]


@dataclass(frozen=True)
class SensorDraw:
    """Everything `realistic` drew for one drop."""

    seed: int
    audio: AudioDraw
    camera: CameraDraw
    physics: PhysicsDraw


def _u(rng: np.random.Generator, pair) -> float:
    """Uniform in [low, high]; one number drawn even for a fixed pair, so changing one range never shifts the
    stream's later draws."""
    return float(pair[0] + (pair[1] - pair[0]) * rng.random())


def _origin_range(table_centre: float, table_size: float, room_size: float, margin: float) -> tuple[float, float]:
    """Room coordinates of the world origin that keep the table's extent `margin` inside the walls."""
    lo = margin - (table_centre - table_size / 2)
    hi = room_size - margin - (table_centre + table_size / 2)
    if hi < lo:   # the room is too small for the margin: centre the table
        mid = room_size / 2 - table_centre
        return mid, mid
    return lo, hi


def draw_sensors(config: SensorsConfig, seed: int, table_centre_xy_m, table_size_m) -> SensorDraw | None:
    """The realism values of drop `seed`, or None under `ideal` (which draws nothing).

    Args:
        config: the scenario's `sensors` section.
        table_centre_xy_m, table_size_m: the scenario's table (world, m), to place it in the drawn room.
    """
    if not config.realistic:
        return None
    rng = realism_rng(seed)
    a, c, p = config.audio, config.camera, config.physics
    weights = np.array([_u(rng, a.noise_mix_weights_range) for _ in range(4)])
    weights = weights / weights.sum() if weights.sum() > 0 else np.full(4, 0.25)
    size = (_u(rng, a.room_size_x_m_range), _u(rng, a.room_size_y_m_range), _u(rng, a.room_size_z_m_range))
    ox = _u(rng, _origin_range(table_centre_xy_m[0], table_size_m[0], size[0], a.table_wall_margin_m))
    oy = _u(rng, _origin_range(table_centre_xy_m[1], table_size_m[1], size[1], a.table_wall_margin_m))
    k = a.table_mode_radiators
    half = np.asarray(table_size_m, dtype=float) / 2
    radiators = np.asarray(table_centre_xy_m, dtype=float) + rng.uniform(-0.8, 0.8, (16, 2))[:k] * half
    audio = AudioDraw(
        noise_level_dba=_u(rng, a.noise_level_dba_range), noise_weights=tuple(float(w) for w in weights),
        fan_blade_pass_hz=_u(rng, a.fan_blade_pass_hz_range),
        motor_level_db_spl_at_1m=_u(rng, a.motor_level_db_spl_at_1m_range),
        mic_gain_db=rng.uniform(-a.mic_gain_db_limit, a.mic_gain_db_limit, N_MICS),
        mic_phase_deg=rng.uniform(-a.mic_phase_deg_limit, a.mic_phase_deg_limit, N_MICS),
        room_size_m=size, rt60_s=_u(rng, a.rt60_s_range), table_origin_xy_in_room_m=(ox, oy),
        click_level_db_spl_at_1m=_u(rng, a.click_level_db_spl_at_1m_range), radiator_xy_m=radiators,
        radiator_share=_u(rng, a.table_mode_radiator_share_range), gain_boost_db=_u(rng, a.gain_boost_db_range),
        noise_seed=int(rng.integers(0, 2 ** 63 - 1)))
    azimuth = np.radians(_u(rng, c.light_azimuth_deg_range))
    elevation = np.radians(_u(rng, c.light_elevation_deg_range))
    camera = CameraDraw(
        noise_std=_u(rng, c.noise_std_range), exposure_s=_u(rng, c.exposure_s_range),
        jpeg_quality=int(round(_u(rng, c.jpeg_quality_range))),
        light_direction=(float(np.cos(elevation) * np.cos(azimuth)), float(np.cos(elevation) * np.sin(azimuth)),
                         float(np.sin(elevation))),
        light_gain=_u(rng, c.light_gain_range), frame_drop_probability=_u(rng, c.frame_drop_probability_range),
        av_offset_s=_u(rng, c.av_offset_s_range), frame_jitter_std_s=float(c.frame_jitter_std_s),
        calibration_error_px=_u(rng, c.calibration_error_px_range),
        calibration_axis_rad=float(rng.uniform(0.0, 2 * np.pi)), frame_seed=int(rng.integers(0, 2 ** 63 - 1)))
    physics = PhysicsDraw(finger_opening_speed_mps=_u(rng, p.finger_opening_speed_mps_range),
                          table_material=str(p.table_materials[int(rng.integers(len(p.table_materials)))]))
    return SensorDraw(int(seed), audio, camera, physics)


__all__ = ["AudioDraw", "CameraDraw", "PhysicsDraw", "REALISM_STREAM_TAG", "SensorDraw", "draw_sensors",
           "realism_rng"]
