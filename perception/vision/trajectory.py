"""The paper's trajectory processing: observed (65) + post (70) = complete (135) points in the wrist camera's frame.

Inputs are per-frame pixel tracks, (T, 2) float (u, v) px with NaN rows where the object was missing, from the wrist and
the ceiling camera on the same frame clock (the simulator renders both cameras at every video frame, so frame t of one
track and frame t of the other are simultaneous; both tracks must have the same T).

- observed: the wrist track up to and including the last frame in which the wrist camera saw the object (after which
  it left the view for good); missing frames are dropped; the last 65 points are kept, and a shorter track is padded at
  the front with its first point.
- post: the ceiling track mapped into the wrist image frame with the table-plane calibration, from the first frame after
  that last wrist frame on (earlier frames overlap the observed part, which the wrist camera still saw, and are removed);
  missing frames are dropped; the first 70 points are kept, and a shorter track is padded at the end with its last point.
- complete = observed followed by post: (135, 2).

For the model the paper makes tracks relative, `traj[0] - traj` (note the sign: the first point minus every point), and
min-max normalises them per axis to [0, 1] with fixed ranges, x in [-1476, 1758] px and y in [-678, 1785] px (for its
640x480 wrist frames): `TrackNormalizer.paper()`; `TrackNormalizer.fit` derives the ranges from a training set instead.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from perception.errors import TrajectoryError
from perception.vision.calibration import apply_homography

OBSERVED_LEN = 65
POST_LEN = 70
COMPLETE_LEN = OBSERVED_LEN + POST_LEN

PAPER_FRAME_SIZE = (640, 480)
PAPER_X_RANGE_PX = (-1476.0, 1758.0)
PAPER_Y_RANGE_PX = (-678.0, 1785.0)

# --- exclusion reasons ---------------------------------------------------------------------------------------------
NOT_SEEN_BY_WRIST_CAMERA = "not_seen_by_wrist_camera"
NEVER_LEFT_WRIST_VIEW = "never_left_wrist_view"
LOST_BY_CEILING_CAMERA = "lost_by_ceiling_camera"
LEFT_TABLE = "left_table"
NOT_AT_REST = "not_at_rest"
HIT_ROBOT = "hit_robot"

EXCLUSION_REASONS: dict[str, str] = {
    NOT_SEEN_BY_WRIST_CAMERA: "the wrist track has no valid frame at all, so there is no observed trajectory",
    NEVER_LEFT_WRIST_VIEW: "the wrist camera still (or again) sees the object in the last frame of the recording: it "
                           "never left the wrist view for good, so there is nothing to recover",
    LOST_BY_CEILING_CAMERA: "the ceiling track's last frame is missing (the end point is not seen: out of the ceiling "
                            "view, hidden, or off the table), or it has no valid frame after the last wrist frame (no "
                            "post trajectory), or the post part has a run of more than `max_post_gap_frames` missing "
                            "frames",
    LEFT_TABLE: "simulator flag: the object ended off the table top (fell off)",
    NOT_AT_REST: "simulator flag, or when absent the ceiling track: the object was still moving at the end of the "
                 "recording (did not stop within 3 s)",
    HIT_ROBOT: "simulator flag: the object touched the robot after the release (bounced back into the arm)",
}


def _check_track(track: Any, name: str) -> np.ndarray:
    arr = np.asarray(track, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise TrajectoryError(f"{name}: expected a (T, 2) pixel track, got shape {np.shape(track)}")
    return arr


def valid_frames(track: np.ndarray) -> np.ndarray:
    """(T,) bool: the frames of a (T, 2) track where both coordinates are finite."""
    arr = _check_track(track, "track")
    return np.isfinite(arr).all(axis=1)


def last_wrist_frame(wrist_track: np.ndarray) -> int | None:
    """Index of the last frame in which the wrist camera saw the object, or None when it never did."""
    idx = np.flatnonzero(valid_frames(wrist_track))
    return int(idx[-1]) if len(idx) else None


def keep_last(points: np.ndarray, length: int) -> np.ndarray:
    """The last `length` rows of (N >= 1, 2) `points`; fewer are padded at the front with the first row."""
    pts = _check_track(points, "points")
    if len(pts) == 0:
        raise TrajectoryError("points: cannot pad an empty track")
    if len(pts) >= length:
        return pts[len(pts) - length:].copy()
    return np.concatenate([np.repeat(pts[:1], length - len(pts), axis=0), pts])


def keep_first(points: np.ndarray, length: int) -> np.ndarray:
    """The first `length` rows of (N >= 1, 2) `points`; fewer are padded at the end with the last row."""
    pts = _check_track(points, "points")
    if len(pts) == 0:
        raise TrajectoryError("points: cannot pad an empty track")
    if len(pts) >= length:
        return pts[:length].copy()
    return np.concatenate([pts, np.repeat(pts[-1:], length - len(pts), axis=0)])


def observed_trajectory(wrist_track: np.ndarray, length: int = OBSERVED_LEN) -> np.ndarray:
    """(length, 2) observed trajectory (wrist px) from a (T, 2) wrist track with NaN rows for missing frames.

    Raises:
        TrajectoryError: the track has no valid frame.
    """
    arr = _check_track(wrist_track, "wrist_track")
    ok = valid_frames(arr)
    if not ok.any():
        raise TrajectoryError(f"wrist_track: none of its {len(arr)} frames holds a detection; no observed trajectory")
    return keep_last(arr[ok], length)


def post_trajectory(ceiling_track_wrist_px: np.ndarray, last_wrist: int, length: int = POST_LEN) -> np.ndarray:
    """(length, 2) post trajectory (wrist px) from the ceiling track already mapped into the wrist frame.

    Args:
        ceiling_track_wrist_px: (T, 2) mapped ceiling track, NaN rows for missing frames.
        last_wrist: index of the last frame the wrist camera saw the object; this frame and all earlier ones overlap
            the observed trajectory and are removed.

    Raises:
        TrajectoryError: no valid frame after `last_wrist`.
    """
    arr = _check_track(ceiling_track_wrist_px, "ceiling_track")
    after = arr[last_wrist + 1:]
    after = after[valid_frames(after)]
    if len(after) == 0:
        raise TrajectoryError(f"ceiling_track: no detection after frame {last_wrist} (the last wrist frame) among "
                              f"{len(arr)} frames; no post trajectory")
    return keep_first(after, length)


def _map_ceiling(ceiling_track: np.ndarray, mapping: Any) -> np.ndarray:
    if hasattr(mapping, "ceiling_to_wrist"):
        return np.asarray(mapping.ceiling_to_wrist(ceiling_track), dtype=float)
    H = np.asarray(mapping, dtype=float)
    if H.shape != (3, 3):
        raise TrajectoryError(f"mapping: expected a TablePlaneMapping or a (3, 3) homography, got {type(mapping).__name__}"
                              f" of shape {H.shape}")
    return apply_homography(H, ceiling_track)


@dataclass(frozen=True)
class DropTrajectory:
    """One drop's trajectories in the wrist camera's pixel frame (absolute px, not yet relative).

    Attributes:
        observed: (65, 2) observed trajectory.
        post: (70, 2) post trajectory.
        complete: (135, 2) observed followed by post.
        last_wrist_frame: index of the last frame the wrist camera saw the object.
        n_observed, n_post: valid points available before trimming or padding.
    """

    observed: np.ndarray
    post: np.ndarray
    complete: np.ndarray
    last_wrist_frame: int
    n_observed: int
    n_post: int


def build_trajectory(wrist_track: np.ndarray, ceiling_track: np.ndarray, mapping: Any,
                     observed_len: int = OBSERVED_LEN, post_len: int = POST_LEN) -> DropTrajectory:
    """Observed, post and complete trajectories from two synchronised (T, 2) tracks (NaN = missing).

    Args:
        wrist_track: (T, 2) wrist-camera track (px).
        ceiling_track: (T, 2) ceiling-camera track (ceiling px), same frame clock as `wrist_track`.
        mapping: a `perception.vision.calibration.TablePlaneMapping` (anything with `ceiling_to_wrist`) or a (3, 3)
            ceiling -> wrist homography, at the tracks' resolutions.

    Raises:
        TrajectoryError: shapes differ, or there is no observed or no post point (check `exclusion_reasons` first).
    """
    w = _check_track(wrist_track, "wrist_track")
    c = _check_track(ceiling_track, "ceiling_track")
    if len(w) != len(c):
        raise TrajectoryError(f"wrist_track has {len(w)} frames but ceiling_track has {len(c)}; they must share the "
                              f"frame clock")
    last = last_wrist_frame(w)
    if last is None:
        raise TrajectoryError(f"wrist_track: none of its {len(w)} frames holds a detection; no observed trajectory")
    mapped = _map_ceiling(c, mapping)
    observed = observed_trajectory(w[:last + 1], observed_len)
    post = post_trajectory(mapped, last, post_len)
    n_obs = int(valid_frames(w[:last + 1]).sum())
    n_post = int(valid_frames(mapped[last + 1:]).sum())
    return DropTrajectory(observed, post, np.concatenate([observed, post]), last, n_obs, n_post)


def make_relative(traj: np.ndarray) -> np.ndarray:
    """The paper's relative track `traj[0] - traj` for (T, 2) or batched (B, T, 2) tracks (first point minus each)."""
    arr = np.asarray(traj, dtype=float)
    if arr.ndim not in (2, 3) or arr.shape[-1] != 2:
        raise TrajectoryError(f"traj: expected (T, 2) or (B, T, 2), got shape {arr.shape}")
    return arr[..., :1, :] - arr


