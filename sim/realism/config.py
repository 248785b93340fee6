"""The `sensors:` section of a scenario: a named realism preset and the per-drop randomisation ranges it draws from.

    sensors:
      preset: realistic          # or ideal (the default: the simulator as the paper's datasets were made)
      audio:
        noise_level_dba_range: [40.0, 60.0]    # override one range, keep the others

`ideal` draws nothing and changes nothing: drops are bit-identical to those of a scenario without the section.
`realistic` draws, per drop and from its own random stream (`sim.realism.draw.realism_rng`), one value in each range
below; the ranges are ignored under `ideal`. Every range's source is in docs/sensor_realism.md. A range is a
[low, high] pair drawn uniformly unless its docstring says otherwise; units are in the names.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Literal

from rig.config import bounded
from sim.errors import ScenarioError

PRESETS = ("ideal", "realistic")


def _check_pairs(section) -> None:
    for f in fields(section):
        value = getattr(section, f.name)
        if "_range" in f.name:
            if value[0] > value[1]:
                raise ScenarioError(f"{f.name}: lower end {value[0]!r} exceeds upper end {value[1]!r}")


@dataclass(frozen=True)
class AudioRealismConfig:
    """Per-drop ranges of the audio effects.

    Attributes:
        noise_level_dba_range: A-weighted level of the diffuse room noise at the array (dB(A) SPL re 20 uPa).
        noise_mix_weights_range: each of the four noise spectra (ventilation, fans, babble, motors) gets a weight
            drawn in this range; the weights are normalised, so they set the mix, not the level.
        fan_blade_pass_hz_range: blade-pass frequency of the fan tone (Hz).
        motor_level_db_spl_at_1m_range: level of each arm joint's motor noise at 1 m (the point sources of
            `sim.audio.noise`, dB SPL).
        mic_gain_db_limit: per-channel gain error, uniform in +-this (dB).
        mic_phase_deg_limit: per-channel phase error, uniform in +-this (deg, a frequency-independent phase shift).
        room_size_x_m_range, room_size_y_m_range, room_size_z_m_range: shoebox size (m).
        rt60_s_range: reverberation time (s).
        table_wall_margin_m: the table's outline stays at least this far from every wall when its place is drawn (m).
        click_level_db_spl_at_1m_range: peak level of the gripper's opening click at 1 m (dB SPL).
        table_mode_radiators: points spread over the table top from which its modes radiate besides the contact point.
        table_mode_radiator_share_range: share of the table modes' pressure radiated from those points.
        gain_boost_db_range: extra gain before the converter (a louder hit or a closer array), dB: positive values
            make clipping at full scale possible.
    """

    noise_level_dba_range: tuple[float, ...] = bounded((35.0, 65.0), 0.0, 110.0, length=2)
    noise_mix_weights_range: tuple[float, ...] = bounded((0.1, 1.0), 0.0, 10.0, length=2)
    fan_blade_pass_hz_range: tuple[float, ...] = bounded((80.0, 250.0), 10.0, 2000.0, length=2)
    motor_level_db_spl_at_1m_range: tuple[float, ...] = bounded((25.0, 45.0), 0.0, 100.0, length=2)
    mic_gain_db_limit: float = bounded(1.0, 0.0, 6.0)
    mic_phase_deg_limit: float = bounded(2.0, 0.0, 30.0)
    room_size_x_m_range: tuple[float, ...] = bounded((4.0, 10.0), 2.0, 50.0, length=2)
    room_size_y_m_range: tuple[float, ...] = bounded((3.5, 8.0), 2.0, 50.0, length=2)
    room_size_z_m_range: tuple[float, ...] = bounded((2.6, 3.5), 2.0, 20.0, length=2)
    rt60_s_range: tuple[float, ...] = bounded((0.16, 0.61), 0.1, 1.0, length=2)
    table_wall_margin_m: float = bounded(0.5, 0.0, 5.0)
    click_level_db_spl_at_1m_range: tuple[float, ...] = bounded((55.0, 70.0), 0.0, 120.0, length=2)
    table_mode_radiators: int = bounded(4, 0, 16)
    table_mode_radiator_share_range: tuple[float, ...] = bounded((0.2, 0.5), 0.0, 1.0, length=2)
    gain_boost_db_range: tuple[float, ...] = bounded((0.0, 6.0), -20.0, 40.0, length=2)

    def validate(self) -> None:
        _check_pairs(self)


@dataclass(frozen=True)
class CameraRealismConfig:
    """Per-drop ranges of the camera effects (both cameras).

    Attributes:
        noise_std_range: sensor noise, Gaussian per pixel and channel, std in 8-bit levels.
        exposure_s_range: exposure time of a frame (s), at most the 1/fps frame period; motion blur averages the
            frame over the exposure.
        blur_subframes: renders averaged over the exposure (1 = no motion blur).
        jpeg_quality_range: JPEG quality of the stream's frames (OpenCV scale 0-100; drawn as an integer).
        light_azimuth_deg_range, light_elevation_deg_range: direction of the scene's light (deg).
        light_gain_range: overall brightness factor of the lighting.
        shadows: render shadows (the whole scene through PyBullet's shadow flag instead of the compositing renderer).
        frame_drop_probability_range: each frame is lost with this probability (drawn per drop, then per frame).
        av_offset_s_range: constant audio-video offset (s; positive: the audio lags the video).
        frame_jitter_std_s: standard deviation of each frame's timestamp error (s).
        calibration_error_px_range: the hand-eye calibration the robot believes rotates the true wrist camera by an
            angle equivalent to this many pixels at the image centre, about a random axis in the image plane.
    """

    noise_std_range: tuple[float, ...] = bounded((1.0, 4.0), 0.0, 50.0, length=2)
    exposure_s_range: tuple[float, ...] = bounded((0.004, 0.02), 0.0, 1.0, length=2)
    blur_subframes: int = bounded(3, 1, 16)
    jpeg_quality_range: tuple[float, ...] = bounded((60.0, 90.0), 1.0, 100.0, length=2)
    light_azimuth_deg_range: tuple[float, ...] = bounded((-180.0, 180.0), -360.0, 360.0, length=2)
    light_elevation_deg_range: tuple[float, ...] = bounded((40.0, 85.0), 5.0, 90.0, length=2)
    light_gain_range: tuple[float, ...] = bounded((0.8, 1.15), 0.1, 3.0, length=2)
    shadows: bool = True
    frame_drop_probability_range: tuple[float, ...] = bounded((0.0, 0.05), 0.0, 0.9, length=2)
    av_offset_s_range: tuple[float, ...] = bounded((-0.03, 0.03), -1.0, 1.0, length=2)
    frame_jitter_std_s: float = bounded(0.002, 0.0, 0.05)
    calibration_error_px_range: tuple[float, ...] = bounded((0.5, 3.0), 0.0, 50.0, length=2)

    def validate(self) -> None:
        _check_pairs(self)


@dataclass(frozen=True)
class PhysicsRealismConfig:
    """Per-drop physics changes.

    Attributes:
        finger_opening_speed_mps_range: speed at which the gap between the pads grows when the gripper opens at the
            release (m/s; the 2F-85's stroke speed is 20-150 mm/s); each finger moves at half of it.
        table_materials: the table-top materials drawn from, uniformly (`sim.realism.materials.MATERIALS`).
    """

    finger_opening_speed_mps_range: tuple[float, ...] = bounded((0.02, 0.15), 0.001, 1.0, length=2)
    table_materials: tuple[str, ...] = ("mdf", "plywood", "laminate", "solid_wood")

    def validate(self) -> None:
        _check_pairs(self)
        from sim.realism.materials import MATERIALS

        if not self.table_materials:
            raise ScenarioError(f"table_materials: empty; choose from {', '.join(MATERIALS)}")
        for name in self.table_materials:
            if name not in MATERIALS:
                raise ScenarioError(f"table_materials: {name!r} is not a known material; choose from "
                                    f"{', '.join(MATERIALS)}")


@dataclass(frozen=True)
class SensorsConfig:
    """The `sensors:` section: which preset, and the ranges `realistic` draws from (see the module docstring)."""

    preset: Literal["ideal", "realistic"] = "ideal"
    audio: AudioRealismConfig = field(default_factory=AudioRealismConfig)
    camera: CameraRealismConfig = field(default_factory=CameraRealismConfig)
    physics: PhysicsRealismConfig = field(default_factory=PhysicsRealismConfig)

    @property
    def realistic(self) -> bool:
        return self.preset == "realistic"


__all__ = ["PRESETS", "AudioRealismConfig", "CameraRealismConfig", "PhysicsRealismConfig", "SensorsConfig"]
