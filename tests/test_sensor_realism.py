"""Sensor realism (`sim.realism`): `ideal` is the simulator as it was, and each `realistic` effect does what it says.

The reference drops in tests/fixtures/ideal_drops.json were recorded from the code before `sim.realism` existed
(commit 1c7cc2f, three block("tests") seeds of cube_30cm, `simulate_drop`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from sim.realism.config import SensorsConfig
from sim.scenario import load_scenario, scenario_from_dict
from sim.errors import ScenarioError

FIXTURE = Path(__file__).parent / "fixtures" / "ideal_drops.json"


def _sha(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _with_preset(scenario, preset: str, **ranges):
    return scenario.replace(sensors=dataclasses.replace(SensorsConfig(preset=preset), **ranges))


@pytest.fixture(scope="module")
def reference():
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="module")
def cube():
    return load_scenario("cube_30cm_ideal")


# --- ideal: bit-identical to the code before sim.realism ---------------------------------------------------------
def test_the_bundled_scenarios_are_realistic_and_their_ideal_copies_ideal():
    from sim.scenario import scenarios_dir

    for path in sorted(scenarios_dir().glob("*.yaml")):
        sc = load_scenario(path)
        if path.stem.endswith("_ideal"):
            assert sc.sensors.preset == "ideal"
            twin = load_scenario(path.stem[:-len("_ideal")])
            assert twin.sensors.preset == "realistic"
            assert dataclasses.replace(twin, name=sc.name, description=sc.description, sensors=sc.sensors) == sc
        else:
            assert sc.sensors.preset == "realistic" and (path.parent / f"{path.stem}_ideal.yaml").is_file()


def test_ideal_reproduces_the_reference_drops(reference, cube):
    """Physics and frames are integer- or Bullet-exact (no BLAS or FFT on their path): compared by hash. The audio goes
    through float32 FFT convolutions (scipy.signal.fftconvolve, pocketfft), whose rounding may change with the FFT
    build or SIMD width of another machine: it is compared sample by sample (every 256th) within 1e-6 FS, ten times
    the float32 rounding of a unit-peak convolution (~1e-7) and far below the self-noise (4.5e-5 FS rms)."""
    from sim.drop import simulate_drop

    sc = _with_preset(cube, "ideal")
    assert sc.sensors.preset == "ideal"
    step = reference["decimation"]
    for seed, ref in reference["drops"].items():
        r = simulate_drop(sc, int(seed))
        assert _sha(r.position_m) == ref["position_m_sha256"], f"seed {seed}: trajectory differs"
        assert _sha(r.quaternion_xyzw) == ref["quaternion_xyzw_sha256"], f"seed {seed}: orientation differs"
        assert _sha(r.frame_times_s) == ref["frame_times_s_sha256"], f"seed {seed}: frame times differ"
        assert _sha(r.wrist_frames) == ref["wrist_frames_sha256"], f"seed {seed}: wrist frames differ"
        assert _sha(r.ceiling_frames) == ref["ceiling_frames_sha256"], f"seed {seed}: ceiling frames differ"
        assert list(r.audio.samples.shape) == ref["audio_shape"]
        assert r.audio.start_time_s == ref["audio_start_time_s"]
        np.testing.assert_allclose(r.audio.samples[:, ::step], np.asarray(ref["audio_decimated"]), rtol=0, atol=1e-6,
                                   err_msg=f"seed {seed}: audio differs")
        assert r.release_camera is r.true_release_camera


def test_ideal_is_exactly_the_scenario_without_the_section(cube):
    """Same machine, same process: the explicit preset and the default give the same bytes, audio included."""
    from sim.drop import simulate_drop

    data = cube.to_dict()
    del data["sensors"]
    seed = 70_003
    a = simulate_drop(scenario_from_dict(data), seed, cameras=("wrist",))
    b = simulate_drop(_with_preset(cube, "ideal"), seed, cameras=("wrist",))
    assert _sha(a.audio.samples) == _sha(b.audio.samples)
    assert _sha(a.position_m) == _sha(b.position_m)
    assert _sha(a.wrist_frames) == _sha(b.wrist_frames)


# --- the scenario section --------------------------------------------------------------------------------------
def _bad(sensors) -> str:
    data = load_scenario("cube_30cm").to_dict()
    data["sensors"] = sensors
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data)
    return str(exc.value)


def test_unknown_preset_lists_the_presets():
    msg = _bad({"preset": "studio"})
    assert "sensors.preset" in msg and "'ideal'" in msg and "'realistic'" in msg and "\n" not in msg


def test_unknown_key_lists_the_valid_keys():
    msg = _bad({"preset": "realistic", "noise": 3})
    assert "sensors" in msg and "'noise'" in msg and "audio, camera, physics, preset" in msg
    msg = _bad({"audio": {"noise_dba": [40, 50]}})
    assert "sensors.audio" in msg and "noise_level_dba_range" in msg


def test_wrong_type_and_reversed_range_are_named():
    assert "sensors.audio.rt60_s_range" in _bad({"audio": {"rt60_s_range": "long"}})
    msg = _bad({"audio": {"rt60_s_range": [0.5, 0.2]}})
    assert "sensors.audio.rt60_s_range" in msg and "exceeds" in msg
    assert "sensors.audio.noise_level_dba_range" in _bad({"audio": {"noise_level_dba_range": [30, 200]}})
    msg = _bad({"physics": {"table_materials": ["glass"]}})
    assert "sensors.physics.table_materials" in msg and "mdf" in msg and "plywood" in msg
    assert "sensors" in _bad("realistic")


def test_realism_stream_is_independent_of_the_drop_streams():
    from sim.realism.draw import draw_sensors
    from sim.world import drop_seeds

    cfg = SensorsConfig(preset="realistic")
    a = draw_sensors(cfg, 70_000, (0.45, 0.0), (1.4, 1.0))
    b = draw_sensors(cfg, 70_000, (0.45, 0.0), (1.4, 1.0))
    assert a.audio.noise_level_dba == b.audio.noise_level_dba and np.array_equal(a.audio.mic_gain_db, b.audio.mic_gain_db)
    assert draw_sensors(SensorsConfig(), 70_000, (0.45, 0.0), (1.4, 1.0)) is None
    r1, _ = drop_seeds(70_000)
    r2, _ = drop_seeds(70_000)
    draw_sensors(cfg, 70_000, (0.45, 0.0), (1.4, 1.0))
    assert r1.random() == r2.random()


# --- audio effects ---------------------------------------------------------------------------------------------
QUIET = {"noise_level_dba_range": (0.0, 0.0), "motor_level_db_spl_at_1m_range": (0.0, 0.0)}


def _a_weight_db(f):
    """A-weighting in dB (IEC 61672-1 closed form), written out here rather than imported from the code."""
    f2 = np.maximum(np.asarray(f, dtype=float), 1e-3) ** 2
    ra = 12194.0 ** 2 * f2 ** 2 / ((f2 + 20.6 ** 2) * np.sqrt((f2 + 107.7 ** 2) * (f2 + 737.9 ** 2)) * (f2 + 12194.0 ** 2))
    return 20 * np.log10(ra) + 2.0


def _welch_dba(x, fs):
    """A-weighted level (dB re 20 uPa) of pressure signals (M, N) from Welch's PSD estimate, mean over channels."""
    from scipy.signal import welch

    f, psd = welch(x, fs=fs, nperseg=8192, axis=-1)
    power = np.sum(psd * 10 ** (_a_weight_db(f) / 10), axis=-1) * (f[1] - f[0])
    return 10 * np.log10(np.mean(power) / (20e-6) ** 2)


