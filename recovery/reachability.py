"""Before the arm moves: is a target spot a place the recovery may go, and if not, why.

A spot (world xy on the table, m) passes when, in this order:

1. it is finite and lies on the table, at least `recovery.table_edge_margin_m` inside its outline (`off_table`);
2. it lies outside the base keep-out disc of radius `recovery.base_keepout_radius_m` (`base_keepout`);
3. the arm can look at it and grasp it (`out_of_reach`): the wrist camera looking at it from
   `recovery.view_height_m` away, the gripper at the approach height above it and at the grasp height, each with
   an IK solution inside the joint limits with their margins; and the same three poses
   `recovery.reach_margin_m` further out from the base, so the arm never has to work at full stretch (singular).
   Each pose is tried straight down first, then leaned away from and towards the base by the scenario's tilts
   (`recovery.tilt_step_deg` up to `recovery.max_tilt_deg`); a leaned grasp checked here closes across the direction
   from the base (the object's edges are not known yet: `recovery.grasp` tries the real yaws).

`check_spot` returns a `SpotCheck`; `require_spot` raises `TargetUnreachable` with the reason. The arm-specific part
(the IK) comes from the robot description through `recovery.moves.Kinematics`; nothing here is Gen3-specific.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recovery.errors import IKFailed, TargetUnreachable
from recovery.moves import first_solved

OFF_TABLE = "off_table"
BASE_KEEPOUT = "base_keepout"
OUT_OF_REACH = "out_of_reach"
REASONS = (OFF_TABLE, BASE_KEEPOUT, OUT_OF_REACH)
"""The reasons a spot fails, in the order they are checked."""


@dataclass(frozen=True)
class SpotCheck:
    """The verdict on one spot.

    Attributes:
        xy_m: (2,) the spot (m).
        ok: the spot passed every check.
        reason: "" when ok, else one of `REASONS`.
        message: a readable explanation naming the values.
        view_q: (7,) IK solution of the view pose over the spot (rad), when it was computed.
        view_tilt_rad, grasp_tilt_rad: the least lean from the vertical (rad) with a view pose / a grasp there.
    """

    xy_m: np.ndarray
    ok: bool
    reason: str = ""
    message: str = ""
    view_q: np.ndarray | None = None
    view_tilt_rad: float = 0.0
    grasp_tilt_rad: float = 0.0


def table_edge_distance_m(table, xy_m) -> float:
    """Signed distance (m) from `xy_m` to the nearest edge of the table outline: positive inside, negative outside."""
    cx, cy = table.center_xy_m
    hx, hy = table.size_m[0] / 2.0, table.size_m[1] / 2.0
    return float(min(hx - abs(xy_m[0] - cx), hy - abs(xy_m[1] - cy)))


def grasp_height_m(robot, rest_height_m: float, clearance_m: float, tilt_rad: float = 0.0) -> float:
    """Height of the grasp frame above the table for a grasp from above (m), top-down or leaned by `tilt_rad` about
    the closing axis.

    The grasp frame sits midway along the pads; the pads' lowest corner (half their length along the approach axis
    and half their width across it, turned by the tilt) stays `clearance_m` above the table, and the frame is no
    lower than the object's centre (`rest_height_m`), so the pads close on the object's sides.
    """
    width, _, length = robot.pad_size_m
    depth = 0.5 * length * np.cos(tilt_rad) + 0.5 * width * abs(np.sin(tilt_rad))
    return float(max(rest_height_m, depth + clearance_m))


def check_geometry(xy_m, table, config) -> SpotCheck | None:
    """Checks 1 and 2 (table and base keep-out); None when both pass, else the failing `SpotCheck`."""
    xy = np.asarray(xy_m, dtype=float).reshape(-1)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        return SpotCheck(np.full(2, np.nan), False, OFF_TABLE, f"spot {xy_m!r} is not 2 finite numbers (m)")
    edge = table_edge_distance_m(table, xy)
    if edge < config.table_edge_margin_m:
        where = "off the table" if edge < 0 else f"{100 * edge:.1f} cm from the table edge"
        return SpotCheck(xy, False, OFF_TABLE,
                         f"spot ({xy[0]:.3f}, {xy[1]:.3f}) m is {where}; targets must lie at least "
                         f"{100 * config.table_edge_margin_m:.1f} cm inside the table outline")
    r = float(np.hypot(*xy))
    if r < config.base_keepout_radius_m:
        return SpotCheck(xy, False, BASE_KEEPOUT,
                         f"spot ({xy[0]:.3f}, {xy[1]:.3f}) m is {100 * r:.1f} cm from the base axis, inside the "
                         f"{100 * config.base_keepout_radius_m:.1f} cm keep-out")
    return None


def check_spot(xy_m, kinematics, table, config, rest_height_m: float, current_q=None) -> SpotCheck:
    """Whether the recovery may go to `xy_m` (see the module docstring).

    Args:
        xy_m: (2,) the spot, world xy (m).
        kinematics: a `recovery.moves.Kinematics` (IK of the view and grasp poses).
        table: the scenario's table section (its outline is configuration the robot knows).
        config: the scenario's recovery section.
        rest_height_m: the object's centre height at rest (m).
        current_q: (7,) joints to start the IK from (rad), or None.
    """
    bad = check_geometry(xy_m, table, config)
    if bad is not None:
        return bad
    xy = np.asarray(xy_m, dtype=float).reshape(2)
    r = float(np.hypot(*xy))
    tilts = config.tilts_rad()
    outward = xy / r
    view_q, view_tilt, grasp_tilt = None, 0.0, 0.0
    for extra in (0.0, config.reach_margin_m):
        p = xy + extra * outward
        try:
            q, tilt = kinematics.solve_view_tilts(p, config.view_height_m, tilts, current_q=current_q)
            if extra == 0.0:
                view_q, view_tilt = q, tilt
            tilt = _grasp_tilt(kinematics, p, tilts, rest_height_m, config, q)
            if extra == 0.0:
                grasp_tilt = tilt
        except IKFailed as exc:
            what = "the spot" if extra == 0.0 else f"{100 * extra:.0f} cm beyond the spot (the reach margin)"
            return SpotCheck(xy, False, OUT_OF_REACH,
                             f"spot ({xy[0]:.3f}, {xy[1]:.3f}) m, {100 * r:.1f} cm from the base, is out of reach: "
                             f"no view or grasp pose at {what} leaning at most {np.degrees(max(map(abs, tilts))):.0f} deg "
                             f"({exc})")
    return SpotCheck(xy, True, "", f"spot ({xy[0]:.3f}, {xy[1]:.3f}) m is reachable", view_q, view_tilt, grasp_tilt)


def _grasp_tilt(kinematics, p: np.ndarray, tilts, rest_height_m: float, config, current_q) -> float:
    """The least of `tilts` (rad) with a grasp at `p` and its approach pose above (closing axis free when
    top-down, normal to the direction from the base when leaned).

    Raises:
        IKFailed: none has both poses (the most tilted one's failure).
    """
    def solve(tilt: float, diagnose: bool):
        z = grasp_height_m(kinematics.robot, rest_height_m, config.grasp_clearance_m, tilt)
        return kinematics.solve_grasp_chain(p, (z + config.approach_height_m, z), None, tilt, current_q, diagnose)

    tilt, _ = first_solved(list(tilts), solve)
    return float(tilt)


def require_spot(xy_m, kinematics, table, config, rest_height_m: float, current_q=None) -> SpotCheck:
    """`check_spot`, raising `TargetUnreachable` (with the reason) when the spot fails."""
    check = check_spot(xy_m, kinematics, table, config, rest_height_m, current_q)
    if not check.ok:
        raise TargetUnreachable(check.reason, check.message)
    return check


__all__ = ["OFF_TABLE", "BASE_KEEPOUT", "OUT_OF_REACH", "REASONS", "SpotCheck", "check_spot", "require_spot",
           "check_geometry", "table_edge_distance_m", "grasp_height_m"]
