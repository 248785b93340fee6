"""Inverse kinematics for the recovery: the wrist camera looking down at a table point, and a grasp from above.

Both poses may lean by a tilt (rad, 0 = straight down; > 0 away from the base, < 0 towards it): leaning away, the
camera's optical axis or the gripper's approach axis points from above and nearer the base towards the point, so the
wrist stays closer to the shoulder and the arm reaches farther out than with a vertical axis; leaning towards the
base keeps the wrist farther out, for points near the base (`robots.kinematics.tilt_towards`).

Both run `robots.kinematics.ArmKinematics.solve` (Pinocchio damped least squares, joints clipped to the robot file's
limits with margin) over a few yaws and several seeds:

- yaw: the one given (a grasp's gripper is symmetric: yaw and yaw + pi are the same grasp and both are tried,
  the one nearer the current yaw first); when free, first the frame's current yaw, then a 5-D task that leaves the
  rotation about the frame's z axis free, started from the current configuration, so the answer's yaw stays near
  the current one;
- seeds: the current configuration, the robot file's drop seed and home poses, and a fixed set of seeded random
  configurations inside the limits;
- a converged configuration must also pass the safety envelope's target check (no link in the table keep-out,
  inside the workspace box), otherwise the next seed or yaw is tried;
- continuous joints of the answer are unwrapped to lie within pi of the current configuration.

A failure raises `IKFailed` with a reason: "out_of_reach" (the target lies beyond the frame's reach, or the solver
cannot reach it even ignoring joint limits), "joint_limits" (only configurations beyond the limits reach it),
"keep_out" (every configuration found enters the table keep-out or leaves the workspace), "did_not_converge", or
"invalid_target". The world frame is the robot's base frame; the table top is z = 0.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from devices.envelope import SafetyEnvelope
from devices.errors import EnvelopeViolation
from recovery.errors import IKFailed
from robots.description import RobotDescription
from robots.kinematics import (ANGLE_TOL_RAD, POSITION_TOL_M, arm_kinematics, look_down_camera_rotation, tilt_towards,
                               top_down_grasp_rotation, wrap_near, yaw_of_downward_frame)

N_RANDOM_SEEDS = 6
"""Seeded random start configurations added after the current, drop-seed and home configurations."""
MAX_ITERS = 150
"""Solver iterations per seed."""


@dataclass(frozen=True, eq=False)
class PoseSolution:
    """An IK answer.

    Attributes:
        q: (7,) joint angles (rad), continuous joints unwrapped near the current configuration.
        frame: the frame that was placed (the camera frame for views, the grasp frame for grasps).
        T_world_frame: (4, 4) that frame's achieved pose (forward kinematics of `q`); for a view this is
            T_world_cam (OpenCV camera axes).
        yaw_rad: the yaw that was achieved (rad).
        position_error_m, angle_error_rad: distance to the target pose (m, rad).
    """

    q: np.ndarray
    frame: str
    T_world_frame: np.ndarray
    yaw_rad: float
    position_error_m: float
    angle_error_rad: float

    @property
    def T_world_cam(self) -> np.ndarray:
        """Alias of `T_world_frame` (meaningful for a view pose)."""
        return self.T_world_frame


def _finite(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise IKFailed("invalid_target", f"{name}: expected {shape[0] if shape else 1} finite numbers, got {value!r}")
    return arr


def _seeds(robot: RobotDescription, current_q: np.ndarray | None) -> list[np.ndarray]:
    seeds = [] if current_q is None else [current_q]
    seeds += [robot.drop_seed_q, robot.home_q]
    rng = np.random.default_rng(0x1C)
    lo = np.where(robot.continuous, -np.pi, robot.lower_limits_rad)
    hi = np.where(robot.continuous, np.pi, robot.upper_limits_rad)
    seeds += [rng.uniform(lo, hi) for _ in range(N_RANDOM_SEEDS)]
    return [np.asarray(q, dtype=float) for i, q in enumerate(seeds) if not any(np.array_equal(q, p) for p in seeds[:i])]


def _tasks(reference: float, given: float | None, symmetric: bool) -> list[tuple[float, bool]]:
    """(yaw, yaw left free) tasks in the order they are tried."""
    if given is None:
        return [(reference, False), (reference, True)]
    if not symmetric:
        return [(given, False)]
    # The same grasp turned by pi: try the one nearer the current yaw first.
    yaws = sorted([given, given + np.pi], key=lambda y: abs((y - reference + np.pi) % (2 * np.pi) - np.pi))
    return [(y, False) for y in yaws]


def _solve(robot: RobotDescription, frame: str, rotation: Callable[[float], np.ndarray], p_target: np.ndarray,
           tasks: list[tuple[float, bool]], current_q: np.ndarray | None, envelope: SafetyEnvelope,
           what: str, diagnose: bool = True) -> PoseSolution:
    kin = arm_kinematics(robot)
    # The wrist centre lies on a circle about the frame's z axis (a point of it when the yaw is fixed): its
    # nearest possible distance from the shoulder must be within the arm's reach.
    centre, radius, offset = kin.wrist_reach_bound(frame)
    z_axis = rotation(tasks[0][0])[:, 2]
    distance = float(np.linalg.norm(p_target + offset[2] * z_axis - centre) - np.hypot(offset[0], offset[1]))
    if distance > radius:
        raise IKFailed("out_of_reach", f"{what}: {frame} at {p_target.round(4).tolist()} m with that orientation puts "
                                       f"the wrist at least {distance:.3f} m from the shoulder; it reaches at most "
                                       f"{radius:.3f} m")
    seeds = _seeds(robot, current_q)
    reference = current_q if current_q is not None else robot.drop_seed_q
    keep_out = None
    for yaw, free in tasks:
        R = rotation(yaw)
        for k, seed in enumerate(seeds):
            solution, _ = kin.solve(frame, R, p_target, [seed], max_iters=MAX_ITERS, free_yaw=free)
            if solution is None:
                continue
            q = wrap_near(solution.q, reference, robot.continuous)
            try:
                envelope.check_target(q)
            except EnvelopeViolation as exc:
                keep_out = exc
                continue
            T = kin.frame_pose(q, frame)
            return PoseSolution(q, frame, T, yaw_of_downward_frame(T[:3, :3]), solution.position_error_m,
                                solution.angle_error_rad)
    if keep_out is not None:
        raise IKFailed("keep_out", f"{what}: every configuration found for {frame} at {p_target.round(4).tolist()} m "
                                   f"leaves the safety envelope ({keep_out})")
    if not diagnose:
        raise IKFailed("did_not_converge", f"{what}: no configuration of {frame} at {p_target.round(4).tolist()} m "
                                           f"from {len(seeds)} seeds (not diagnosed further)")
    # Why: can the pose be reached at all when the joint limits are ignored?
    yaw, free_yaw = tasks[-1]
    free, best = kin.solve(frame, rotation(yaw), p_target, seeds, max_iters=MAX_ITERS, respect_limits=False,
                           free_yaw=free_yaw)
    if free is not None:
        raise IKFailed("joint_limits", f"{what}: {frame} at {p_target.round(4).tolist()} m needs joint angles "
                                       f"{free.q.round(3).tolist()} rad beyond the limits with margin "
                                       f"[{robot.lower_limits_rad.round(3).tolist()}, "
                                       f"{robot.upper_limits_rad.round(3).tolist()}] rad")
    if best.position_error_m > 1e-3:
        raise IKFailed("out_of_reach", f"{what}: {frame} cannot reach {p_target.round(4).tolist()} m with that "
                                       f"orientation: the closest of {len(seeds)} seeds stays "
                                       f"{best.position_error_m:.4f} m away (tolerance {POSITION_TOL_M:g} m)")
    raise IKFailed("did_not_converge", f"{what}: the solver stalled {best.position_error_m:.2e} m / "
                                       f"{best.angle_error_rad:.2e} rad from {frame} at {p_target.round(4).tolist()} m "
                                       f"(tolerance {POSITION_TOL_M:g} m / {ANGLE_TOL_RAD:g} rad) from "
                                       f"{len(seeds)} seeds")


def _current(robot: RobotDescription, current_q) -> np.ndarray | None:
    if current_q is None:
        return None
    return _finite(np.asarray(current_q, dtype=float).reshape(-1), (7,), "current_q")


def solve_view_pose(robot: RobotDescription, target_xy_m, height_m: float, yaw_rad: float | None = None,
                    current_q: np.ndarray | None = None, envelope: SafetyEnvelope | None = None,
                    tilt_rad: float = 0.0, diagnose: bool = True) -> PoseSolution:
    """Joints that put the wrist camera `height_m` from the table point `target_xy_m` along its optical axis, looking
    at it: straight down from that height when `tilt_rad` is 0.

    The camera frame (OpenCV axes) gets the orientation of `rig.cameras.look_down_pose(..., yaw)` (optical axis along
    world -z, image x along (cos yaw, sin yaw, 0)), leaned by `tilt_rad` away from the base (towards it when
    negative; `robots.kinematics.tilt_towards`): the camera then sits `height_m * cos(tilt)` above the table and
    `height_m * |sin(tilt)|` nearer the base (farther when negative), and the point stays on the optical axis at the same distance, so the
    object is imaged at the same scale.

    Args:
        robot: the robot description (its `camera_frame`).
        target_xy_m: (2,) table point under the camera (m).
        height_m: camera height above the table top (m, > 0).
        yaw_rad: the camera's yaw (rad); None = free (the one nearest the current camera yaw that works).
        current_q: (7,) current joints (rad): first seed, yaw reference, and where continuous joints unwrap to.
        envelope: checks each answer (default `SafetyEnvelope(robot)`).
        tilt_rad: lean of the optical axis from the vertical (rad, > 0 away from the base, < 0 towards it,
            |tilt| < pi/2).
        diagnose: on failure, find out why (a second search ignoring the joint limits); False raises
            "did_not_converge" at once (for a caller that will try another pose anyway).

    Returns:
        The solution; `T_world_frame` is the achieved T_world_cam.

    Raises:
        IKFailed: reason "out_of_reach", "joint_limits", "keep_out", "did_not_converge" or "invalid_target".
    """
    xy = _finite(np.asarray(target_xy_m, dtype=float).reshape(-1), (2,), "target_xy_m")
    h = float(_finite(height_m, (), "height_m"))
    if h <= 0.0:
        raise IKFailed("invalid_target", f"height_m: {height_m!r} m is not valid; the camera must be above the table "
                                         "(height > 0)")
    if yaw_rad is not None:
        yaw_rad = float(_finite(yaw_rad, (), "yaw_rad"))
    q0 = _current(robot, current_q)
    reference = 0.0
    if q0 is not None:
        reference = yaw_of_downward_frame(arm_kinematics(robot).frame_pose(q0, robot.camera_frame)[:3, :3])
    tilt = _tilt(tilt_rad)
    tasks = _tasks(reference, yaw_rad, symmetric=False)
    outward = xy.copy()

    def rotation(yaw: float) -> np.ndarray:
        return tilt_towards(look_down_camera_rotation(yaw), outward, tilt)

    axis = rotation(0.0)[:, 2]
    p_cam = np.array([xy[0], xy[1], 0.0]) - h * axis
    return _solve(robot, robot.camera_frame, rotation, p_cam, tasks, q0, envelope or SafetyEnvelope(robot),
                  "view pose" if tilt == 0.0 else f"view pose tilted {np.degrees(tilt):.0f} deg", diagnose)


def solve_grasp_pose(robot: RobotDescription, grasp_xyz_m, yaw_rad: float | None = None,
                     current_q: np.ndarray | None = None, envelope: SafetyEnvelope | None = None,
                     tilt_rad: float = 0.0, diagnose: bool = True) -> PoseSolution:
    """Joints that put the grasp frame at `grasp_xyz_m` for a grasp from above: top-down when `tilt_rad` is 0.

    The grasp frame's x (the closing axis) points along (cos yaw, sin yaw, 0) and its z (approach) along world -z,
    leaned by `tilt_rad` about the closing axis towards the side facing away from the base (towards the base when
    negative): the closing axis stays
    horizontal, so the pads still close on two vertical faces. The gripper is symmetric, so yaw and yaw + pi are both
    tried (nearest the current grasp yaw first). A tilted grasp with a free yaw takes the closing axis normal to the
    direction from the base (the lean then points straight away from it).

    Args:
        robot: the robot description (its `grasp_frame`).
        grasp_xyz_m: (3,) target position of the grasp frame (m).
        yaw_rad: closing-axis yaw (rad); None = free.
        current_q: (7,) current joints (rad).
        envelope: checks each answer (default `SafetyEnvelope(robot)`).
        tilt_rad: lean of the approach axis from the vertical (rad, > 0 away from the base, < 0 towards it,
            |tilt| < pi/2).
        diagnose: as for `solve_view_pose`.

    Raises:
        IKFailed: reason "out_of_reach", "joint_limits", "keep_out", "did_not_converge" or "invalid_target".
    """
    p = _finite(np.asarray(grasp_xyz_m, dtype=float).reshape(-1), (3,), "grasp_xyz_m")
    if yaw_rad is not None:
        yaw_rad = float(_finite(yaw_rad, (), "yaw_rad"))
    q0 = _current(robot, current_q)
    reference = 0.0
    if q0 is not None:
        reference = yaw_of_downward_frame(arm_kinematics(robot).frame_pose(q0, robot.grasp_frame)[:3, :3])
    tilt = _tilt(tilt_rad)
    outward = p[:2].copy()
    if tilt != 0.0 and yaw_rad is None:
        yaw_rad = float(np.arctan2(outward[1], outward[0]) + np.pi / 2)
    tasks = _tasks(reference, yaw_rad, symmetric=True)

    def rotation(yaw: float) -> np.ndarray:
        R = top_down_grasp_rotation(yaw)
        if tilt == 0.0:
            return R
        side = R[:, 1] if R[:2, 1] @ outward >= 0.0 else -R[:, 1]   # the horizontal normal to the closing axis
        return tilt_towards(R, side[:2], tilt)

    return _solve(robot, robot.grasp_frame, rotation, p, tasks, q0, envelope or SafetyEnvelope(robot),
                  "grasp pose" if tilt == 0.0 else f"grasp pose tilted {np.degrees(tilt):.0f} deg", diagnose)


def _tilt(tilt_rad) -> float:
    t = float(_finite(tilt_rad, (), "tilt_rad"))
    if not abs(t) < np.pi / 2:
        raise IKFailed("invalid_target", f"tilt_rad: {tilt_rad!r} rad is not valid; a view or grasp leans less than "
                                         "pi/2 from straight down (> 0 away from the base, < 0 towards it)")
    return t


__all__ = ["PoseSolution", "solve_view_pose", "solve_grasp_pose", "N_RANDOM_SEEDS"]
