"""The Kortex driver's wire format on the fake kortex_api: sessions, frames, units, gripper scale, limits of tracking.

Ground truth: the fake arm's own state and the frames it recorded, computed here independently of the driver's
`units` module (numpy degrees and interpolation of the planned samples).
"""
from __future__ import annotations

import numpy as np
import pytest

from devices.arm import StopReason
from devices.driver_config import KortexOptions
from devices.errors import ArmFault, DriverError, DriverUnavailable, EmergencyStop
from recovery.motion import MotionPlanner
from tests.drivers import fake_kortex


def test_connect_opens_a_tcp_and_a_udp_session_and_enters_single_level_servoing(kortex_rig):
    rig = kortex_rig()
    rig.driver.connect()
    calls = rig.arm.calls
    assert calls[0] == ("connect", ("TCPTransport", "192.168.1.10", 10000))
    assert calls[1] == ("CreateSession", ("admin", 60000, 2000))
    assert calls[2] == ("connect", ("UDPTransport", "192.168.1.10", 10001))
    assert calls[3][0] == "CreateSession"
    assert calls[4] == ("SetServoingMode", fake_kortex.SINGLE_LEVEL_SERVOING)
    assert rig.arm.sessions_open == 2 and rig.arm.connected_ports == {10000, 10001}
    rig.driver.connect()                                    # connected already: nothing new
    assert len(rig.arm.calls) == 5
    rig.driver.disconnect()
    assert rig.arm.names()[-6:] == ["SetServoingMode", "Stop", "CloseSession", "disconnect", "CloseSession",
                                    "disconnect"]


def test_a_refused_login_or_an_unreachable_arm_is_one_driver_error(kortex_rig, monkeypatch):
    rig = kortex_rig(password="secret")
    monkeypatch.delenv("KORTEX_PASSWORD", raising=False)
    with pytest.raises(DriverError, match="as 'admin': login failed"):
        rig.driver.connect()
    assert rig.arm.sessions_open == 0 and not rig.arm.connected_ports
    monkeypatch.setenv("KORTEX_PASSWORD", "secret")       # the password from the environment
    rig.driver.connect()
    assert rig.driver.connected
    rig.driver.disconnect()
    rig.arm.reachable = False
    with pytest.raises(DriverError, match=r"cannot open a Kortex session with the arm at 192.168.1.10 \(TCP 10000"):
        rig.driver.connect()


def test_joint_state_is_the_feedback_in_radians_unwrapped_across_the_seam(kortex_rig):
    rig = kortex_rig()
    rig.arm.q = np.degrees(rig.robot.drop_seed_q)
    rig.arm.q[0] = -0.5            # joint_1 just below 0: the arm reports 359.5 deg
    rig.arm.q[2] = 180.0 + 720.0   # joint_3 after two turns, reported 180 deg: nearest the home value pi
    with rig.driver as driver:
        s = driver.joint_state()
        assert s.positions_rad[0] == pytest.approx(np.radians(-0.5), abs=1e-12)
        assert s.positions_rad[2] == pytest.approx(np.pi, abs=1e-12) or \
            s.positions_rad[2] == pytest.approx(-np.pi, abs=1e-12)
        np.testing.assert_allclose(driver.torques_nm, rig.arm.torques_nm, atol=0)
        # A motion of joint_1 across 0 deg: streamed as [0, 360) degrees, measured continuous.
        delta = np.zeros(7)
        delta[0] = 0.6
        traj = MotionPlanner(driver.robot).plan_from(s, s.positions_rad + delta)
        result = driver.execute(traj)
        assert result.completed
        frames = rig.arm.refreshes()
        sent = np.array([f["positions_deg"] for f in frames])
        assert np.all((sent >= 0.0) & (sent < 360.0))
        j1 = sent[:, 0]
        assert j1.max() > 359.0 and j1.min() < 1.0         # it crossed the seam on the wire
        assert result.final_state.positions_rad[0] == pytest.approx(np.radians(-0.5) + 0.6, abs=2e-3)
        assert rig.arm.q[0] == pytest.approx(np.degrees(np.radians(-0.5) + 0.6), abs=0.1)   # no turn the long way
        # joint_7 across 180 deg (the radian seam of [-pi, pi)): its measured angle goes on past pi.
        delta = np.zeros(7)
        delta[6] = np.pi - 0.2 - result.final_state.positions_rad[6]
        driver.execute(MotionPlanner(driver.robot).plan_from(driver.joint_state(), result.final_state.positions_rad
                                                             + delta))
        delta = np.zeros(7)
        delta[6] = 0.5
        start = driver.joint_state()
        result = driver.execute(MotionPlanner(driver.robot).plan_from(start, start.positions_rad + delta))
        assert result.completed
        assert result.final_state.positions_rad[6] == pytest.approx(np.pi + 0.3, abs=2e-3)
        assert rig.arm.q[6] == pytest.approx(np.degrees(np.pi + 0.3), abs=0.1)


