"""Wall time per simulated drop with all sensors (both cameras rendered, 7-channel audio), on one core.

    python bench/sim_throughput.py [--scenario cube_30cm] [--drops 10]

Prints, for 320x240 and 640x480 rendering, the median wall time per 3 s drop, its parts (world set-up, physics,
rendering, audio synthesis) and the real-time factor (simulated seconds per wall second). Target: at most 1.5 s per
drop at 320x240. Run it on an otherwise idle machine; it uses one process with one BLAS/OpenMP thread
(OMP/OPENBLAS/MKL_NUM_THREADS are set to 1 at start).
"""
from __future__ import annotations

import os

# One thread for the numeric libraries, so that "one core" is true: they read these when they are first imported, so
# this must come before numpy (imported by sim) is.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import dataclasses  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402

from rig.cli import Parser, description_of, fail, positive_int  # noqa: E402
from sim.drop import simulate_drop  # noqa: E402
from sim.errors import SimError  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402


def main(argv=None) -> int:
    parser = Parser(prog="python bench/sim_throughput.py", description=description_of(__doc__))
    parser.add_argument("--scenario", default="cube_30cm", help="scenario YAML path or bundled name")
    parser.add_argument("--drops", type=positive_int, default=10, help="drops per resolution")
    args = parser.parse_args(argv)
    try:
        base = load_scenario(args.scenario)
    except SimError as exc:
        return fail(exc)
    print(f"scenario {base.name}, {args.drops} drops per resolution, seeds 0..{args.drops - 1}, one process")
    print(f"{'render':>9} {'total s':>8} {'setup':>6} {'physics':>8} {'render':>7} {'audio':>6} {'RTF':>6}")
    for w, h in ((320, 240), (640, 480)):
        sc = base.replace(wrist_camera=dataclasses.replace(base.wrist_camera, width=w, height=h),
                          ceiling_camera=dataclasses.replace(base.ceiling_camera, width=w, height=h))
        simulate_drop(sc, seed=10_000)  # warm-up: imports, caches, marker textures
        parts = {k: [] for k in ("total", "setup", "physics", "render", "audio")}
        for seed in range(args.drops):
            rec = simulate_drop(sc, seed)
            for k in parts:
                parts[k].append(rec.timings_s[k])
        med = {k: statistics.median(v) for k, v in parts.items()}
        rtf = sc.physics.duration_s / med["total"]
        print(f"{w}x{h:<5} {med['total']:8.3f} {med['setup']:6.3f} {med['physics']:8.3f} {med['render']:7.3f} "
              f"{med['audio']:6.3f} {rtf:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
