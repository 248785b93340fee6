"""Arm kinematics on the robot description's URDF (Pinocchio): forward kinematics and the camera-looking-down pose.

Joint vectors here are the 7 arm angles in `description.arm_joint_names` order (rad). Pinocchio represents a
continuous joint by (cos, sin) (nq = 2), so every call converts with `pin.neutral` / `pin.integrate`. Finger joints
are held at `finger_m` (metres per finger, default closed); they move no arm frame. This module does not use PyBullet.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from robots.description import RobotDescription
from sim.cameras import look_down_pose
from sim.errors import ReleasePoseError

POSITION_TOL_M = 1e-5
ANGLE_TOL_RAD = 1e-4


@dataclass(frozen=True, eq=False)
class _ArmModel:
    """A Pinocchio model of one URDF with the index maps of its arm joints."""

    model: pin.Model
    data: pin.Data
    q_index: np.ndarray      # (7,) first configuration index of each arm joint
    v_index: np.ndarray      # (7,) velocity index of each arm joint
    continuous: np.ndarray   # (7,) bool: nq = 2 (cos, sin)
    finger_q_index: np.ndarray


_MODELS: dict[tuple[Path, tuple[str, ...], tuple[str, ...]], _ArmModel] = {}


def _arm_model(description: RobotDescription) -> _ArmModel:
    """The cached Pinocchio model for the description's URDF."""
    key = (description.urdf_path, description.arm_joint_names, description.finger_joint_names)
    if key not in _MODELS:
        model = pin.buildModelFromUrdf(str(description.urdf_path))

        def joint(name: str):
            if not model.existJointName(name):
                raise ValueError(f"joint {name!r} is not in {description.urdf_path.name}; "
                                 f"its joints are {', '.join(list(model.names)[1:])}")
            return model.joints[model.getJointId(name)]

        arm = [joint(n) for n in description.arm_joint_names]
        _MODELS[key] = _ArmModel(
            model=model,
            data=model.createData(),
            q_index=np.array([j.idx_q for j in arm]),
            v_index=np.array([j.idx_v for j in arm]),
            continuous=np.array([j.nq == 2 for j in arm]),
            finger_q_index=np.array([joint(n).idx_q for n in description.finger_joint_names]),
        )
    return _MODELS[key]


def _to_pin(arm: _ArmModel, q: np.ndarray, finger_m: float = 0.0) -> np.ndarray:
    """7 joint angles -> Pinocchio configuration (nq,)."""
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q must be 7 finite joint angles (rad), got {q!r}")
    q_pin = pin.neutral(arm.model)
    for i, (iq, cont) in enumerate(zip(arm.q_index, arm.continuous)):
        if cont:
            q_pin[iq], q_pin[iq + 1] = np.cos(q[i]), np.sin(q[i])
        else:
            q_pin[iq] = q[i]
    q_pin[arm.finger_q_index] = finger_m
    return q_pin


def _from_pin(arm: _ArmModel, q_pin: np.ndarray) -> np.ndarray:
    """Pinocchio configuration -> 7 joint angles (continuous joints in (-pi, pi])."""
    return np.array([np.arctan2(q_pin[iq + 1], q_pin[iq]) if cont else q_pin[iq]
                     for iq, cont in zip(arm.q_index, arm.continuous)])


def _frame_id(arm: _ArmModel, frame: str) -> int:
    if not arm.model.existFrame(frame):
        links = [f.name for f in arm.model.frames if f.type == pin.FrameType.BODY]
        raise ValueError(f"frame {frame!r} is not in the URDF; its links are {', '.join(links)}")
    return arm.model.getFrameId(frame)


def forward_kinematics(description: RobotDescription, q: np.ndarray, frame: str, finger_m: float = 0.0) -> np.ndarray:
    """(4, 4) pose T_base_frame of URDF link `frame` at the 7 arm angles `q` (rad), fingers at `finger_m` (m)."""
    arm = _arm_model(description)
    fid = _frame_id(arm, frame)
    pin.framesForwardKinematics(arm.model, arm.data, _to_pin(arm, q, finger_m))
    return arm.data.oMf[fid].homogeneous.copy()


def look_down_rotation(yaw_rad: float = 0.0) -> np.ndarray:
    """(3, 3) orientation of end_effector_link with its z axis along world -z, turned by `yaw_rad` about world z.

    The convention is that of `sim.cameras.look_down_pose`: camera_color_frame (= end_effector_link turned by pi about
    its z axis) then has exactly `look_down_pose(..., yaw_rad)`'s orientation. At yaw 0 the image x axis points along
    world +x and image y along world -y, end_effector_link x points along world -x and its y (the side the camera sits
    on, 0.056 m off the flange axis) along world +y; the fingers close along world x.
    """
    # camera_color_frame is end_effector_link turned by pi about z: undo that turn on the camera's orientation.
    return look_down_pose(np.zeros(3), yaw_rad)[:3, :3] @ np.diag([-1.0, -1.0, 1.0])


