"""The safety envelope: one check in front of every driver, for every command.

A command (one joint target, or a whole sampled trajectory) passes only when every sample

- is finite and of the right shape (`kind="nan"` / `"shape"`),
- lies within the robot file's joint position limits, which already include its margin (`"position"`),
- moves within the velocity and acceleration limits, plus a small relative tolerance, both as given and as
  measured by finite differences of the positions, so a trajectory cannot understate its own speed
  (`"velocity"`, `"acceleration"`),
- keeps the arm above the table (z = 0 in the world frame): every arm link frame at least `link_clearance_m` above
  it (the links' own radius) and the fingertips at least `table_margin_m` (`"table"`), by Pinocchio forward
  kinematics over the samples,
- keeps those points inside the workspace box (`"workspace"`),
- keeps the forearm, wrist and fingertip points out of the robot's own base column, when the robot file gives one
  (`base_column`: a vertical cylinder about the base axis): below its top, link frames at least `link_clearance_m`
  and fingertips at least `base_clearance_m` outside its radius (`"base"`),
- keeps the arm off itself (`"self_collision"`): Pinocchio's collision model of the URDF's collision geometry
  (`pin.buildGeomFromUrdf(..., COLLISION)`, checked by the coal/hpp-fcl library the pin wheel ships) at every
  sample, the fingers open (their widest), every pair of geometries on different links tested with a security
  margin of `self_collision_margin_m`, except the pairs on adjacent links (a joint's parent and child links, whose
  shapes meet at the joint by construction; links joined by fixed joints count as one). Mesh shapes (the Panda's)
  are checked as their convex hulls first and, where the hulls touch, as the meshes. With those pairs excluded no pair touches at the robot file's home pose (Gen3
  and Panda), which the constructor checks.

A failed check raises `EnvelopeViolation(kind=...)`, whose message names the sample, joint or point, the bad value and
the valid range (a self-collision: the two links, the sample and its time, also as the exception's `links`, `sample`
and `time_s`); nothing is sent to the arm (`ArmDriver.execute` checks before it calls the driver).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from devices.errors import EnvelopeViolation
from devices.pin_config import PinConfiguration
from robots.description import RobotDescription
from robots.kinematics import arm_kinematics


@dataclass(frozen=True)
class EnvelopeConfig:
    """Parameters of the safety envelope (SI units, world frame = robot base frame, table top at z = 0).

    Attributes:
        workspace_min_m, workspace_max_m: (3,) corners of the box every checked point must stay in (m).
        table_margin_m: least height of the fingertips above the table top (m).
        link_clearance_m: least height of every arm link frame (on the joint axes) above the table top (m): the
            links' radius (about 0.045 m on the Gen3) plus a margin.
        base_clearance_m: least horizontal distance of the fingertips from the robot's base column (m).
        velocity_tolerance: relative tolerance on the velocity limits (0.02 = 2 %).
        acceleration_tolerance: relative tolerance on the acceleration limits.
        position_tolerance_rad: absolute tolerance on the position limits (rad), for rounding only: the robot
            file's limits already include the safety margin.
        self_collision_margin_m: least distance between two non-adjacent links' collision shapes (m).
        check_self_collision: run the self-collision check (off only for building test configurations that the
            other checks must catch on their own).
    """

    workspace_min_m: tuple[float, float, float] = (-1.0, -1.0, 0.0)
    workspace_max_m: tuple[float, float, float] = (1.0, 1.0, 1.5)
    table_margin_m: float = 0.005
    link_clearance_m: float = 0.05
    base_clearance_m: float = 0.02
    velocity_tolerance: float = 0.02
    acceleration_tolerance: float = 0.05
    position_tolerance_rad: float = 1e-6
    self_collision_margin_m: float = 0.005
    check_self_collision: bool = True

    def __post_init__(self):
        lo, hi = np.asarray(self.workspace_min_m, float), np.asarray(self.workspace_max_m, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)) \
                or np.any(lo >= hi):
            raise ValueError(f"workspace box: min {self.workspace_min_m} must lie below max {self.workspace_max_m} "
                             "in x, y and z (3 finite numbers each, m)")
        for name in ("table_margin_m", "link_clearance_m", "base_clearance_m", "velocity_tolerance",
                     "acceleration_tolerance", "position_tolerance_rad", "self_collision_margin_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 <= value < 1.0):
                raise ValueError(f"{name}: {value!r} is out of range; valid values lie in [0, 1)")


class SafetyEnvelope:
    """Checks commands against the robot file's limits, a workspace box and the table keep-out.

    Args:
        robot: the robot description (limits, frames, gripper pad size).
        config: envelope parameters (defaults: `EnvelopeConfig()`).

    Attributes:
        point_names: names of the checked points, in the order of `points_along`'s second axis.
    """

    def __init__(self, robot: RobotDescription, config: EnvelopeConfig | None = None):
        self.robot = robot
        self.config = config or EnvelopeConfig()
        self._kin = arm_kinematics(robot)
        model = self._kin.model
        # Arm link frames: the child link of every arm joint, then the flange.
        link_frames = []
        for name in robot.arm_joint_names:
            jid = model.getJointId(name)
            child = [f.name for f in model.frames if f.parentJoint == jid and f.type.name == "BODY"]
            link_frames.append(child[0] if child else name)
        link_frames.append(robot.end_effector_frame)
        self._frames = tuple(link_frames)
        self._offsets = [np.zeros(3)] * len(link_frames)
        # Fingertips: the four outer corners of the pads' tips with the fingers open, so a gripper leaned about
        # either axis cannot hide a corner below the table.
        width, thickness, length = robot.pad_size_m
        half_gap = robot.finger_open_m + thickness
        for side, sign in (("left", -1.0), ("right", 1.0)):
            for edge, across in (("a", -0.5 * width), ("b", 0.5 * width)):
                self._frames += (robot.grasp_frame,)
                self._offsets.append(np.array([sign * half_gap, across, length / 2.0]))
                link_frames.append(f"{side}_fingertip_{edge}")
        self._offsets = np.array(self._offsets)
        self.point_names = tuple(link_frames)
        n_links = len(robot.arm_joint_names) + 1
        self._min_z = np.array([self.config.link_clearance_m] * n_links + [self.config.table_margin_m] * 4)
        # The base column: from the elbow on (the shoulder and upper arm start inside it), and the fingertips.
        self._column_min_r = None
        if robot.base_column_radius_m is not None:
            r = robot.base_column_radius_m
            self._column_min_r = np.array([np.nan] * 3 + [r + self.config.link_clearance_m] * (n_links - 3)
                                          + [r + self.config.base_clearance_m] * 4)
            self._column_top_m = robot.base_column_height_m
        self._build_collision_model()

    # --- checks -------------------------------------------------------------------------------------------------
    def check_target(self, q: np.ndarray) -> None:
        """Check one joint target (7,) rad: finite, within the position limits, above the table, in the box.

        Raises:
            EnvelopeViolation: kind "shape", "nan", "position", "table", "base", "workspace" or "self_collision".
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (7,):
            raise EnvelopeViolation("shape", f"joint target: expected shape (7,), got {q.shape}")
        self._check_positions(q[None], what="joint target")
        self._check_points(q[None], what="joint target")
        self._check_self_collision(q[None], what="joint target")

    def check_trajectory(self, trajectory) -> None:
        """Check every sample of a `devices.arm.JointTrajectory`.

        Raises:
            EnvelopeViolation: kind "shape", "nan", "position", "velocity", "acceleration", "table", "base",
                "workspace" or "self_collision".
        """
        t = np.asarray(trajectory.times_s, dtype=float)
        q = np.asarray(trajectory.positions_rad, dtype=float)
        v = np.asarray(trajectory.velocities_rad_s, dtype=float)
        a = np.asarray(trajectory.accelerations_rad_s2, dtype=float)
        n = len(t)
        for name, arr in (("positions_rad", q), ("velocities_rad_s", v), ("accelerations_rad_s2", a)):
            if arr.shape != (n, 7):
                raise EnvelopeViolation("shape", f"trajectory {name}: expected shape ({n}, 7), got {arr.shape}")
        for name, arr in (("times_s", t), ("positions_rad", q), ("velocities_rad_s", v),
                          ("accelerations_rad_s2", a)):
            bad = ~np.isfinite(arr)
            if bad.any():
                idx = np.argwhere(bad)[0]
                raise EnvelopeViolation("nan", f"trajectory {name}{list(map(int, idx))} is {arr[tuple(idx)]!r}; "
                                               "every value must be finite")
        if n == 0 or t[0] != 0.0:
            raise EnvelopeViolation("shape", f"trajectory times_s must start at 0 s, got {t[:1].tolist()}")
        dt = np.diff(t)
        if np.any(dt <= 0.0):
            k = int(np.argmax(dt <= 0.0))
            raise EnvelopeViolation("shape", f"trajectory times_s must increase strictly; sample {k + 1} is at "
                                             f"{t[k + 1]!r} s after {t[k]!r} s")
        self._check_positions(q, what="trajectory")
        cfg, r = self.config, self.robot
        v_max = r.velocity_limits_rad_s * (1.0 + cfg.velocity_tolerance)
        a_max = r.acceleration_limits_rad_s2 * (1.0 + cfg.acceleration_tolerance)
        self._check_limit(np.abs(v), v_max, "velocity", "velocity (as given)", "rad/s", t)
        self._check_limit(np.abs(a), a_max, "acceleration", "acceleration (as given)", "rad/s^2", t)
        if n >= 2:
            v_fd = np.diff(q, axis=0) / dt[:, None]
            self._check_limit(np.abs(v_fd), v_max, "velocity", "velocity (finite difference of positions)", "rad/s",
                              t[1:])
        if n >= 3:
            a_fd = np.diff(v_fd, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]
            self._check_limit(np.abs(a_fd), a_max, "acceleration", "acceleration (finite difference of positions)",
                              "rad/s^2", t[1:-1])
        self._check_points(q, what="trajectory", times_s=t)
        self._check_self_collision(q, what="trajectory", times_s=t)

    # --- geometry -----------------------------------------------------------------------------------------------
    def points_along(self, qs: np.ndarray) -> np.ndarray:
        """(N, P, 3) world positions of the checked points (`point_names`) over configurations `qs` (N, 7)."""
        return self._kin.frame_positions_along(qs, self._frames, self._offsets)

    def lowest_clearance_m(self, qs: np.ndarray) -> float:
        """The smallest height above its required minimum of any checked point over `qs` (m; < 0 = violation)."""
        z = self.points_along(qs)[..., 2]
        return float(np.min(z - self._min_z))

    def geometry_problem(self, q: np.ndarray, clearance_slack_m: float = 0.0) -> tuple[str, str] | None:
        """The first geometric check one configuration `q` (7,) rad fails, as (kind, message), or None.

        The table, base-column and workspace checks of the plan (not the self-collision check), each loosened by
        `clearance_slack_m` (m: the table clearances lowered, the base column's radius shrunk and the workspace box
        grown by it): the execution monitor's check of a measured state.
        """
        q = np.asarray(q, dtype=float)
        pts = self._points_one(q)
        slack = clearance_slack_m
        ok = bool(np.all(pts[:, 2] >= self._min_z - slack))
        if ok and self._column_min_r is not None:
            r = np.hypot(pts[:, 0], pts[:, 1])
            low = pts[:, 2] < self._column_top_m + self._column_min_r - self.robot.base_column_radius_m
            ok = not np.any(low & (r < self._column_min_r - slack))   # NaN radii (shoulder, upper arm): False
        ok = ok and bool(np.all(pts >= self._box_lo - slack) and np.all(pts <= self._box_hi + slack))
        if ok:
            return None
        try:
            self._check_points(q[None], what="state", slack_m=clearance_slack_m)
        except EnvelopeViolation as exc:
            return exc.kind, str(exc).split("] ", 1)[-1]
        return None

    def _points_one(self, q: np.ndarray) -> np.ndarray:
        """(P, 3) the checked points at one configuration (as `points_along`, one pass, no validation)."""
        data = self._col_data
        pin.framesForwardKinematics(self._col_model, data, self._to_pin.convert(q))
        out = self._pts
        for k, fid in enumerate(self._link_fids):
            out[k] = data.oMf[fid].translation
        grasp = data.oMf[self._grasp_fid]
        out[len(self._link_fids):] = self._tip_offsets @ grasp.rotation.T + grasp.translation
        return out

    def self_collision(self, q: np.ndarray) -> tuple[str, str] | None:
        """The first pair of non-adjacent links whose collision shapes come within `self_collision_margin_m` at
        `q` (7,) rad, fingers open, as (link, link), or None."""
        q_pin = self._to_pin.convert(np.asarray(q, dtype=float))
        if not pin.computeCollisions(self._col_model, self._col_data, self._geom, self._geom_data, q_pin, True):
            return None
        geom, data = self._geom, self._geom_data
        if self._exact is not None:           # meshes: a hull hit is confirmed on the meshes themselves
            geom, data = self._exact
            if not pin.computeCollisions(self._col_model, self._col_data, geom, data, q_pin, True):
                return None
        for k, res in enumerate(data.collisionResults):
            if res.isCollision():
                return self._pair_links[k]
        return None

    @property
    def reach_bound_m(self) -> float:
        """An upper bound (m) on the distance of any checked point from any arm joint's axis, in every configuration:
        the chain's joint-to-joint distances plus the farthest checked point from the last joint (each is fixed in
        its link). A joint change dq moves every checked point by at most `reach_bound_m * sum(|dq|)`."""
        return self._reach_m

    @property
    def collision_pairs(self) -> tuple[tuple[str, str], ...]:
        """The link pairs the self-collision check tests (one entry per pair of collision shapes)."""
        return tuple(self._pair_links)

    @property
    def excluded_adjacent_pairs(self) -> tuple[tuple[str, str], ...]:
        """The pairs of links left out of the self-collision check because a joint connects them."""
        return self._excluded

    # --- helpers ------------------------------------------------------------------------------------------------
    def _build_collision_model(self) -> None:
        """Pinocchio's geometry model of the URDF's collision shapes, adjacent-link pairs excluded."""
        robot = self.robot
        model = self._kin.model.copy()       # a data of its own: the kinematics' data is shared
        # Meshes named package://<pkg>/... are looked up under every folder above the URDF.
        dirs = [str(p) for p in robot.urdf_path.resolve().parents]
        geom = pin.buildGeomFromUrdf(model, str(robot.urdf_path), pin.GeometryType.COLLISION, package_dirs=dirs)
        exact = pin.buildGeomFromUrdf(model, str(robot.urdf_path), pin.GeometryType.COLLISION, package_dirs=dirs)
        has_mesh = False
        for obj in geom.geometryObjects:
            # A mesh is checked first as its convex hull (GJK on hulls is an order of magnitude faster than a
            # mesh-mesh BVH test, and a hull contains its mesh), and a hull hit again on the mesh itself.
            if hasattr(obj.geometry, "buildConvexRepresentation"):
                obj.geometry.buildConvexRepresentation(False)
                obj.geometry = obj.geometry.convex
                has_mesh = True
        link_of = [model.frames[o.parentFrame].name for o in geom.geometryObjects]
        joint_of = [o.parentJoint for o in geom.geometryObjects]
        adjacent, excluded, pairs = set(), set(), []
        for j in range(1, model.njoints):
            adjacent.add(frozenset((j, model.parents[j])))
        for a in range(geom.ngeoms):
            for b in range(a + 1, geom.ngeoms):
                ja, jb = joint_of[a], joint_of[b]
                if ja == jb:
                    continue                  # one rigid body (links joined by fixed joints)
                if frozenset((ja, jb)) in adjacent:
                    excluded.add(tuple(sorted((link_of[a], link_of[b]))))
                    continue
                geom.addCollisionPair(pin.CollisionPair(a, b))
                exact.addCollisionPair(pin.CollisionPair(a, b))
                pairs.append((link_of[a], link_of[b]))
        self._col_model, self._col_data = model, model.createData()
        # The fast path of `geometry_problem`: the link frames, then the fingertip offsets in the grasp frame.
        n_links = len(robot.arm_joint_names) + 1
        self._link_fids = [model.getFrameId(f) for f in self._frames[:n_links]]
        self._grasp_fid = model.getFrameId(robot.grasp_frame)
        self._tip_offsets = np.array(self._offsets[n_links:])
        self._pts = np.empty((len(self._frames), 3))
        self._box_lo = np.asarray(self.config.workspace_min_m, dtype=float)
        self._box_hi = np.asarray(self.config.workspace_max_m, dtype=float)
        self._to_pin = PinConfiguration(self._kin, robot.finger_open_m)
        origins = self._kin.frame_positions_along(robot.home_q[None], robot.arm_joint_names)[0]
        last = self._kin.model.getJointId(robot.arm_joint_names[-1])
        pin.framesForwardKinematics(model, self._col_data, self._to_pin.convert(robot.home_q))
        tips = self._points_one(robot.home_q)
        self._reach_m = float(np.sum(np.linalg.norm(np.diff(origins, axis=0), axis=1))
                              + np.max(np.linalg.norm(tips - self._col_data.oMi[last].translation, axis=1)))
        self._geom, self._geom_data = geom, pin.GeometryData(geom)
        self._exact = (exact, pin.GeometryData(exact)) if has_mesh else None
        for data in (self._geom_data,) + ((self._exact[1],) if has_mesh else ()):
            for req in data.collisionRequests:
                req.security_margin = self.config.self_collision_margin_m
        self._pair_links = pairs
        self._excluded = tuple(sorted(excluded))
        hit = self.self_collision(robot.home_q)
        if hit is not None:
            raise ValueError(f"{robot.urdf_path.name}: links {hit[0]} and {hit[1]} touch at the home pose (within "
                             f"{self.config.self_collision_margin_m} m); the self-collision check needs a home pose "
                             "where only adjacent links touch")

    def _check_self_collision(self, q: np.ndarray, what: str, times_s: np.ndarray | None = None) -> None:
        if not self.config.check_self_collision:
            return
        for k in range(len(q)):
            hit = self.self_collision(q[k])
            if hit is not None:
                when = f" at t = {times_s[k]:.4f} s" if times_s is not None else ""
                raise EnvelopeViolation(
                    "self_collision", f"{what}: links {hit[0]} and {hit[1]} come within "
                                      f"{self.config.self_collision_margin_m:.3f} m of each other{when} (sample {k})",
                    links=hit, sample=k, time_s=None if times_s is None else float(times_s[k]))

    def _check_positions(self, q: np.ndarray, what: str) -> None:
        bad = ~np.isfinite(q)
        if bad.any():
            k, j = map(int, np.argwhere(bad)[0])
            raise EnvelopeViolation("nan", f"{what}: joint {self.robot.arm_joint_names[j]} at sample {k} is "
                                           f"{q[k, j]!r}; every value must be finite")
        tol = self.config.position_tolerance_rad
        lo, hi = self.robot.lower_limits_rad - tol, self.robot.upper_limits_rad + tol
        bad = (q < lo) | (q > hi)
        if bad.any():
            k, j = map(int, np.argwhere(bad)[0])
            raise EnvelopeViolation(
                "position", f"{what}: joint {self.robot.arm_joint_names[j]} at sample {k} is {q[k, j]:.6f} rad, "
                            f"outside its limits with margin [{self.robot.lower_limits_rad[j]:.6f}, "
                            f"{self.robot.upper_limits_rad[j]:.6f}] rad")

    def _check_limit(self, values: np.ndarray, limit: np.ndarray, kind: str, what: str, unit: str,
                     times_s: np.ndarray) -> None:
        bad = values > limit
        if bad.any():
            k, j = np.unravel_index(int(np.argmax(values / limit)), values.shape)
            raise EnvelopeViolation(
                kind, f"trajectory {what}: joint {self.robot.arm_joint_names[j]} reaches {values[k, j]:.6g} {unit} "
                      f"at t = {times_s[k]:.4f} s; its limit is {limit[j]:.6g} {unit} (robot file plus "
                      f"{100 * (limit[j] / self._base_limit(kind)[j] - 1):.0f} % tolerance)")

    def _base_limit(self, kind: str) -> np.ndarray:
        return self.robot.velocity_limits_rad_s if kind == "velocity" else self.robot.acceleration_limits_rad_s2

    def _check_points(self, q: np.ndarray, what: str, times_s: np.ndarray | None = None,
                      slack_m: float = 0.0) -> None:
        pts = self.points_along(q)
        z_short = self._min_z - slack_m - pts[..., 2]
        if np.any(z_short > 0.0):
            k, p = np.unravel_index(int(np.argmax(z_short)), z_short.shape)
            when = f" at t = {times_s[k]:.4f} s" if times_s is not None else ""
            raise EnvelopeViolation(
                "table", f"{what}: {self.point_names[p]} comes down to z = {pts[k, p, 2]:.4f} m{when} (sample {k}); "
                         f"it must stay at least {self._min_z[p] - slack_m:.3f} m above the table top (z = 0)")
        if self._column_min_r is not None:
            r = np.hypot(pts[..., 0], pts[..., 1])
            low = pts[..., 2] < self._column_top_m + self._column_min_r - self.robot.base_column_radius_m
            short = np.where(low & ~np.isnan(self._column_min_r), self._column_min_r - slack_m - r, -np.inf)
            if np.any(short > 0.0):
                k, p = np.unravel_index(int(np.argmax(short)), short.shape)
                when = f" at t = {times_s[k]:.4f} s" if times_s is not None else ""
                raise EnvelopeViolation(
                    "base", f"{what}: {self.point_names[p]} comes within {r[k, p]:.4f} m of the base axis{when} "
                            f"(sample {k}), at z = {pts[k, p, 2]:.4f} m; below {self._column_top_m:.3f} m it must "
                            f"stay at least {self._column_min_r[p] - slack_m:.3f} m from it (the base column)")
        lo = np.asarray(self.config.workspace_min_m) - slack_m
        hi = np.asarray(self.config.workspace_max_m) + slack_m
        out = np.maximum(lo - pts, pts - hi)
        if np.any(out > 0.0):
            k, p, axis = np.unravel_index(int(np.argmax(out)), out.shape)
            when = f" at t = {times_s[k]:.4f} s" if times_s is not None else ""
            raise EnvelopeViolation(
                "workspace", f"{what}: {self.point_names[p]} reaches {'xyz'[axis]} = {pts[k, p, axis]:.4f} m{when} "
                             f"(sample {k}), outside the workspace box [{lo[axis]:.3f}, {hi[axis]:.3f}] m")


__all__ = ["EnvelopeConfig", "SafetyEnvelope"]