@pytest.mark.parametrize("level_dba, weights", [(35.0, (1, 0, 0, 0)), (50.0, (0, 1, 0, 0)), (58.0, (0, 0, 1, 0)),
                                                (65.0, (0.25, 0.25, 0.25, 0.25)), (44.0, (0, 0, 0, 1))])
def test_room_noise_has_the_drawn_a_weighted_level(level_dba, weights):
    from rig.mic_array import MicArrayConfig, mic_positions_m
    from sim.realism.audio import room_noise

    fs, n = 48000, 48000 * 2
    x = room_noise(mic_positions_m(MicArrayConfig()), n, fs, 343.0, level_dba, weights, 150.0,
                   np.random.default_rng(3))
    assert x.shape == (7, n)
    assert abs(_welch_dba(x, fs) - level_dba) < 0.2      # Welch's estimate against the exact scaling
    # A diffuse field: neighbouring channels 40 mm apart are correlated at low frequencies, not identical.
    c = np.corrcoef(x[0], x[1])[0, 1]
    assert 0.05 < c < 0.999


def test_noise_spectra_differ_where_their_sources_do():
    from sim.realism.audio import component_psd

    f = np.array([100.0, 150.0, 165.0, 500.0, 4000.0])
    fan = component_psd("fans", f, 150.0)
    assert fan[1] > 50 * fan[4] and fan[1] > 10 * fan[2]      # the blade-pass tone stands out
    vent = component_psd("ventilation", f, 150.0)
    assert np.isclose(10 * np.log10(vent[3] / vent[4]), 15.0, atol=0.01)   # -5 dB/octave over 3 octaves
    babble = component_psd("babble", f, 150.0)
    assert babble[3] > 10 * babble[4]
    with pytest.raises(ValueError, match="ventilation, fans, babble, machinery"):
        component_psd("traffic", f, 150.0)


