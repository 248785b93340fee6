"""Grouping contact rows into impacts."""
import numpy as np
import pytest

from sim.contacts import ContactLog


def _log(rows, dt=0.001):
    log = ContactLog(dt)
    for t, surface, impulse, approach in rows:
        log.add(t, [t, 0.0, 0.0], impulse, approach, 0.0, surface, False)
    return log


def test_consecutive_approaching_steps_on_one_surface_are_one_impact():
    log = _log([(0.248, "table", 0.03, 2.4), (0.249, "table", 0.02, 1.8), (0.250, "table", 0.01, 0.7),
                (0.254, "table", 0.005, 0.9)])
    imps = log.impacts()
    assert len(imps) == 2                                    # a 3 ms gap starts a new collision
    assert imps[0].impulse_Ns == pytest.approx(0.06) and imps[0].approach_speed_mps == 2.4
    assert imps[0].t_s == 0.248 and imps[1].t_s == 0.254
    # Impulse-weighted contact point.
    assert imps[0].position_m[0] == pytest.approx((0.248 * 0.03 + 0.249 * 0.02 + 0.250 * 0.01) / 0.06)


def test_simultaneous_contacts_with_two_surfaces_stay_two_impacts():
    rows = []
    for k in range(3):
        t = 0.3 + k * 0.001
        rows += [(t, "table", 0.01, 1.0), (t, "robot", 0.002, 0.5)]
    imps = _log(rows).impacts()
    assert sorted(i.surface for i in imps) == ["robot", "table"]
    assert {i.surface: i.impulse_Ns for i in imps} == pytest.approx({"table": 0.03, "robot": 0.006})


def test_slow_or_resting_contacts_are_not_impacts():
    log = _log([(0.5, "table", 0.0002, 0.01), (0.501, "table", 0.0002, -0.001)])
    assert log.impacts() == []
    assert np.array_equal(log.sliding(), [])
