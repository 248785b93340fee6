"""Parts of the audio synthesis: array geometry, modal sound, propagation, diffuse noise, sliding frames."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import signal as ssig

from rig.mic_array import mic_positions_m
from sim.audio.config import FrictionSoundConfig, ImpactSoundConfig, MicArrayConfig, TablePlateConfig
from sim.audio.friction import friction_frames
from sim.audio.modal import draw_hits, force_train, modal_response, plate_modes
from sim.audio.noise import diffuse_noise
from sim.audio.propagation import render_batch, table_image_paths
from sim.contacts import ContactLog

FS = 48000


def test_default_array_matches_the_published_layout():
    mics = mic_positions_m(MicArrayConfig())
    mm = np.array([(0, 0), (0, 40), (34.64, 20), (34.64, -20), (0, -40), (-34.64, -20), (-34.64, 20)]) / 1000.0
    np.testing.assert_allclose(mics[:, :2], mm + [0.45, -0.35], atol=1e-5)
    np.testing.assert_allclose(mics[:, 2], 0.04)


def test_yaw_radius_and_channel_order():
    base = mic_positions_m(MicArrayConfig(centre_xy_m=(0.0, 0.0)))
    turned = mic_positions_m(MicArrayConfig(centre_xy_m=(0.0, 0.0), yaw_deg=90.0, radius_m=0.0425))
    np.testing.assert_allclose(turned[1, :2], [-0.0425, 0.0], atol=1e-12)  # +y rotated to -x
    np.testing.assert_allclose(np.linalg.norm(turned[1:, :2], axis=1), 0.0425)
    order = (0, 4, 5, 6, 1, 2, 3)
    permuted = mic_positions_m(MicArrayConfig(centre_xy_m=(0.0, 0.0), channel_order=order))
    np.testing.assert_allclose(permuted, base[list(order)])


def test_plate_modes_of_an_mdf_top():
    table = TablePlateConfig(size_m=(1.2, 0.8), max_frequency_hz=4000.0)
    f, mn = plate_modes(table)
    assert 55.0 < f[0] < 65.0 and tuple(mn[0]) == (1, 1)
    spacing = (f[80] - f[0]) / 80
    assert 30.0 < spacing < 42.0  # about one mode per 36 Hz
    assert np.all(np.diff(f) >= 0) and f[-1] <= 4000.0


def test_table_sound_depends_on_where_it_is_struck():
    cfg = ImpactSoundConfig()
    centre = modal_response("table", np.array([0.45, 0.0, 0.0]), 0.02, cfg, FS)
    off = modal_response("table", np.array([0.13, -0.31, 0.0]), 0.02, cfg, FS)
    # Struck exactly at the plate's centre, every mode with an even index is silent: look at those with no mode of
    # odd indices within 20 Hz (their spectra would leak into the bin).
    spec_c, spec_o = np.abs(np.fft.rfft(centre, n=FS)), np.abs(np.fft.rfft(off, n=FS))  # 1 Hz bins
    f, mn = plate_modes(cfg.table)
    odd = f[(mn[:, 0] % 2 == 1) & (mn[:, 1] % 2 == 1)]
    even = [fk for fk, (m, n) in zip(f, mn) if (m % 2 == 0 or n % 2 == 0) and np.min(np.abs(odd - fk)) > 20][:5]
    assert len(even) == 5
    bins = np.round(even).astype(int)
    assert np.sum(spec_c[bins]) < 0.35 * np.sum(spec_o[bins])
    assert spec_c[41] > 1.5 * spec_o[41]  # mode (1, 1) at 41 Hz is strongest at the centre


def test_force_train_and_hits():
    cfg = ImpactSoundConfig()
    q = force_train(np.array([0.0, 0.0012]), np.array([0.03, 0.06]), np.array([3e-4, 5e-4]), FS)
    assert q.sum() == pytest.approx(0.09) and np.all(q >= -1e-15)
    rng = np.random.default_rng(0)
    for _ in range(50):
        offsets, impulses, durations = draw_hits(0.09, 2.43, 0.02, cfg, rng)
        assert impulses.sum() == pytest.approx(0.09)
        assert offsets[0] == 0.0 and np.all(offsets <= cfg.micro_collision_spread_s)
        assert np.all((durations >= 2e-4) & (durations <= 7e-4))
    # Heavier objects ring lower and press longer (Hertz).
    _, _, light = draw_hits(0.09, 2.43, 0.01, dataclasses.replace(cfg, micro_collision_probability=0.0),
                            np.random.default_rng(1))
    _, _, heavy = draw_hits(0.09, 2.43, 0.04, dataclasses.replace(cfg, micro_collision_probability=0.0),
                            np.random.default_rng(1))
    assert heavy[0] == pytest.approx(light[0] * 4 ** 0.4)


def test_fractional_delay_is_exact_for_band_limited_signals():
    t = np.arange(2048) / FS
    sig = np.sin(2 * np.pi * 1234.5 * t) * np.hanning(2048)
    out = np.zeros((2, 4096))
    delays = np.array([[[3.37 / FS, 0.0]], [[17.81 / FS, 0.0]]]).reshape(1, 2, 2)
    gains = np.array([[[1.0, 0.0], [0.5, 0.0]]])
    render_batch(out, sig[None], np.array([100.25]), delays, gains, FS)
    for m, (d, g) in enumerate([(3.37, 1.0), (17.81, 0.5)]):
        tt = (np.arange(4096) - 100.25 - d) / FS
        inside = (tt >= 0) & (tt < 2047 / FS)
        want = np.where(inside, g * np.sin(2 * np.pi * 1234.5 * tt) * 0.5 * (1 - np.cos(2 * np.pi * tt * FS / 2047)),
                        0.0)
        assert np.max(np.abs(out[m] - want)) < 1e-3 * g


def test_table_image_path():
    mics = mic_positions_m(MicArrayConfig())
    table = TablePlateConfig()
    d, g = table_image_paths(np.array([0.5, 0.0, 0.0]), mics, table, 343.0)
    np.testing.assert_allclose(d[:, 0], d[:, 1])  # a source on the table coincides with its image
    np.testing.assert_allclose(g[:, 1], 0.9 * g[:, 0])
    d, g = table_image_paths(np.array([0.5, 0.0, 0.2]), mics, table, 343.0)
    assert np.all(d[:, 1] > d[:, 0]) and np.all(g[:, 1] > 0)
    _, g = table_image_paths(np.array([2.5, 0.0, 0.01]), mics, table, 343.0)  # reflection point off the table
    assert np.all(g[:, 1] == 0)
    _, g = table_image_paths(np.array([0.5, 0.0, -0.75]), mics, table, 343.0)  # on the floor
    assert np.all(g[:, 1] == 0)


def test_diffuse_noise_has_diffuse_field_coherence():
    mics = mic_positions_m(MicArrayConfig())
    x = diffuse_noise(mics, 4 * FS, FS, 343.0, np.random.default_rng(0))
    assert np.sqrt(np.mean(x ** 2)) == pytest.approx(1.0)
    f, coh = ssig.coherence(x[0], x[1], fs=FS, nperseg=1024)  # 40 mm apart
    d = np.linalg.norm(mics[0] - mics[1])
    expected = np.sinc(2 * f * d / 343.0) ** 2
    band = (f > 200) & (f < 15000)
    assert np.mean(np.abs(coh[band] - expected[band])) < 0.05
    f, coh = ssig.coherence(x[1], x[4], fs=FS, nperseg=1024)  # 80 mm apart: first zero near 2.1 kHz
    d = np.linalg.norm(mics[1] - mics[4])
    expected = np.sinc(2 * f * d / 343.0) ** 2
    assert np.mean(np.abs(coh[band] - expected[band])) < 0.05


def test_sliding_rows_become_frames():
    dt = 0.001
    log = ContactLog(dt)
    for i in range(100):
        log.add(0.5 + i * dt, (0.5 + 0.001 * i, 0.0, 0.0), 0.2 * dt, 0.0, 0.1, "table", False)
    log.add(0.55, (0.3, 0.0, 0.0), 0.0, 0.0, 0.1, "robot", False)  # no normal impulse: silent
    log.add(0.56, (0.3, 0.0, 0.0), 1e-3, 0.0, 0.001, "table", False)  # too slow
    log.add(0.57, (0.3, 0.0, 0.0), 0.05, 1.5, 0.2, "floor", True)  # an impact, not a sliding load
    frames = friction_frames(log, FrictionSoundConfig(), -0.1, 3 * FS, FS, impact_speed_mps=0.05)
    assert frames.hop == 240 and len(frames) in (20, 21)
    assert set(frames.surface) == {"table"}
    inner = frames.normal_force_N[1:-1]
    np.testing.assert_allclose(inner, 0.2, rtol=1e-9)
    assert np.all(np.diff(frames.position_m[:, 0]) > 0)
    first = np.floor((0.5 - 0.0005 + 0.1) * FS / 240) * 240
    assert frames.start_samples[0] == first - 120