def test_channel_gain_and_phase_are_the_drawn_ones(cube):
    """The same drop with and without channel errors: per channel, the cross-spectrum of the two clips is a gain of
    the drawn dB and a delay whose phase at 1 kHz is the drawn angle."""
    from sim.drop import simulate_drop
    from sim.realism.draw import draw_sensors

    audio = {**QUIET, "click_level_db_spl_at_1m_range": (-40.0, -40.0)}
    ref = simulate_drop(_realistic(cube, audio={**audio, "mic_gain_db_limit": 0.0, "mic_phase_deg_limit": 0.0}),
                        70_009, cameras=())
    err = simulate_drop(_realistic(cube, audio=audio), 70_009, cameras=())
    d = err.realism.audio
    x, y = ref.audio.samples.astype(float), err.audio.samples.astype(float)
    k = int(np.argmax(np.abs(x[0])))
    seg = slice(k - 1000, k + 8000)
    fs = ref.audio.sample_rate
    X, Y = np.fft.rfft(x[:, seg], axis=1), np.fft.rfft(y[:, seg], axis=1)
    f = np.fft.rfftfreq(seg.stop - seg.start, 1 / fs)
    band = (f > 300) & (f < 3000)
    for m in range(7):
        gain_db = 10 * np.log10(np.sum(np.abs(Y[m]) ** 2) / np.sum(np.abs(X[m]) ** 2))
        assert abs(gain_db - d.mic_gain_db[m]) < 0.01      # both clips share the common gain boost
        cross = Y[m, band] * np.conj(X[m, band])
        slope = np.polyfit(f[band], np.unwrap(np.angle(cross)), 1, w=np.abs(cross))[0]   # -2 pi tau
        assert abs(-slope / (2 * np.pi) * 360 * 1000.0 - d.mic_phase_deg[m]) < 0.05
    for seed in range(70_010, 70_030):
        d = draw_sensors(SensorsConfig(preset="realistic"), seed, (0.45, 0.0), (1.4, 1.0)).audio
        assert np.all(np.abs(d.mic_gain_db) <= 1.0) and np.all(np.abs(d.mic_phase_deg) <= 2.0)
        assert d.mic_gain_db.std() > 0.1 and d.mic_phase_deg.std() > 0.2      # a spread, not one common value


