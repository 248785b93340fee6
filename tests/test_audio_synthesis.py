"""End-to-end checks of the drop-audio synthesis: timing (TDOAs, clock), levels, scaling, reproducibility, config."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rig.config import from_mapping
from rig.errors import ConfigError
from sim.audio.config import AudioConfig, ClockConfig, MicArrayConfig, NoiseConfig, RoomConfig
from sim.audio.synth import synthesize_drop_audio
from sim.contacts import ContactLog

FS = 48000
C = 343.0
MASS = 0.0184
# Kinova Gen3 joint positions at a drop pose, roughly (m): the motor-noise sources.
MOTORS = np.array([[0.0, 0.0, 0.156], [0.0, 0.0, 0.28], [0.0, 0.0, 0.49], [0.1, 0.0, 0.68], [0.3, 0.0, 0.74],
                   [0.45, 0.0, 0.68], [0.5, 0.05, 0.55]])
SOURCES = [(0.45, 0.10, 0.0), (0.90, -0.30, 0.0), (0.10, -0.42, 0.0), (0.62, -0.12, 0.0), (0.30, -0.20, 0.0)]


def quiet(duration_s: float = 1.0, lead_s: float | None = 0.1) -> AudioConfig:
    """Room, noise and clock jitter off: only the contact sounds."""
    clock = ClockConfig((lead_s, lead_s)) if lead_s is not None else ClockConfig()
    return AudioConfig(duration_s=duration_s, room=RoomConfig(enabled=False),
                       noise=NoiseConfig(ambient_enabled=False, motor_enabled=False, self_noise_enabled=False),
                       clock=clock)


def ideal_mics(**kw) -> MicArrayConfig:
    return MicArrayConfig(gain_mismatch_db_std=0.0, delay_mismatch_std_s=0.0, **kw)


def one_impact(position, t_s: float = 0.1, impulse_Ns: float = 0.09, speed_mps: float = 2.43,
               surface: str = "table") -> ContactLog:
    log = ContactLog(1.0 / 240.0)
    log.add(t_s, position, impulse_Ns, speed_mps, 0.0, surface, True)
    return log


def gcc_phat_delays(x: np.ndarray, ref: int = 0, max_lag: int = 16, up: int = 16) -> np.ndarray:
    """(C,) delay of each channel relative to channel `ref` in samples, by GCC-PHAT with a 16x interpolated
    correlation and a parabolic fit around its peak. Bins more than 80 dB below the strongest are left out (PHAT
    would otherwise give numerical noise and window leakage full weight)."""
    n = 2 * x.shape[1]
    spec = np.fft.rfft(x * np.hanning(x.shape[1])[None, :], n=n, axis=1)
    cross = spec * np.conj(spec[ref])
    mag = np.abs(cross)
    cross = np.where(mag > 1e-8 * mag.max(axis=1, keepdims=True), cross / np.maximum(mag, 1e-30), 0.0)
    cc = np.fft.irfft(cross, n=n * up, axis=1)
    lags = np.arange(-max_lag * up, max_lag * up + 1)
    cc = cc[:, lags % (n * up)]
    out = np.empty(x.shape[0])
    for c in range(x.shape[0]):
        k = int(np.argmax(cc[c]))
        k = min(max(k, 1), len(lags) - 2)
        a, b, d = cc[c, k - 1], cc[c, k], cc[c, k + 1]
        denom = a - 2 * b + d
        shift = 0.5 * (a - d) / denom if denom != 0 else 0.0
        out[c] = (lags[k] + shift) / up
    return out


def geometric_tdoa_samples(p, mics) -> np.ndarray:
    d = np.linalg.norm(mics - np.asarray(p), axis=1)
    return (d - d[0]) / C * FS


def onset_window(x: np.ndarray, before: int = 64, after: int = 192) -> np.ndarray:
    """All channels around the first sample of the centre channel above 20 % of its peak."""
    k = int(np.argmax(np.abs(x[0]) > 0.2 * np.abs(x[0]).max()))
    return x[:, k - before: k + after].astype(float)


@pytest.mark.parametrize("position", SOURCES)
def test_tdoas_match_geometry_free_field(position):
    clip = synthesize_drop_audio(one_impact(position), quiet(0.5), ideal_mics(), MASS, np.zeros((0, 3)),
                                 np.random.default_rng(1))
    est = gcc_phat_delays(onset_window(clip.samples))
    want = geometric_tdoa_samples(position, clip.mic_positions_m)
    assert np.max(np.abs(est - want)[1:]) < 1.0, (est, want)
    assert np.max(np.abs(est - want)[1:]) < 0.25  # in fact far better than one sample


@pytest.mark.parametrize("position", SOURCES[:3])
def test_tdoas_match_geometry_with_room_and_noise(position):
    config = AudioConfig(duration_s=1.0)  # realistic defaults: room, ambient, motors, self-noise, clock offset
    clip = synthesize_drop_audio(one_impact(position, t_s=0.3), config, MicArrayConfig(), MASS, MOTORS,
                                 np.random.default_rng(2))
    est = gcc_phat_delays(onset_window(clip.samples))
    want = geometric_tdoa_samples(position, clip.mic_positions_m)
    assert np.max(np.abs(est - want)[1:]) < 1.0, (est, want)


def test_amplitude_is_linear_in_impulse():
    config, mics = quiet(0.5), ideal_mics()
    a = synthesize_drop_audio(one_impact((0.5, 0.0, 0.0), impulse_Ns=0.05), config, mics, MASS, np.zeros((0, 3)),
                              np.random.default_rng(3))
    b = synthesize_drop_audio(one_impact((0.5, 0.0, 0.0), impulse_Ns=0.10), config, mics, MASS, np.zeros((0, 3)),
                              np.random.default_rng(3))
    peak_a, peak_b = np.abs(a.samples).max(axis=1), np.abs(b.samples).max(axis=1)
    np.testing.assert_allclose(peak_b, 2.0 * peak_a, rtol=1e-5)
    np.testing.assert_allclose(b.samples, 2.0 * a.samples, rtol=1e-4, atol=1e-8)


def test_amplitude_falls_as_one_over_distance():
    # Hits on the robot use a position-independent modal response, so only the propagation differs.
    mics = ideal_mics()
    centre = np.array([*mics.centre_xy_m, 0.0])
    direction = np.array([0.6, 0.8, 0.0])
    products = []
    for r in (0.2, 0.4, 0.8):
        p = centre + r * direction
        clip = synthesize_drop_audio(one_impact(p, surface="robot"), quiet(0.5), mics, MASS, np.zeros((0, 3)),
                                     np.random.default_rng(4))
        dist = np.linalg.norm(clip.mic_positions_m[0] - p)
        products.append(np.abs(clip.samples[0]).max() * dist)
    np.testing.assert_allclose(products, products[0], rtol=0.03)


def rms_dbfs(x: np.ndarray) -> float:
    return 20.0 * math.log10(math.sqrt(2.0) * float(np.sqrt(np.mean(np.asarray(x, dtype=float) ** 2))))


def test_self_noise_level():
    config = AudioConfig(duration_s=1.0, room=RoomConfig(enabled=False),
                         noise=NoiseConfig(ambient_enabled=False, motor_enabled=False))
    clip = synthesize_drop_audio(ContactLog(1 / 240), config, MicArrayConfig(), MASS, MOTORS,
                                 np.random.default_rng(5))
    for ch in clip.samples:
        assert abs(rms_dbfs(ch) - (-87.0)) < 2.0


def test_ambient_noise_level_follows_the_calibration():
    level = 45.0
    config = AudioConfig(duration_s=1.0, room=RoomConfig(enabled=False),
                         noise=NoiseConfig(ambient_level_db_spl=level, motor_enabled=False, self_noise_enabled=False))
    clip = synthesize_drop_audio(ContactLog(1 / 240), config, MicArrayConfig(), MASS, MOTORS,
                                 np.random.default_rng(6))
    expected = level - 20 * math.log10(1 / 20e-6) - 22.0  # -22 dBFS at 94 dB SPL
    assert abs(rms_dbfs(clip.samples) - expected) < 3.0
    for ch in clip.samples:
        assert abs(rms_dbfs(ch) - expected) < 3.0


def test_motor_noise_comes_from_the_joints():
    config = AudioConfig(duration_s=1.0, room=RoomConfig(enabled=False),
                         noise=NoiseConfig(ambient_enabled=False, self_noise_enabled=False,
                                           motor_level_db_spl_at_1m=60.0))
    mics = ideal_mics()
    joint = np.array([[0.45, 0.60, 0.30]])  # one joint, 0.99 m from the array, straight along +y
    clip = synthesize_drop_audio(ContactLog(1 / 240), config, mics, MASS, joint, np.random.default_rng(7))
    est = gcc_phat_delays(clip.samples[:, 1000:9000])
    want = geometric_tdoa_samples(joint[0], clip.mic_positions_m)
    assert np.max(np.abs(est - want)[1:]) < 1.0, (est, want)
    # 60 dB at 1 m, about 1 m away, plus a table reflection of at most 0.9: between -56 and -50 dBFS.
    assert -57.0 < rms_dbfs(clip.samples) < -49.0


def test_huge_impulse_clips_at_full_scale():
    config = AudioConfig(duration_s=0.5)
    clip = synthesize_drop_audio(one_impact((0.5, -0.3, 0.0), impulse_Ns=500.0), config, MicArrayConfig(), MASS,
                                 MOTORS, np.random.default_rng(8))
    assert clip.samples.dtype == np.float32
    assert np.max(np.abs(clip.samples)) == 1.0
    assert np.max(clip.samples) == 1.0 and np.min(clip.samples) == -1.0


def realistic_log() -> ContactLog:
    """Eight bounces with decaying impulse, then 300 sliding rows."""
    rng = np.random.default_rng(0)
    dt = 1.0 / 240.0
    log = ContactLog(dt)
    t, p, j, v = 0.247, np.array([0.5, 0.0, 0.0]), 0.09, 2.43
    for _ in range(8):
        log.add(t, p, j, v, 0.2, "table", True)
        t += 0.1 * v / 2.43 + 0.01
        p = p + np.r_[rng.normal(0, 0.02, 2), 0.0]
        j, v = j * 0.6, v * 0.6
    for i in range(300):
        log.add(t + i * dt, p + [4e-4 * i, 1e-4 * i, 0.0], MASS * 9.81 * dt, 0.0, 0.25 * (1 - i / 300) + 0.02,
                "table", False)
    return log


def test_same_seed_is_bitwise_identical_and_other_seeds_differ():
    log, config = realistic_log(), AudioConfig()
    a = synthesize_drop_audio(log, config, MicArrayConfig(), MASS, MOTORS, np.random.default_rng(9))
    b = synthesize_drop_audio(log, config, MicArrayConfig(), MASS, MOTORS, np.random.default_rng(9))
    c = synthesize_drop_audio(log, config, MicArrayConfig(), MASS, MOTORS, np.random.default_rng(10))
    assert a.samples.tobytes() == b.samples.tobytes()
    assert a.start_time_s == b.start_time_s
    assert a.samples.shape == (7, 144000) and a.sample_rate == FS
    assert not np.array_equal(a.samples, c.samples)
    # Noise alone differs too (no contacts).
    quiet_log = ContactLog(1 / 240)
    d = synthesize_drop_audio(quiet_log, config, MicArrayConfig(), MASS, MOTORS, np.random.default_rng(11))
    e = synthesize_drop_audio(quiet_log, config, MicArrayConfig(), MASS, MOTORS, np.random.default_rng(12))
    assert np.mean(np.abs(d.samples - e.samples)) > 0.5 * np.mean(np.abs(d.samples))


def test_clock_offset_lies_in_its_range():
    config = dataclasses.replace(quiet(0.3, lead_s=None), clock=ClockConfig((0.05, 0.2)))
    leads = [-synthesize_drop_audio(ContactLog(1 / 240), config, MicArrayConfig(), MASS, np.zeros((0, 3)),
                                    np.random.default_rng(s)).start_time_s for s in range(12)]
    assert all(0.05 <= lead <= 0.2 for lead in leads)
    assert len(set(leads)) == len(leads)


@pytest.mark.parametrize("lead_s", [0.0, 0.137])
def test_impact_appears_at_its_arrival_sample(lead_s):
    t_hit, p = 0.4, np.array([0.7, -0.1, 0.0])
    clip = synthesize_drop_audio(one_impact(p, t_s=t_hit), quiet(1.0, lead_s=lead_s), ideal_mics(), MASS,
                                 np.zeros((0, 3)), np.random.default_rng(13))
    assert clip.start_time_s == -lead_s
    for m in range(7):
        x = np.abs(clip.samples[m])
        arrival = (t_hit - clip.start_time_s + np.linalg.norm(p - clip.mic_positions_m[m]) / C) * FS
        # Nothing before the sound arrives but the band-limited interpolation's faint pre-ringing.
        assert np.all(x[: int(arrival) - 32] < 1e-5 * x.max())
        assert np.all(x[: int(arrival) - 4] < 3e-3 * x.max())
        onset = int(np.argmax(x > 0.05 * x.max()))
        assert arrival - 2 <= onset <= arrival + 48, (m, onset, arrival)


def test_impact_after_the_clip_is_left_out():
    clip = synthesize_drop_audio(one_impact((0.5, 0.0, 0.0), t_s=5.0), quiet(0.5), ideal_mics(), MASS,
                                 np.zeros((0, 3)), np.random.default_rng(14))
    assert not np.any(clip.samples)


@pytest.mark.parametrize("data, key", [
    ({"bogus": 1}, "bogus"),
    ({"room": {"rt60_s": "long"}}, "room.rt60_s"),
    ({"room": {"rt60_s": 2.0}}, "room.rt60_s"),
    ({"room": {"reverb": True}}, "room"),
    ({"noise": {"self_noise_dbfs": 10.0}}, "noise.self_noise_dbfs"),
    ({"impact": {"table": {"thickness_m": -0.01}}}, "impact.table.thickness_m"),
    ({"impact": {"contact_pulse": "square"}}, "impact.contact_pulse"),
    ({"sample_rate_hz": 44100.5}, "sample_rate_hz"),
    ({"clock": {"lead_range_s": [0.3, 0.1]}}, "clock.lead_range_s"),
    ({"clock": {"lead_range_s": [0.1]}}, "clock.lead_range_s"),
])
def test_config_errors_name_the_key(data, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        from_mapping(AudioConfig, data)


def test_config_loads_and_mic_config_validates():
    cfg = from_mapping(AudioConfig, {"room": {"rt60_s": 0.5}, "noise": {"ambient_level_db_spl": 50}})
    assert cfg.room.rt60_s == 0.5 and cfg.noise.ambient_level_db_spl == 50.0 and cfg.sample_rate_hz == 48000
    assert from_mapping(MicArrayConfig, {"channel_order": [0, 2, 1, 3, 4, 5, 6]}).channel_order[1] == 2
    with pytest.raises(ConfigError, match="channel_order"):
        from_mapping(MicArrayConfig, {"channel_order": [0, 1, 1, 3, 4, 5, 6]})
    with pytest.raises(ConfigError, match="radius_m"):
        from_mapping(MicArrayConfig, {"radius_m": 0.5})


def test_bad_inputs_raise_clear_errors():
    config, mics, rng = quiet(0.2), ideal_mics(), np.random.default_rng(0)
    with pytest.raises(ValueError, match="position_m"):
        synthesize_drop_audio(one_impact((np.nan, 0.0, 0.0)), config, mics, MASS, MOTORS, rng)
    with pytest.raises(ValueError, match="normal_impulse_Ns"):
        synthesize_drop_audio(one_impact((0.5, 0.0, 0.0), impulse_Ns=np.inf), config, mics, MASS, MOTORS, rng)
    with pytest.raises(ValueError, match="motor_positions_m"):
        synthesize_drop_audio(ContactLog(1 / 240), config, mics, MASS, np.zeros((7, 2)), rng)
    with pytest.raises(ValueError, match="motor_positions_m"):
        synthesize_drop_audio(ContactLog(1 / 240), config, mics, MASS, np.full((2, 3), np.nan), rng)
    with pytest.raises(ValueError, match="object_mass_kg"):
        synthesize_drop_audio(ContactLog(1 / 240), config, mics, 0.0, MOTORS, rng)
    with pytest.raises(ValueError, match="rng"):
        synthesize_drop_audio(ContactLog(1 / 240), config, mics, MASS, MOTORS, 7)
    with pytest.raises(ValueError, match="room"):
        small = RoomConfig(size_m=(2.0, 5.0, 3.0), world_origin_in_room_m=(1.9, 2.5, 0.75))  # array at x = 2.35 m
        far = AudioConfig(duration_s=0.2, room=small)
        synthesize_drop_audio(ContactLog(1 / 240), far, mics, MASS, MOTORS, rng)


def test_sliding_noise_level_and_linearity():
    dt = 1.0 / 240.0
    mics = ideal_mics()
    p = np.array([0.45, 0.0, 0.0])  # 0.35 m from the array's centre

    def slide(normal_force):
        log = ContactLog(dt)
        for i in range(120):
            log.add(0.2 + i * dt, p, normal_force * dt, 0.0, 0.1, "table", False)
        return synthesize_drop_audio(log, quiet(1.0), mics, MASS, np.zeros((0, 3)), np.random.default_rng(15))

    a, b = slide(0.2), slide(0.4)
    np.testing.assert_allclose(b.samples, 2.0 * a.samples, rtol=1e-4, atol=1e-9)
    t = a.times_s()
    during = (t > 0.3) & (t < 0.6)
    assert not np.any(a.samples[:, t < 0.19])
    # Configured: 0.004 Pa rms at 1 m per N at 0.1 m/s; on the table the image path adds 0.9 of it.
    dist = np.linalg.norm(a.mic_positions_m[0] - p)
    expected_pa = 0.004 * 0.2 * 1.9 / dist
    measured_pa = np.sqrt(np.mean(a.samples[0, during].astype(float) ** 2)) / (10 ** (-22 / 20) / math.sqrt(2))
    assert abs(20 * math.log10(measured_pa / expected_pa)) < 3.0
