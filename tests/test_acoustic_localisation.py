"""Impact localisation against geometry: GCC-PHAT pair delays of a point source, plane-wave bearings, onsets, and a
pyroomacoustics SRP-PHAT cross-check on an impact simulated in a pyroomacoustics room."""
from __future__ import annotations

import numpy as np
import pytest

from perception.audio.localisation import (PAIRS, ImpactSet, LocalisationError, LocaliserConfig, azimuth_to,
                                           detect_onsets, expected_delays, localise_impacts, pair_delays,
                                           plane_wave_bearing, wrap_angle)
from tests.free_field import C, FS, IMPACT_MODES_HZ, MICS, burst, free_field


def _click(n: int, rng) -> np.ndarray:
    return burst(n, rng)


def _free_field(source_m, onsets_s, n=48000, noise=1e-4, seed=0, amps=None) -> np.ndarray:
    """(7, n) free-field recordings of impacts from `source_m` at `onsets_s` (amplitudes `amps`, default halving)."""
    events = [(source_m, t0, amps[k] if amps is not None else 0.5 ** k, IMPACT_MODES_HZ, 0.004)
              for k, t0 in enumerate(onsets_s)]
    return free_field(events, n, np.random.default_rng(seed), noise)


@pytest.mark.parametrize("source", [(0.55, 0.05, 0.0), (0.30, -0.05, 0.01), (0.70, -0.30, 0.0), (0.40, -0.65, 0.0)])
def test_gcc_phat_delays_and_bearing_match_geometry(source):
    x = _free_field(source, [0.1])
    i0 = int(0.1 * FS) + int(np.linalg.norm(MICS[0] - source) / C * FS) - 48
    d, s = pair_delays(x[:, i0:i0 + 144].astype(float), FS)
    truth = expected_delays(np.array(source), MICS, C)
    assert np.max(np.abs(d - truth)) < 2e-6                  # < 0.1 sample at 48 kHz
    assert np.all(s > 0.8)
    az, speed, res = plane_wave_bearing(d, MICS, s)
    true_az = float(azimuth_to(np.array(source[:2]), MICS))
    assert abs(np.degrees(wrap_angle(az - true_az))) < 1.5
    assert speed == pytest.approx(C, rel=0.05) and res < 6e-6          # near-field curvature: a few us


def test_plane_wave_fit_recovers_exact_plane_wave_and_sign_convention():
    for az_deg in (-170.0, -60.0, 0.0, 45.0, 135.0):
        u = np.array([np.cos(np.radians(az_deg)), np.sin(np.radians(az_deg))])
        t = -(MICS[:, :2] @ u) / C                           # arrival times of a plane wave from direction u
        tau = np.array([t[i] - t[j] for i, j in PAIRS])
        az, speed, res = plane_wave_bearing(tau, MICS)
        assert np.degrees(wrap_angle(az - np.radians(az_deg))) == pytest.approx(0.0, abs=1e-9)
        assert speed == pytest.approx(C) and res < 1e-12


def test_onsets_and_impact_set_of_several_impacts():
    src = [(0.55, 0.05, 0.0)]
    onsets = [0.20, 0.35, 0.52, 0.61]
    x = _free_field(src[0], onsets, n=48000, amps=[1.0, 0.5, 0.3, 0.2])
    arrival = np.linalg.norm(MICS - np.array(src[0]), axis=1).min() / C
    on = detect_onsets(x, FS)
    assert len(on.times_s) == 4
    np.testing.assert_allclose(on.times_s, np.array(onsets) + arrival, atol=3e-4)
    imp = localise_impacts(x, FS)
    assert len(imp) == 4
    b = imp.bearings(MICS)
    true_az = float(azimuth_to(np.array(src[0][:2]), MICS))
    assert np.all(np.abs(np.degrees(wrap_angle(b.azimuth_rad - true_az))) < 2.0)
    arr = imp.to_array(24)
    assert arr.shape == (24, ImpactSet.ROW) and np.isnan(arr[4:]).all()
    back = ImpactSet.from_array(arr)
    np.testing.assert_array_equal(back.delays_s, imp.delays_s)


def test_srp_phat_cross_check_in_a_pyroomacoustics_room():
    """An impact simulated by pyroomacoustics (image sources, order 6) on the table: our GCC-PHAT bearing and
    pyroomacoustics' SRP-PHAT (on the same onset window) agree within a few degrees, and both with the geometry."""
    import pyroomacoustics as pra

    rng = np.random.default_rng(3)
    origin = np.array([2.0, 2.5, 0.75])                     # world origin in the room (table top 0.75 m up)
    room = pra.ShoeBox([6.0, 5.0, 3.0], fs=FS, materials=pra.Material(0.3), max_order=6)
    source = np.array([0.62, 0.12, 0.005])
    sig = np.zeros(12000)
    sig[2400:] = _click(12000 - 2400, rng)
    room.add_source(origin + source, signal=sig)
    room.add_microphone_array(pra.MicrophoneArray((MICS + origin).T, FS))
    room.simulate()
    x = room.mic_array.signals[:, :24000]
    x = x / np.abs(x).max() * 0.5 + rng.normal(0, 1e-4, x.shape)
    imp = localise_impacts(x, FS)
    assert len(imp) >= 1
    ours = float(imp.bearings(MICS).azimuth_rad[0])
    true_az = float(azimuth_to(source[:2], MICS))
    # SRP-PHAT over the same window (144 samples from 1 ms before the onset), one zero-padded snapshot per channel
    cfg = LocaliserConfig()
    i0 = int(round(imp.onsets.times_s[0] * FS)) - int(round(cfg.pre_onset_s * FS))
    nfft = 512
    seg = np.zeros((7, nfft))
    seg[:, :144] = x[:, i0:i0 + 144]
    X = np.fft.rfft(seg, axis=1)[:, :, None]                 # (M, F, 1)
    L = (MICS[:, :2] - MICS[:, :2].mean(0)).T
    grid = np.radians(np.arange(0.0, 360.0, 0.25))
    doa = pra.doa.algorithms["SRP"](L, FS, nfft, c=C, num_src=1, azimuth=grid)
    doa.locate_sources(X, freq_range=[1000.0, 16000.0])
    srp = float(doa.azimuth_recon[0])
    assert abs(np.degrees(wrap_angle(ours - srp))) < 3.0
    assert abs(np.degrees(wrap_angle(ours - true_az))) < 3.0


def test_bad_inputs():
    with pytest.raises(LocalisationError, match="7, samples"):
        localise_impacts(np.zeros((6, 1000)), FS)
    with pytest.raises(LocalisationError, match="NaN"):
        localise_impacts(np.full((7, 1000), np.nan), FS)
    with pytest.raises(LocalisationError, match="microphone"):
        plane_wave_bearing(np.zeros(21), None)
    with pytest.raises(LocalisationError, match="21"):
        plane_wave_bearing(np.zeros(20), MICS)
    with pytest.raises(LocalisationError, match="onset_fraction"):
        LocaliserConfig(onset_fraction=1.5)
    with pytest.raises(LocalisationError, match="unknown key"):
        LocaliserConfig.from_dict({"window": 1})
    assert LocaliserConfig.from_dict(LocaliserConfig().to_dict()) == LocaliserConfig()
