"""Room reverberation: our reflections-only RIR against pyroomacoustics' own, the late tail's RT60, the cell cache."""
from __future__ import annotations

import numpy as np
import pyroomacoustics as pra
import pytest

from rig.mic_array import mic_positions_m
from sim.audio.config import MicArrayConfig, RoomConfig
from sim.audio.room import RoomReverb, complete_distance_m

MICS = mic_positions_m(MicArrayConfig())
PRA_LATENCY = pra.constants.get("frac_delay_length") // 2  # 40 samples


def pra_rirs(draw, source_world, order):
    room = pra.ShoeBox(list(draw.size_m), fs=48000, materials=pra.Material(draw.absorption), max_order=order)
    room.set_sound_speed(343.0)
    room.add_source((np.asarray(source_world) + draw.world_origin_in_room_m).tolist())
    room.add_microphone_array((MICS + draw.world_origin_in_room_m).T)
    room.compute_rir()
    return [np.asarray(room.rir[m][0]) for m in range(len(MICS))]


def test_reflections_match_pyroomacoustics_minus_its_direct_path():
    config = RoomConfig(max_image_order=3, late_tail=False)
    reverb = RoomReverb(config, MICS, 48000, 343.0, np.random.default_rng(0))
    position = np.array([0.6, -0.1, 0.0])
    ours = reverb.early_rir(position)
    centre = (np.floor(position / config.rir_cell_m) + 0.5) * config.rir_cell_m  # RIRs are computed per cell
    full, direct = pra_rirs(reverb.draw, centre, 3), pra_rirs(reverb.draw, centre, 0)
    for m in range(len(MICS)):
        n = max(len(full[m]), len(direct[m]))
        reflections = (np.pad(full[m], (0, n - len(full[m]))) - np.pad(direct[m], (0, n - len(direct[m]))))
        theirs = reflections[PRA_LATENCY:]  # pyroomacoustics delays everything by its filter's half-length
        k = min(len(theirs), ours.shape[1])
        a, b = theirs[:k], ours[m, :k]
        assert np.argmax(np.abs(a)) == np.argmax(np.abs(b))
        assert np.corrcoef(a, b)[0, 1] > 0.99  # the rest is its 10 Hz high-pass and its longer sinc
        assert abs(np.sum(a ** 2) / np.sum(b ** 2) - 1.0) < 0.05


@pytest.mark.parametrize("rt60_s", [0.2, 0.35, 0.8])
def test_reverberation_time_matches_the_configured_rt60(rt60_s):
    reverb = RoomReverb(RoomConfig(rt60_s=rt60_s), MICS, 48000, 343.0, np.random.default_rng(1))
    early = reverb.early_rir(np.array([0.6, -0.1, 0.0]))
    start, tail = reverb.tail()
    h = np.zeros((len(MICS), max(early.shape[1], start + tail.shape[1])))
    h[:, : early.shape[1]] += early
    h[:, start: start + tail.shape[1]] += tail
    edc = np.cumsum(np.sum(h ** 2, axis=0)[::-1])[::-1]
    edc_db = 10 * np.log10(edc / edc[0])
    t5, t25 = np.argmax(edc_db < -5) / 48000, np.argmax(edc_db < -25) / 48000
    assert 3 * (t25 - t5) == pytest.approx(rt60_s, rel=0.15)


def test_image_sources_are_complete_up_to_the_bound():
    size, order = (6.0, 5.0, 3.0), 8
    d_c = complete_distance_m(size, order)
    assert 13.0 < d_c < 16.0  # (2, 2, 5) reflections: sqrt(6² + 5² + 12²) = 14.3 m
    room = pra.ShoeBox(list(size), fs=48000, max_order=order + 4)
    room.add_source([2.3, 1.7, 0.9])
    room.add_microphone_array(np.array([[3.1, 2.2, 0.8]]).T)
    room.image_source_model()
    src = room.sources[0]
    dist = np.linalg.norm(src.images - np.array([[3.1], [2.2], [0.8]]), axis=0)
    assert dist[src.orders > order].min() >= d_c - 1e-9


def test_rirs_are_cached_per_cell_and_reproducible():
    a = RoomReverb(RoomConfig(), MICS, 48000, 343.0, np.random.default_rng(2))
    r1 = a.early_rir(np.array([0.601, -0.101, 0.0]))
    r2 = a.early_rir(np.array([0.603, -0.104, 0.0]))  # same 1 cm cell
    assert r1 is r2 and a.n_cached == 1
    a.early_rir(np.array([0.65, -0.1, 0.0]))
    assert a.n_cached == 2
    b = RoomReverb(RoomConfig(), MICS, 48000, 343.0, np.random.default_rng(2))
    np.testing.assert_array_equal(b.early_rir(np.array([0.601, -0.101, 0.0])), r1)
    np.testing.assert_array_equal(a.tail()[1], b.tail()[1])


def test_randomised_rooms_stay_in_range():
    config = RoomConfig(randomize=True, image_jitter_m=0.05)
    rt60s = []
    for seed in range(6):
        reverb = RoomReverb(config, MICS, 48000, 343.0, np.random.default_rng(seed))
        d = reverb.draw
        rt60s.append(d.rt60_s)
        assert config.rt60_range_s[0] <= d.rt60_s <= config.rt60_range_s[1]
        inside = MICS + d.world_origin_in_room_m
        assert np.all(inside > 0.1 - 1e-9) and np.all(inside < np.asarray(d.size_m) - 0.1 + 1e-9)
        assert np.all(np.isfinite(reverb.early_rir(np.array([0.5, 0.0, 0.0]))))
    assert len(set(rt60s)) == 6
