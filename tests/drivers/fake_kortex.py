"""A fake of the `kortex_api` surface the Kortex driver uses (`devices.kortex.api`), over a simulated Gen3.

`FakeGen3` is the arm: seven joints that follow their commanded angles as first-order lags (time constant
`tau_s`) stepped at 1 kHz on a virtual clock (`clock()` / `sleep(s)`; the driver is built with them, so a 5 s
motion takes milliseconds), a 2F-85 whose fingers move towards their target at the commanded speed and stall on
an object of a given width, the base's servoing mode and arm state, and faults. Angles are kept continuous inside
(degrees) and reported as Kortex does, in [0, 360).

It records every call (`calls`: (name, payload) tuples; Refresh frames with their commanded degrees and velocities)
and injects trouble on a chosen cyclic frame: a fault (`fault_at`), the emergency stop (`estop_at`), a dropped
connection (`disconnect_at`: every later call raises KClientException), a Ctrl-C (`interrupt_at`: that Refresh
raises KeyboardInterrupt). Messages are plain classes with `__slots__`, so a misspelt field fails as in protobuf.

`install(monkeypatch, arm)` puts the fake modules into `sys.modules` under kortex_api's module paths.
"""
from __future__ import annotations

import math
import sys
import types

import numpy as np

SINGLE_LEVEL_SERVOING, LOW_LEVEL_SERVOING = 2, 3        # Kortex Base.ServoingMode
ARMSTATE_IN_FAULT, ARMSTATE_SERVOING_LOW_LEVEL, ARMSTATE_SERVOING_READY = 4, 6, 7
JOINT_FAULT, EMERGENCY_STOP_ACTIVATED = 0x10, 0x800000  # Kortex Base.SafetyIdentifier
ROBOTIQ_STAT_OBJECT_DETECTED = 0x02


class KServerException(Exception):
    pass


class KClientException(Exception):
    pass


# --- messages ----------------------------------------------------------------------------------------------------
class _Msg:
    __slots__ = ()
    _defaults: dict = {}

    def __init__(self):
        for name, default in self._defaults.items():
            object.__setattr__(self, name, default() if callable(default) else default)


class Repeated(list):
    def __init__(self, factory):
        super().__init__()
        self._factory = factory

    def add(self):
        item = self._factory()
        self.append(item)
        return item


def _message(name: str, **defaults):
    return type(name, (_Msg,), {"__slots__": tuple(defaults), "_defaults": defaults})


CreateSessionInfo = _message("CreateSessionInfo", username="", password="", session_inactivity_timeout=0,
                             connection_inactivity_timeout=0)
ServoingModeInformation = _message("ServoingModeInformation", servoing_mode=0)
MessageId = _message("MessageId", identifier=0)
ActuatorCommand = _message("ActuatorCommand", command_id=0, flags=0, position=0.0, velocity=0.0, torque_joint=0.0,
                           current_motor=0.0)
MotorCommand = _message("MotorCommand", motor_id=0, position=0.0, velocity=0.0, force=0.0)
GripperCyclicCommand = _message("GripperCommand", command_id=MessageId, flags=0,
                                motor_cmd=lambda: Repeated(MotorCommand))
InterconnectCommand = _message("InterconnectCommand", command_id=MessageId, flags=0,
                               gripper_command=GripperCyclicCommand)
Command = _message("Command", frame_id=0, actuators=lambda: Repeated(ActuatorCommand), interconnect=InterconnectCommand)
ActuatorFeedback = _message("ActuatorFeedback", command_id=0, status_flags=0, jitter_comm=0, position=0.0,
                            velocity=0.0, torque=0.0, current_motor=0.0, voltage=0.0, temperature_motor=0.0,
                            temperature_core=0.0, fault_bank_a=0, fault_bank_b=0, warning_bank_a=0, warning_bank_b=0)
BaseFeedback = _message("BaseFeedback", active_state=0, fault_bank_a=0, fault_bank_b=0, warning_bank_a=0,
                        warning_bank_b=0)
MotorFeedback = _message("MotorFeedback", motor_id=0, position=0.0, velocity=0.0, current_motor=0.0, voltage=0.0,
                         temperature_motor=0.0)