def _realistic(cube, audio=None, camera=None, physics=None):
    cfg = SensorsConfig(preset="realistic")
    return cube.replace(sensors=dataclasses.replace(
        cfg, audio=dataclasses.replace(cfg.audio, **(audio or {})),
        camera=dataclasses.replace(cfg.camera, **(camera or {})),
        physics=dataclasses.replace(cfg.physics, **(physics or {}))))


def test_a_loud_drop_clips_at_full_scale_and_never_beyond(cube):
    from sim.drop import simulate_drop

    r = simulate_drop(_realistic(cube, audio={"gain_boost_db_range": (30.0, 30.0)}), 70_004, cameras=())
    x = r.audio.samples
    assert np.abs(x).max() <= 1.0
    assert np.count_nonzero(np.abs(x) == 1.0) > 10      # the impact's peaks are cut at full scale


def test_av_offset_shifts_the_audio_by_the_drawn_amount(cube):
    """The same drop (same draws but the offset) with a 10 ms offset: its clip is the other one 480 samples later."""
    from sim.drop import simulate_drop

    a = simulate_drop(_realistic(cube, audio=QUIET, camera={"av_offset_s_range": (0.0, 0.0)}), 70_005, cameras=())
    b = simulate_drop(_realistic(cube, audio=QUIET, camera={"av_offset_s_range": (0.01, 0.01)}), 70_005, cameras=())
    assert a.audio.start_time_s == b.audio.start_time_s        # the clock claims the same start
    assert np.array_equal(a.position_m, b.position_m)
    xa, xb = a.audio.samples[0].astype(float), b.audio.samples[0].astype(float)
    k = int(np.argmax(np.abs(xa)))
    seg = slice(k - 2000, k + 4000)
    lags = np.arange(-600, 601)
    corr = [np.dot(xa[seg], xb[seg.start + lag: seg.stop + lag]) for lag in lags]
    assert lags[int(np.argmax(corr))] == 480
    peak = np.abs(xa).max()
    assert np.abs(xb[480 + seg.start: 480 + seg.stop] - xa[seg]).max() < 0.02 * peak


def test_the_gripper_click_sounds_at_the_release(cube):
    """The same drop with and without the click: the difference (the synthesis is linear below full scale) is the
    click alone, and it arrives at the release (plus the AV offset) from the pads, 1/r quieter than at 1 m."""
    from sim.drop import simulate_drop

    level = 75.0
    loud = simulate_drop(_realistic(cube, audio={**QUIET, "click_level_db_spl_at_1m_range": (level, level)}), 70_006,
                         cameras=())
    mute = simulate_drop(_realistic(cube, audio={**QUIET, "click_level_db_spl_at_1m_range": (-40.0, -40.0)}), 70_006,
                         cameras=())
    clip, fs = loud.audio, loud.audio.sample_rate
    diff = loud.audio.samples.astype(float) - mute.audio.samples.astype(float)
    from sim.world import DropWorld

    with DropWorld(cube) as world:
        world.reset(70_006)
        pads = world.link_pose(world.robot.grasp_frame)[:3, 3]
    r = np.linalg.norm(clip.mic_positions_m - pads, axis=1)
    arrival = (0.0 + loud.realism.camera.av_offset_s - clip.start_time_s + r.min() / 343.0) * fs
    # The fractional-delay kernels ring up to 1 ms (48 samples) ahead of an arrival; nothing comes earlier.
    win = slice(int(arrival) - 48, int(arrival) + int(0.03 * fs))
    # Direct sound and early reflections in the first 30 ms; the rest is the room's reverberation of the click.
    assert np.sum(diff[:, win] ** 2) > 0.6 * np.sum(diff ** 2)
    assert np.abs(diff[:, :win.start]).max() < 1e-3 * np.abs(diff).max()     # -60 dB: kernel tails only
    assert win.start <= int(np.argmax(np.abs(diff[0]))) < win.stop
    # 1 Pa reads 10^(-22/20) FS (the sensitivity); direct path 1/r; the table image and the room add up to 3x; the
    # rendering's band limit (a taper below Nyquist) takes the top off the click's broadband onset, up to half.
    expected = 20e-6 * 10 ** (level / 20) / r.min() * 10 ** (-22 / 20)
    gains = 10 ** ((loud.realism.audio.mic_gain_db.max() + loud.realism.audio.gain_boost_db) / 20)
    assert 0.5 * expected < np.abs(diff).max() / gains < 3.0 * expected


