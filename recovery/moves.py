"""The recovery's view of IK and motion: the poses it needs, and moves that are logged.

`Kinematics` answers the two pose questions of the recovery for one robot description: the wrist camera looking
down at a table point from a distance (`recovery.ik.solve_view_pose`), and the gripper at a point with a yaw
(`recovery.ik.solve_grasp_pose`), each straight down or leaned by a tilt (away from the base to reach farther,
towards it for points near it); both raise `IKFailed` with a reason. `Mover` plans a jerk-limited,
envelope-checked trajectory from the measured state (`recovery.motion.MotionPlanner`), executes it through the
driver and logs a `move` event; a move the driver stopped early (a contact, a tracking fault) raises `DriverError`.
Everything arm-specific comes from the robot description.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from devices.arm import ArmDriver, ExecutionResult
from devices.errors import DriverError
from recovery.errors import IKFailed
from recovery.events import EventLog
from recovery.motion import MotionPlanner
from robots.description import RobotDescription
from robots.kinematics import arm_kinematics, yaw_of_downward_frame


def first_solved(candidates: Sequence, solve: Callable[[Any, bool], Any]) -> tuple[Any, Any]:
    """(candidate, answer) for the first of `candidates` that `solve(candidate, diagnose)` answers without IKFailed.

    `diagnose` is True for the last candidate only: an earlier failure is followed by another try, so finding out why
    it failed (`recovery.ik`'s second search) would be wasted.

    Raises:
        IKFailed: every candidate failed (the last one's failure), or there is none ("invalid_target").
    """
    last = None
    for k, candidate in enumerate(candidates):
        try:
            return candidate, solve(candidate, k == len(candidates) - 1)
        except IKFailed as exc:
            last = exc
    if last is None:
        raise IKFailed("invalid_target", "no pose to try")
    raise last


class Kinematics:
    """The recovery's pose questions for one robot (see the module docstring).

    Args:
        robot: the robot description.
        envelope: the safety envelope every IK answer must pass (default: the robot's default envelope).
    """

    def __init__(self, robot: RobotDescription, envelope=None):
        from devices.envelope import SafetyEnvelope

        self.robot = robot
        self.envelope = envelope or SafetyEnvelope(robot)
        self._kin = arm_kinematics(robot)

    def solve_view(self, xy_m, height_m: float, yaw_rad: float | None = None, current_q=None,
                   tilt_rad: float = 0.0, diagnose: bool = True) -> np.ndarray:
        """(7,) joints that put the wrist camera `height_m` from the table point `xy_m` along its optical axis,
        looking at it, the axis leaned `tilt_rad` away from the base (towards it when negative; 0: straight down
        from `height_m`).

        Raises:
            IKFailed: no such configuration within the joint limits (the reason says why).
        """
        from recovery.ik import solve_view_pose

        return _q_of(solve_view_pose(self.robot, np.asarray(xy_m, dtype=float), float(height_m), yaw_rad=yaw_rad,
                                     current_q=current_q, envelope=self.envelope, tilt_rad=tilt_rad,
                                     diagnose=diagnose))

    def solve_view_tilts(self, xy_m, height_m: float, tilts_rad, current_q=None) -> tuple[np.ndarray, float]:
        """The view of `solve_view` at the first of `tilts_rad` (rad, least first) that has one: (q (7,), tilt).

        Raises:
            IKFailed: no tilt has a view pose (the reason and message are the most tilted one's).
        """
        tilts = list(tilts_rad)
        if not tilts:
            raise IKFailed("invalid_target", "solve_view_tilts: no tilt to try")
        try:
            tilt, q = first_solved(tilts, lambda t, diagnose: self.solve_view(
                xy_m, height_m, current_q=current_q, tilt_rad=t, diagnose=diagnose))
        except IKFailed as last:
            raise IKFailed(last.reason, f"no view pose at tilts {[round(float(np.degrees(t))) for t in tilts]} deg; "
                                        f"the last: {last}") from None
        return q, float(tilt)

    def solve_grasp(self, xyz_m, yaw_rad: float | None, current_q=None, tilt_rad: float = 0.0,
                    diagnose: bool = True) -> np.ndarray:
        """(7,) joints that put the grasp frame at `xyz_m`, fingers closing along yaw, approaching straight down or
        leaned `tilt_rad` about the closing axis away from the base (towards it when negative).

        Raises:
            IKFailed: no such configuration within the joint limits.
        """
        from recovery.ik import solve_grasp_pose

        return _q_of(solve_grasp_pose(self.robot, np.asarray(xyz_m, dtype=float), yaw_rad=yaw_rad,
                                      current_q=current_q, envelope=self.envelope, tilt_rad=tilt_rad,
                                      diagnose=diagnose))

    def solve_grasp_chain(self, xy_m, heights_m, yaw_rad: float | None, tilt_rad: float = 0.0, current_q=None,
                          diagnose: bool = True) -> list[np.ndarray]:
        """(7,) joints for the grasp frame over `xy_m` at each of `heights_m` (m) in turn (e.g. approach, grasp,
        lift), with one yaw and tilt, each solved from the previous answer (the first from `current_q`).

        Raises:
            IKFailed: one of the poses has no solution (`solve_grasp`).
        """
        qs, q = [], current_q
        for z in heights_m:
            q = self.solve_grasp(np.array([xy_m[0], xy_m[1], z]), yaw_rad, current_q=q, tilt_rad=tilt_rad,
                                 diagnose=diagnose)
            qs.append(q)
        return qs

    def frame_positions_m(self, qs, frame: str) -> np.ndarray:
        """(N, 3) world positions of a frame over N configurations `qs` (N, 7) (m)."""
        return self._kin.frame_positions_along(np.asarray(qs, dtype=float), [frame])[:, 0]

    def frame_xy_m(self, q, frame: str) -> np.ndarray:
        """(2,) world xy of a frame at joints `q` (m)."""
        return self._kin.frame_pose(np.asarray(q, dtype=float), frame)[:2, 3].copy()

    def grasp_yaw(self, q) -> float:
        """Yaw (rad) of the grasp frame's closing axis at joints `q`."""
        return yaw_of_downward_frame(self._kin.frame_pose(np.asarray(q, dtype=float), self.robot.grasp_frame)[:3, :3])


def _q_of(solution) -> np.ndarray:
    """The (7,) joints of an IK answer (an array, or an object with `.q`)."""
    return np.asarray(getattr(solution, "q", solution), dtype=float).reshape(7)


class Mover:
    """Plans and executes joint motions on a driver, logging each as a `move` event.

    Args:
        driver: the connected arm driver.
        planner: the motion planner (default: `MotionPlanner(driver.robot, driver.envelope)`).
        log: where `move` events go (set by the state machine), or None.

    Attributes:
        moves: motions executed. moving_s: driver time spent in them (s).
    """

    def __init__(self, driver: ArmDriver, planner: MotionPlanner | None = None, log: EventLog | None = None):
        self.driver = driver
        self.planner = planner or MotionPlanner(driver.robot, driver.envelope)
        self.log = log
        self.moves = 0
        self.moving_s = 0.0

    def move_to(self, q_target, purpose: str = "") -> ExecutionResult:
        """Move to `q_target` (7,) rad from the measured state.

        Raises:
            EnvelopeViolation: the planned motion leaves the envelope (nothing moved).
            DriverError: planning failed, or the driver stopped the motion early.
        """
        state = self.driver.joint_state()
        robot = self.driver.robot
        # A joint resting on its limit (an IK answer clipped there) may read a few microradians beyond it after the
        # motors settle; plan from the measured state clipped into the limits (the driver accepts a start within
        # its start tolerance of the measured state), so the first sample passes the envelope.
        start = np.clip(state.positions_rad, robot.lower_limits_rad, robot.upper_limits_rad)
        trajectory = self.planner.plan(start, np.asarray(q_target, dtype=float),
                                       start_velocity=state.velocities_rad_s)
        result = self.driver.execute(trajectory)
        self.moves += 1
        self.moving_s += result.duration_s
        if self.log is not None:
            self.log.emit("move", result.final_state.time_s, purpose=purpose, duration_s=result.duration_s,
                          completed=result.completed, max_tracking_error_rad=result.max_tracking_error_rad,
                          stop_reason=result.stop_reason.value)
        if not result.completed:
            raise DriverError(f"the {purpose or 'move'} motion was stopped after {result.duration_s:.3f} s "
                              f"({result.stop_reason.value}: {result.stop_message})")
        return result


__all__ = ["Kinematics", "Mover"]
