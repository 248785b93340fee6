"""The grasp of the centred object from above: yaw from the image, approach, descend, close, lift, verify.

Top-down where the arm can; where it cannot, leaned about the closing axis by the least of the scenario's tilts
(`recovery.tilt_step_deg` up to `recovery.max_tilt_deg`, away from the base first, then towards it) that has every
pose: the pads still close on two vertical faces, and the wrist stays nearer the shoulder (far spots) or farther
from the base (spots near it).

The grasp yaw comes from the object's outline in the centred wrist image: `cv2.minAreaRect` of the tracker's mask
gives the direction of one edge; the fingers close along an edge direction (normal to a pair of faces), and of the
four such yaws (edge + k * 90 deg) the one nearest the gripper's current yaw is tried first. The gripper comes down
from `recovery.approach_height_m` above the grasp pose (grasp frame at `reachability.grasp_height_m`: the pads'
lowest point `recovery.grasp_clearance_m` above the table), closes with at most `recovery.grasp_force_n`, and lifts by
`recovery.lift_height_m`. Verification is the driver's: the fingers stalled on an object after the close and still
after the lift (`GripperState.holding`, the real gripper's "object detected"). A failed attempt opens the fingers,
goes back up and raises `GraspFailed`.

A wedge is not lifted. Pads closing on faces that lean (the prism lying on one of its long faces, closed across its
sloping face) squeeze the object down into the table, and the table pushes the gripper up by a large part of the grip
force; lifting then drags the object over the table (the execution monitor stops it on the external torque) or lets it
squirt out. Where the driver measures joint torques, the change of the contact wrench at the grasp frame over the
close (`devices.torque`, one pose, so the model's error cancels) tells it: an upward push above
`WEDGE_PUSH_FRACTION` of `recovery.grasp_force_n` opens the fingers, goes back up and closes along the other edge
direction (for a prism lying on a long face, across its two parallel end faces); if that one pushes too, the attempt
fails.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recovery.context import RecoveryContext, Sighting
from recovery.errors import GraspFailed, IKFailed, TargetUnreachable
from recovery.moves import first_solved
from recovery.reachability import grasp_height_m


@dataclass(frozen=True)
class GraspResult:
    """A verified grasp.

    Attributes:
        xyz_m: (3,) grasp-frame position of the grasp (m). yaw_rad: grasp yaw (closing axis heading, rad).
        width_m: pad gap when the fingers stalled (m).
        tilt_rad: lean of the approach axis from the vertical (rad, 0 = top-down).
    """

    xyz_m: np.ndarray
    yaw_rad: float
    width_m: float
    tilt_rad: float = 0.0


def edge_yaw_rad(sighting: Sighting, tracker, plane_z_m: float) -> float:
    """World yaw (rad, in [-pi/4, pi/4)) of the object's edges seen in the sighting's image (defined modulo pi/2).

    The largest contour of the tracker's mask is back-projected through the camera at capture onto the horizontal
    plane at `plane_z_m` (m; the object's rest height), and `cv2.minAreaRect` of that outline, in millimetres on the
    table, gives the direction of one edge. Working on the table rather than in the image keeps the direction right
    for a camera leaned away from the base, whose image of a square is not a rectangle.
    """
    import cv2

    mask = tracker.mask(sighting.frame.image_rgb)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return 0.0
    contour = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(float)
    on_table_mm = 1000.0 * sighting.frame.camera.ray_plane(contour, float(plane_z_m))[:, :2]
    (_, _), (_, _), angle_deg = cv2.minAreaRect(on_table_mm.astype(np.float32))
    yaw = float(np.radians(angle_deg))
    return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def candidate_yaws(edge_yaw: float, current_yaw: float) -> list[float]:
    """The two grasp yaws edge_yaw and edge_yaw + pi/2, the one nearer `current_yaw` (modulo pi: the gripper is
    symmetric, and the IK tries yaw + pi itself) first (rad)."""
    cands = [edge_yaw, edge_yaw + np.pi / 2]
    diff = [abs((c - current_yaw + np.pi / 2) % np.pi - np.pi / 2) for c in cands]
    return [float(cands[i]) for i in np.argsort(diff)]


def _across(yaw: float, xy: np.ndarray) -> float:
    """How nearly the closing axis at `yaw` lies across the direction from the base to `xy` (|sin|, 1 = across)."""
    r = float(np.hypot(*xy))
    if r < 1e-9:
        return 1.0
    return float(abs(np.cos(yaw) * xy[1] - np.sin(yaw) * xy[0]) / r)


DESCENT_MAX_DRIFT_M = 0.01
"""Largest horizontal distance (m) of the grasp frame from the vertical through the grasp point while it descends to
the object and lifts it. The IK answers of a chain are solved one from the other, but where the solver falls back to
another seed they lie on different branches, and the joint motion between them sweeps the fingers around (or into
the table next to) the object."""
WEDGE_PUSH_FRACTION = 0.25
"""Largest upward push of the close on the gripper, as a fraction of the grip force cap, before the grasp counts as a
wedge (see the module docstring). On the PyBullet rig (`recovery.grasp_force_n` 40 N; demo seeds 1000000-1000007
of `cube_30cm_ideal` and `prism_30cm_ideal`, ci seeds 1010000-1010015 of `prism_30cm_ideal`) closes on vertical
faces pushed up by at most 6.3 N, closes across the prism's sloping face by 14.4-81 N: 10 N lies between."""
PATH_CHECK_STRIDE = 10
"""Every this many samples of a planned descent or lift is checked for drift (1 ms samples)."""


def check_vertical_path(ctx: RecoveryContext, q_from: np.ndarray, q_to: np.ndarray, xy: np.ndarray, what: str) -> None:
    """Plan the motion from rest at `q_from` to `q_to` as the mover will (the envelope checks it) and check that the
    grasp frame stays within `DESCENT_MAX_DRIFT_M` of the vertical through `xy`.

    Raises:
        IKFailed: "keep_out" when the planned motion leaves the envelope or drifts (the next candidate is tried).
    """
    from devices.errors import EnvelopeViolation

    try:
        trajectory = ctx.mover.planner.plan(q_from, q_to)
        trajectory.check(ctx.driver.envelope)
    except EnvelopeViolation as exc:
        raise IKFailed("keep_out", f"the {what} from the chain's IK answers leaves the envelope ({exc})") from None
    path = ctx.kinematics.frame_positions_m(trajectory.positions_rad[::PATH_CHECK_STRIDE],
                                            ctx.driver.robot.grasp_frame)
    drift = float(np.max(np.hypot(path[:, 0] - xy[0], path[:, 1] - xy[1])))
    if drift > DESCENT_MAX_DRIFT_M:
        raise IKFailed("keep_out", f"the {what} would carry the grasp frame {100 * drift:.1f} cm away from the "
                                   f"vertical over the object (at most {100 * DESCENT_MAX_DRIFT_M:.0f} cm): its IK "
                                   "answers lie on different branches")


def _solve_grasp_poses(ctx: RecoveryContext, xy: np.ndarray, yaws: list[float]):
    """(yaw, tilt, z, q_pre, q_grasp, q_lift) for the least tilt, then the first yaw, with all three IK solutions
    and a descent and lift that stay over the object inside the envelope (`check_vertical_path`).

    Top-down first, each yaw in the given order; then each of the scenario's tilts, the yaw whose closing axis lies
    more nearly across the direction from the base first (its lean then points farther away from the base).
    """
    cfg = ctx.config
    q_now = ctx.driver.joint_state().positions_rad
    tilts = cfg.tilts_rad()
    candidates = []                                          # (tilt, grasp height, yaw), in the order tried
    for tilt in tilts:
        z = grasp_height_m(ctx.driver.robot, ctx.rest_height_m, cfg.grasp_clearance_m, tilt)
        order = yaws if tilt == 0.0 else sorted(yaws, key=lambda y: -_across(y, xy))
        candidates += [(tilt, z, yaw) for yaw in order]

    def solve(candidate, diagnose: bool):
        tilt, z, yaw = candidate
        chain = ctx.kinematics.solve_grasp_chain(xy, (z + cfg.approach_height_m, z, z + cfg.lift_height_m), yaw,
                                                 tilt, q_now, diagnose)
        check_vertical_path(ctx, chain[0], chain[1], xy, "descent")
        check_vertical_path(ctx, chain[1], chain[2], xy, "lift")
        return chain

    try:
        (tilt, z, yaw), (q_pre, q_grasp, q_lift) = first_solved(candidates, solve)
    except IKFailed as last:
        raise TargetUnreachable("out_of_reach", f"no grasp at ({xy[0]:.3f}, {xy[1]:.3f}) m for any of the yaws "
                                                f"{[round(float(np.degrees(y)), 1) for y in yaws]} deg leaning at "
                                                f"most {np.degrees(max(map(abs, tilts))):.0f} deg: {last}") from None
    return yaw, float(tilt), z, q_pre, q_grasp, q_lift


VERIFY_SAMPLES = 6
"""Gripper reads after the lift; the grasp is verified when any of them reports "object detected"."""
VERIFY_PERIOD_S = 0.05
"""Time between those reads (s): the fingers settle for a moment after the arm stops."""


def _settled_gripper_state(ctx: RecoveryContext):
    """The gripper state after the lift, read up to `VERIFY_SAMPLES` times `VERIFY_PERIOD_S` apart.

    "Object detected" needs the fingers stopped; right after a motion they may still creep for a moment. An object
    that slipped out lets the fingers close fully, which no read reports as holding.
    """
    state = ctx.driver.gripper_state()
    for _ in range(VERIFY_SAMPLES - 1):
        if state.holding:
            break
        ctx.driver.wait(VERIFY_PERIOD_S)
        state = ctx.driver.gripper_state()
    return state


def squeeze_push_n(ctx: RecoveryContext, before, after) -> float | None:
    """Upward force (N) that the close added on the grasp frame, from the measured joint states `before` and
    `after` it (the arm at rest at one pose), or None where the driver measures no joint torques."""
    if before.torques_nm is None or after.torques_nm is None:
        return None
    from devices.torque import estimator_for

    robot = ctx.driver.robot
    est = estimator_for(robot)
    ext = [est.external_nm(s.positions_rad, s.velocities_rad_s, np.zeros(7), s.torques_nm) for s in (before, after)]
    return float(est.contact_wrench(after.positions_rad, ext[1] - ext[0], robot.grasp_frame)[2])


def grasp_once(ctx: RecoveryContext, sighting: Sighting, attempt: int) -> GraspResult:
    """One grasp attempt on the centred object: along the first edge direction that has a pose, and along the other
    one if the first close squeezes a wedge (see the module docstring).

    Raises:
        TargetUnreachable: no top-down grasp pose at the object for either edge yaw (reason "out_of_reach").
        GraspFailed: the fingers closed on nothing, the object slipped during the lift, or both closing directions
            squeeze a wedge (or the second has no pose).
    """
    cfg = ctx.config
    xy = np.asarray(sighting.xy_m, dtype=float)
    edge = edge_yaw_rad(sighting, ctx.tracker, ctx.rest_height_m)
    yaws = candidate_yaws(edge, ctx.kinematics.grasp_yaw(ctx.driver.joint_state().positions_rad))
    poses = _solve_grasp_poses(ctx, xy, yaws)
    limit = WEDGE_PUSH_FRACTION * cfg.grasp_force_n
    for closing in (1, 2):
        yaw, tilt, z, q_pre, q_grasp, q_lift = poses
        ctx.log.emit("grasp", ctx.now_s, attempt=attempt, phase="approach", xyz_m=[xy[0], xy[1], z],
                     yaw_deg=float(np.degrees(yaw)), edge_yaw_deg=float(np.degrees(edge)),
                     tilt_deg=float(np.degrees(tilt)), closing=closing)
        ctx.driver.open_gripper()
        ctx.mover.move_to(q_pre, purpose="pre_grasp")
        ctx.mover.move_to(q_grasp, purpose="descend")
        before = ctx.driver.joint_state()
        state = ctx.driver.close_gripper(cfg.grasp_force_n)
        push = squeeze_push_n(ctx, before, ctx.driver.joint_state())
        ctx.log.emit("grasp", ctx.now_s, attempt=attempt, phase="closed", width_m=state.width_m,
                     holding=state.holding, push_n=push)
        if not state.holding:
            ctx.driver.open_gripper()
            ctx.mover.move_to(q_pre, purpose="retreat")
            raise GraspFailed(f"attempt {attempt}: the fingers closed to {1000 * state.width_m:.1f} mm without "
                              f"stalling on the object at ({xy[0]:.3f}, {xy[1]:.3f}) m")
        if push is None or push <= limit:
            break
        ctx.log.emit("grasp", ctx.now_s, attempt=attempt, phase="wedge", push_n=push, limit_n=limit)
        ctx.driver.open_gripper()
        ctx.mover.move_to(q_pre, purpose="retreat")
        message = (f"attempt {attempt}: closing at yaw {np.degrees(yaw):.1f} deg pushed the gripper up by "
                   f"{push:.1f} N (more than {limit:.1f} N): the pads squeeze a wedge")
        if closing == 2:
            raise GraspFailed(message + ", along both edge directions")
        other = [y for y in yaws if y != yaw] or [yaw + np.pi / 2]
        try:
            poses = _solve_grasp_poses(ctx, xy, other)
        except TargetUnreachable as exc:
            raise GraspFailed(message + f", and the other edge direction has no grasp pose ({exc})") from None
    ctx.mover.move_to(q_lift, purpose="lift")
    after = _settled_gripper_state(ctx)
    ctx.log.emit("verify", ctx.now_s, attempt=attempt, holding=after.holding, width_m=after.width_m,
                 lifted_m=cfg.lift_height_m)
    if not after.holding:
        ctx.driver.open_gripper()
        raise GraspFailed(f"attempt {attempt}: the object slipped out during the {100 * cfg.lift_height_m:.0f} cm "
                          f"lift (pad gap {1000 * after.width_m:.1f} mm, not stalled)")
    return GraspResult(np.array([xy[0], xy[1], z]), yaw, float(after.width_m), tilt)


__all__ = ["GraspResult", "WEDGE_PUSH_FRACTION", "edge_yaw_rad", "candidate_yaws", "squeeze_push_n", "grasp_once"]