def test_table_modes_radiate_from_the_drawn_points(cube):
    """With all of the table's response sent from the radiator points, the first impact reaches each microphone
    when sound from the nearest radiator would; with none, when sound from the contact point would."""
    from sim.drop import simulate_drop

    audio = {**QUIET, "click_level_db_spl_at_1m_range": (-40.0, -40.0)}

    def onsets(share):
        r = simulate_drop(_realistic(cube, audio={**audio, "table_mode_radiator_share_range": (share, share)}),
                          70_017, cameras=())
        first = r.first_impact
        assert first.surface == "table"
        clip, fs = r.audio, r.audio.sample_rate
        k1 = int((first.t_s + r.realism.camera.av_offset_s - clip.start_time_s) * fs)
        x = np.abs(clip.samples[:, k1 - 10: k1 + int(0.01 * fs)].astype(float))
        got = np.array([np.argmax(ch > 0.05 * ch.max()) for ch in x]) + k1 - 10
        t0 = first.t_s + r.realism.camera.av_offset_s - clip.start_time_s
        return r, got / fs - t0

    r0, direct = onsets(0.0)
    r1, spread = onsets(1.0)
    mics = r0.audio.mic_positions_m
    from_contact = np.linalg.norm(mics - r0.first_impact.position_m, axis=1) / 343.0
    radiators = np.column_stack([r1.realism.audio.radiator_xy_m, np.zeros(len(r1.realism.audio.radiator_xy_m))])
    from_radiators = np.linalg.norm(mics[:, None] - radiators[None], axis=2).min(axis=1) / 343.0
    assert np.abs(from_radiators - from_contact).min() > 5e-4      # the two hypotheses are told apart
    np.testing.assert_allclose(direct, from_contact, atol=1.5e-4)
    np.testing.assert_allclose(spread, from_radiators, atol=1.5e-4)


def test_the_room_is_drawn_within_its_ranges_and_holds_the_table(cube):
    from sim.realism.audio import realistic_configs
    from sim.realism.draw import draw_sensors

    cfg = SensorsConfig(preset="realistic")
    rt60s = []
    for seed in range(70_040, 70_060):
        d = draw_sensors(cfg, seed, cube.table.center_xy_m, cube.table.size_m)
        audio, mics = realistic_configs(cube.audio, cube.microphones, d, cube.table.height_m)
        room = audio.room
        assert 0.16 <= room.rt60_s <= 0.61 and not room.randomize
        rt60s.append(room.rt60_s)
        lo = np.array(cube.table.center_xy_m) - np.array(cube.table.size_m) / 2 + room.world_origin_in_room_m[:2]
        hi = np.array(cube.table.center_xy_m) + np.array(cube.table.size_m) / 2 + room.world_origin_in_room_m[:2]
        assert np.all(lo >= 0.5 - 1e-9) and np.all(hi <= np.array(room.size_m[:2]) - 0.5 + 1e-9)
        assert room.world_origin_in_room_m[2] == cube.table.height_m
        assert not audio.noise.ambient_enabled and mics.gain_mismatch_db_std == 0.0
        assert audio.impact.table.youngs_modulus_pa == d.physics.material.youngs_modulus_pa
    assert np.ptp(rt60s) > 0.2      # a spread of rooms


# --- cameras ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clean_frame(cube):
    from sim.drop import simulate_drop

    return simulate_drop(cube, 70_000, cameras=("wrist",), audio=False).wrist_frames[0]


def test_jpeg_artefacts_are_present_and_grow_with_compression(clean_frame):
    from sim.realism.camera import jpeg_round_trip, psnr_db

    p90, p60, p10 = (psnr_db(jpeg_round_trip(clean_frame, q), clean_frame) for q in (90, 60, 10))
    assert 30.0 < p60 < p90 < 50.0      # visible but mild artefacts at the stream's qualities
    assert p10 < p60 - 3.0