def test_every_cycle_streams_the_planned_sample_of_its_time(kortex_rig):
    rig = kortex_rig()
    with rig.driver as driver:
        start = driver.joint_state()
        traj = MotionPlanner(driver.robot).plan_from(start, start.positions_rad + np.array([0.2, 0.1, -0.1, 0.1,
                                                                                         0.2, -0.1, 0.3]))
        n_before = len(rig.arm.refreshes())
        driver.execute(traj)
        frames = rig.arm.refreshes()[n_before:]
        n = int(np.ceil(traj.duration_s / 1e-3 - 1e-9))
        # The entry frame (hold), one frame per 1 ms cycle, the final hold.
        assert len(frames) == n + 2
        t = np.minimum(np.arange(1, n + 1) * 1e-3, traj.duration_s)
        q = np.column_stack([np.interp(t, traj.times_s, traj.positions_rad[:, j]) for j in range(7)])
        v = np.column_stack([np.interp(t, traj.times_s, traj.velocities_rad_s[:, j]) for j in range(7)])
        sent = np.array([f["positions_deg"] for f in frames[1:-1]])
        diff = (sent - np.degrees(q) + 180.0) % 360.0 - 180.0
        assert np.max(np.abs(diff)) < 1e-9
        np.testing.assert_allclose([f["velocities_deg_s"] for f in frames[1:-1]], np.degrees(v), atol=1e-9)
        assert all(flags == [1] * 7 for flags in (f["flags"] for f in frames))          # SERVO_ENABLE
        ids = [f["frame_id"] for f in frames]
        assert np.all(np.diff(ids) == 1)
        assert rig.arm.mode == fake_kortex.SINGLE_LEVEL_SERVOING                        # left low level after
        assert driver.stats["late_cycles"] == 0 and driver.stats["missed_frames"] == 0


def test_a_late_loop_skips_ahead_instead_of_slowing_the_motion(kortex_rig):
    rig = kortex_rig()
    with rig.driver as driver:
        start = driver.joint_state()
        traj = MotionPlanner(driver.robot).plan_from(start, start.positions_rad + np.array([0.3, 0, 0, 0, 0, 0, 0]))
        refresh = rig.arm.refresh

        def slow_refresh(command):
            rig.arm.t += 2.5e-3                          # every call takes 2.5 ms
            return refresh(command)

        rig.arm.refresh = slow_refresh
        result = driver.execute(traj)
        assert result.completed
        assert driver.stats["late_cycles"] > 0
        assert result.duration_s == pytest.approx(traj.duration_s, abs=0.02)


def test_a_joint_that_cannot_follow_stops_the_motion_holding_where_it_is(kortex_rig):
    rig = kortex_rig(tau_s=0.5)                        # a blocked, sluggish arm
    with rig.driver as driver:
        start = driver.joint_state()
        traj = MotionPlanner(driver.robot).plan_from(start, start.positions_rad + np.array([0.6, 0, 0, 0, 0, 0, 0]))
        result = driver.execute(traj)
        assert not result.completed and result.stop_reason == StopReason.DEVIATION   # the monitor's, every driver's
        limit = driver.monitor_config.max_deviation_rad
        assert limit < result.max_tracking_error_rad < limit + 0.01
        hold = rig.arm.refreshes()[-1]
        assert hold["velocities_deg_s"] == [0.0] * 7
        assert rig.arm.mode == fake_kortex.SINGLE_LEVEL_SERVOING


