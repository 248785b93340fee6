"""Arm kinematics from the robot description (Pinocchio): forward kinematics, Jacobian-based IK, look-down targets.

The one kinematics module of the project: the simulated world's release pose (`sim.arm_pose`) and the recovery
stack's IK (`recovery.ik`) and safety envelope (`devices.envelope`) all use it. It imports neither PyBullet nor sim.

Joint vectors are the 7 arm angles in `robot.arm_joint_names` order (rad). Pinocchio represents a continuous joint by
(cos, sin) (nq = 2), so every call converts with `pin.neutral` / `pin.integrate`. Finger joints are held at
`finger_m` (metres per finger, default closed); they move no arm frame. Frames the URDF lacks but the robot file
defines (`RobotDescription.added_frames`: parent link + offset) are added to the Pinocchio model as operational
frames, so they are looked up like any URDF link.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pinocchio as pin

from robots.description import RobotDescription

POSITION_TOL_M = 1e-5
"""Default IK convergence tolerance on the frame's position (m)."""
ANGLE_TOL_RAD = 1e-4
"""Default IK convergence tolerance on the frame's orientation (rad)."""


class KinematicsError(ValueError):
    """A joint vector, frame name or target pose given to the kinematics is malformed or unknown."""


@dataclass(frozen=True)
class IKSolution:
    """The outcome of one damped-least-squares IK run.

    Attributes:
        q: (7,) joint angles (rad); continuous joints unwrapped nearest to the seed.
        position_error_m: distance between the frame's position and the target (m).
        angle_error_rad: rotation angle between the frame's orientation and the target (rad).
        converged: both errors are within the requested tolerances.
        seed_index: index in the seed list of the seed this run started from.
    """

    q: np.ndarray
    position_error_m: float
    angle_error_rad: float
    converged: bool
    seed_index: int


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation between two (3, 3) rotation matrices."""
    return float(np.linalg.norm(pin.log3(np.asarray(R_a).T @ np.asarray(R_b))))


def look_down_camera_rotation(yaw_rad: float = 0.0) -> np.ndarray:
    """(3, 3) orientation of an OpenCV camera frame looking straight down (optical z = world -z), turned by `yaw_rad`.

    At yaw 0 the image x axis points along world +x and image y along world -y (as `rig.cameras.look_down_pose`).
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def top_down_grasp_rotation(yaw_rad: float = 0.0) -> np.ndarray:
    """(3, 3) orientation of a grasp frame for a top-down grasp: z (approach) along world -z, x (the fingers'
    closing axis) along (cos yaw, sin yaw, 0)."""
    return look_down_camera_rotation(yaw_rad)


def tilt_towards(R_world_frame: np.ndarray, toward_xy, tilt_rad: float) -> np.ndarray:
    """(3, 3) `R_world_frame` turned about the horizontal axis perpendicular to `toward_xy` so that its z axis leans
    by `tilt_rad` towards that direction.

    A frame looking straight down (z = world -z) ends with z = (cos t) (0, 0, -1) + (sin t) u, u the unit of
    `toward_xy`: a camera or gripper reaching past the point below it. A frame axis along the turning axis stays
    horizontal (a grasp's closing axis, when u is normal to it). tilt 0 returns the rotation unchanged.
    """
    u = np.array([toward_xy[0], toward_xy[1], 0.0], dtype=float)
    n = float(np.linalg.norm(u))
    if n < 1e-12 or tilt_rad == 0.0:
        return np.array(R_world_frame, dtype=float)
    k = np.cross(u / n, [0.0, 0.0, 1.0])      # turning by +t about u x z moves -z towards +u
    return pin.exp3(k * float(tilt_rad)) @ np.asarray(R_world_frame, dtype=float)


def yaw_of_downward_frame(R_world_frame: np.ndarray) -> float:
    """Yaw (rad) of a frame whose z axis points (about) down: the heading of its x axis in the world xy plane."""
    x = np.asarray(R_world_frame)[:, 0]
    return float(np.arctan2(x[1], x[0]))