def test_sensor_noise_has_the_drawn_std():
    from sim.realism.camera import add_sensor_noise

    grey = np.full((240, 320, 3), 128, np.uint8)
    for std in (1.0, 4.0):
        noisy = add_sensor_noise(grey, std, np.random.default_rng(0)).astype(float)
        assert abs(noisy.std() - np.sqrt(std ** 2 + 1 / 12)) < 0.02 * std      # rounding to levels adds 1/12 level²
        assert abs(noisy.mean() - 128) < 0.05


def test_hand_eye_error_moves_the_image_by_the_drawn_pixels(cube):
    from sim.realism.camera import believed_camera
    from sim.realism.draw import draw_sensors
    from sim.world import DropWorld

    with DropWorld(cube) as world:
        world.reset(70_000)
        true = world.release_camera
    for seed in range(70_060, 70_066):
        d = draw_sensors(SensorsConfig(preset="realistic"), seed, (0.45, 0.0), (1.4, 1.0)).camera
        believed = believed_camera(true, d)
        k = true.intrinsics
        T = np.asarray(true.T_world_cam)
        centre_ray_point = T[:3, 3] + T[:3, 2] * 0.4          # a point on the true optical axis
        px_true = true.project(centre_ray_point[None])[0]
        px_believed = believed.project(centre_ray_point[None])[0]
        np.testing.assert_allclose(px_true, [k.cx, k.cy], atol=1e-6)
        assert abs(np.linalg.norm(px_believed - px_true) - d.calibration_error_px) < 0.02 * d.calibration_error_px
        assert 0.5 <= d.calibration_error_px <= 3.0


def test_lost_frames_are_missing_and_the_others_keep_their_times(cube):
    from sim.drop import simulate_drop

    sc = _realistic(cube, camera={"frame_drop_probability_range": (0.3, 0.3)})
    r = simulate_drop(sc, 70_007, cameras=("wrist",), audio=False)
    fps, n_nominal = sc.wrist_camera.fps, int(round(sc.physics.duration_s * sc.wrist_camera.fps))
    kept = np.setdiff1d(np.arange(n_nominal), r.lost_frames)
    assert 0.15 * n_nominal < len(r.lost_frames) < 0.45 * n_nominal and 0 not in r.lost_frames
    assert len(r.wrist_frames) == len(r.frame_times_s) == len(kept) == n_nominal - len(r.lost_frames)
    assert np.all(np.diff(r.frame_times_s) > 0)
    jitter = sc.sensors.camera.frame_jitter_std_s
    err = r.frame_times_s - kept / fps
    assert np.abs(err).max() < 5 * jitter + sc.physics.time_step_s and err.std() > 0.3 * jitter


def test_motion_blur_smears_the_falling_object(cube):
    """With a long exposure a falling cube smears over more pixels than with an (almost) instantaneous one."""
    from sim.drop import simulate_drop

    common = {"noise_std_range": (0.0, 0.0), "jpeg_quality_range": (100.0, 100.0), "frame_drop_probability_range":
              (0.0, 0.0), "light_gain_range": (1.0, 1.0)}
    sharp = simulate_drop(_realistic(cube, camera={**common, "exposure_s_range": (0.0, 0.0)}), 70_008,
                          cameras=("wrist",), audio=False)
    blurred = simulate_drop(_realistic(cube, camera={**common, "exposure_s_range": (0.03, 0.03)}), 70_008,
                            cameras=("wrist",), audio=False)
    # The cube is (0.8, 0.05, 0.05) red, the table (0.72, 0.62, 0.48): red minus green tells cube pixels (> 100) from
    # pixels that mix cube and table over the exposure (45-100) and from the table (about 25).
    def counts(img):
        rg = img[..., 0].astype(int) - img[..., 1].astype(int)
        return np.count_nonzero(rg > 100), np.count_nonzero((rg > 45) & (rg <= 100))

    for k in (4, 5, 6):      # 0.13-0.2 s after the release: falling at 1.3-2 m/s
        full_s, mixed_s = counts(sharp.wrist_frames[k])
        full_b, mixed_b = counts(blurred.wrist_frames[k])
        assert mixed_b > 2.0 * mixed_s and full_b + mixed_b > full_s + mixed_s


