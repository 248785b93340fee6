"""Conformance of every arm driver to `devices.arm.ArmDriver`: the same tests over the PyBullet driver (the
reference) and the Kortex driver on the fake kortex_api (tests/drivers/fake_kortex.py).

Ground truth is the arm seen from outside the driver (the simulated world, or the fake arm's state and the frames it
received), never the driver's own report. Driver-specific checks (the Kortex wire format, faults) are at the end.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from devices.arm import ArmDriver, JointTrajectory
from devices.errors import ArmFault, ConnectionLost, DriverError, EmergencyStop, EnvelopeViolation
from recovery.motion import MotionPlanner
from robots.kinematics import forward_kinematics
from tests.drivers import fake_kortex

DELTA_RAD = np.array([0.25, 0.12, -0.2, 0.15, 0.3, -0.15, 0.4])
"""A small joint motion from the drop pose that stays inside the envelope."""


def _plan(driver, delta=DELTA_RAD):
    start = driver.joint_state()
    return MotionPlanner(driver.robot).plan_from(start, start.positions_rad + delta)


# --- the interface -----------------------------------------------------------------------------------------------
def test_execute_is_the_interfaces_one_envelope_path(rig):
    """Every driver keeps `ArmDriver.execute` (envelope first, then `_execute`) and implements only `_execute`."""
    assert type(rig.driver).execute is ArmDriver.execute


def test_every_command_needs_a_connection(rig):
    traj = JointTrajectory(np.zeros(1), np.zeros((1, 7)), np.zeros((1, 7)), np.zeros((1, 7)))
    calls = [rig.driver.joint_state, lambda: rig.driver._execute(traj, lambda state, t_s: None), lambda: rig.driver.wait(0.1),
             rig.driver.open_gripper, rig.driver.close_gripper, rig.driver.gripper_state, rig.driver.wrist_frame]
    before = rig.sent()
    for call in calls:
        with pytest.raises(DriverError, match="not connected"):
            call()
    assert rig.sent() == before


def test_a_trajectory_is_tracked_to_its_end(rig):
    with rig.driver as driver:
        driver.wait(0.3)
        traj = _plan(driver)
        target = traj.positions_rad[-1]
        result = driver.execute(traj)
        assert result.completed
        assert result.duration_s == pytest.approx(traj.duration_s, abs=0.01)
        assert result.max_tracking_error_rad < 0.02
        np.testing.assert_allclose(result.final_state.positions_rad, target, atol=2e-3)
        driver.wait(0.2)
        state = driver.joint_state()
        np.testing.assert_allclose(state.positions_rad, target, atol=2e-4)
        assert np.all(np.abs(state.velocities_rad_s) < 5e-3)


def test_the_clock_advances_with_wait(rig):
    with rig.driver as driver:
        t0 = driver.joint_state().time_s
        driver.wait(0.25)
        assert driver.joint_state().time_s - t0 == pytest.approx(0.25, abs=2e-3)
        for bad in (-0.1, math.nan, math.inf):
            with pytest.raises(DriverError, match="wait: duration"):
                driver.wait(bad)


def test_a_trajectory_not_starting_at_the_arm_is_refused_with_nothing_sent(rig):
    with rig.driver as driver:
        driver.wait(0.3)
        traj = _plan(driver)
        shifted = JointTrajectory(traj.times_s, traj.positions_rad + np.array([0, 0.05, 0, 0, 0, 0, 0]),
                                  traj.velocities_rad_s, traj.accelerations_rad_s2)
        before = rig.sent()
        with pytest.raises(DriverError, match="joint_2"):
            driver.execute(shifted)
        assert rig.sent() == before


def test_an_envelope_violation_sends_nothing_and_never_reaches_the_driver(rig, monkeypatch):
    with rig.driver as driver:
        driver.wait(0.3)
        start = driver.joint_state().positions_rad
        n = 200
        q = np.repeat(start[None], n, axis=0)
        q[:, 1] = np.linspace(start[1], 2.6, n)          # joint_2 past its 2.19 rad limit (with margin)
        traj = JointTrajectory(np.arange(n) * 0.05, q, np.zeros((n, 7)), np.zeros((n, 7)))
        called = []
        monkeypatch.setattr(driver, "_execute", lambda t, on_state: called.append(t))
        before = rig.sent()
        with pytest.raises(EnvelopeViolation) as err:
            driver.execute(traj)
        assert err.value.kind in ("position", "velocity")
        assert called == [] and rig.sent() == before
        with pytest.raises(DriverError, match="expected a JointTrajectory"):
            driver.execute(q)
        assert called == [] and rig.sent() == before


def test_the_gripper_opens_to_the_stroke_and_closing_on_nothing_is_not_holding(rig):
    with rig.driver as driver:
        opened = driver.open_gripper()
        assert opened.width_m == pytest.approx(2 * rig.robot.finger_open_m, abs=1.5e-3)
        assert not opened.holding
        closed = driver.close_gripper(40.0)
        assert closed.width_m < 2e-3 and not closed.holding
        assert not driver.gripper_state().holding
        before = rig.sent()
        for bad in (-1.0, 0.0, math.nan, 1e4):
            with pytest.raises(DriverError, match="force"):
                driver.close_gripper(bad)
        assert rig.sent() == before


def test_the_wrist_frame_is_stamped_with_the_camera_pose_of_the_measured_joints(rig):
    with rig.driver as driver:
        if rig.name == "kortex":
            rig.frames.append(np.full((240, 320, 3), 7, np.uint8))
        frame = driver.wrist_frame()
        state = driver.joint_state()
        T = forward_kinematics(rig.robot, state.positions_rad, rig.robot.camera_frame)
        np.testing.assert_allclose(frame.camera.T_world_cam, T, atol=2e-4)
        assert frame.image_rgb.shape == (240, 320, 3) and frame.image_rgb.dtype == np.uint8
        assert frame.camera.intrinsics.width == 320
        assert frame.time_s == pytest.approx(state.time_s, abs=2e-3)


def test_disconnect_is_safe_twice_and_leaves_the_arm_holding(rig):
    rig.driver.connect()
    rig.driver.wait(0.1)
    rig.driver.disconnect()
    rig.assert_holding()
    rig.driver.disconnect()
    rig.assert_holding()
    with pytest.raises(DriverError, match="not connected"):
        rig.driver.joint_state()


def test_ctrl_c_mid_trajectory_stops_the_arm_and_propagates(rig):
    with rig.driver as driver:
        driver.wait(0.3)
        traj = _plan(driver)
        rig.interrupt_at_cycle(200)                      # 0.2 s into the motion
        with pytest.raises(KeyboardInterrupt):
            driver.execute(traj)
        rig.assert_stopped_after_interrupt()
        q_stop = driver.joint_state().positions_rad
        assert np.max(np.abs(q_stop - traj.positions_rad[-1])) > 0.1      # it did not run to the end
    rig.assert_holding()


# --- faults (drivers of real arms) -------------------------------------------------------------------------------
def _needs_faults(rig):
    if not rig.faults:
        pytest.skip(f"the {rig.name} arm has no fault, emergency stop or link to lose")


@pytest.mark.parametrize("trouble, error, match", [
    ("fault_at", ArmFault, "JOINT_FAULT"),
    ("estop_at", EmergencyStop, "emergency stop"),
    ("disconnect_at", ConnectionLost, "stopped answering"),
])
def test_trouble_mid_motion_is_a_typed_error_and_the_arm_is_stopped(rig, trouble, error, match):
    _needs_faults(rig)
    with rig.driver as driver:
        traj = _plan(driver)
        setattr(rig.arm, trouble, rig.arm.frames + 300)
        with pytest.raises(error, match=match):
            driver.execute(traj)
        if trouble != "disconnect_at":
            assert rig.arm.mode == fake_kortex.SINGLE_LEVEL_SERVOING and rig.arm.names()[-1] == "Stop"
            with pytest.raises(error):                   # the fault stays until cleared on the arm
                driver.joint_state()
    assert rig.arm.sessions_open == 0 and not rig.arm.connected_ports
    driver.disconnect()


def test_a_fault_at_connect_refuses_the_connection_and_closes_the_sessions(rig):
    _needs_faults(rig)
    rig.arm.estop_at = 1
    with pytest.raises(EmergencyStop, match="EMERGENCY_STOP_ACTIVATED"):
        rig.driver.connect()
    assert rig.arm.sessions_open == 0 and not rig.arm.connected_ports
    assert not rig.driver.connected