GripperFeedback = _message("GripperFeedback", status_flags=0, fault_bank_a=0, fault_bank_b=0,
                           motor=lambda: Repeated(MotorFeedback))
InterconnectFeedback = _message("InterconnectFeedback", status_flags=0, gripper_feedback=GripperFeedback)
Feedback = _message("Feedback", frame_id=0, base=BaseFeedback, actuators=lambda: Repeated(ActuatorFeedback),
                    interconnect=InterconnectFeedback)
RouterClientSendOptions = _message("RouterClientSendOptions", andForget=False, delay_ms=0, timeout_ms=0)


# --- the arm -----------------------------------------------------------------------------------------------------
class FakeGen3:
    """The simulated arm behind the fake API (see the module docstring).

    Args:
        q_deg: (7,) initial joint angles (deg, continuous; reported modulo 360).
        tau_s: the joints' first-order time constant (s).
        gripper_percent: initial finger position (0 open .. 100 closed).
        object_percent: the finger position where an object between the pads stops them (None: nothing held).
        username, password: the credentials the arm accepts.
    """

    STEP_S = 1e-3
    GRIPPER_TOP_SPEED_PERCENT_S = 100.0 / 0.85 * 1.5   # 150 mm/s over the 85 mm stroke, in % per s

    def __init__(self, q_deg, tau_s: float = 0.004, gripper_percent: float = 0.0, object_percent: float | None = None,
                 username: str = "admin", password: str = "admin", torques_nm=None):
        self.q = np.array(q_deg, dtype=float)
        self.q_cmd = self.q.copy()
        self.v = np.zeros(7)
        self.tau_s = tau_s
        self.torques_nm = np.array(torques_nm if torques_nm is not None else [1.5, -12.0, 0.4, 6.0, 0.1, 1.2, 0.05])
        self.gripper = float(gripper_percent)
        self.gripper_target = self.gripper
        self.gripper_speed = 0.0
        self.gripper_v = 0.0
        self.object_percent = object_percent
        self.credentials = (username, password)
        self.mode = SINGLE_LEVEL_SERVOING
        self.fault_a = 0
        self.t = 0.0
        self._stepped_to = 0.0
        self.frames = 0                  # cyclic calls answered (Refresh and RefreshFeedback)
        self.calls: list[tuple[str, object]] = []
        self.sessions_open = 0
        self.connected_ports: set[int] = set()
        self.fault_at = self.estop_at = self.disconnect_at = self.interrupt_at = None
        self.fault_bank = JOINT_FAULT
        self.lost = False
        self.reachable = True

    # clock
    def clock(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, float(seconds))

    # physics
    def _advance(self) -> None:
        while self._stepped_to + self.STEP_S <= self.t + 1e-12:
            h = self.STEP_S
            q_before = self.q.copy()
            if self.mode == LOW_LEVEL_SERVOING and not self.fault_a:
                self.q += (self.q_cmd - self.q) * (1.0 - math.exp(-h / self.tau_s))
            self.v = (self.q - q_before) / h
            stop = self.gripper_target
            if self.object_percent is not None and self.gripper <= self.object_percent < stop:
                stop = self.object_percent           # the object between the pads stops the fingers
            step = self.gripper_speed / 100.0 * self.GRIPPER_TOP_SPEED_PERCENT_S * h
            g_before = self.gripper
            if self.gripper < stop:
                self.gripper = min(stop, self.gripper + step)
            elif self.gripper > stop:
                self.gripper = max(stop, self.gripper - step)
            self.gripper_v = (self.gripper - g_before) / h / self.GRIPPER_TOP_SPEED_PERCENT_S * 100.0
            self._stepped_to += h

    def _cyclic_call(self, name: str):
        if self.lost:
            raise KClientException("UDP timeout: no answer from the arm")
        self.frames += 1
        k = self.frames
        if self.disconnect_at is not None and k >= self.disconnect_at:
            self.lost = True
            raise KClientException("UDP timeout: no answer from the arm")
        if self.interrupt_at is not None and k == self.interrupt_at:
            self.interrupt_at = None
            raise KeyboardInterrupt
        if self.fault_at is not None and k >= self.fault_at:
            self.fault_a |= self.fault_bank
        if self.estop_at is not None and k >= self.estop_at:
            self.fault_a |= EMERGENCY_STOP_ACTIVATED
        self._advance()

    def feedback(self):
        fb = Feedback()
        fb.frame_id = self.frames % 65536
        fb.base.active_state = ARMSTATE_IN_FAULT if self.fault_a else (
            ARMSTATE_SERVOING_LOW_LEVEL if self.mode == LOW_LEVEL_SERVOING else ARMSTATE_SERVOING_READY)
        fb.base.fault_bank_a = self.fault_a
        for j in range(7):
            a = fb.actuators.add()
            a.position = float(np.mod(self.q[j], 360.0))
            a.velocity = float(self.v[j])
            a.torque = float(self.torques_nm[j])
        g = fb.interconnect.gripper_feedback
        blocked = self.object_percent is not None and self.gripper >= self.object_percent - 1e-9 \
            and self.gripper_target > self.gripper
        g.status_flags = ROBOTIQ_STAT_OBJECT_DETECTED if blocked else 0
        m = g.motor.add()
        m.motor_id = 1
        m.position, m.velocity = self.gripper, self.gripper_v
        return fb

    def refresh(self, command):
        self._cyclic_call("Refresh")
        self.calls.append(("Refresh", {"frame_id": command.frame_id,
                                       "positions_deg": [a.position for a in command.actuators],
                                       "velocities_deg_s": [a.velocity for a in command.actuators],
                                       "flags": [a.flags for a in command.actuators],
                                       "gripper": [(m.position, m.velocity, m.force)
                                                   for m in command.interconnect.gripper_command.motor_cmd]}))
        if self.mode == LOW_LEVEL_SERVOING and not self.fault_a:
            if len(command.actuators) != 7:
                raise KServerException("low-level frame must command 7 actuators")
            cmd = np.array([a.position for a in command.actuators])
            # The actuator takes its [0, 360) command by the shortest way from where it is.
            self.q_cmd = self.q + (np.mod(cmd - self.q + 180.0, 360.0) - 180.0)
            motors = command.interconnect.gripper_command.motor_cmd
            if len(motors):
                self.gripper_target, self.gripper_speed = motors[0].position, motors[0].velocity
        return self.feedback()

    def refresh_feedback(self):
        self._cyclic_call("RefreshFeedback")
        return self.feedback()

    # base (TCP)
    def base_call(self, name: str, payload=None):
        if self.lost:
            raise KClientException("TCP connection lost")
        self.calls.append((name, payload))
        if name == "SetServoingMode":
            if payload == LOW_LEVEL_SERVOING and self.fault_a:
                raise KServerException("arm in fault: cannot enter low-level servoing")
            self.mode = payload
            self.q_cmd = self.q.copy()
        elif name == "Stop":
            self.q_cmd = self.q.copy()
            self.gripper_target = self.gripper
        elif name == "ApplyEmergencyStop":
            self.fault_a |= EMERGENCY_STOP_ACTIVATED
        elif name == "ClearFaults":
            self.fault_a = 0

    def names(self) -> list[str]:
        return [name for name, _ in self.calls]

    def refreshes(self) -> list[dict]:
        return [p for name, p in self.calls if name == "Refresh"]


