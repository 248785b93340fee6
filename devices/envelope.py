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
  and fingertips at least `base_clearance_m` outside its radius (`"base"`).

A failed check raises `EnvelopeViolation(kind=...)`, whose message names the sample, joint or point, the bad value and
the valid range; nothing is sent to the arm (`ArmDriver.execute` checks before it calls the driver).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.errors import EnvelopeViolation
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
    """

    workspace_min_m: tuple[float, float, float] = (-1.0, -1.0, 0.0)
    workspace_max_m: tuple[float, float, float] = (1.0, 1.0, 1.5)
    table_margin_m: float = 0.005
    link_clearance_m: float = 0.05
    base_clearance_m: float = 0.02
    velocity_tolerance: float = 0.02
    acceleration_tolerance: float = 0.05
    position_tolerance_rad: float = 1e-6

    def __post_init__(self):
        lo, hi = np.asarray(self.workspace_min_m, float), np.asarray(self.workspace_max_m, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)) \
                or np.any(lo >= hi):
            raise ValueError(f"workspace box: min {self.workspace_min_m} must lie below max {self.workspace_max_m} "
                             "in x, y and z (3 finite numbers each, m)")
        for name in ("table_margin_m", "link_clearance_m", "base_clearance_m", "velocity_tolerance",
                     "acceleration_tolerance", "position_tolerance_rad"):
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

    # --- checks -------------------------------------------------------------------------------------------------
    def check_target(self, q: np.ndarray) -> None:
        """Check one joint target (7,) rad: finite, within the position limits, above the table, in the box.

        Raises:
            EnvelopeViolation: kind "shape", "nan", "position", "table" or "workspace".
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (7,):
            raise EnvelopeViolation("shape", f"joint target: expected shape (7,), got {q.shape}")
        self._check_positions(q[None], what="joint target")
        self._check_points(q[None], what="joint target")

    def check_trajectory(self, trajectory) -> None:
        """Check every sample of a `devices.arm.JointTrajectory`.

        Raises:
            EnvelopeViolation: kind "shape", "nan", "position", "velocity", "acceleration", "table" or "workspace".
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

    # --- geometry -----------------------------------------------------------------------------------------------
    def points_along(self, qs: np.ndarray) -> np.ndarray:
        """(N, P, 3) world positions of the checked points (`point_names`) over configurations `qs` (N, 7)."""
        return self._kin.frame_positions_along(qs, self._frames, self._offsets)

    def lowest_clearance_m(self, qs: np.ndarray) -> float:
        """The smallest height above its required minimum of any checked point over `qs` (m; < 0 = violation)."""
        z = self.points_along(qs)[..., 2]
        return float(np.min(z - self._min_z))

    # --- helpers ------------------------------------------------------------------------------------------------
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

    def _check_points(self, q: np.ndarray, what: str, times_s: np.ndarray | None = None) -> None:
        pts = self.points_along(q)
        z_short = self._min_z - pts[..., 2]
        if np.any(z_short > 0.0):
            k, p = np.unravel_index(int(np.argmax(z_short)), z_short.shape)
            when = f" at t = {times_s[k]:.4f} s" if times_s is not None else ""
            raise EnvelopeViolation(
                "table", f"{what}: {self.point_names[p]} comes down to z = {pts[k, p, 2]:.4f} m{when} (sample {k}); "
                         f"it must stay at least {self._min_z[p]:.3f} m above the table top (z = 0)")
        if self._column_min_r is not None:
            r = np.hypot(pts[..., 0], pts[..., 1])
            low = pts[..., 2] < self._column_top_m + self._column_min_r - self.robot.base_column_radius_m
            short = np.where(low & ~np.isnan(self._column_min_r), self._column_min_r - r, -np.inf)
            if np.any(short > 0.0):
                k, p = np.unravel_index(int(np.argmax(short)), short.shape)
                when = f" at t = {times_s[k]:.4f} s" if times_s is not None else ""
                raise EnvelopeViolation(
                    "base", f"{what}: {self.point_names[p]} comes within {r[k, p]:.4f} m of the base axis{when} "
                            f"(sample {k}), at z = {pts[k, p, 2]:.4f} m; below {self._column_top_m:.3f} m it must "
                            f"stay at least {self._column_min_r[p]:.3f} m from it (the base column)")
        lo, hi = np.asarray(self.config.workspace_min_m), np.asarray(self.config.workspace_max_m)
        out = np.maximum(lo - pts, pts - hi)
        if np.any(out > 0.0):
            k, p, axis = np.unravel_index(int(np.argmax(out)), out.shape)
            when = f" at t = {times_s[k]:.4f} s" if times_s is not None else ""
            raise EnvelopeViolation(
                "workspace", f"{what}: {self.point_names[p]} reaches {'xyz'[axis]} = {pts[k, p, axis]:.4f} m{when} "
                             f"(sample {k}), outside the workspace box [{lo[axis]:.3f}, {hi[axis]:.3f}] m")


__all__ = ["EnvelopeConfig", "SafetyEnvelope"]
