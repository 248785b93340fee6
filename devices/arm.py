"""The arm driver interface: everything the recovery code may ask of an arm, simulated or real.

A driver owns one arm with its gripper and wrist camera. Recovery code talks only to `ArmDriver`; the PyBullet driver
(`sim.pybullet_arm`) and a real Kinova driver sit behind it and are picked by name from the composition root's
registry (`demo.drivers.DRIVERS`), so a configuration file, not code, chooses the arm. Every trajectory goes through the driver's `SafetyEnvelope`
(`devices.envelope`) before anything is sent: `ArmDriver.execute` is concrete for that reason, and drivers implement
`_execute`. A trajectory cannot change once made (its arrays are read-only views of immutable bytes), so
`JointTrajectory.check` remembers the envelopes it passed and a trajectory the planner has checked against the
driver's envelope is not checked by the same envelope a second time.

Units: SI (s, rad, rad/s, rad/s^2, m, N). Joint vectors are (7,) in `robot.arm_joint_names` order.
"""
from __future__ import annotations

import abc
import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from devices.errors import DriverError
from robots.description import RobotDescription

if TYPE_CHECKING:  # imported lazily: the envelope needs Pinocchio, the camera type lives in sim
    from devices.envelope import SafetyEnvelope
    from devices.monitor import MonitorConfig
    from rig.cameras import PinholeCamera


def _frozen_array(value, shape: tuple[int, ...] | None, name: str, dtype=float) -> np.ndarray:
    """A copy of `value` that cannot be written, nor made writeable again (its buffer is a bytes object)."""
    arr = np.asarray(value, dtype=dtype)
    if shape is not None and arr.shape != shape:
        raise DriverError(f"{name}: expected shape {shape}, got {arr.shape}")
    return np.frombuffer(arr.tobytes(), dtype=arr.dtype).reshape(arr.shape)


