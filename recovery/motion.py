"""Jerk-limited joint motion with Ruckig: plan from the arm's current state to a target configuration, check, execute.

A motion is one time-synchronised Ruckig trajectory for all 7 joints within the robot file's velocity, acceleration
and jerk limits (optionally scaled down), its duration a whole number of control periods, sampled at the control
rate (1 kHz by default, the physics step) into a `JointTrajectory` whose first sample is the current state and whose
last is the target exactly. Before anything moves the whole trajectory goes through the safety envelope (joint,
velocity and acceleration limits, workspace, table keep-out by forward kinematics of every sample); the driver's
`execute` checks it against its own envelope (a second check by the same envelope object is skipped, see
`JointTrajectory.check`) and runs it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import DurationDiscretization, InputParameter, Result, Ruckig, Trajectory

from devices.arm import ArmDriver, ExecutionResult, JointState, JointTrajectory
from devices.envelope import SafetyEnvelope
from devices.errors import DriverError
from robots.description import RobotDescription

DEFAULT_CONTROL_DT_S = 1e-3
"""Control period (s): the simulated world's physics step."""


@dataclass(frozen=True)
class MotionLimits:
    """Per-joint kinematic limits used for planning, (7,) each.

    Attributes:
        velocity_rad_s, acceleration_rad_s2, jerk_rad_s3: the limits (positive).
    """

    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    jerk_rad_s3: np.ndarray

    @staticmethod
    def from_robot(robot: RobotDescription, velocity_scale: float = 1.0, acceleration_scale: float = 1.0,
                   jerk_scale: float = 1.0) -> "MotionLimits":
        """The robot file's limits, each scaled by a factor in (0, 1].

        Raises:
            ValueError: a scale outside (0, 1].
        """
        for name, s in (("velocity_scale", velocity_scale), ("acceleration_scale", acceleration_scale),
                        ("jerk_scale", jerk_scale)):
            if not (np.isfinite(s) and 0.0 < s <= 1.0):
                raise ValueError(f"{name}: {s!r} is out of range; valid scales lie in (0, 1]")
        return MotionLimits(robot.velocity_limits_rad_s * velocity_scale,
                            robot.acceleration_limits_rad_s2 * acceleration_scale,
                            robot.jerk_limits_rad_s3 * jerk_scale)


