"""Seconds from start to answer for `--help` of every command-line tool (median of several runs, one at a time).

    python bench/cli_help.py [--runs 5]

Each run is a fresh `python -m <tool> --help` (or `python bench/<script>.py --help`), so the figure includes the
interpreter's start (about 0.05 s here). Target: under a second for every tool; the heavy libraries (torch, PyBullet,
Pinocchio, numba, scikit-learn, scipy.signal, matplotlib, OpenCV) are imported only after the arguments are parsed.
"""
from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

from rig.cli import Parser, description_of, positive_int

ROOT = Path(__file__).resolve().parents[1]
TOOLS = [["-m", "demo.run"], ["-m", "sim.drop"], ["-m", "sim.drop_stats"], ["-m", "perception.dataset"],
         ["-m", "perception.train"], ["-m", "perception.evaluate"], ["-m", "perception.finetune"],
         ["-m", "perception.ensemble"], ["-m", "perception.models.b6"]] + \
        [[f"bench/{name}.py"] for name in ("sim_throughput", "dataset_throughput", "inference", "training",
                                           "episode", "soak")]


def main(argv=None) -> int:
    p = Parser(prog="python bench/cli_help.py", description=description_of(__doc__))
    p.add_argument("--runs", type=positive_int, default=5, help="runs per tool (the median is reported)")
    args = p.parse_args(argv)
    print(f"{'tool':<34} {'median s':>9} {'max s':>7}")
    worst = 0.0
    for tool in TOOLS:
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, *tool, "--help"], cwd=ROOT, capture_output=True, check=True)
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        worst = max(worst, med)
        print(f"{' '.join(tool):<34} {med:9.3f} {max(times):7.3f}", flush=True)
    print(f"slowest median {worst:.3f} s (target < 1 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
