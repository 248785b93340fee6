"""The Kortex unit translations (devices.kortex.units), exhaustively: degrees in [0, 360) against continuous radians
(the 0/360 and +-180 seams, many turns, the limited joints' whole ranges), the gripper's scales, the fault flags."""
from __future__ import annotations

import math

import numpy as np
import pytest

from devices.kortex import units
from robots.description import load_robot_description

GEN3 = load_robot_description("gen3")
CONT = np.asarray(GEN3.continuous, dtype=bool)


def test_the_gen3s_continuous_joints_are_1_3_5_7():
    assert CONT.tolist() == [True, False, True, False, True, False, True]


def test_radians_become_degrees_in_0_360_everywhere():
    q = np.concatenate([np.linspace(-40.0, 40.0, 200001), [0.0, -0.0, -1e-300, -1e-17, 2 * math.pi, -2 * math.pi,
                                                           math.pi, -math.pi, 1e-17]])
    d = units.radians_to_kortex_degrees(q)
    assert np.all((d >= 0.0) & (d < 360.0))
    # The same angle: the difference to q in degrees is a whole number of turns.
    turns = (np.degrees(q) - d) / 360.0
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    assert units.radians_to_kortex_degrees(-1e-17) == 0.0


@pytest.mark.parametrize("reference", [0.0, 3.0, -3.0, math.pi, 25.0, -100.0])
def test_a_continuous_joint_round_trips_within_half_a_turn_of_its_reference(reference):
    # (-pi, pi): the unique branch, 1e-9 rad clear of the half turn, where rounding picks a side (tested below)
    offsets = np.linspace(-math.pi + 1e-9, math.pi - 1e-9, 20001)
    q = reference + offsets
    back = units.kortex_degrees_to_radians(units.radians_to_kortex_degrees(q), np.full_like(q, reference),
                                           np.ones_like(q, dtype=bool))
    np.testing.assert_allclose(back, q, atol=1e-9)


def test_the_half_turn_boundary_picks_minus_pi():
    ref = np.array([0.3])
    # exactly half a turn ahead of the reference: the branch is [-pi, pi), so half a turn behind
    d = units.radians_to_kortex_degrees(ref + math.pi)
    assert units.kortex_degrees_to_radians(d, ref, [True])[0] == pytest.approx(0.3 - math.pi, abs=1e-9)
    just = units.radians_to_kortex_degrees(ref + math.pi - 1e-6)
    assert units.kortex_degrees_to_radians(just, ref, [True])[0] == pytest.approx(0.3 + math.pi - 1e-6, abs=1e-9)


def test_the_seams_of_the_reported_degrees():
    cont = [True]
    assert units.kortex_degrees_to_radians([359.999], [0.0], cont)[0] == pytest.approx(math.radians(-0.001))
    assert units.kortex_degrees_to_radians([0.001], [0.0], cont)[0] == pytest.approx(math.radians(0.001))
    assert units.kortex_degrees_to_radians([0.0], [2 * math.pi * 3], cont)[0] == pytest.approx(6 * math.pi)
    assert units.kortex_degrees_to_radians([181.0], [math.radians(179.0)], cont)[0] == \
        pytest.approx(math.radians(181.0))
    assert units.kortex_degrees_to_radians([179.0], [math.radians(-179.0)], cont)[0] == \
        pytest.approx(math.radians(-181.0))
    # a reported 360.0 (outside Kortex's range) is the same angle as 0
    assert units.kortex_degrees_to_radians([360.0], [0.0], cont)[0] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("j", [1, 3, 5])
def test_a_limited_joint_has_one_value_over_its_whole_range_whatever_the_reference(j):
    lo, hi = GEN3.lower_limits_rad[j] - GEN3.limit_margin_rad, GEN3.upper_limits_rad[j] + GEN3.limit_margin_rad
    assert -math.pi < lo and hi < math.pi
    q = np.linspace(lo, hi, 100001)
    for reference in (0.0, 3.0, -40.0):
        back = units.kortex_degrees_to_radians(units.radians_to_kortex_degrees(q), np.full_like(q, reference),
                                               np.zeros_like(q, dtype=bool))
        np.testing.assert_allclose(back, q, atol=1e-9)


def test_seven_joints_at_once_use_each_joints_kind():
    q = np.array([7.0, -2.0, -9.5, 2.5, 100.0, -1.9, -0.01])
    d = units.radians_to_kortex_degrees(q)
    back = units.kortex_degrees_to_radians(d, q + 0.4, CONT)
    np.testing.assert_allclose(back, q, atol=1e-9)
    assert units.degrees_per_s_to_radians([50.0])[0] == pytest.approx(0.8726646)
    assert units.radians_per_s_to_degrees([0.8727])[0] == pytest.approx(50.002, abs=1e-3)


def test_the_gripper_scales():
    open_gap, closed = 0.085, 0.0
    assert units.gripper_percent_to_gap_m(0.0, open_gap, closed) == pytest.approx(0.085)
    assert units.gripper_percent_to_gap_m(100.0, open_gap, closed) == pytest.approx(0.0)
    assert units.gripper_percent_to_gap_m(25.0, open_gap, closed) == pytest.approx(0.06375)
    assert units.gripper_percent_to_gap_m(130.0, open_gap, closed) == 0.0     # clipped to the stroke
    for p in np.linspace(0, 100, 101):
        assert units.gap_m_to_gripper_percent(units.gripper_percent_to_gap_m(p, open_gap, closed), open_gap,
                                              closed) == pytest.approx(p)
    assert units.gripper_force_percent(20.0) == 0.0 and units.gripper_force_percent(235.0) == 100.0
    assert units.gripper_force_percent(127.5) == pytest.approx(50.0)
    assert units.gripper_speed_percent(0.150) == pytest.approx(100.0)
    assert units.gripper_speed_percent(0.030) == pytest.approx(20.0)
    for bad in (19.9, 235.1, math.nan, -5.0):
        with pytest.raises(ValueError, match=r"\[20, 235\] N"):
            units.gripper_force_percent(bad)
    for bad in (0.0, 0.2, math.inf):
        with pytest.raises(ValueError, match="0.02-0.15 m/s"):
            units.gripper_speed_percent(bad)


def test_fault_flags():
    assert units.fault_names(0) == ()
    assert units.fault_names(0x10 | 0x800000) == ("JOINT_FAULT", "EMERGENCY_STOP_ACTIVATED")
    assert units.fault_names(1 << 40) == ("0x10000000000",)
    ok = [(0, 0)] * 7
    assert units.feedback_fault(7, 0, 0, ok) is None
    kind, msg, flags = units.feedback_fault(4, 0x800000, 0, ok)
    assert kind == "estop" and "EMERGENCY_STOP_ACTIVATED" in msg and flags == ("EMERGENCY_STOP_ACTIVATED",)
    assert units.feedback_fault(4, 0x1000000, 0, ok)[0] == "estop"               # the e-stop line
    kind, msg, _ = units.feedback_fault(7, 0, 0, [(0, 0)] * 2 + [(0, 0x2)] + [(0, 0)] * 4)
    assert kind == "fault" and "joint_3 (bank A 0x0, bank B 0x2)" in msg
    kind, msg, _ = units.feedback_fault(4, 0, 0, ok)
    assert kind == "fault" and "IN_FAULT" in msg