def test_the_gripper_commands_and_holding_from_the_stall(kortex_rig):
    rig = kortex_rig(object_percent=60.0)
    with rig.driver as driver:
        state = driver.close_gripper(63.0)
        gripper_frames = [f["gripper"][0] for f in rig.arm.refreshes()[1:]]
        position, speed, force = gripper_frames[-1]
        assert position == 100.0
        assert speed == pytest.approx(100 * 0.05 / 0.150)                   # 50 mm/s of the 150 mm/s top speed
        assert force == pytest.approx(100 * (63.0 - 20.0) / (235.0 - 20.0))  # 63 N in the 20-235 N range
        assert rig.arm.gripper == pytest.approx(60.0)
        assert state.holding
        assert state.width_m == pytest.approx(0.085 * 0.4, abs=1e-9)       # 60 % of the 85 mm stroke closed
        assert driver.gripper_state().holding
        opened = driver.open_gripper()
        assert not opened.holding and opened.width_m == pytest.approx(0.085, abs=1e-9)
        with pytest.raises(DriverError, match=r"valid forces lie in \[20, 235\] N"):
            driver.close_gripper(10.0)


def test_a_fault_flag_on_one_actuator_is_an_arm_fault(kortex_rig):
    rig = kortex_rig()
    with rig.driver as driver:
        fb = rig.arm.feedback
        def faulty():
            out = fb()
            out.actuators[3].fault_bank_a = 0x4
            return out
        rig.arm.feedback = faulty
        with pytest.raises(ArmFault, match=r"joint_4 \(bank A 0x4") as err:
            driver.joint_state()
        assert not isinstance(err.value, EmergencyStop)


def test_the_wrist_frame_needs_a_frame_source(kortex_rig):
    rig = kortex_rig()
    rig.driver.frame_source = None
    with rig.driver as driver:
        with pytest.raises(DriverError, match="no wrist camera: build it with frame_source="):
            driver.wrist_frame()
        driver.frame_source = lambda: np.zeros((240, 320), np.uint8)
        with pytest.raises(DriverError, match=r"expected an \(H, W, 3\) uint8 RGB image"):
            driver.wrist_frame()
        driver.frame_source = lambda: (np.zeros((480, 640, 3), np.uint8), 12.5)
        frame = driver.wrist_frame()
        assert frame.time_s == 12.5 and frame.camera.intrinsics.fx == pytest.approx(653.7)


def test_without_kortex_api_the_driver_says_how_to_get_it(monkeypatch, gen3):
    from devices.kortex.driver import KortexDriver

    monkeypatch.setitem(__import__("sys").modules, "kortex_api", None)       # import kortex_api -> ImportError
    with pytest.raises(DriverUnavailable, match=r"^the kortex driver needs Kinova's kortex_api .* pip install"):
        KortexDriver(gen3, KortexOptions())


def test_a_refused_servoing_mode_is_a_driver_error_and_nothing_moves(kortex_rig):
    rig = kortex_rig()
    with rig.driver as driver:
        start = driver.joint_state()
        traj = MotionPlanner(driver.robot).plan_from(start, start.positions_rad + np.array([0.2, 0, 0, 0, 0, 0, 0]))
        base_call = rig.arm.base_call

        def refusing(name, payload=None):
            if name == "SetServoingMode" and payload == fake_kortex.LOW_LEVEL_SERVOING:
                raise fake_kortex.KServerException("another session holds the arm")
            return base_call(name, payload)

        rig.arm.base_call = refusing
        with pytest.raises(DriverError, match="refused low-level servoing: another session holds the arm"):
            driver.execute(traj)
        assert rig.arm.refreshes() == [] and rig.arm.mode == fake_kortex.SINGLE_LEVEL_SERVOING


def test_ctrl_c_while_the_fingers_move_stops_them_and_the_arm(kortex_rig):
    rig = kortex_rig()
    with rig.driver as driver:
        rig.arm.interrupt_at = rig.arm.frames + 100
        with pytest.raises(KeyboardInterrupt):
            driver.close_gripper()
        assert rig.arm.names()[-2:] == ["SetServoingMode", "Stop"]
        assert rig.arm.mode == fake_kortex.SINGLE_LEVEL_SERVOING
        assert 0.0 < rig.arm.gripper < 100.0 and rig.arm.gripper_target == rig.arm.gripper   # stopped part-way
