"""The Kortex driver: a Kinova Gen3 and its Robotiq 2F-85 behind `ArmDriver`, through Kinova's `kortex_api`.

Sessions. Two, as in Kinova's examples: TCP port 10000 for the high-level Base service (servoing mode, stop) and UDP
port 10001 for the 1 kHz BaseCyclic service (feedback and low-level commands), each logged in with
`SessionManager.CreateSession` and closed with `CloseSession` on disconnect. The sessions' connection-inactivity
timeout makes the arm stop by itself when this process stops talking (a pulled cable, a killed process).

Joint state. From the cyclic feedback (`BaseCyclic.RefreshFeedback`): each actuator's position (deg in [0, 360)),
velocity (deg/s) and torque (N m). Angles become continuous radians by `units.kortex_degrees_to_radians`, unwrapped
relative to the last measured (or, while streaming, the commanded) angles.

Trajectories: streamed, not sent as waypoints. Kortex offers two ways to move the joints: high-level actions
(`Base.ExecuteWaypointTrajectory`, reach-joint-angles actions), which the arm's controller re-times with its own
velocity and acceleration profile, and low-level servoing, where the client sends every actuator's position each
1 ms cycle (`BaseCyclic.Refresh` in `LOW_LEVEL_SERVOING`). The safety envelope checks the planned samples (their
positions, velocities and accelerations, and the poses along them); a re-timed motion is another motion, whose
samples nobody checked. So the driver streams the envelope-checked trajectory itself: it enters low-level servoing
with the first frame equal to the measured angles (no jump), then every cycle sends the trajectory's position and
feed-forward velocity at the cycle's time since the start (a late cycle skips ahead instead of slowing the motion
down), reads the feedback in the same call, and stops the motion (holding the measured angles) when a joint lags
its command by more than `abort_tracking_error_rad`, or raises when the arm reports a fault or the emergency stop
or stops answering. Afterwards it returns to single-level servoing, where the base holds the arm still.

Gripper. Low-level gripper commands in the same cyclic frame (position and speed in % of the stroke and of the
top speed; force in % of the 2F-85's 20-235 N range), streamed until the fingers stop. Kinova's reference marks
the cyclic force field deprecated: on current firmware the gripper may grip with its own fixed force (not checkable
without a real gripper). `holding` is what a 2F-85 can report: the fingers stopped short of the commanded closed
position with a gap left between the pads (the stall at the commanded force), as the PyBullet driver does.

Faults. Every feedback is checked (`units.feedback_fault`): the base's fault banks and arm state and every
actuator's fault banks; the emergency stop raises `EmergencyStop`, any other fault `ArmFault`, a lost connection
(`max_missed_frames` unanswered frames in a row) `ConnectionLost`.

Ctrl-C. A KeyboardInterrupt (or any error) during a streamed motion sends a frame holding the measured angles,
returns the base to single-level servoing, sends `Base.Stop`, then re-raises. `disconnect` always leaves the arm in
single-level servoing, stopped, and closes both sessions.

Wrist camera. The Gen3's colour stream is RTSP (a camera object, not this SDK): give the driver a `frame_source`,
a callable returning an (H, W, 3) uint8 RGB image or a tuple (image, time_s on this driver's clock); `wrist_frame`
stamps it with the camera pose from forward kinematics at the measured joints. Without one it raises DriverError.

Timing. The loop paces itself with `clock` and `sleep` (monotonic time by default; tests pass a fake clock). Python
on a stock kernel misses 1 ms deadlines now and then; `stats` counts late cycles and missed frames.
"""
from __future__ import annotations

import contextlib
import math
import time
from typing import Callable

import numpy as np

from devices.arm import (ArmDriver, ExecutionResult, GripperState, JointState, JointTrajectory, StateCallback,
                         WristFrame)
from devices.driver_config import KortexOptions
from devices.errors import ArmFault, ConnectionLost, DriverError, EmergencyStop
from devices.kortex import units
from devices.kortex.api import KortexApi, load_kortex_api