class MotionPlanner:
    """Plans envelope-checked, jerk-limited joint trajectories for one robot and executes them on a driver.

    Args:
        robot: the robot description (limits).
        envelope: the safety envelope trajectories are checked against (default: `SafetyEnvelope(robot)`).
        control_dt_s: sample period of the trajectories (s).
        limits: planning limits (default: the robot file's).
    """

    def __init__(self, robot: RobotDescription, envelope: SafetyEnvelope | None = None,
                 control_dt_s: float = DEFAULT_CONTROL_DT_S, limits: MotionLimits | None = None):
        if not (np.isfinite(control_dt_s) and 1e-5 <= control_dt_s <= 0.1):
            raise ValueError(f"control_dt_s: {control_dt_s!r} s is out of range; valid periods lie in [1e-5, 0.1] s")
        self.robot = robot
        self.envelope = envelope or SafetyEnvelope(robot)
        self.control_dt_s = float(control_dt_s)
        self.limits = limits or MotionLimits.from_robot(robot)
        self._otg = Ruckig(7, self.control_dt_s)

    def plan(self, start_q: np.ndarray, target_q: np.ndarray, start_velocity: np.ndarray | None = None,
             start_acceleration: np.ndarray | None = None, unwrap_continuous: bool = True,
             check: bool = True) -> JointTrajectory:
        """A trajectory from a start state to rest at `target_q`.

        Args:
            start_q: (7,) start joint angles (rad), e.g. the measured state.
            target_q: (7,) target joint angles (rad).
            start_velocity, start_acceleration: (7,) start derivatives (default zero).
            unwrap_continuous: move each continuous joint's target by whole turns to within pi of its start (the
                short way round); the trajectory then ends at that unwrapped value.
            check: run the envelope over the trajectory (raises before anything could be sent).

        Returns:
            The trajectory sampled every `control_dt_s` from t = 0 (the start state) to its duration (the target
            exactly, at rest).

        Raises:
            EnvelopeViolation: the target or a sample leaves the envelope (kind as in `devices.envelope`).
            DriverError: Ruckig rejected the input (its result code is named).
        """
        q0 = self._vector(start_q, "start_q")
        q1 = self._vector(target_q, "target_q")
        v0 = np.zeros(7) if start_velocity is None else self._vector(start_velocity, "start_velocity")
        a0 = np.zeros(7) if start_acceleration is None else self._vector(start_acceleration, "start_acceleration")
        if unwrap_continuous:
            turns = np.where(self.robot.continuous, np.round((q0 - q1) / (2.0 * np.pi)), 0.0)
            q1 = np.where(turns != 0.0, q1 + 2.0 * np.pi * turns, q1)   # whole turns only: unchanged if none
        if check:
            self.envelope.check_target(q1)
        inp = InputParameter(7)
        inp.current_position, inp.current_velocity, inp.current_acceleration = q0.tolist(), v0.tolist(), a0.tolist()
        inp.target_position, inp.target_velocity, inp.target_acceleration = q1.tolist(), [0.0] * 7, [0.0] * 7
        lim = self.limits
        inp.max_velocity = lim.velocity_rad_s.tolist()
        inp.max_acceleration = lim.acceleration_rad_s2.tolist()
        inp.max_jerk = lim.jerk_rad_s3.tolist()
        inp.duration_discretization = DurationDiscretization.Discrete
        traj = Trajectory(7)
        result = self._otg.calculate(inp, traj)
        if result not in (Result.Working, Result.Finished):
            raise DriverError(f"Ruckig could not plan from {q0.round(4).tolist()} to {q1.round(4).tolist()} rad: "
                              f"result {result!r}")
        n = int(round(traj.duration / self.control_dt_s))
        times = np.arange(n + 1) * self.control_dt_s
        pos = np.empty((n + 1, 7))
        vel = np.empty((n + 1, 7))
        acc = np.empty((n + 1, 7))
        for k, tk in enumerate(times):
            p, v, a = traj.at_time(min(tk, traj.duration))
            pos[k], vel[k], acc[k] = p, v, a
        pos[0], vel[0], acc[0] = q0, v0, a0
        pos[-1], vel[-1], acc[-1] = q1, 0.0, 0.0
        trajectory = JointTrajectory(times, pos, vel, acc)
        if check:
            trajectory.check(self.envelope)   # remembered: a driver with the same envelope does not check it again
        return trajectory

    def plan_from(self, state: JointState, target_q: np.ndarray, **kwargs) -> JointTrajectory:
        """`plan` from a measured joint state (its positions and velocities, zero acceleration)."""
        return self.plan(state.positions_rad, target_q, start_velocity=state.velocities_rad_s, **kwargs)

    def move_to(self, driver: ArmDriver, target_q: np.ndarray) -> ExecutionResult:
        """Plan from the driver's measured state to `target_q`, check it, execute it (blocking).

        Raises:
            EnvelopeViolation: the motion leaves the envelope; the arm did not move.
            DriverError: planning or execution failed.
        """
        trajectory = self.plan_from(driver.joint_state(), target_q)
        return driver.execute(trajectory)

    @staticmethod
    def _vector(value, name: str) -> np.ndarray:
        arr = np.asarray(value, dtype=float).reshape(-1)
        if arr.shape != (7,) or not np.all(np.isfinite(arr)):
            from devices.errors import EnvelopeViolation

            kind = "shape" if arr.shape != (7,) else "nan"
            raise EnvelopeViolation(kind, f"{name}: expected 7 finite joint values, got {np.asarray(value)!r}")
        return arr


__all__ = ["DEFAULT_CONTROL_DT_S", "MotionLimits", "MotionPlanner"]