def wrap_near(q: np.ndarray, reference: np.ndarray, continuous: np.ndarray) -> np.ndarray:
    """(7,) copy of `q` with each continuous joint moved by whole turns to lie within pi of `reference`."""
    q = np.array(q, dtype=float)
    ref = np.asarray(reference, dtype=float)
    c = np.asarray(continuous, dtype=bool)
    q[c] = ref[c] + (q[c] - ref[c] + np.pi) % (2.0 * np.pi) - np.pi
    return q


class ArmKinematics:
    """A Pinocchio model of one robot description with the index maps of its arm and finger joints.

    Build it with `arm_kinematics(robot)` (cached per description). Not thread-safe: it owns one `pin.Data`.

    Attributes:
        robot: the description it was built from.
        model, data: Pinocchio model (with the description's added frames) and its data.
        q_index: (7,) first configuration index of each arm joint. v_index: (7,) velocity index of each arm joint.
        continuous: (7,) bool, the joint has nq = 2 (cos, sin).
        finger_q_index: (F,) configuration index of each finger joint.
    """

    def __init__(self, robot: RobotDescription):
        self.robot = robot
        model = pin.buildModelFromUrdf(str(robot.urdf_path))
        for frame in robot.added_frames:
            if not model.existFrame(frame.parent):
                raise KinematicsError(f"added frame {frame.name!r}: parent link {frame.parent!r} is not in "
                                      f"{robot.urdf_path.name}; its links are {', '.join(self._link_names(model))}")
            if model.existFrame(frame.name):
                raise KinematicsError(f"added frame {frame.name!r} is already a frame of {robot.urdf_path.name}")
            parent = model.frames[model.getFrameId(frame.parent)]
            offset = pin.SE3(pin.rpy.rpyToMatrix(*frame.rpy_rad), np.asarray(frame.xyz_m, dtype=float))
            model.addFrame(pin.Frame(frame.name, parent.parentJoint, model.getFrameId(frame.parent),
                                     parent.placement * offset, pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()

        def joint(name: str):
            if not model.existJointName(name):
                raise KinematicsError(f"joint {name!r} is not in {robot.urdf_path.name}; "
                                      f"its joints are {', '.join(list(model.names)[1:])}")
            return model.joints[model.getJointId(name)]

        arm = [joint(n) for n in robot.arm_joint_names]
        self.q_index = np.array([j.idx_q for j in arm])
        self.v_index = np.array([j.idx_v for j in arm])
        self.continuous = np.array([j.nq == 2 for j in arm])
        self.finger_q_index = np.array([joint(n).idx_q for n in robot.finger_joint_names])
        limited = ~self.continuous
        self._limited = limited
        self._lo = robot.lower_limits_rad[limited]
        self._hi = robot.upper_limits_rad[limited]
        self._iq_limited = self.q_index[limited]

    @staticmethod
    def _link_names(model: pin.Model) -> list[str]:
        return [f.name for f in model.frames if f.type == pin.FrameType.BODY]

    # --- conversions --------------------------------------------------------------------------------------------
    def to_pin(self, q: np.ndarray, finger_m: float = 0.0) -> np.ndarray:
        """(7,) joint angles (rad) -> Pinocchio configuration (nq,), fingers at `finger_m` (m)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise KinematicsError(f"q must be 7 finite joint angles (rad), got {q!r}")
        q_pin = pin.neutral(self.model)
        for i, (iq, cont) in enumerate(zip(self.q_index, self.continuous)):
            if cont:
                q_pin[iq], q_pin[iq + 1] = np.cos(q[i]), np.sin(q[i])
            else:
                q_pin[iq] = q[i]
        q_pin[self.finger_q_index] = finger_m
        return q_pin

    def from_pin(self, q_pin: np.ndarray) -> np.ndarray:
        """Pinocchio configuration -> (7,) joint angles (rad; continuous joints in (-pi, pi])."""
        return np.array([np.arctan2(q_pin[iq + 1], q_pin[iq]) if cont else q_pin[iq]
                         for iq, cont in zip(self.q_index, self.continuous)])

    def frame_id(self, frame: str) -> int:
        """Pinocchio frame index of a URDF link or added frame.

        Raises:
            KinematicsError: no such frame (the message lists the links).
        """
        if not self.model.existFrame(frame):
            names = self._link_names(self.model) + [f.name for f in self.robot.added_frames]
            raise KinematicsError(f"frame {frame!r} is not in the robot model; its frames are {', '.join(names)}")
        return self.model.getFrameId(frame)

    # --- forward kinematics -------------------------------------------------------------------------------------
    def frame_pose(self, q: np.ndarray, frame: str, finger_m: float = 0.0) -> np.ndarray:
        """(4, 4) pose T_base_frame of `frame` at joint angles `q` (7,) rad, fingers at `finger_m` (m)."""
        fid = self.frame_id(frame)
        pin.framesForwardKinematics(self.model, self.data, self.to_pin(q, finger_m))
        return self.data.oMf[fid].homogeneous.copy()

    def frame_poses(self, q: np.ndarray, frames: Sequence[str], finger_m: float = 0.0) -> np.ndarray:
        """(F, 4, 4) poses of several frames from one forward-kinematics pass."""
        ids = [self.frame_id(f) for f in frames]
        pin.framesForwardKinematics(self.model, self.data, self.to_pin(q, finger_m))
        return np.stack([self.data.oMf[i].homogeneous for i in ids])

    def frame_positions_along(self, qs: np.ndarray, frames: Sequence[str], offsets_m: np.ndarray | None = None,
                              finger_m: float = 0.0) -> np.ndarray:
        """(N, F, 3) base-frame positions of points fixed in `frames` over N configurations `qs` (N, 7).

        Args:
            offsets_m: (F, 3) point of each frame in that frame's own coordinates (m); None = the frame origins.
        """
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        if qs.shape[1:] != (7,) or not np.all(np.isfinite(qs)):
            raise KinematicsError(f"qs must be (N, 7) finite joint angles (rad), got shape {qs.shape}")
        ids = [self.frame_id(f) for f in frames]
        off = np.zeros((len(ids), 3)) if offsets_m is None else np.asarray(offsets_m, dtype=float).reshape(len(ids), 3)
        has_offset = np.any(off != 0.0, axis=1)
        # All configurations converted at once (the per-call `to_pin` dominates otherwise).
        q_pin = np.tile(pin.neutral(self.model), (len(qs), 1))
        cont = self.continuous
        q_pin[:, self.q_index[cont]] = np.cos(qs[:, cont])
        q_pin[:, self.q_index[cont] + 1] = np.sin(qs[:, cont])
        q_pin[:, self.q_index[~cont]] = qs[:, ~cont]
        q_pin[:, self.finger_q_index] = finger_m
        out = np.empty((len(qs), len(ids), 3))
        model, data = self.model, self.data
        for n in range(len(qs)):
            pin.forwardKinematics(model, data, q_pin[n])
            for k, fid in enumerate(ids):
                M = pin.updateFramePlacement(model, data, fid)
                out[n, k] = M.rotation @ off[k] + M.translation if has_offset[k] else M.translation
        return out

    def rotation_to_frame(self, q: np.ndarray, from_frame: str, to_frame: str) -> np.ndarray:
        """(3, 3) fixed rotation R_from_to between two frames rigidly attached to the same link chain end.

        Entries within 1e-12 of an integer are snapped to it (axis-aligned mounts give exact matrices).
        """
        T = self.frame_poses(q, (from_frame, to_frame))
        R = T[0, :3, :3].T @ T[1, :3, :3]
        snapped = np.round(R)
        R = np.where(np.abs(R - snapped) < 1e-12, snapped, R)
        return R + 0.0   # no negative zeros

    # --- inverse kinematics -------------------------------------------------------------------------------------
    def solve(self, frame: str, R_target: np.ndarray, p_target_m: np.ndarray, seeds: Sequence[np.ndarray],
              max_iters: int = 200, damping: float = 1e-6, max_step_rad: float = 0.5,
              position_tol_m: float = POSITION_TOL_M, angle_tol_rad: float = ANGLE_TOL_RAD,
              respect_limits: bool = True, free_yaw: bool = False) -> tuple[IKSolution | None, IKSolution]:
        """Damped-least-squares IK of `frame` to the pose (R_target, p_target_m) from each seed in turn.

        Each iteration solves for the joint step that removes the 6-D pose error (Pinocchio's log6 in the frame,
        with the Jacobian of the log), damped by `damping`, its largest component capped at `max_step_rad`; with
        `respect_limits` the limited joints are clipped to the description's limits (with margin) after each step,
        and the seed is clipped first. With `free_yaw` the rotation about the frame's own z axis is left free
        (a 5-D task: position and the direction of z); the angle error is then the angle between the z axes.

        Args:
            frame: the frame to place (a URDF link or added frame).
            R_target: (3, 3) target orientation in the base frame. p_target_m: (3,) target position (m).
            seeds: (7,) start configurations (rad), tried in order.
            respect_limits: clip to the position limits (False: a test of pure reachability).

        Returns:
            (first converged solution or None, best solution over the seeds by position then angle error).
            Continuous joints are unwrapped nearest to the seed the solution started from.
        """
        fid = self.frame_id(frame)
        target = pin.SE3(np.asarray(R_target, dtype=float), np.asarray(p_target_m, dtype=float).reshape(3))
        best: IKSolution | None = None
        for k, seed in enumerate(seeds):
            seed = np.asarray(seed, dtype=float).reshape(7)
            q_pin, pos_err, ang_err = self._solve_one(fid, target, seed, max_iters, damping, max_step_rad,
                                                      position_tol_m, angle_tol_rad, respect_limits, free_yaw)
            q = wrap_near(self.from_pin(q_pin), seed, self.continuous)
            sol = IKSolution(q, pos_err, ang_err, pos_err < position_tol_m and ang_err < angle_tol_rad, k)
            if sol.converged:
                return sol, sol
            if best is None or (pos_err, ang_err) < (best.position_error_m, best.angle_error_rad):
                best = sol
        if best is None:
            raise KinematicsError("solve: at least one seed configuration is needed")
        return None, best

    def _solve_one(self, fid: int, target: pin.SE3, seed: np.ndarray, max_iters: int, damping: float,
                   max_step_rad: float, position_tol_m: float, angle_tol_rad: float,
                   respect_limits: bool, free_yaw: bool = False) -> tuple[np.ndarray, float, float]:
        """One damped-least-squares run from `seed`: (Pinocchio configuration, position error m, angle error rad).

        With `free_yaw` the log6 error's rotation about the frame's z axis (its last row) and that Jacobian row are
        dropped, and the angle error is the angle between the frame's z axis and the target's.
        """
        model, data = self.model, self.data
        lo, hi, iq_limited = self._lo, self._hi, self._iq_limited
        if respect_limits:
            seed = np.clip(seed, self.robot.lower_limits_rad, self.robot.upper_limits_rad)
        q = self.to_pin(seed)
        v = np.zeros(model.nv)
        rows = 5 if free_yaw else 6
        eye = np.eye(rows)
        z_target = target.rotation[:, 2]

        def errors() -> tuple[float, float]:
            M = data.oMf[fid]
            if not free_yaw:
                return _pose_error(M, target)
            pos = float(np.linalg.norm(M.translation - target.translation))
            return pos, float(np.arccos(np.clip(M.rotation[:, 2] @ z_target, -1.0, 1.0)))

        for _ in range(max_iters):
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacement(model, data, fid)
            pos_err, ang_err = errors()
            if pos_err < position_tol_m and ang_err < angle_tol_rad:
                return q, pos_err, ang_err
            iMd = data.oMf[fid].actInv(target)
            err = pin.log6(iMd).vector[:rows]                # the target seen from the current frame (LOCAL)
            J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)[:, self.v_index]
            J = (-pin.Jlog6(iMd.inverse()) @ J)[:rows]     # derivative of err with respect to the arm joints
            dq = -J.T @ np.linalg.solve(J @ J.T + damping * eye, err)
            step = np.max(np.abs(dq))
            if step > max_step_rad:
                dq *= max_step_rad / step
            v[self.v_index] = dq
            q = pin.integrate(model, q, v)
            if respect_limits:
                q[iq_limited] = np.clip(q[iq_limited], lo, hi)
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacement(model, data, fid)
        pos_err, ang_err = errors()
        return q, pos_err, ang_err

    def wrist_reach_bound(self, frame: str) -> tuple[np.ndarray, float, np.ndarray]:
        """A bound on reach that also uses the frame's orientation.

        The last arm joint's axis is fixed in `frame`, and so is the point W of that axis nearest the previous
        joint's origin (the wrist centre). A pose (R, p) of `frame` puts W at p + R @ offset, and no configuration
        puts W farther than `radius` from the shoulder C (the point of the first joint's axis nearest the second
        joint's origin): the sum of the distances between consecutive joint origins from the second arm joint to the
        last but one, plus the distances of the chain's two ends from C and W. Checking it rejects poses beyond
        reach before any iteration of the IK.

        Returns:
            (centre (3,): C, radius (m), offset (3,): W in `frame` coordinates (m)).
        """
        q0 = np.zeros(7)
        pin.framesForwardKinematics(self.model, self.data, self.to_pin(q0))
        joint_ids = [self.model.getJointId(n) for n in self.robot.arm_joint_names]
        chain = [self.data.oMi[j].translation.copy() for j in joint_ids[1:-1]]
        last = self.data.oMi[joint_ids[-1]]
        axis = last.rotation @ _revolute_axis(self.model, joint_ids[-1])
        w = last.translation + axis * float(axis @ (chain[-1] - last.translation))
        first = self.data.oMi[joint_ids[0]]
        axis0 = first.rotation @ _revolute_axis(self.model, joint_ids[0])
        centre = first.translation + axis0 * float(axis0 @ (chain[0] - first.translation))
        # Both ends are off the first and last joints' axes by a little (mm on the Gen3): counted into the radius.
        radius = float(sum(np.linalg.norm(b - a) for a, b in zip(chain[:-1], chain[1:]))
                       + np.linalg.norm(chain[-1] - w) + np.linalg.norm(chain[0] - centre))
        M = self.data.oMf[self.frame_id(frame)]
        offset = M.rotation.T @ (w - M.translation)
        return centre, radius, offset


def _revolute_axis(model: pin.Model, joint_id: int) -> np.ndarray:
    """(3,) unit rotation axis of a revolute (or continuous) joint in its own frame: the angular velocity of that
    frame when only this joint turns, at unit rate."""
    data = model.createData()
    v = np.zeros(model.nv)
    v[model.joints[joint_id].idx_v] = 1.0
    pin.forwardKinematics(model, data, pin.neutral(model), v)
    w = np.array(data.v[joint_id].angular)
    return w / np.linalg.norm(w)


def _pose_error(current: pin.SE3, target: pin.SE3) -> tuple[float, float]:
    pos = float(np.linalg.norm(current.translation - target.translation))
    ang = float(np.linalg.norm(pin.log3(current.rotation.T @ target.rotation)))
    return pos, ang


_CACHE: dict[tuple, ArmKinematics] = {}


def arm_kinematics(robot: RobotDescription) -> ArmKinematics:
    """The cached `ArmKinematics` of a robot description (one per URDF, joint names, added frames and limits)."""
    key = (robot.urdf_path, robot.arm_joint_names, robot.finger_joint_names, robot.added_frames,
           robot.lower_limits_rad.tobytes(), robot.upper_limits_rad.tobytes())
    kin = _CACHE.get(key)
    if kin is None:
        kin = ArmKinematics(robot)
        _CACHE[key] = kin
    return kin


def forward_kinematics(robot: RobotDescription, q: np.ndarray, frame: str, finger_m: float = 0.0) -> np.ndarray:
    """(4, 4) pose T_base_frame of `frame` (URDF link or added frame) at the 7 arm angles `q` (rad)."""
    return arm_kinematics(robot).frame_pose(q, frame, finger_m)


__all__ = ["POSITION_TOL_M", "ANGLE_TOL_RAD", "KinematicsError", "IKSolution", "ArmKinematics", "arm_kinematics",
           "forward_kinematics", "look_down_camera_rotation", "top_down_grasp_rotation", "yaw_of_downward_frame",
           "tilt_towards",
           "wrap_near", "rotation_angle_rad"]