def _pose_error(current: pin.SE3, target: pin.SE3) -> tuple[float, float]:
    pos = float(np.linalg.norm(current.translation - target.translation))
    ang = float(np.linalg.norm(pin.log3(current.rotation.T @ target.rotation)))
    return pos, ang


def _solve(arm: _ArmModel, description: RobotDescription, fid: int, target: pin.SE3, seed: np.ndarray,
           max_iters: int, damping: float, max_step_rad: float) -> tuple[np.ndarray, float, float]:
    """Damped-least-squares (Levenberg-Marquardt style) IK from one seed; returns (q_pin, pos_err_m, ang_err_rad)."""
    model, data = arm.model, arm.data
    limited = ~arm.continuous
    lo = description.lower_limits_rad[limited]
    hi = description.upper_limits_rad[limited]
    iq_limited = arm.q_index[limited]
    q = _to_pin(arm, np.clip(seed, description.lower_limits_rad, description.upper_limits_rad))
    v = np.zeros(model.nv)
    for _ in range(max_iters):
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacement(model, data, fid)
        pos_err, ang_err = _pose_error(data.oMf[fid], target)
        if pos_err < POSITION_TOL_M and ang_err < ANGLE_TOL_RAD:
            return q, pos_err, ang_err
        iMd = data.oMf[fid].actInv(target)
        err = pin.log6(iMd).vector                      # target seen from the current frame (LOCAL)
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)[:, arm.v_index]
        J = -pin.Jlog6(iMd.inverse()) @ J              # derivative of err w.r.t. the arm joints
        dq = -J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        step = np.max(np.abs(dq))
        if step > max_step_rad:
            dq *= max_step_rad / step
        v[arm.v_index] = dq
        q = pin.integrate(model, q, v)
        q[iq_limited] = np.clip(q[iq_limited], lo, hi)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacement(model, data, fid)
    pos_err, ang_err = _pose_error(data.oMf[fid], target)
    return q, pos_err, ang_err


def solve_look_down_pose(description: RobotDescription, grasp_xyz_m, yaw_rad: float = 0.0,
                         seed_q: np.ndarray | None = None, max_iters: int = 200) -> np.ndarray:
    """Arm angles that hold `grasp_frame` at `grasp_xyz_m` with the camera looking straight down.

    The target pose of end_effector_link's axes is `look_down_rotation(yaw_rad)`: its z axis (the gripper's approach
    and the camera's optical axis) along world -z; at yaw 0 the camera's image x axis points along world +x (see
    `look_down_rotation`, the same convention as `sim.cameras.look_down_pose`). World frame = base_link frame.

    Damped least squares on the 6-D pose error, joints clipped to the description's limits (with margin) after each
    step. Tries `seed_q` first (if given), then the description's drop seed, then home. Continuous joints are returned
    as the angle nearest to the seed that converged (so a move from that seed takes the short way round).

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
    arm = _arm_model(description)
    fid = _frame_id(arm, description.grasp_frame)
    target = pin.SE3(look_down_rotation(yaw_rad), target_p)
    seeds = [description.drop_seed_q, description.home_q]
    if seed_q is not None:
        seeds.insert(0, np.asarray(seed_q, dtype=float).reshape(7))
    seeds = [q for i, q in enumerate(seeds) if not any(np.array_equal(q, p) for p in seeds[:i])]
    best = (np.inf, np.inf)
    for seed in seeds:
        q_pin, pos_err, ang_err = _solve(arm, description, fid, target, seed, max_iters, damping=1e-6,
                                         max_step_rad=0.5)
        if pos_err < POSITION_TOL_M and ang_err < ANGLE_TOL_RAD:
            q = _from_pin(arm, q_pin)
            wrap = arm.continuous
            q[wrap] = seed[wrap] + (q[wrap] - seed[wrap] + np.pi) % (2.0 * np.pi) - np.pi
            return q
        best = min(best, (pos_err, ang_err))
    raise ReleasePoseError(
        f"no look-down pose holds {description.grasp_frame} at {target_p.round(4).tolist()} m with yaw "
        f"{yaw_rad:.3f} rad: best of {len(seeds)} seeds missed by {best[0]:.2e} m / {best[1]:.2e} rad "
        f"(tolerance {POSITION_TOL_M:g} m / {ANGLE_TOL_RAD:g} rad); the point may be out of reach "
        f"(reach about 0.9 m from the shoulder) or need joints beyond their limits")