def from_relative(rel: np.ndarray, origin_px: np.ndarray) -> np.ndarray:
    """Invert `make_relative`: absolute px `origin - rel` for (T, 2) or (B, T, 2) with origins (2,) or (B, 2)."""
    r = np.asarray(rel, dtype=float)
    o = np.asarray(origin_px, dtype=float)
    if r.ndim == 3 and o.ndim == 2:
        o = o[:, None, :]
    return o - r


@dataclass(frozen=True)
class TrackNormalizer:
    """Per-axis min-max scaling of relative tracks to [0, 1].

    Attributes:
        x_range_px, y_range_px: (lo, hi) of each axis (px, relative tracks).
    """

    x_range_px: tuple[float, float]
    y_range_px: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("x_range_px", "y_range_px"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise TrajectoryError(f"{name}: expected finite (lo, hi) with hi > lo, got ({lo}, {hi})")

    @classmethod
    def paper(cls, frame_width_px: int = PAPER_FRAME_SIZE[0]) -> "TrackNormalizer":
        """The paper's fixed ranges, rescaled from its 640 px wide wrist frames to `frame_width_px`."""
        s = frame_width_px / PAPER_FRAME_SIZE[0]
        return cls((PAPER_X_RANGE_PX[0] * s, PAPER_X_RANGE_PX[1] * s), (PAPER_Y_RANGE_PX[0] * s, PAPER_Y_RANGE_PX[1] * s))

    @classmethod
    def fit(cls, trajectories: Any) -> "TrackNormalizer":
        """Per-axis min and max over a training set of relative tracks, (N, T, 2) or a list of (T_i, 2); NaNs ignored.

        An axis without spread gets a span of 1 px around its value, so `transform` stays finite.

        Raises:
            TrajectoryError: wrong shapes, or no finite value on an axis.
        """
        if isinstance(trajectories, np.ndarray):
            if trajectories.ndim != 3 or trajectories.shape[-1] != 2:
                raise TrajectoryError(f"trajectories: expected (N, T, 2), got shape {trajectories.shape}")
            flat = trajectories.reshape(-1, 2).astype(float)
        else:
            parts = [_check_track(t, f"trajectories[{i}]") for i, t in enumerate(trajectories)]
            if not parts:
                raise TrajectoryError("trajectories: cannot fit a normaliser to an empty set")
            flat = np.concatenate(parts)
        ranges = []
        for axis, name in enumerate("xy"):
            col = flat[:, axis]
            col = col[np.isfinite(col)]
            if len(col) == 0:
                raise TrajectoryError(f"trajectories: no finite {name} value to fit a normaliser to")
            lo, hi = float(col.min()), float(col.max())
            if hi <= lo:
                lo, hi = lo - 0.5, hi + 0.5
            ranges.append((lo, hi))
        return cls(ranges[0], ranges[1])

    @property
    def _lo(self) -> np.ndarray:
        return np.array([self.x_range_px[0], self.y_range_px[0]])

    @property
    def _span(self) -> np.ndarray:
        return np.array([self.x_range_px[1] - self.x_range_px[0], self.y_range_px[1] - self.y_range_px[0]])

    def transform(self, rel: np.ndarray) -> np.ndarray:
        """Relative tracks (..., 2) px -> normalised (..., 2), [0, 1] inside the ranges."""
        arr = np.asarray(rel, dtype=float)
        if arr.shape[-1:] != (2,):
            raise TrajectoryError(f"rel: expected (..., 2), got shape {arr.shape}")
        return (arr - self._lo) / self._span

    def inverse_transform(self, norm: np.ndarray) -> np.ndarray:
        """Normalised (..., 2) -> relative tracks (..., 2) px."""
        arr = np.asarray(norm, dtype=float)
        if arr.shape[-1:] != (2,):
            raise TrajectoryError(f"norm: expected (..., 2), got shape {arr.shape}")
        return arr * self._span + self._lo

    def to_dict(self) -> dict:
        """Plain (JSON/YAML-ready) form."""
        return {"x_range_px": list(self.x_range_px), "y_range_px": list(self.y_range_px)}

    @classmethod
    def from_dict(cls, data: dict) -> "TrackNormalizer":
        """Inverse of `to_dict`.

        Raises:
            TrajectoryError: a key is missing or a range is not (lo, hi) with hi > lo.
        """
        try:
            x, y = data["x_range_px"], data["y_range_px"]
        except (KeyError, TypeError):
            raise TrajectoryError(f"normaliser: expected a mapping with keys x_range_px, y_range_px, got {data!r}") \
                from None
        if len(x) != 2 or len(y) != 2:
            raise TrajectoryError(f"normaliser: ranges must be [lo, hi], got x {x!r}, y {y!r}")
        return cls((float(x[0]), float(x[1])), (float(y[0]), float(y[1])))


def exclusion_reasons(wrist_track: np.ndarray, ceiling_track: np.ndarray, *, left_table: bool = False,
                      at_rest: bool | None = None, hit_robot: bool = False, max_post_gap_frames: int | None = 15,
                      rest_frames: int = 10, rest_tol_px: float = 2.0) -> tuple[str, ...]:
    """Why a drop is excluded from the data set; an empty tuple keeps it. See `EXCLUSION_REASONS` for each reason.

    Args:
        wrist_track, ceiling_track: (T, 2) synchronised tracks (px), NaN = missing. The ceiling track may be in
            ceiling or wrist px (only its missing frames and, for the rest test, its motion are used).
        left_table, hit_robot: simulator flags.
        at_rest: simulator flag; None infers it from the ceiling track: at rest when its last `rest_frames` frames are
            all valid and lie within `rest_tol_px` of their final point (unknown, so not flagged, when some are
            missing: `lost_by_ceiling_camera` then covers it).
        max_post_gap_frames: the longest run of missing ceiling frames allowed in the post part (from the frame after
            the last wrist frame to the end); None disables the gap test.

    Returns:
        Reasons in the order of `EXCLUSION_REASONS`.
    """
    w = _check_track(wrist_track, "wrist_track")
    c = _check_track(ceiling_track, "ceiling_track")
    if len(w) != len(c):
        raise TrajectoryError(f"wrist_track has {len(w)} frames but ceiling_track has {len(c)}; they must share the "
                              f"frame clock")
    reasons: set[str] = set()
    w_ok = valid_frames(w)
    c_ok = valid_frames(c)
    last = last_wrist_frame(w)
    if last is None:
        reasons.add(NOT_SEEN_BY_WRIST_CAMERA)
    elif w_ok[-1]:
        reasons.add(NEVER_LEFT_WRIST_VIEW)
    has_post = last is not None and not w_ok[-1]  # a post part is defined only after the object left the wrist view
    post_ok = c_ok[last + 1:] if has_post else c_ok[:0]
    # A post part always holds the last frame, so "no valid post frame" is covered by the last-frame test.
    if len(c_ok) == 0 or not c_ok[-1]:
        reasons.add(LOST_BY_CEILING_CAMERA)
    elif has_post and max_post_gap_frames is not None:
        gap = run = 0
        for ok in post_ok:
            run = 0 if ok else run + 1
            gap = max(gap, run)
        if gap > max_post_gap_frames:
            reasons.add(LOST_BY_CEILING_CAMERA)
    if left_table:
        reasons.add(LEFT_TABLE)
    if at_rest is None:
        tail = c[-rest_frames:] if rest_frames > 0 else c[-1:]
        if len(tail) and np.isfinite(tail).all():
            if np.linalg.norm(tail - tail[-1], axis=1).max() > rest_tol_px:
                reasons.add(NOT_AT_REST)
    elif not at_rest:
        reasons.add(NOT_AT_REST)
    if hit_robot:
        reasons.add(HIT_ROBOT)
    return tuple(r for r in EXCLUSION_REASONS if r in reasons)


def end_point_px(complete: np.ndarray) -> np.ndarray:
    """(2,) end point (wrist px): the last row of an absolute (T, 2) complete trajectory."""
    arr = _check_track(complete, "complete")
    if len(arr) == 0:
        raise TrajectoryError("complete: empty trajectory has no end point")
    return arr[-1].copy()


def pixels_to_table_xy(uv: np.ndarray, H_px_from_table: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 2) world xy (m) on a plane, with that plane's (3, 3) world-xy -> pixel homography."""
    pts = _check_track(np.atleast_2d(uv), "uv")
    return apply_homography(np.linalg.inv(np.asarray(H_px_from_table, dtype=float)), pts)


def end_point_world(complete: np.ndarray, wrist_camera: Any, plane_z_m: float = 0.0) -> np.ndarray:
    """(2,) world xy (m) of the end point, back-projected with the wrist camera's homography of plane z = plane_z_m.

    `wrist_camera` is the `rig.cameras.PinholeCamera` at the release pose and the track's resolution. The tracked
    point is the silhouette centre of an object whose centre lies above the table: pass its centre height (0.015 m
    for the 3 cm cube at rest) to remove most of the parallax that the table plane (0.0) leaves.
    """
    return pixels_to_table_xy(end_point_px(complete)[None], wrist_camera.table_homography(plane_z_m))[0]
