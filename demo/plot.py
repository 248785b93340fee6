"""The top-down plot of a run: table, base keep-out, and per trial the true path, the predicted path and end points."""
from __future__ import annotations

from pathlib import Path

import numpy as np

OUTCOME_COLOURS = {"grasped": "tab:green", "asked_for_help": "tab:orange", "missed": "tab:red"}


def plot_topdown(path, scenario, results, title: str = "") -> Path:
    """Write a PNG of the run seen from above (world xy, m).

    Per trial: the object's true path during the drop (solid, coloured by outcome), the predicted trajectory mapped
    to the table (dashed) when the predictor gives one, the predicted end (x) and the true end (o), joined by a thin
    line (the end error). Also the table outline, the base keep-out circle and the release point. The view is
    zoomed to the paths, the ends and the release point (`view_limits`), not to the whole table.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6.5))
    t = scenario.table
    cx, cy = t.center_xy_m
    hx, hy = t.size_m[0] / 2, t.size_m[1] / 2
    ax.add_patch(plt.Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, fill=True, color="#e9dcc8", zorder=0))
    ax.add_patch(plt.Circle((0, 0), scenario.recovery.base_keepout_radius_m, fill=False, ls=":", color="grey"))
    ax.plot([0], [0], "ks", ms=6, label="base")
    rx, ry = scenario.release.xy_m
    ax.plot([rx], [ry], "k*", ms=11, label="release point")
    for r in results:
        colour = OUTCOME_COLOURS.get(r.outcome, "black")
        if r.true_path_xy_m is not None:
            ax.plot(r.true_path_xy_m[:, 0], r.true_path_xy_m[:, 1], "-", color=colour, lw=0.8, alpha=0.7)
        if r.predicted_path_xy_m is not None:
            ax.plot(r.predicted_path_xy_m[:, 0], r.predicted_path_xy_m[:, 1], "--", color="tab:blue", lw=0.6,
                    alpha=0.6)
        p, e = np.asarray(r.predicted_end_xy_m), np.asarray(r.true_end_xy_m)
        ax.plot([p[0], e[0]], [p[1], e[1]], "-", color="grey", lw=0.5)
        ax.plot(p[0], p[1], "x", color="tab:blue", ms=5)
        ax.plot(e[0], e[1], "o", mfc="none", color=colour, ms=5)
    for name, colour in OUTCOME_COLOURS.items():
        ax.plot([], [], "-o", color=colour, mfc="none", label=f"true path / end: {name}")
    ax.plot([], [], "x--", color="tab:blue", label="predicted path / end")
    ax.set_aspect("equal")
    (x0, x1), (y0, y1) = view_limits(results, (rx, ry))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.set_title(title or f"{scenario.name}: {len(results)} trials")
    ax.legend(loc="best", fontsize=7, framealpha=0.8)
    path = Path(path)
    from rig.files import atomic_output

    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


def view_limits(results, release_xy, margin_m: float = 0.05, min_span_m: float = 0.25):
    """((x0, x1), (y0, y1)) world limits (m) around every trial's paths and ends and the release point, with
    `margin_m` on each side and at least `min_span_m` across."""
    pts = [np.asarray(release_xy, dtype=float).reshape(1, 2)]
    for r in results:
        for a in (r.true_path_xy_m, r.predicted_path_xy_m, r.predicted_end_xy_m, r.true_end_xy_m):
            if a is not None:
                pts.append(np.asarray(a, dtype=float).reshape(-1, 2))
    p = np.concatenate(pts)
    p = p[np.all(np.isfinite(p), axis=1)]
    lo, hi = p.min(axis=0) - margin_m, p.max(axis=0) + margin_m
    grow = np.maximum(min_span_m - (hi - lo), 0.0) / 2.0
    lo, hi = lo - grow, hi + grow
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


__all__ = ["plot_topdown", "view_limits", "OUTCOME_COLOURS"]
