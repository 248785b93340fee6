"""The release pose: the arm holding the object over a table point with the wrist camera looking straight down.

A thin layer over `robots.kinematics` (the project's one kinematics module, shared with the recovery stack's IK):
it names the release's target and turns a failed solve into the world's `ReleasePoseError`. Joint vectors are the
7 arm angles in `description.arm_joint_names` order (rad). This module does not use PyBullet.
"""
from __future__ import annotations

import numpy as np

from robots.description import RobotDescription
from robots.kinematics import (ANGLE_TOL_RAD, POSITION_TOL_M, arm_kinematics, forward_kinematics,
                               look_down_camera_rotation)
from sim.errors import ReleasePoseError


def look_down_rotation(yaw_rad: float = 0.0, description: RobotDescription | None = None) -> np.ndarray:
    """(3, 3) orientation of the grasp frame when the wrist camera looks straight down, turned by `yaw_rad`.

    The camera then has exactly `rig.cameras.look_down_pose(..., yaw_rad)`'s orientation: at yaw 0 the image x axis
    points along world +x and image y along world -y. On the Gen3 (the default description) the grasp frame and
    end_effector_link share their axes, which are the camera's turned by pi about z: end_effector_link x points along
    world -x and its y (the side the camera sits on, 0.056 m off the flange axis) along world +y; the fingers close
    along world x.
    """
    if description is None:
        from robots.description import load_robot_description

        description = load_robot_description("gen3")
    kin = arm_kinematics(description)
    R_cam_grasp = kin.rotation_to_frame(description.home_q, description.camera_frame, description.grasp_frame)
    return look_down_camera_rotation(yaw_rad) @ R_cam_grasp


def solve_look_down_pose(description: RobotDescription, grasp_xyz_m, yaw_rad: float = 0.0,
                         seed_q: np.ndarray | None = None, max_iters: int = 200) -> np.ndarray:
    """Arm angles that hold `grasp_frame` at `grasp_xyz_m` with the camera looking straight down.

    The target orientation of the grasp frame is `look_down_rotation(yaw_rad, description)`. Damped least squares on
    the 6-D pose error (`robots.kinematics.ArmKinematics.solve`), joints clipped to the description's limits (with
    margin) after each step. Tries `seed_q` first (if given), then the description's drop seed, then home.
    Continuous joints are returned as the angle nearest to the seed that converged (so a move from that seed takes
    the short way round).

    Args:
        description: the robot description.
        grasp_xyz_m: (3,) target position of grasp_frame in the base frame (m).
        yaw_rad: turn of the gripper about the vertical (rad).
        seed_q: (7,) start configuration (rad), e.g. the arm's current joints.
        max_iters: iterations per seed.

    Returns:
        (7,) joint angles (rad), inside the limits, with position error < 1e-5 m and orientation error < 1e-4 rad.

    Raises:
        ReleasePoseError: no seed converged (target out of reach or blocked by joint limits).
    """
    target_p = np.asarray(grasp_xyz_m, dtype=float).reshape(-1)
    if target_p.shape != (3,) or not np.all(np.isfinite(target_p)) or not np.isfinite(yaw_rad):
        raise ReleasePoseError(f"grasp_xyz_m must be 3 finite numbers (m) and yaw_rad finite, "
                               f"got {grasp_xyz_m!r}, {yaw_rad!r}")
    kin = arm_kinematics(description)
    seeds = [description.drop_seed_q, description.home_q]
    if seed_q is not None:
        seeds.insert(0, np.asarray(seed_q, dtype=float).reshape(7))
    seeds = [q for i, q in enumerate(seeds) if not any(np.array_equal(q, p) for p in seeds[:i])]
    solution, best = kin.solve(description.grasp_frame, look_down_rotation(yaw_rad, description), target_p, seeds,
                               max_iters=max_iters)
    if solution is not None:
        return solution.q
    raise ReleasePoseError(
        f"no look-down pose holds {description.grasp_frame} at {target_p.round(4).tolist()} m with yaw "
        f"{yaw_rad:.3f} rad: best of {len(seeds)} seeds missed by {best.position_error_m:.2e} m / "
        f"{best.angle_error_rad:.2e} rad (tolerance {POSITION_TOL_M:g} m / {ANGLE_TOL_RAD:g} rad); the point may be "
        f"out of reach (reach about 0.9 m from the shoulder) or need joints beyond their limits")


__all__ = ["forward_kinematics", "look_down_rotation", "solve_look_down_pose"]
