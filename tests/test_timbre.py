"""Impact timbre (`perception.audio.timbre`): band shapes and decays against exponentially damped tones whose decay is
known exactly, degenerate windows, B6's use of it, and the table-top's damping in simulated drops."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from perception.audio.timbre import (
    ATTACK_S,
    BANDS_HZ,
    N_BANDS,
    N_COLUMNS,
    impact_timbre,
)

FS = 48000


def _tone(freq_hz: float, tau_s: float, onset_s: float = 0.1, n: int = FS) -> np.ndarray:
    t = np.arange(n) / FS - onset_s
    x = np.where(t >= 0, np.exp(-np.maximum(t, 0) / tau_s) * np.sin(2 * np.pi * freq_hz * np.maximum(t, 0)), 0.0)
    return np.tile(x, (7, 1))


def _band_of(freq_hz: float) -> int:
    return int(np.digitize(freq_hz, BANDS_HZ) - 1)


@pytest.mark.parametrize("freq, tau", [(700.0, 0.02), (2600.0, 0.05), (9000.0, 0.01)])
def test_a_damped_tone_peaks_in_its_band_and_decays_at_its_rate(freq, tau):
    out = impact_timbre(_tone(freq, tau), FS, np.array([0.1]))
    assert out.shape == (1, N_COLUMNS)
    shape, decay = out[0, :N_BANDS], out[0, N_BANDS:]
    b = _band_of(freq)
    assert int(np.argmax(shape)) == b
    # An exponential's power falls by exp(-2 T / tau) from one window to the next, the same in every band it fills.
    expected_db = 10.0 * np.log10(np.exp(-2.0 * ATTACK_S / tau))
    assert decay[b] * 10.0 == pytest.approx(expected_db, abs=0.05)
    assert shape.mean() == pytest.approx(0.0, abs=1e-9)        # levels relative to their mean over the bands


def test_the_level_does_not_change_the_numbers():
    a = impact_timbre(_tone(2600.0, 0.03), FS, np.array([0.1]))
    b = impact_timbre(0.01 * _tone(2600.0, 0.03), FS, np.array([0.1]))
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_degenerate_windows_give_nan_rows_not_errors():
    x = _tone(2600.0, 0.03)
    out = impact_timbre(x, FS, np.array([0.1, 0.99, np.nan, -0.5]))
    assert np.isfinite(out[0]).all()
    assert np.isnan(out[1:]).all()                                # past the clip's end, unknown, before its start
    assert np.isnan(impact_timbre(np.zeros((7, FS)), FS, np.array([0.1]))).all()    # silence: no energy
    assert impact_timbre(x, FS, np.zeros(0)).shape == (0, N_COLUMNS)


def test_b6_without_timbre_reads_the_localiser_columns_only():
    """A configuration saved before the timbre features gives the same design matrix from the full impact array as
    from its first 47 columns."""
    from perception.audio.localisation import ImpactSet
    from perception.data.observation import Calibration, Observation
    from perception.models.b6 import (
        B6Config,
        design_matrix,
        feature_names,
        impact_array,
    )
    from rig.cameras import Intrinsics, PinholeCamera, look_down_pose
    from rig.mic_array import mic_positions_from_mapping

    mics = mic_positions_from_mapping({"radius_m": 0.04, "centre_xy_m": (0.45, -0.35), "height_m": 0.04})
    cam = PinholeCamera(Intrinsics.from_hfov(640, 480, np.radians(60)), look_down_pose([0.45, 0.0, 0.6]))
    calib = Calibration(cam, mic_positions_m=mics)
    x = (_tone(2600.0, 0.03) + _tone(900.0, 0.02, onset_s=0.4)).astype(np.float32)
    obs = Observation(x, np.column_stack([np.linspace(300, 330, 65), np.linspace(240, 200, 65)]))
    new = B6Config()
    legacy = B6Config.from_dict({k: v for k, v in new.to_dict().items() if k != "timbre"})
    full = impact_array(obs, new.localiser)[None]
    X_full, names, *_ = design_matrix(full, obs.observed_px[None], calib, legacy)
    X_47, *_ = design_matrix(full[:, :, :ImpactSet.ROW], obs.observed_px[None], calib, legacy)
    np.testing.assert_array_equal(X_full, X_47)
    X_new, names_new, *_ = design_matrix(full, obs.observed_px[None], calib, new)
    assert names_new == list(feature_names(new)) and names_new[:len(names)] == names
    np.testing.assert_array_equal(X_new[:, :len(names)], X_full)
    assert np.isfinite(X_new[0, len(names):]).all()


@pytest.mark.parametrize("seed", [70_007, 70_008])
def test_a_stiffer_table_top_sounds_higher(seed):
    """The same drop on laminate (3 GPa, 680 kg/m3) and on solid wood (12 GPa, 720 kg/m3): a plate's bending-mode
    frequencies grow with sqrt(E / rho), so the first impact's spectrum moves up (its band centroid) and its lowest
    band loses level on the stiffer top."""
    from sim.drop import simulate_drop
    from sim.realism.config import SensorsConfig
    from sim.scenario import load_scenario

    cube = load_scenario("cube_30cm_ideal")
    cfg = SensorsConfig(preset="realistic")
    quiet = dataclasses.replace(cfg.audio, noise_level_dba_range=(20.0, 20.0), motor_level_db_spl_at_1m_range=(0.0, 0.0),
                                click_level_db_spl_at_1m_range=(-40.0, -40.0))
    shape = {}
    for material in ("laminate", "solid_wood"):
        sc = cube.replace(sensors=dataclasses.replace(cfg, audio=quiet, physics=dataclasses.replace(
            cfg.physics, table_materials=(material,))))
        r = simulate_drop(sc, seed, cameras=())
        shift = r.realism.camera.av_offset_s - r.audio.start_time_s
        first = r.contacts.impacts()[0]
        arrival = first.t_s + shift + np.linalg.norm(r.audio.mic_positions_m - first.position_m, axis=1).min() / 343.0
        shape[material] = impact_timbre(r.audio.samples, r.audio.sample_rate, np.array([arrival]))[0, :N_BANDS]
    centroid = {m: float((10 ** v * np.arange(N_BANDS)).sum() / (10 ** v).sum()) for m, v in shape.items()}
    assert centroid["solid_wood"] > centroid["laminate"] + 0.2
    assert shape["solid_wood"][0] < shape["laminate"][0] - 0.5           # 5 dB less in 150-226 Hz
