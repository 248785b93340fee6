"""Finding the object in the wrist image and centring the camera over it.

`find_object` is the bounded search (every look straight down where the arm can, else leaning):
the first look from `recovery.view_height_m` over the predicted spot; when the
object is not in that image, a higher look (`recovery.search_height_m`, a wider view) over the same spot, then a
ring of `recovery.search_ring_points` higher looks `recovery.search_ring_radius_m` around it (spots off the table or
with no view pose are skipped). It raises `ObjectNotFound` when none of those images shows the object.

`recentre` is the visual servo: each wrist detection is back-projected through the camera's pose at capture onto the
object's rest plane, the camera moves to look at that point from the view height (straight down, or leaning where
the arm cannot look straight down), and it looks again, until the detection lies within
`recovery.servo_tolerance_px` of the principal point (and not on the border) or `recovery.servo_max_iterations`
moves are spent. Before each move the estimated object position is checked like
any target (`recovery.reachability`): an object seen off the table or out of reach raises `TargetUnreachable`.
"""
from __future__ import annotations

import numpy as np

from recovery.context import RecoveryContext, Sighting
from recovery.errors import IKFailed, ObjectNotFound, TargetUnreachable
from recovery.reachability import check_spot, table_edge_distance_m


def ring_spots(centre_xy_m, radius_m: float, count: int) -> np.ndarray:
    """(count, 2) spots evenly spaced on a circle around `centre_xy_m`, the first on the side towards the base."""
    c = np.asarray(centre_xy_m, dtype=float)
    if count <= 0:
        return np.zeros((0, 2))
    start = float(np.arctan2(-c[1], -c[0])) if np.hypot(*c) > 1e-9 else 0.0
    angles = start + 2.0 * np.pi * np.arange(count) / count
    return c + radius_m * np.column_stack([np.cos(angles), np.sin(angles)])


def look_from(ctx: RecoveryContext, xy_m, height_m: float, purpose: str) -> Sighting | None:
    """Move the camera to look at `xy_m` from `height_m` away, then look: straight down, or leaning by the first
    of the scenario's tilts that has a view pose.

    Raises:
        IKFailed: no view pose there. EnvelopeViolation / DriverError: from the motion.
    """
    q, _ = ctx.kinematics.solve_view_tilts(np.asarray(xy_m, dtype=float), height_m, ctx.config.tilts_rad(),
                                           current_q=ctx.driver.joint_state().positions_rad)
    ctx.mover.move_to(q, purpose=purpose)
    return ctx.look(purpose)


def find_object(ctx: RecoveryContext, predicted_xy_m) -> tuple[Sighting, bool]:
    """The bounded search around the predicted spot.

    Looks, in order: from `view_height_m` over the spot (the first look); from `search_height_m` over it; from
    `search_height_m` over each of `search_ring_points` spots on a ring of `search_ring_radius_m` around it (from
    `view_height_m` where the higher view pose is out of reach). Spots off the table's outline, and spots with no
    view pose at either height, are skipped.

    Args:
        predicted_xy_m: (2,) where to look first (m); already checked by `recovery.reachability`.

    Returns:
        (the first sighting, whether it came from the first look).

    Raises:
        ObjectNotFound: no look of the search showed the object.
    """
    cfg = ctx.config
    centre = np.asarray(predicted_xy_m, dtype=float)
    seen = look_from(ctx, centre, cfg.view_height_m, "first_look")
    if seen is not None:
        return seen, True
    high = max(cfg.search_height_m, cfg.view_height_m)
    plan: list[tuple[np.ndarray, str]] = []
    if high > cfg.view_height_m + 1e-9:
        plan.append((centre, "search_high"))
    for i, spot in enumerate(ring_spots(centre, cfg.search_ring_radius_m, cfg.search_ring_points)):
        plan.append((spot, f"search_ring_{i}"))
    skipped = []
    for spot, purpose in plan:
        if table_edge_distance_m(ctx.table, spot) < 0.0:
            skipped.append(purpose)
            continue
        seen = None
        for height in dict.fromkeys((high, cfg.view_height_m)):
            try:
                seen = look_from(ctx, spot, height, purpose)
                break
            except IKFailed:
                continue
        else:
            skipped.append(purpose)
            continue
        if seen is not None:
            return seen, False
    raise ObjectNotFound(f"the object is not in any of the {ctx.looks} wrist images of the search around "
                         f"({centre[0]:.3f}, {centre[1]:.3f}) m (first look from {cfg.view_height_m:.2f} m, then "
                         f"from {high:.2f} m over it and {cfg.search_ring_points} spots {cfg.search_ring_radius_m:.2f}"
                         f" m around it; skipped as off the table or unreachable: {', '.join(skipped) or 'none'})")


def centred(ctx: RecoveryContext, sighting: Sighting) -> bool:
    """The sighting is within the servo tolerance of the principal point, not on the border, and the camera is the
    view height away from the table point under the object (straight down: at the view height)."""
    cam = sighting.frame.camera.T_world_cam[:3, 3]
    distance = float(np.linalg.norm(cam - np.array([sighting.xy_m[0], sighting.xy_m[1], 0.0])))
    return (sighting.offset_px <= ctx.config.servo_tolerance_px and not sighting.detection.touches_border
            and abs(distance - ctx.config.view_height_m) < 0.02)


def recentre(ctx: RecoveryContext, sighting: Sighting) -> Sighting:
    """Servo the camera until the object is centred in the wrist image (see the module docstring).

    Every sighting's position is checked by `recovery.reachability` first, the centred one included.

    Returns:
        the last sighting (centred, or the best after `servo_max_iterations` moves).

    Raises:
        ObjectNotFound: the object vanished from the image during the servo.
        TargetUnreachable: the object's estimated position fails the reachability check.
    """
    cfg = ctx.config
    current = sighting
    for i in range(cfg.servo_max_iterations):
        check = check_spot(current.xy_m, ctx.kinematics, ctx.table, cfg, ctx.rest_height_m,
                           current_q=ctx.driver.joint_state().positions_rad)
        done = centred(ctx, current)
        ctx.log.emit("recentre", current.frame.time_s, iteration=i, centred=done, offset_px=current.offset_px,
                     object_xy_m=current.xy_m, reachable=check.ok, reason=check.reason)
        if not check.ok:
            raise TargetUnreachable(check.reason, f"the object seen at ({current.xy_m[0]:.3f}, "
                                                  f"{current.xy_m[1]:.3f}) m: {check.message}")
        if done:
            return current
        ctx.mover.move_to(check.view_q, purpose="recentre")
        nxt = ctx.look("recentre")
        if nxt is None:
            raise ObjectNotFound(f"the object left the wrist image while re-centring over ({current.xy_m[0]:.3f}, "
                                 f"{current.xy_m[1]:.3f}) m (iteration {i + 1})")
        current = nxt
    ctx.log.emit("recentre", current.frame.time_s, iteration=cfg.servo_max_iterations, centred=centred(ctx, current),
                 offset_px=current.offset_px, object_xy_m=current.xy_m)
    return current


__all__ = ["ring_spots", "look_from", "find_object", "centred", "recentre"]
