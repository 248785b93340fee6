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
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from devices.errors import DriverError
from robots.description import RobotDescription

if TYPE_CHECKING:  # imported lazily: the envelope needs Pinocchio, the camera type lives in sim
    from devices.envelope import SafetyEnvelope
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
    """

    time_s: float
    positions_rad: np.ndarray
    velocities_rad_s: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "positions_rad", _frozen_array(self.positions_rad, (7,), "positions_rad"))
        object.__setattr__(self, "velocities_rad_s", _frozen_array(self.velocities_rad_s, (7,), "velocities_rad_s"))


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

    @property
    def duration_s(self) -> float:
        """Time of the last sample (s)."""
        return float(self.times_s[-1])

    def __len__(self) -> int:
        return len(self.times_s)


@dataclass(frozen=True)
class ExecutionResult:
    """What happened when a trajectory was executed.

    Attributes:
        completed: True when the whole trajectory ran (False: stopped early, e.g. a contact or a fault).
        final_state: joint state at the end.
        max_tracking_error_rad: largest |commanded - measured| joint angle over the run (rad).
        duration_s: time the execution took on the driver clock (s).
    """

    completed: bool
    final_state: JointState
    max_tracking_error_rad: float
    duration_s: float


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


@dataclass(frozen=True)
class GripperState:
    """Gripper state.

    Attributes:
        width_m: gap between the pads (m).
        holding: the fingers stalled before closing with an object between the pads (the real gripper's
            "object detected").
    """

    width_m: float
    holding: bool


class ArmDriver(abc.ABC):
    """One arm, its gripper and its wrist camera.

    Use as a context manager (`with driver: ...` connects and disconnects). Subclasses implement the abstract methods
    and `_execute`; `execute` checks the whole trajectory against `envelope` first and sends nothing if it fails.

    Attributes:
        robot: the robot description (limits, frames, camera).
        envelope: the safety envelope every command goes through.
    """

    robot: RobotDescription
    envelope: "SafetyEnvelope"

    def __init__(self, robot: RobotDescription, envelope: "SafetyEnvelope"):
        self.robot = robot
        self.envelope = envelope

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
        """Check `trajectory` against the envelope, then run it to the end (blocking).

        Raises:
            EnvelopeViolation: some sample violates the envelope (`envelope.check_trajectory`, run here unless the
                same envelope passed this trajectory before, see `JointTrajectory.check`; nothing was sent).
            DriverError: not a JointTrajectory, or the driver refused it (e.g. it does not start at the measured
                joint state) or failed.
        """
        if not isinstance(trajectory, JointTrajectory):
            raise DriverError(f"execute: expected a JointTrajectory, got {type(trajectory).__name__}")
        trajectory.check(self.envelope)
        return self._execute(trajectory)

    @abc.abstractmethod
    def _execute(self, trajectory: JointTrajectory) -> ExecutionResult:
        """Run an envelope-checked trajectory (blocking)."""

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
        """Pad gap and whether an object is held."""

    # --- camera ------------------------------------------------------------------------------------------------
    @abc.abstractmethod
    def wrist_frame(self) -> WristFrame:
        """A wrist-camera image taken now, with the camera pose at capture."""


__all__ = ["JointState", "JointTrajectory", "ExecutionResult", "WristFrame", "GripperState", "ArmDriver"]
