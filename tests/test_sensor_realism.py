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
    return load_scenario("cube_30cm_ideal") if Path("scenarios/cube_30cm_ideal.yaml").is_file() \
        else load_scenario("cube_30cm")


# --- ideal: bit-identical to the code before sim.realism ---------------------------------------------------------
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
