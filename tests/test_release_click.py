"""The gripper's release click is not an impact (`perception.audio.release_click`): the rule on peak lists, on
free-field audio whose click comes from the gripper's height, and on a simulated realistic drop against the physics'
own first impact."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from perception.audio.features import detect_bounce_peaks
from perception.audio.gcc import GccConfig, onset_sample
from perception.audio.localisation import LocaliserConfig, detect_onsets
from perception.audio.release_click import MARGIN_DB, leading_release_clicks
from perception.data.observation import Observation
from perception.models.b1 import B1
from tests.free_field import C, FS, MICS, free_field


@pytest.mark.parametrize("times, levels, clicks", [
    ([0.0, 0.245, 0.40, 0.52], [18.0, 40.0, 30.0, 24.0], 1),        # a click, then the impacts
    ([0.0, 0.012, 0.257, 0.41], [20.0, 17.0, 41.0, 30.0], 2),       # a click heard twice
    ([0.0, 0.245, 0.40], [30.0, 35.0, 25.0], 0),                    # a second impact 5 dB louder: a bounce
    ([0.0, 0.030, 0.20], [20.0, 40.0, 30.0], 0),                    # a glancing first contact, the slap 30 ms on
    ([0.0, 0.80], [15.0, 40.0], 0),                                 # louder, but later than any fall
    ([0.0, 0.245], [18.0, 18.0 + MARGIN_DB], 1),                    # exactly the margin
    ([0.0, 0.245], [18.0, 17.9 + MARGIN_DB], 0),                    # just under it
    ([0.3], [30.0], 0),
    ([], [], 0),
])
def test_the_rule_on_peak_lists(times, levels, clicks):
    assert leading_release_clicks(np.array(times), np.array(levels)) == clicks


def test_the_rule_refuses_mismatched_arrays():
    with pytest.raises(ValueError, match="two"):
        leading_release_clicks(np.zeros(3), np.zeros(2))


def _scene(n=48000 * 2, click_amp=0.03, seed=0):
    """(7, n) free-field audio: a click from the pads 0.30 m above the table at 0.10 s, then impacts on the table
    0.245 s later (the fall from 0.30 m) and two bounces. Returns the audio and the impacts' first arrivals (s)."""
    rng = np.random.default_rng(seed)
    pads = np.array([0.45, 0.0, 0.315])
    table = np.array([0.47, 0.02, 0.0])
    events = [(pads, 0.10, click_amp, (2500, 4800, 7200), 0.004)] + [
        (table + [0.01 * k, 0.0, 0.0], t0, a, (2100, 3900, 6200, 8800), 0.004)
        for k, (t0, a) in enumerate([(0.345, 1.0), (0.52, 0.4), (0.64, 0.2)])]
    arrivals = [t0 + np.linalg.norm(MICS - src[None], axis=1).min() / C for src, t0, *_ in events[1:]]
    return free_field(events, n, rng), np.array(arrivals)


def test_onsets_gcc_crop_and_bounce_duration_skip_the_click():
    x, arrivals = _scene()
    peaks = detect_bounce_peaks(x, FS)
    assert len(peaks.times_s) == 4 and peaks.times_s[0] < 0.11          # the picker hears the click
    on = detect_onsets(x, FS)                                            # the localiser's default rejects it
    np.testing.assert_allclose(on.times_s, arrivals, atol=3e-4)
    legacy = detect_onsets(x, FS, dataclasses.replace(LocaliserConfig(), reject_release_click=False))
    assert len(legacy.times_s) == 4 and legacy.times_s[0] < 0.11

    start = onset_sample(x, GccConfig()) / FS
    assert start == pytest.approx(arrivals[0] - GccConfig().pre_onset_s, abs=1.5e-3)
    assert onset_sample(x, dataclasses.replace(GccConfig(), reject_release_click=False)) / FS < 0.11 - 0.03 + 2e-3

    obs = Observation(x, np.zeros((65, 2)))
    assert B1().bounce_duration_s(obs) == pytest.approx(arrivals[-1] - arrivals[0], abs=3e-3)
    assert B1(reject_release_click=False).bounce_duration_s(obs) == pytest.approx(arrivals[-1] - 0.10, abs=3e-3)


