"""Summary numbers and the paper's Fig. 4 for a drop dataset.

(a) travel distance after the first impact (straight-line xy distance from the first impact's contact point to the
    resting centre, as the paper's "geodesic distance"), histogram with a Gaussian kernel density curve
    (scipy.stats.gaussian_kde, Scott's bandwidth) scaled to counts;
(b) bounce duration measured from the audio (first to last peak, `perception.audio.features.detect_bounce_peaks`);
(c) hexbin of the end locations in the ceiling camera's image (the true resting centres projected with the stored
    ceiling camera model), with the wrist camera's initial view (its image outline on the table plane) drawn as a
    polygon.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from perception.data.format import DatasetError, open_dataset


def collect(dataset) -> dict[str, np.ndarray]:
    """Per-drop numbers of an opened dataset: seed, travel_m, bounce_s, true_bounce_s, end_position_m, outside."""
    rows = {"seed": [], "travel_m": [], "bounce_s": [], "true_bounce_s": [], "end_position_m": [], "outside": [],
            "n_impacts": [], "rest_time_s": []}
    for drop in dataset:
        rows["seed"].append(drop.seed)
        rows["travel_m"].append(drop.travel_after_first_impact_m)
        rows["bounce_s"].append(drop.bounce_duration_s)
        rows["true_bounce_s"].append(drop.true_bounce_duration_s)
        rows["end_position_m"].append(drop.end_position_m)
        rows["outside"].append(drop.ends_outside_wrist_view)
        rows["n_impacts"].append(drop.n_impacts)
        rows["rest_time_s"].append(drop.rest_time_s)
    return {k: np.asarray(v) for k, v in rows.items()}


def summarize(dataset, rows: dict | None = None) -> dict:
    """The summary numbers (JSON-ready): counts, exclusions by reason, travel and bounce statistics."""
    rows = rows if rows is not None else collect(dataset)
    rejected = dataset.rejected()
    exclusions: dict[str, int] = {}
    for r in rejected:
        exclusions[r.get("exclusion_reason", "unknown")] = exclusions.get(r.get("exclusion_reason", "unknown"), 0) + 1
    n = len(rows["seed"])
    attempted = n + len(rejected)
    travel_cm = 100.0 * rows["travel_m"]
    bounce = rows["bounce_s"][np.isfinite(rows["bounce_s"])] if n else np.zeros(0)
    true_bounce = rows["true_bounce_s"][np.isfinite(rows["true_bounce_s"])] if n else np.zeros(0)

    def stats(x):
        if len(x) == 0:
            return None
        p = np.percentile(x, [5, 25, 50, 75, 95])
        return {"mean": float(np.mean(x)), "std": float(np.std(x)), "median": float(p[2]),
                "p5": float(p[0]), "p25": float(p[1]), "p75": float(p[3]), "p95": float(p[4]),
                "min": float(np.min(x)), "max": float(np.max(x))}

    return {"path": str(dataset.path), "scenario": dataset.scenario_name, "accepted": n, "attempted": attempted,
            "acceptance_rate": n / attempted if attempted else None,
            "exclusions": dict(sorted(exclusions.items())),
            "splits": {k: int(sum(1 for s in rows["seed"] if dataset.split_of.get(int(s)) == k))
                       for k in ("train", "val", "test")},
            "travel_after_first_impact_cm": stats(travel_cm),
            "bounce_duration_audio_s": stats(bounce),
            "bounce_duration_true_s": stats(true_bounce),
            "fraction_ending_outside_initial_view": float(np.mean(rows["outside"])) if n else None}


def format_summary(s: dict) -> str:
    lines = [f"dataset {s['path']} (scenario {s['scenario']}): {s['accepted']} accepted of {s['attempted']} seeds"
             + (f" ({100 * s['acceptance_rate']:.1f} %)" if s["acceptance_rate"] is not None else ""),
             f"  splits: " + ", ".join(f"{k} {v}" for k, v in s["splits"].items())]
    if s["exclusions"]:
        lines.append("  exclusions: " + ", ".join(f"{k} {v} ({100 * v / s['attempted']:.1f} %)"
                                                  for k, v in s["exclusions"].items()))
    else:
        lines.append("  exclusions: none")
    for key, label, unit in (("travel_after_first_impact_cm", "travel after first impact", "cm"),
                             ("bounce_duration_audio_s", "bounce duration (audio peaks)", "s"),
                             ("bounce_duration_true_s", "bounce duration (contact log)", "s")):
        st = s[key]
        if st is None:
            lines.append(f"  {label}: n/a")
            continue
        lines.append(f"  {label}: median {st['median']:.3f} {unit}, mean {st['mean']:.3f}, std {st['std']:.3f}, "
                     f"p5/p25/p75/p95 {st['p5']:.3f}/{st['p25']:.3f}/{st['p75']:.3f}/{st['p95']:.3f}, "
                     f"range {st['min']:.3f}..{st['max']:.3f}")
    if s["fraction_ending_outside_initial_view"] is not None:
        lines.append(f"  ending outside the wrist camera's initial view: "
                     f"{100 * s['fraction_ending_outside_initial_view']:.1f} %")
    return "\n".join(lines)


def _hist_with_kde(ax, x, bins, color, label, unit):
    from scipy.stats import gaussian_kde

    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        return
    counts, edges, _ = ax.hist(x, bins=bins, color=color, alpha=0.75, edgecolor="white")
    if len(x) >= 3 and np.std(x) > 0:
        kde = gaussian_kde(x)
        grid = np.linspace(edges[0], edges[-1], 300)
        ax.plot(grid, kde(grid) * len(x) * (edges[1] - edges[0]), color="red", lw=2, label="Gaussian KDE")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel(f"{label} ({unit})")
    ax.set_ylabel("drops")


def plot_figure4(dataset, path: Path, rows: dict | None = None) -> Path:
    """Draw Fig. 4 (a, b, c) of the paper for `dataset` into `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = rows if rows is not None else collect(dataset)
    n = len(rows["seed"])
    bins = max(5, min(40, int(np.sqrt(max(n, 1))) * 2))
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    _hist_with_kde(axes[0], 100.0 * rows["travel_m"], bins, "tab:blue", "travel distance after first impact", "cm")
    axes[0].set_title("(a) travel distance after the first impact")
    _hist_with_kde(axes[1], rows["bounce_s"], bins, "tab:green", "bounce duration, first to last audio peak", "s")
    axes[1].set_title("(b) bounce duration from the audio")
    ax = axes[2]
    ceiling = dataset.camera("ceiling")
    wrist = dataset.camera("wrist")
    W, H = ceiling.intrinsics.width, ceiling.intrinsics.height
    if n:
        uv = ceiling.project(rows["end_position_m"])
        hb = ax.hexbin(uv[:, 0], uv[:, 1], gridsize=32, extent=(-0.5, W - 0.5, -0.5, H - 0.5), mincnt=1,
                       cmap="viridis")
        fig.colorbar(hb, ax=ax, label="drops per cell")
    z = float(np.median(rows["end_position_m"][:, 2])) if n else 0.0
    foot = wrist.footprint_on_plane(z)
    poly = ceiling.project(np.column_stack([foot, np.full(len(foot), z)]))
    poly = np.vstack([poly, poly[:1]])
    ax.plot(poly[:, 0], poly[:, 1], color="red", lw=2, label="wrist camera's initial view")
    table = dataset.manifest.get("scenario", {}).get("table", {})
    if "center_xy_m" in table and "size_m" in table:
        (cx, cy), (sx, sy) = table["center_xy_m"], table["size_m"]
        corners = np.array([[cx - sx / 2, cy - sy / 2, 0], [cx + sx / 2, cy - sy / 2, 0], [cx + sx / 2, cy + sy / 2, 0],
                            [cx - sx / 2, cy + sy / 2, 0], [cx - sx / 2, cy - sy / 2, 0]])
        t_uv = ceiling.project(corners)
        ax.plot(t_uv[:, 0], t_uv[:, 1], color="0.4", lw=1, ls="--", label="table edge")
    base = ceiling.project(np.zeros((1, 3)))[0]
    if np.all(np.isfinite(base)):
        ax.plot([base[0]], [base[1]], marker="s", color="black", ms=8, ls="none", label="robot base")
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)  # image convention: v down
    ax.set_aspect("equal")
    ax.set_xlabel("ceiling image u (px)")
    ax.set_ylabel("ceiling image v (px)")
    ax.legend(loc="lower right", fontsize=7)
    ax.set_title("(c) end locations in the ceiling camera's view")
    fig.suptitle(f"{dataset.scenario_name}: {n} drops ({dataset.path.name})")
    fig.tight_layout()
    from rig.files import atomic_output

    path = Path(path)
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
    return path


def run_stats(folder, plot: Path | None = None, json_out: Path | None = None, log=print) -> dict:
    """Open a dataset (a folder or an opened `DropDataset`), print its summary, optionally draw Fig. 4 and write the
    summary as JSON (missing parent folders of `plot` and `json_out` are created).

    Raises:
        DatasetError: the dataset cannot be opened or a drop file fails its check. OSError: an output cannot be
            written.
    """
    ds = folder if hasattr(folder, "manifest") else open_dataset(folder)
    rows = collect(ds)
    summary = summarize(ds, rows)
    log(format_summary(summary))
    if plot is not None:
        p = plot_figure4(ds, plot, rows)
        log(f"wrote {p}")
    if json_out is not None:
        from rig.files import atomic_output

        json_out = Path(json_out)
        with atomic_output(json_out) as tmp:
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
        log(f"wrote {json_out}")
    return summary


__all__ = ["collect", "summarize", "format_summary", "plot_figure4", "run_stats", "DatasetError"]