def test_the_object_rendered_in_its_window_is_the_full_render_cut_out(cube):
    """The object is rendered only in a window around its projection (`window_camera`); those pixels are the full
    image's, and no object pixel lies outside the window, near and far from the camera, in both cameras."""
    from sim.realism.camera import LitRenderer, _render_lit, window_camera
    from sim.realism.draw import draw_sensors
    from sim.world import DropWorld

    sc = _realistic(cube)
    with DropWorld(sc) as world:
        world.prepare_release(np.random.default_rng(0))
        draw = draw_sensors(sc.sensors, 70_000, sc.table.center_xy_m, sc.table.size_m)
        lit = LitRenderer(world, draw.camera, True)
        overlay = world.sensors.renderer
        quat = [0.1, 0.2, 0.3, float(np.sqrt(1 - 0.14))]
        start = np.asarray(world.scene.object_state().position_m)
        for camera in (world.release_camera, world.ceiling_camera):
            for offset in ([0.0, 0.0, 0.0], [0.01, 0.02, -0.1], [-0.03, 0.02, -0.25]):
                pos = start + offset
                overlay.overlay_client.resetBasePositionAndOrientation(overlay.overlay_body, list(pos), quat)
                full_rgb, full_depth = _render_lit(camera, overlay.overlay_client, lit.light, False)
                u0, v0, u1, v1 = lit._object_window(camera, pos, quat)
                rgb, depth = _render_lit(window_camera(camera, u0, v0, u1 - u0, v1 - v0), overlay.overlay_client,
                                         lit.light, False)
                on_object = full_depth < 1.0 - 1e-6
                assert on_object.sum() > 40
                assert on_object[v0:v1, u0:u1].sum() == on_object.sum()            # nothing outside the window
                assert np.array_equal(depth < 1.0 - 1e-6, on_object[v0:v1, u0:u1])
                # the same rays: the colours agree to a level of rounding, the depths to float32 precision
                assert np.abs(rgb.astype(int) - full_rgb[v0:v1, u0:u1]).max() <= 1
                assert np.abs(depth - full_depth[v0:v1, u0:u1]).max() < 1e-6


def test_the_finger_step_moves_the_fingers_the_same_pixels_in_each_camera(cube):
    """About FINGER_STEP_PX of image motion in each camera: fine where the fingers are near (wrist), coarse far
    (ceiling)."""
    from sim.realism.camera import FINGER_STEP_PX, finger_step_m
    from sim.world import DropWorld

    with DropWorld(cube) as world:
        world.prepare_release(np.random.default_rng(0))
        pads = world.link_pose(world.robot.grasp_frame)[:3, 3]
        for camera in (world.release_camera, world.ceiling_camera):
            step = finger_step_m(camera, pads)
            axis = np.asarray(camera.T_world_cam)[:3, 0]              # along the image rows, at the pads' depth
            moved = camera.project(np.stack([pads, pads + step * axis]))
            # the step is scaled by the pads' distance, which exceeds their depth by 1 / cos(angle off the axis)
            offset = pads - np.asarray(camera.T_world_cam)[:3, 3]
            off_axis = np.linalg.norm(offset) / (offset @ np.asarray(camera.T_world_cam)[:3, 2])
            assert abs(np.linalg.norm(moved[1] - moved[0]) - FINGER_STEP_PX * off_axis) < 0.01 * FINGER_STEP_PX
        assert finger_step_m(world.release_camera, pads) < 0.25 * finger_step_m(world.ceiling_camera, pads)