def make_modules(arm: FakeGen3) -> dict[str, types.ModuleType]:
    """The fake `kortex_api` modules, bound to `arm`."""

    class _Transport:
        port = None

        def connect(self, ip, port):
            if not arm.reachable:
                raise KClientException(f"cannot reach {ip}:{port}")
            self.port = port
            arm.connected_ports.add(port)
            arm.calls.append(("connect", (type(self).__name__, ip, port)))

        def disconnect(self):
            arm.connected_ports.discard(self.port)
            arm.calls.append(("disconnect", type(self).__name__))

    class TCPTransport(_Transport):
        pass

    class UDPTransport(_Transport):
        pass

    class RouterClient:
        def __init__(self, transport, error_callback):
            self.transport, self.error_callback = transport, error_callback

    class SessionManager:
        def __init__(self, router):
            self.router = router

        def CreateSession(self, info):
            arm.calls.append(("CreateSession", (info.username, info.session_inactivity_timeout,
                                                info.connection_inactivity_timeout)))
            if (info.username, info.password) != arm.credentials:
                raise KServerException("login failed: wrong username or password")
            arm.sessions_open += 1

        def CloseSession(self, options=None):
            arm.calls.append(("CloseSession", None))
            arm.sessions_open -= 1

    class BaseClient:
        def __init__(self, router):
            assert isinstance(router.transport, TCPTransport), "the Base service runs over TCP"

        def SetServoingMode(self, info):
            arm.base_call("SetServoingMode", info.servoing_mode)

        def GetServoingMode(self):
            info = ServoingModeInformation()
            info.servoing_mode = arm.mode
            return info

        def Stop(self, *args):
            arm.base_call("Stop")

        def ApplyEmergencyStop(self, *args):
            arm.base_call("ApplyEmergencyStop")

        def ClearFaults(self, *args):
            arm.base_call("ClearFaults")

    class BaseCyclicClient:
        def __init__(self, router):
            assert isinstance(router.transport, UDPTransport), "the BaseCyclic service runs over UDP"

        def Refresh(self, command, device_id=0, options=None):
            return arm.refresh(command)

        def RefreshFeedback(self, *args):
            return arm.refresh_feedback()

    def module(name, **attrs):
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        return m

    mods = {
        "kortex_api": module("kortex_api"),
        "kortex_api.TCPTransport": module("kortex_api.TCPTransport", TCPTransport=TCPTransport),
        "kortex_api.UDPTransport": module("kortex_api.UDPTransport", UDPTransport=UDPTransport),
        "kortex_api.RouterClient": module("kortex_api.RouterClient", RouterClient=RouterClient,
                                          RouterClientSendOptions=RouterClientSendOptions),
        "kortex_api.SessionManager": module("kortex_api.SessionManager", SessionManager=SessionManager),
        "kortex_api.autogen": module("kortex_api.autogen"),
        "kortex_api.autogen.client_stubs": module("kortex_api.autogen.client_stubs"),
        "kortex_api.autogen.client_stubs.BaseClientRpc": module("kortex_api.autogen.client_stubs.BaseClientRpc",
                                                                BaseClient=BaseClient),
        "kortex_api.autogen.client_stubs.BaseCyclicClientRpc": module(
            "kortex_api.autogen.client_stubs.BaseCyclicClientRpc", BaseCyclicClient=BaseCyclicClient),
        "kortex_api.autogen.messages": module("kortex_api.autogen.messages"),
        "kortex_api.autogen.messages.Session_pb2": module("kortex_api.autogen.messages.Session_pb2",
                                                          CreateSessionInfo=CreateSessionInfo),
        "kortex_api.autogen.messages.Base_pb2": module("kortex_api.autogen.messages.Base_pb2",
                                                       ServoingModeInformation=ServoingModeInformation,
                                                       SINGLE_LEVEL_SERVOING=SINGLE_LEVEL_SERVOING,
                                                       LOW_LEVEL_SERVOING=LOW_LEVEL_SERVOING),
        "kortex_api.autogen.messages.BaseCyclic_pb2": module("kortex_api.autogen.messages.BaseCyclic_pb2",
                                                             Command=Command, Feedback=Feedback),
        "kortex_api.Exceptions": module("kortex_api.Exceptions"),
        "kortex_api.Exceptions.KServerException": module("kortex_api.Exceptions.KServerException",
                                                         KServerException=KServerException),
        "kortex_api.Exceptions.KClientException": module("kortex_api.Exceptions.KClientException",
                                                         KClientException=KClientException),
    }
    return mods


def install(monkeypatch, arm: FakeGen3) -> None:
    """Put the fake `kortex_api` (bound to `arm`) into `sys.modules` for the test."""
    for name, mod in make_modules(arm).items():
        monkeypatch.setitem(sys.modules, name, mod)