@dataclass(frozen=True, eq=False)
class JointState:
    """Measured arm joint state at one instant.

    Attributes:
        time_s: driver clock (s); simulated time for the PyBullet driver.
        positions_rad: (7,) joint angles (rad); continuous joints are not wrapped.
        velocities_rad_s: (7,) joint velocities (rad/s).
        torques_nm: (7,) measured joint torques (N·m, about each joint's axis, the torque the actuator applies to
            the child link: what the Gen3's joint torque sensors report), or None for a driver that cannot measure
            them (the execution monitor then cannot estimate external torques, see `devices.monitor`).
    """

    time_s: float
    positions_rad: np.ndarray
    velocities_rad_s: np.ndarray
    torques_nm: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "positions_rad", _frozen_array(self.positions_rad, (7,), "positions_rad"))
        object.__setattr__(self, "velocities_rad_s", _frozen_array(self.velocities_rad_s, (7,), "velocities_rad_s"))
        if self.torques_nm is not None:
            object.__setattr__(self, "torques_nm", _frozen_array(self.torques_nm, (7,), "torques_nm"))


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A joint trajectory sampled at the control rate, times from 0.

    Attributes:
        times_s: (N,) sample times (s), starting at 0, strictly increasing.
        positions_rad: (N, 7) joint angles (rad).
        velocities_rad_s: (N, 7) joint velocities (rad/s).
        accelerations_rad_s2: (N, 7) joint accelerations (rad/s^2).
    """

    times_s: np.ndarray
    positions_rad: np.ndarray
    velocities_rad_s: np.ndarray
    accelerations_rad_s2: np.ndarray

    def __post_init__(self):
        times = _frozen_array(self.times_s, None, "times_s")
        if times.ndim != 1 or len(times) < 1:
            raise DriverError(f"times_s: expected a non-empty (N,) array, got shape {times.shape}")
        n = len(times)
        object.__setattr__(self, "times_s", times)
        for name in ("positions_rad", "velocities_rad_s", "accelerations_rad_s2"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), (n, 7), name))
        object.__setattr__(self, "_passed", [])   # envelopes whose check_trajectory this trajectory passed

    def __getstate__(self) -> dict:
        """Pickled and copied without the envelopes it passed: a copy is checked afresh."""
        return {name: getattr(self, name) for name in ("times_s", "positions_rad", "velocities_rad_s",
                                                       "accelerations_rad_s2")}

    def __setstate__(self, state: dict) -> None:
        for name, value in state.items():
            object.__setattr__(self, name, value)
        self.__post_init__()

    def check(self, envelope: "SafetyEnvelope") -> None:
        """`envelope.check_trajectory(self)`, unless this very envelope has passed it already (the trajectory's
        samples cannot change, so a pass holds for good).

        Raises:
            EnvelopeViolation: as `SafetyEnvelope.check_trajectory`.
        """
        if any(e is envelope for e in self._passed):
            return
        envelope.check_trajectory(self)
        self._passed.append(envelope)

    def passed(self, envelope: "SafetyEnvelope") -> bool:
        """Whether this very envelope's `check_trajectory` has passed this trajectory."""
        return any(e is envelope for e in self._passed)

    @property
    def duration_s(self) -> float:
        """Time of the last sample (s)."""
        return float(self.times_s[-1])

    def at_control_steps(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The commands of a driver that runs this trajectory at a fixed control period `dt_s` (s): for each step
        k = 1..n (n = ceil(duration / dt)) the time k dt (the last clipped to the duration) and the positions and
        velocities linearly interpolated there, shapes (n,), (n, 7), (n, 7)."""
        n = int(np.ceil(self.duration_s / dt_s - 1e-9))
        t_steps = np.minimum(np.arange(1, n + 1) * dt_s, self.duration_s)
        q = np.column_stack([np.interp(t_steps, self.times_s, self.positions_rad[:, j]) for j in range(7)])
        v = np.column_stack([np.interp(t_steps, self.times_s, self.velocities_rad_s[:, j]) for j in range(7)])
        return t_steps, q, v

    def __len__(self) -> int:
        return len(self.times_s)


class StopReason(str, enum.Enum):
    """Why an execution ended (`ExecutionResult.stop_reason`); the values are the names used in events and logs.

    COMPLETED: the whole trajectory ran. The others stopped it early, the arm holding its measured position:
    DEVIATION: a measured state left the commanded sample by more than the monitor's threshold (blocked, or a
    fault); EXTERNAL_TORQUE: the estimated external joint torque passed its threshold (an unexpected contact);
    JOINT_LIMIT / TABLE / WORKSPACE / BASE: a measured state left the envelope's joint limits, table clearance,
    workspace box or base column (`devices.monitor`); FAULT: the driver or the arm stopped it itself (a driver's own
    check, a hardware fault or an emergency stop).
    """

    COMPLETED = "completed"
    DEVIATION = "deviation"
    EXTERNAL_TORQUE = "external_torque"
    JOINT_LIMIT = "joint_limit"
    TABLE = "table"
    WORKSPACE = "workspace"
    BASE = "base"
    FAULT = "fault"


StateCallback = Callable[[JointState, float], "StopReason | None"]
"""`on_state(state, t_s)`: called by a driver's `_execute` with every measured state and the trajectory time `t_s`
(s from the trajectory's start) of the sample commanded when it was measured; a `StopReason` means stop now."""


@dataclass(frozen=True)
class ExecutionResult:
    """What happened when a trajectory was executed.

    Attributes:
        completed: True when the whole trajectory ran (False: stopped early, see `stop_reason`).
        final_state: joint state at the end.
        max_tracking_error_rad: largest |commanded - measured| joint angle over the run (rad).
        duration_s: time the execution took on the driver clock (s).
        stop_reason: why it ended (`StopReason.COMPLETED` when it ran to the end).
        stop_message: a readable explanation of an early stop ("" when completed).
        peak_external_torque_nm: (7,) largest |estimated external torque| per joint over the run (N·m), or None
            when the driver measured no torques.
        states_checked: measured states the execution monitor checked.
    """

    completed: bool
    final_state: JointState
    max_tracking_error_rad: float
    duration_s: float
    stop_reason: StopReason = StopReason.COMPLETED
    stop_message: str = ""
    peak_external_torque_nm: np.ndarray | None = None
    states_checked: int = 0


@dataclass(frozen=True, eq=False)
class WristFrame:
    """One wrist-camera image and the camera it was taken with.

    Attributes:
        time_s: driver clock at capture (s).
        image_rgb: (H, W, 3) uint8 image.
        camera: intrinsics and T_world_cam at capture (OpenCV camera frame).
    """

    time_s: float
    image_rgb: np.ndarray
    camera: "PinholeCamera"


class ObjectDetection(enum.IntEnum):
    """The 2F-85's object-detection status (Robotiq's gOBJ register, same numbers), from the fingers' motion.

    MOVING (0): the fingers are moving towards the requested position. STOPPED_OPENING (1): stopped by a contact
    while opening, short of the requested position. STOPPED_CLOSING (2): stopped by a contact while closing, short of
    the requested position, at the commanded force: an object is gripped. AT_REQUESTED (3): the fingers are at the
    requested position (closing on nothing ends here). `devices.gripper.detect_object` derives it for drivers whose
    gripper does not report it.
    """

    MOVING = 0
    STOPPED_OPENING = 1
    STOPPED_CLOSING = 2
    AT_REQUESTED = 3


@dataclass(frozen=True)
class GripperState:
    """Gripper state.

    Attributes:
        width_m: gap between the pads (m), from the measured finger position.
        holding: an object is gripped: `object_status` is STOPPED_CLOSING (the real gripper's "object detected"
            while closing). Derived from the fields below when they are given.
        requested_width_m: pad gap of the last commanded position (m); NaN when unknown.
        force_n: grip force the finger motors apply (N per finger, > 0 squeezing), measured or estimated from the
            motors (the 2F-85: its motor current); NaN when unknown.
        object_status: the object-detection status; None when the driver did not give one.
    """

    width_m: float
    holding: bool
    requested_width_m: float = float("nan")
    force_n: float = float("nan")
    object_status: ObjectDetection | None = None

    @property
    def object_detected(self) -> bool:
        """The fingers stopped on a contact, closing or opening (gOBJ 1 or 2)."""
        return self.object_status in (ObjectDetection.STOPPED_OPENING, ObjectDetection.STOPPED_CLOSING)


class ArmDriver(abc.ABC):
    """One arm, its gripper and its wrist camera.

    Use as a context manager (`with driver: ...` connects and disconnects). Subclasses implement the abstract methods
    and `_execute`; `execute` checks the whole trajectory against `envelope` first and sends nothing if it fails, and
    then checks every measured state during the motion with one `devices.monitor.ExecutionMonitor` (the same code for
    every driver), which the driver's `_execute` consults through its `on_state` callback.

    Attributes:
        robot: the robot description (limits, frames, camera).
        envelope: the safety envelope every command goes through.
        monitor_config: the execution monitor's thresholds (`devices.monitor.MonitorConfig`).
    """

    robot: RobotDescription
    envelope: "SafetyEnvelope"

    def __init__(self, robot: RobotDescription, envelope: "SafetyEnvelope", monitor: "MonitorConfig | None" = None):
        from devices.monitor import MonitorConfig

        self.robot = robot
        self.envelope = envelope
        self.monitor_config = monitor if monitor is not None else MonitorConfig()
        if not isinstance(self.monitor_config, MonitorConfig):
            raise DriverError(f"monitor: expected a MonitorConfig, got {type(monitor).__name__}")

    # --- lifecycle ---------------------------------------------------------------------------------------------
    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection to the arm (sim: the world must exist)."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Stop the arm holding its position and close the connection. Safe to call twice."""

    def __enter__(self) -> "ArmDriver":
        self.connect()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.disconnect()

    # --- arm ---------------------------------------------------------------------------------------------------
    @abc.abstractmethod
    def joint_state(self) -> JointState:
        """The measured joint state now."""

    def execute(self, trajectory: JointTrajectory) -> ExecutionResult:
        """Check `trajectory` against the envelope, then run it (blocking), every measured state monitored.

        The monitor (`devices.monitor.ExecutionMonitor`) stops the motion on a deviation from the commanded sample,
        an external-torque estimate over its threshold, or a measured state outside the envelope's joint limits,
        table clearance, workspace or base column; the result's `stop_reason` says which.

        Raises:
            EnvelopeViolation: some sample violates the envelope (`envelope.check_trajectory`, run here unless the
                same envelope passed this trajectory before, see `JointTrajectory.check`; nothing was sent).
            DriverError: not a JointTrajectory, or the driver refused it (e.g. it does not start at the measured
                joint state) or failed, or it reported no measured state to the monitor.
        """
        from devices.monitor import ExecutionMonitor

        if not isinstance(trajectory, JointTrajectory):
            raise DriverError(f"execute: expected a JointTrajectory, got {type(trajectory).__name__}")
        trajectory.check(self.envelope)
        monitor = ExecutionMonitor(self.envelope, trajectory, self.monitor_config)
        return monitor.finish(self._execute(trajectory, monitor.observe))

    def check_start(self, trajectory: JointTrajectory, start: JointState, tolerance_rad: float) -> None:
        """Raise DriverError when `trajectory`'s first sample lies more than `tolerance_rad` from the measured
        `start` on any joint (a driver refuses a trajectory that would jump)."""
        gap = np.abs(trajectory.positions_rad[0] - start.positions_rad)
        if gap.max() > tolerance_rad:
            j = int(np.argmax(gap))
            raise DriverError(f"trajectory starts {gap[j]:.4f} rad away from the measured joint "
                              f"{self.robot.arm_joint_names[j]} ({trajectory.positions_rad[0, j]:.4f} vs "
                              f"{start.positions_rad[j]:.4f} rad); it must start within {tolerance_rad} rad of the "
                              "current state")

    @abc.abstractmethod
    def _execute(self, trajectory: JointTrajectory, on_state: StateCallback) -> ExecutionResult:
        """Run an envelope-checked trajectory (blocking).

        Call `on_state(state, t_s)` with every measured state (at the control rate where the arm streams it) and the
        trajectory time of the sample commanded then; when it returns a `StopReason`, stop the arm at once (hold the
        measured position) and return `completed=False`. `execute` fills in the stop reason and the monitor's figures.
        """

    @abc.abstractmethod
    def wait(self, duration_s: float) -> None:
        """Let `duration_s` (s) pass with the arm holding its position (sim: steps physics)."""

    # --- gripper -----------------------------------------------------------------------------------------------
    @abc.abstractmethod
    def open_gripper(self) -> GripperState:
        """Open the fingers fully; returns when they stop."""

    @abc.abstractmethod
    def close_gripper(self, force_n: float | None = None) -> GripperState:
        """Close the fingers with at most `force_n` (N; None = the driver's default); returns when they stop."""

    @abc.abstractmethod
    def gripper_state(self) -> GripperState:
        """Pad gap, requested gap, grip force, object-detection status and whether an object is held."""

    # --- camera ------------------------------------------------------------------------------------------------
    @abc.abstractmethod
    def wrist_frame(self) -> WristFrame:
        """A wrist-camera image taken now, with the camera pose at capture."""


__all__ = ["JointState", "JointTrajectory", "StopReason", "StateCallback", "ExecutionResult", "WristFrame",
           "ObjectDetection", "GripperState", "ArmDriver"]
