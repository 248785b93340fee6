"""Dataset generation throughput: accepted drops per second with 1 and 2 workers, and bytes on disk per drop.

    python bench/dataset_throughput.py                       # 20 accepted drops of cube_30cm per worker count
    python bench/dataset_throughput.py --count 10 --scenario prism_30cm --workers 1 2

Each run generates `--count` accepted drops from base seed `--seed` into a fresh temporary folder (deleted afterwards
unless --keep) with `datagen.generate.generate`, so the wall time includes the one-off camera calibration
and starting the worker processes. Reported per run: wall time, accepted drops, seeds simulated, accepted drops per
second, seeds per second, the mean wall time of one seed inside its worker (s/seed: simulation, tracking, writing; it
grows when the workers compete for cores), and the mean size of a drop file (KB/drop file) and of the whole folder per
accepted drop (KB/drop all: manifest and rejection records included).
"""
from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from datagen.generate import generate  # noqa: E402
from perception.data.format import DROPS_DIR  # noqa: E402


def _folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def run_once(scenario: str, count: int, seed: int, workers: int, keep: bool) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix=f"dataset_bench_w{workers}_"))
    out = tmp / "data"
    try:
        t0 = time.perf_counter()
        res = generate(scenario, count, seed, out, workers, progress=False, log=lambda msg: None)
        wall = time.perf_counter() - t0
        drop_files = list((out / DROPS_DIR).glob("drop_*.npz"))
        drop_bytes = sum(p.stat().st_size for p in drop_files)
        return {"workers": workers, "wall_s": wall, "accepted": res.accepted, "attempted": res.attempted,
                "processed": res.processed_now, "s_per_seed": res.seed_seconds / max(1, res.processed_now),
                "drops_per_s": res.accepted / wall, "seeds_per_s": res.processed_now / wall,
                "bytes_per_drop": drop_bytes / max(1, len(drop_files)),
                "total_bytes_per_drop": _folder_bytes(out) / max(1, res.accepted),
                "exclusions": res.exclusions, "path": str(out) if keep else None}
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None) -> int:
    from rig.cli import Parser, description_of, fail, non_negative_int, positive_int

    p = Parser(prog="python bench/dataset_throughput.py", description=description_of(__doc__))
    p.add_argument("--scenario", default="cube_30cm", help="scenario YAML path or bundled name")
    p.add_argument("--count", type=positive_int, default=20, help="accepted drops per run")
    p.add_argument("--seed", type=non_negative_int, default=0, help="base seed")
    p.add_argument("--workers", type=positive_int, nargs="+", default=[1, 2], help="worker counts to time")
    p.add_argument("--keep", action="store_true", help="keep the generated folders")
    args = p.parse_args(argv)
    from sim.errors import SimError
    from sim.scenario import load_scenario

    try:
        load_scenario(args.scenario)
    except SimError as exc:
        return fail(exc)
    rows = []
    for w in args.workers:
        print(f"generating {args.count} accepted drops of {args.scenario} with {w} worker(s) ...", flush=True)
        rows.append(run_once(args.scenario, args.count, args.seed, w, args.keep))
    print()
    print(f"{'workers':>7} {'wall s':>8} {'accepted':>8} {'seeds':>6} {'drops/s':>8} {'seeds/s':>8} "
          f"{'s/seed':>7} {'KB/drop file':>12} {'KB/drop all':>11}")
    for r in rows:
        print(f"{r['workers']:>7} {r['wall_s']:>8.1f} {r['accepted']:>8} {r['processed']:>6} {r['drops_per_s']:>8.3f} "
              f"{r['seeds_per_s']:>8.3f} {r['s_per_seed']:>7.2f} {r['bytes_per_drop'] / 1024:>12.0f} "
              f"{r['total_bytes_per_drop'] / 1024:>11.0f}")
    excl = rows[0]["exclusions"] if rows else {}
    if rows:
        att = rows[0]["attempted"]
        print(f"exclusions over {att} seeds: " + (", ".join(f"{k} {v}" for k, v in sorted(excl.items())) or "none"))
    if len(rows) >= 2:
        lo = min(rows, key=lambda r: r["workers"])
        hi = max(rows, key=lambda r: r["workers"])
        if lo["drops_per_s"] > 0 and hi is not lo:
            print(f"speed-up {hi['workers']} vs {lo['workers']} workers: {hi['drops_per_s'] / lo['drops_per_s']:.2f}x")
    for r in rows:
        if r["path"]:
            print(f"kept {r['path']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
