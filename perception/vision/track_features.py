"""Features of an observed wrist track (65, 2) px: how many points are real, end-of-track velocity by least squares.

The observed track is front-padded with its first point when the wrist camera saw fewer than 65 frames
(docs/dataset_format.md), so the real points are the last `n_real` rows; a velocity is fitted over the last `k` of
them (k = 2: the difference of the last two points, as the paper's linear extrapolation does).
"""
from __future__ import annotations

import numpy as np

from perception.data.observation import check_observed


def n_real_points(observed_px: np.ndarray) -> int:
    """Points of a (65, 2) observed track that are not front padding (>= 1): 65 minus the repeats of row 0 at the front.

    A real track whose first frames are exactly identical (a static object) is counted as padding too: the
    velocity of such points is zero either way.
    """
    t = check_observed(observed_px)
    same = np.all(t == t[0], axis=1)
    lead = int(np.argmin(same)) if not same.all() else len(t)
    return max(1, len(t) - lead + 1)


def end_velocity(points: np.ndarray, k: int = 2, n_real: int | None = None) -> np.ndarray:
    """(2,) velocity per frame (units of `points` per frame) at the end of a (T, 2) track.

    Least-squares slope of the last min(k, n_real) points against the frame index (k = 2: last minus previous
    point); zero when only one point is real.
    """
    pts = np.asarray(points, dtype=float)
    n = len(pts) if n_real is None else int(n_real)
    m = max(1, min(int(k), n, len(pts)))
    if m < 2:
        return np.zeros(2)
    seg = pts[-m:]
    t = np.arange(m, dtype=float) - (m - 1) / 2.0
    return (t[:, None] * (seg - seg.mean(axis=0))).sum(axis=0) / (t * t).sum()