SERVO_ENABLE = 0x1
"""Kortex `ActuatorCyclic.CommandFlags.SERVO_ENABLE`: the actuator follows the frame's position."""
GRIPPER_STALL_PERCENT_S = 1.0
"""Gripper speed (% of top speed per feedback, 1 % = 1.5 mm/s) below which the fingers count as stopped."""
GRIPPER_STALL_CYCLES = 25
"""Consecutive cycles the fingers must be stopped for a gripper command to return."""
GRIPPER_START_S = 0.05
"""Time the fingers get to start moving before a stop counts (s)."""
GRIPPER_CLOSING_MARGIN_PERCENT = 0.5
"""The fingers are closing when the target lies more than this beyond the measured position (%)."""
HOLDING_MIN_GAP_M = 2e-3
"""A pad gap (m) at or below this means the fingers closed on nothing (as in the PyBullet driver)."""
WAIT_POLL_S = 0.01
"""Feedback period while waiting (s): every feedback is checked for faults."""


class KortexDriver(ArmDriver):
    """A Gen3 through `kortex_api` (see the module docstring).

    Args:
        robot: the robot description (gen3).
        options: connection and control settings (the scenario's `driver` section; default `KortexOptions()`).
        envelope: the safety envelope; by default `SafetyEnvelope(robot)`.
        api: the `kortex_api` surface (default: imported now, `load_kortex_api`).
        frame_source: the wrist camera's frames (see the module docstring), or None.
        clock, sleep: monotonic time (s) and a sleep (s) that pace the control loop.

    Attributes:
        stats: counters since connect: cycles, late_cycles, missed_frames.
        torques_nm: (7,) the joint torques of the last feedback (N m).

    Raises:
        DriverUnavailable: `kortex_api` is not installed.
    """

    def __init__(self, robot, options: KortexOptions | None = None, envelope=None, api: KortexApi | None = None,
                 frame_source: Callable | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if envelope is None:
            from devices.envelope import SafetyEnvelope

            envelope = SafetyEnvelope(robot)
        super().__init__(robot, envelope)
        if len(robot.arm_joint_names) != 7:
            raise DriverError(f"robot {robot.name!r} has {len(robot.arm_joint_names)} arm joints; the Gen3 has 7")
        self.options = options or KortexOptions()
        self.api = api if api is not None else load_kortex_api()
        self.frame_source = frame_source
        self._clock, self._sleep = clock, sleep
        self.dt = 1.0 / self.options.control_rate_hz
        self._open_gap = 2.0 * robot.finger_open_m
        self._closed_gap = 2.0 * robot.finger_closed_m
        self._continuous = np.asarray(robot.continuous, dtype=bool)
        self.connected = False
        self._tcp = self._udp = None          # (transport, router, session manager)
        self._base = self._cyclic = None
        self._low_level = False
        self._frame_id = 0
        self._q_ref = np.asarray(robot.home_q, dtype=float).copy()
        self._last_fb = None
        self._gripper_target = 0.0
        self._t0 = 0.0
        self.router_errors: list = []
        self.stats = {"cycles": 0, "late_cycles": 0, "missed_frames": 0}
        self.torques_nm = np.zeros(7)

    # --- sessions ----------------------------------------------------------------------------------------------
    def _open(self, transport_cls, port: int):
        api, o = self.api, self.options
        transport = transport_cls()
        router = api.RouterClient(transport, self.router_errors.append)
        transport.connect(o.ip, port)
        try:
            info = api.Session_pb2.CreateSessionInfo()
            info.username = o.username
            info.password = o.resolved_password()
            info.session_inactivity_timeout = o.session_inactivity_timeout_ms
            info.connection_inactivity_timeout = o.connection_inactivity_timeout_ms
            session = api.SessionManager(router)
            session.CreateSession(info)
        except BaseException:
            transport.disconnect()
            raise
        return transport, router, session

    def _close(self, opened) -> None:
        if opened is None:
            return
        transport, _, session = opened
        with contextlib.suppress(Exception):
            if session is not None:
                options = self.api.RouterClientSendOptions()
                options.timeout_ms = 1000
                session.CloseSession(options)
        with contextlib.suppress(Exception):
            transport.disconnect()

    def connect(self) -> None:
        """Open both sessions, put the base in single-level servoing and read the joints.

        Raises:
            DriverError: the arm is unreachable or refused the login; ArmFault / EmergencyStop: it is in fault.
        """
        if self.connected:
            return
        api, o = self.api, self.options
        try:
            self._tcp = self._open(api.TCPTransport, o.tcp_port)
            self._udp = self._open(api.UDPTransport, o.udp_port)
            self._base = api.BaseClient(self._tcp[1])
            self._cyclic = api.BaseCyclicClient(self._udp[1])
            self._send_options = api.RouterClientSendOptions()
            self._send_options.andForget = False
            self._send_options.delay_ms = 0
            self._send_options.timeout_ms = 3
            self._set_servoing(api.Base_pb2.SINGLE_LEVEL_SERVOING)
        except Exception as exc:        # whatever the SDK raises for an unreachable arm or a refused login
            self._close_all()
            raise DriverError(f"cannot open a Kortex session with the arm at {o.ip} (TCP {o.tcp_port}, UDP "
                              f"{o.udp_port}) as {o.username!r}: {_one_line(exc)}") from None
        self.connected = True
        self.stats = {"cycles": 0, "late_cycles": 0, "missed_frames": 0}
        self._t0 = self._clock()
        try:
            fb = self._feedback()
            if len(fb.actuators) != 7:
                raise DriverError(f"the arm at {o.ip} has {len(fb.actuators)} actuators; robot "
                                  f"{self.robot.name!r} has 7 joints")
            self._gripper_target = float(self._gripper_motor(fb).position)
        except BaseException:
            self.disconnect()
            raise

    def _close_all(self) -> None:
        self._close(self._udp)
        self._close(self._tcp)
        self._tcp = self._udp = self._base = self._cyclic = None

    def disconnect(self) -> None:
        """Leave the arm stopped in single-level servoing (the base holds it) and close both sessions. Safe to call
        twice, and after a lost connection."""
        if self._tcp is None and self._udp is None:
            self.connected = False
            return
        try:
            if self._low_level:
                self._halt(None)
            else:
                with contextlib.suppress(Exception):
                    self._set_servoing(self.api.Base_pb2.SINGLE_LEVEL_SERVOING)
                with contextlib.suppress(Exception):
                    self._base.Stop()
        finally:
            self._close_all()
            self.connected = False

    def _require_connected(self) -> None:
        if not self.connected:
            raise DriverError("the driver is not connected; call connect() or use it as a context manager")

    def _set_servoing(self, mode: int) -> None:
        """`Base.SetServoingMode`; a refusal is a DriverError."""
        info = self.api.Base_pb2.ServoingModeInformation()
        info.servoing_mode = mode
        low = mode == self.api.Base_pb2.LOW_LEVEL_SERVOING
        try:
            self._base.SetServoingMode(info)
        except (*self.api.errors, OSError, TimeoutError) as exc:
            raise DriverError(f"the arm at {self.options.ip} refused {'low' if low else 'single'}-level servoing: "
                              f"{_one_line(exc)}") from None
        self._low_level = low

    # --- cyclic frames -----------------------------------------------------------------------------------------
    def _check(self, fb):
        b = fb.base
        fault = units.feedback_fault(b.active_state, b.fault_bank_a, b.fault_bank_b,
                                     [(a.fault_bank_a, a.fault_bank_b) for a in fb.actuators])
        self._last_fb = fb
        if fault is not None:
            kind, message, flags = fault
            raise (EmergencyStop if kind == "estop" else ArmFault)(message, flags)
        self.torques_nm = np.array([a.torque for a in fb.actuators], dtype=float)
        return fb

    def _call(self, call, *args):
        """A cyclic call, retried up to `max_missed_frames` times; the feedback is checked for faults."""
        missed = 0
        while True:
            try:
                return self._check(call(*args))
            except (*self.api.errors, TimeoutError, OSError) as exc:
                missed += 1
                self.stats["missed_frames"] += 1
                if missed >= self.options.max_missed_frames:
                    self.connected = False
                    raise ConnectionLost(f"the arm at {self.options.ip} stopped answering ({missed} cyclic frames "
                                         f"in a row lost: {_one_line(exc)}); its connection timeout stops it") \
                        from None

    def _feedback(self):
        return self._call(self._cyclic.RefreshFeedback)

    def _refresh(self, command):
        self._frame_id = (self._frame_id + 1) % 65536
        command.frame_id = self._frame_id
        for actuator in command.actuators:
            actuator.command_id = self._frame_id
        self.stats["cycles"] += 1
        return self._call(self._cyclic.Refresh, command, 0, self._send_options)

    @staticmethod
    def _gripper_motor(fb):
        motors = fb.interconnect.gripper_feedback.motor
        if len(motors) == 0:
            raise DriverError("the arm reports no gripper (interconnect gripper feedback has no motor); mount and "
                              "configure the Robotiq 2F-85")
        return motors[0]

    def _hold_command(self, fb):
        """A low-level frame holding every joint and the gripper where `fb` measured them."""
        command = self.api.BaseCyclic_pb2.Command()
        for a in fb.actuators:
            c = command.actuators.add()
            c.flags = SERVO_ENABLE
            c.position = a.position
            c.velocity = 0.0
        motor = command.interconnect.gripper_command.motor_cmd.add()
        motor.motor_id = 1
        motor.position = self._gripper_target
        motor.velocity = 0.0
        motor.force = units.gripper_force_percent(self.options.gripper_force_n)
        return command

    @staticmethod
    def _set_joints(command, degrees, velocities_deg_s) -> None:
        for c, d, v in zip(command.actuators, degrees, velocities_deg_s):
            c.position = d
            c.velocity = v

    @contextlib.contextmanager
    def _low_level_servoing(self):
        """Low-level servoing for the block: entered with a frame holding the measured joints, left for single-level
        servoing; on any error or Ctrl-C the arm is halted first (`_halt`) and the error re-raised."""
        fb = self._feedback()
        command = self._hold_command(fb)
        self._set_servoing(self.api.Base_pb2.LOW_LEVEL_SERVOING)
        try:
            self._refresh(command)
            yield command
        except BaseException:
            self._halt(command)
            raise
        self._set_servoing(self.api.Base_pb2.SINGLE_LEVEL_SERVOING)

    def _halt(self, command) -> None:
        """Best effort, each step on its own: a frame holding the last measured joints, single-level servoing, Stop."""
        fb = self._last_fb
        if command is not None and fb is not None and self.connected:
            with contextlib.suppress(Exception, KeyboardInterrupt):
                self._set_joints(command, [a.position for a in fb.actuators], [0.0] * len(fb.actuators))
                self._frame_id = (self._frame_id + 1) % 65536
                command.frame_id = self._frame_id
                self._cyclic.Refresh(command, 0, self._send_options)
        with contextlib.suppress(Exception, KeyboardInterrupt):
            self._set_servoing(self.api.Base_pb2.SINGLE_LEVEL_SERVOING)
        self._low_level = False
        with contextlib.suppress(Exception, KeyboardInterrupt):
            self._base.Stop()

    def _sleep_until(self, t: float) -> None:
        remaining = t - self._clock()
        if remaining > 0:
            self._sleep(remaining)

    def _measured(self, fb, reference_rad) -> np.ndarray:
        return units.kortex_degrees_to_radians([a.position for a in fb.actuators], reference_rad, self._continuous)

    # --- arm ---------------------------------------------------------------------------------------------------
    def joint_state(self) -> JointState:
        self._require_connected()
        fb = self._feedback()
        q = self._measured(fb, self._q_ref)
        self._q_ref = q
        v = units.degrees_per_s_to_radians([a.velocity for a in fb.actuators])
        return JointState(self._clock() - self._t0, q, v, [a.torque for a in fb.actuators])

    def _execute(self, trajectory: JointTrajectory, on_state: StateCallback) -> ExecutionResult:
        self._require_connected()
        start = self.joint_state()
        self.check_start(trajectory, start, self.options.start_tolerance_rad)
        # Cycle k sends the trajectory at (k + 1) dt, as the PyBullet driver targets each step's end time.
        dt = self.dt
        t_cycles, q_cycles, v_cycles = trajectory.at_control_steps(dt)
        n = len(t_cycles)
        deg_cycles = units.radians_to_kortex_degrees(q_cycles)
        vdeg_cycles = units.radians_per_s_to_degrees(v_cycles)
        max_err, completed = 0.0, True
        with self._low_level_servoing() as command:
            t0 = self._clock()
            k = 0
            while k < n:
                self._sleep_until(t0 + k * dt)
                behind = int((self._clock() - t0) / dt + 1e-9) - k
                if behind > 0:                       # late: send the sample of now, keep the trajectory's timing
                    self.stats["late_cycles"] += behind
                    k = min(k + behind, n - 1)
                self._set_joints(command, deg_cycles[k], vdeg_cycles[k])
                fb = self._refresh(command)
                measured = self._measured(fb, q_cycles[k])
                err = float(np.max(np.abs(measured - q_cycles[k])))
                max_err = max(max_err, err)
                self._q_ref = measured
                state = JointState(self._clock() - self._t0, measured,
                                   units.degrees_per_s_to_radians([a.velocity for a in fb.actuators]),
                                   [a.torque for a in fb.actuators])
                # The execution monitor (every driver's) decides on each cycle's state; the driver's own tracking
                # abort stays as a backstop for a monitor configured loosely.
                if on_state(state, float(t_cycles[k])) is not None or err > self.options.abort_tracking_error_rad:
                    completed = False
                    self._set_joints(command, [a.position for a in fb.actuators], [0.0] * 7)
                    self._refresh(command)
                    break
                k += 1
            if completed and n > 0:
                self._set_joints(command, deg_cycles[-1], [0.0] * 7)
                self._refresh(command)
        end = self.joint_state()
        return ExecutionResult(completed, end, max_err, end.time_s - start.time_s)

    def wait(self, duration_s: float) -> None:
        """Let `duration_s` (s) pass with the base holding the arm, every feedback checked for faults."""
        self._require_connected()
        if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s >= 0):
            raise DriverError(f"wait: duration {duration_s!r} s is not valid; expected a non-negative number")
        end = self._clock() + duration_s
        while True:
            self._feedback()
            now = self._clock()
            if now >= end:
                return
            self._sleep(min(WAIT_POLL_S, end - now))

    # --- gripper -----------------------------------------------------------------------------------------------
    def _move_gripper(self, target_percent: float, force_n: float) -> GripperState:
        self._require_connected()
        try:
            force = units.gripper_force_percent(force_n)
            speed = units.gripper_speed_percent(self.options.gripper_speed_m_s)
        except ValueError as exc:
            raise DriverError(str(exc)) from None
        self._gripper_target = float(target_percent)
        with self._low_level_servoing() as command:
            motor = command.interconnect.gripper_command.motor_cmd[0]
            motor.position, motor.velocity, motor.force = target_percent, speed, force
            t0, k, still = self._clock(), 0, 0
            while self._clock() - t0 < self.options.gripper_timeout_s:
                k += 1
                self._sleep_until(t0 + k * self.dt)
                fb = self._refresh(command)
                m = self._gripper_motor(fb)
                if abs(m.velocity) < GRIPPER_STALL_PERCENT_S and self._clock() - t0 >= GRIPPER_START_S:
                    still += 1
                    if still >= GRIPPER_STALL_CYCLES:
                        break
                else:
                    still = 0
        return self.gripper_state()

    def open_gripper(self) -> GripperState:
        return self._move_gripper(0.0, self.options.gripper_force_n)

    def close_gripper(self, force_n: float | None = None) -> GripperState:
        return self._move_gripper(100.0, self.options.gripper_force_n if force_n is None else force_n)

    def gripper_state(self) -> GripperState:
        """Pad gap from the finger position, and "object detected": stopped short of the commanded closed position
        with a gap left (the stall at the commanded force)."""
        self._require_connected()
        m = self._gripper_motor(self._feedback())
        gap = units.gripper_percent_to_gap_m(m.position, self._open_gap, self._closed_gap)
        stopped = abs(m.velocity) < GRIPPER_STALL_PERCENT_S
        closing = self._gripper_target > m.position + GRIPPER_CLOSING_MARGIN_PERCENT
        return GripperState(gap, bool(stopped and closing and gap > HOLDING_MIN_GAP_M))

    # --- camera ------------------------------------------------------------------------------------------------
    def wrist_frame(self) -> WristFrame:
        self._require_connected()
        if self.frame_source is None:
            raise DriverError("the kortex driver has no wrist camera: build it with frame_source=<a callable "
                              "returning the RTSP colour stream's latest RGB image> to use wrist_frame")
        got = self.frame_source()
        image, time_s = got if isinstance(got, tuple) else (got, None)
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise DriverError(f"wrist frame source gave a {image.dtype} array of shape {image.shape}; expected an "
                              "(H, W, 3) uint8 RGB image")
        state = self.joint_state()
        from rig.cameras import Intrinsics, PinholeCamera
        from robots.kinematics import forward_kinematics

        r = self.robot
        intrinsics = Intrinsics(r.camera_width, r.camera_height, r.camera_fx, r.camera_fy, r.camera_cx,
                                r.camera_cy).scaled(image.shape[1], image.shape[0])
        T = forward_kinematics(r, state.positions_rad, r.camera_frame)
        return WristFrame(state.time_s if time_s is None else float(time_s), image, PinholeCamera(intrinsics, T))


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


__all__ = ["KortexDriver"]