# --- physics ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("gap_speed_mps", [0.02, 0.15])
def test_fingers_open_at_the_configured_speed(cube, gap_speed_mps):
    from sim.realism.draw import PhysicsDraw
    from sim.realism.physics import finger_speed_mps
    from sim.world import DropWorld

    with DropWorld(cube) as world:
        world.reset(70_000)
        world.release(finger_speed_mps(PhysicsDraw(gap_speed_mps, "mdf")))
        gaps = []
        for _ in range(300):
            world.step()
            gaps.append(sum(world.client.getJointState(world.arm_id, j)[0] for j in world.finger_joints))
    gaps = np.asarray(gaps)
    t = np.arange(1, 301) * cube.physics.time_step_s
    moving = (gaps > gaps[0] + 0.002) & (gaps < 2 * world.robot.finger_open_m - 0.002)
    slope = np.polyfit(t[moving], gaps[moving], 1)[0]
    assert abs(slope - gap_speed_mps) < 0.03 * gap_speed_mps


def test_opening_pads_let_the_object_go_as_the_snap_does(cube):
    """While the fingers open at speed the pads do not touch the object (the calibrated disturbances stand for
    them); once the object is clear of them they collide again; the drops keep the calibrated statistics
    (docs/drop_statistics.md)."""
    import time

    from sim.drop import run_drop_in
    from sim.world import DropWorld

    sc = _realistic(cube, physics={"finger_opening_speed_mps_range": (0.02, 0.02)})   # the slowest: 2.75 s open
    travel = []
    with DropWorld(sc) as world:
        for seed in range(70_200, 70_212):
            r = run_drop_in(world, sc, seed, (), False, time.perf_counter())
            assert not r.hit_robot and not world._pads_passing     # clear of the pads before the object rests
            travel.append(r.travel_after_first_impact_m)
        pads = world._finger_links()
        assert pads and all(world.client.getJointInfo(world.arm_id, j)[16] >= 0 for j in pads)
    assert 0.10 < np.median(travel) < 0.35     # ideal: median 18.5 cm over 40 drops (sim seeds 70200-70239)


def test_ideal_fingers_still_snap_open(cube):
    from sim.world import DropWorld

    with DropWorld(cube) as world:
        world.reset(70_000)
        world.release()
        world.step()
        q = [world.client.getJointState(world.arm_id, j)[0] for j in world.finger_joints]
    np.testing.assert_allclose(q, world.robot.finger_open_m, atol=1e-3)


def test_table_material_sets_the_contact_values(cube):
    from sim.realism.draw import PhysicsDraw
    from sim.realism.materials import MATERIALS
    from sim.realism.physics import apply_table_material
    from sim.world import DropWorld

    with DropWorld(cube) as world:
        for name, m in MATERIALS.items():
            apply_table_material(world, PhysicsDraw(0.05, name))
            info = world.client.getDynamicsInfo(world.table_id, -1)
            assert info[1] == pytest.approx(cube.table.lateral_friction * m.friction_factor)
            assert info[5] == pytest.approx(cube.table.restitution * m.restitution_factor)
    from sim.realism.draw import draw_sensors

    names = {draw_sensors(SensorsConfig(preset="realistic"), s, (0.45, 0.0), (1.4, 1.0)).physics.table_material
             for s in range(70_100, 70_140)}
    assert names == set(MATERIALS)


def test_the_dataset_fingerprint_covers_the_realism_modules():
    """Generated drops depend on sim/realism/ under `realistic`: a change there must change the dataset code's
    fingerprint (datagen.generate.FINGERPRINT_TREES)."""
    from datagen import generate

    root = Path(generate.__file__).resolve().parents[1]
    covered = set()
    for sub, pattern in generate.FINGERPRINT_TREES:
        covered |= {p.resolve() for p in (root / sub).glob(pattern)}
    modules = list((root / "sim" / "realism").glob("*.py"))
    assert len(modules) >= 6 and all(p.resolve() in covered for p in modules)
    assert all(p.resolve() in covered for p in (root / "scenarios").glob("*.yaml"))