def test_audio_without_a_click_is_unchanged():
    x, _ = _scene(click_amp=0.0)
    on = detect_onsets(x, FS)
    legacy = detect_onsets(x, FS, dataclasses.replace(LocaliserConfig(), reject_release_click=False))
    np.testing.assert_array_equal(on.times_s, legacy.times_s)
    assert onset_sample(x, GccConfig()) == onset_sample(x, dataclasses.replace(GccConfig(), reject_release_click=False))


def test_saved_settings_without_the_key_keep_the_old_behaviour():
    loc = LocaliserConfig().to_dict()
    del loc["reject_release_click"]
    assert LocaliserConfig.from_dict(loc).reject_release_click is False
    assert LocaliserConfig.from_dict(LocaliserConfig().to_dict()).reject_release_click is True
    gcc = GccConfig().to_dict()
    del gcc["reject_release_click"]
    assert GccConfig.from_dict(gcc).reject_release_click is False
    assert GccConfig.from_dict(GccConfig().to_dict()) == GccConfig()
    state = B1().state()
    assert B1.from_state(state).reject_release_click is True
    del state["reject_release_click"]
    assert B1.from_state(state).reject_release_click is False


def test_a_simulated_realistic_click_is_skipped_and_the_first_impact_kept():
    """A realistic cube drop with a loud click (70 dB SPL at 1 m): the picker's first peak is the release, the
    localiser's first onset is the physics' first table impact (arrival at the nearest microphone, AV offset added)."""
    from sim.drop import simulate_drop
    from sim.realism.config import SensorsConfig
    from sim.scenario import load_scenario

    cube = load_scenario("cube_30cm_ideal")
    cfg = SensorsConfig(preset="realistic")
    sc = cube.replace(sensors=dataclasses.replace(cfg, audio=dataclasses.replace(
        cfg.audio, click_level_db_spl_at_1m_range=(70.0, 70.0), noise_level_dba_range=(40.0, 40.0))))
    r = simulate_drop(sc, 70_006, cameras=())
    clip = r.audio
    shift = r.realism.camera.av_offset_s - clip.start_time_s               # sim time -> clip time
    first = r.contacts.impacts()[0]
    arrival = first.t_s + shift + np.linalg.norm(clip.mic_positions_m - first.position_m, axis=1).min() / C
    x = clip.samples.astype(np.float32)
    peaks = detect_bounce_peaks(x, clip.sample_rate)
    assert abs(peaks.times_s[0] - shift) < 0.01                           # the release click
    on = detect_onsets(x, clip.sample_rate)
    assert on.times_s[0] == pytest.approx(arrival, abs=1.5e-3)


def test_features_sharing_a_clip_pick_its_peaks_once(monkeypatch):
    """The GCC crop and the localiser find the click in the same peaks: with one `HighpassedClip` the picker runs
    once, and the results equal those computed without sharing."""
    import perception.audio.features as features
    from perception.audio.highpass import HighpassedClip

    x, _ = _scene()
    alone = (onset_sample(x, GccConfig()), detect_onsets(x, FS))
    calls = []
    picker = features.detect_bounce_peaks
    monkeypatch.setattr(features, "detect_bounce_peaks", lambda *a, **k: calls.append(1) or picker(*a, **k))
    clip = HighpassedClip(x, FS)
    shared = (onset_sample(x, GccConfig(), clip=clip), detect_onsets(x, FS, clip=clip))
    assert len(calls) == 1
    assert shared[0] == alone[0]
    np.testing.assert_array_equal(shared[1].times_s, alone[1].times_s)
    np.testing.assert_array_equal(shared[1].levels_db, alone[1].levels_db)
    legacy = detect_onsets(x, FS, dataclasses.replace(LocaliserConfig(), reject_release_click=False), clip=clip)
    assert len(calls) == 1 and len(legacy.times_s) == 4          # the same peaks, the click kept
