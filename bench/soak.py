"""Soak: many closed-loop trials in one process; resident memory and PyBullet clients at the start and the end.

    python bench/soak.py [--scenario cube_30cm] [--trials 500] [--fresh-every 100] [--warmup 10]
                         [--predictor search-only]

Runs `--trials` seeded trials (from the registry's demo block, `rig.seeds`) in one process, building a new
`TrialRunner` (world, driver, renderer clients) every `--fresh-every` trials and closing the old one, so both reuse
and teardown are exercised. Prints the
resident set size (VmRSS) after the first trial, after `--warmup` trials (the working set is then in place: one
drop's frames, the IK, renderer and allocator caches) and at the end, and the growth from the warm-up to the end
(target: at most 50 MB); and the PyBullet clients connected before any runner, while one runs and after the last is
closed (target: the same count before and after, none leaked), plus the outcomes. Exits 1 when a target is missed.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import gc  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402

from rig.cli import Parser, description_of, fail, positive_int  # noqa: E402
from rig.seeds import block  # noqa: E402

RSS_GROWTH_LIMIT_MB = 50.0
MAX_CLIENT_ID = 64


def rss_mb() -> float:
    """Resident set size of this process now (MB), from /proc/self/status."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def connected_clients() -> int:
    """PyBullet physics clients connected in this process (ids 0 .. MAX_CLIENT_ID - 1)."""
    from sim.bullet import pb

    return sum(1 for cid in range(MAX_CLIENT_ID) if pb.getConnectionInfo(physicsClientId=cid)["isConnected"])


def main(argv=None) -> int:
    parser = Parser(prog="python bench/soak.py", description=description_of(__doc__))
    parser.add_argument("--scenario", default="cube_30cm", help="scenario YAML path or bundled name")
    parser.add_argument("--trials", type=positive_int, default=500, help="trials in all")
    parser.add_argument("--fresh-every", type=positive_int, default=100, help="trials per runner")
    parser.add_argument("--warmup", type=positive_int, default=10, help="trials before the baseline RSS")
    parser.add_argument("--predictor", default="search-only", help="search-only, or a model name / checkpoint")
    args = parser.parse_args(argv)
    if args.warmup >= args.trials:
        return fail(f"--warmup ({args.warmup}) must be below --trials ({args.trials}): the growth is measured after "
                    "the warm-up")
    from demo.trial import TrialRunner
    from recovery.errors import RecoveryError
    from recovery.prediction import load_predictor
    from sim.errors import SimError
    from sim.scenario import load_scenario

    try:
        sc = load_scenario(args.scenario)
        predictor = load_predictor(args.predictor)
    except (SimError, RecoveryError) as exc:
        return fail(exc)
    first_seed = block("demo").start
    clients_before = connected_clients()
    print(f"soak: {args.trials} trials of {sc.name}, predictor {predictor.name}, a new runner every "
          f"{args.fresh_every} trials; PyBullet clients before: {clients_before}", flush=True)
    outcomes: Counter = Counter()
    contacts = violations = 0
    rss_first = rss_start = None
    peak = 0.0
    clients_during = 0
    t0 = time.perf_counter()
    done = 0
    while done < args.trials:
        with TrialRunner(sc, predictor) as runner:
            clients_during = max(clients_during, connected_clients())
            for _ in range(min(args.fresh_every, args.trials - done)):
                r = runner.run(first_seed + done)
                outcomes[r.outcome] += 1
                contacts += r.table_contact_steps
                violations += r.envelope_violations
                done += 1
                if rss_first is None:
                    gc.collect()
                    rss_first = rss_mb()
                if done == args.warmup:
                    gc.collect()
                    rss_start = rss_mb()
                peak = max(peak, rss_mb())
                if done % 25 == 0:
                    print(f"  {done:>4} trials  rss {rss_mb():7.1f} MB  {time.perf_counter() - t0:7.1f} s  "
                          f"{dict(outcomes)}", flush=True)
    gc.collect()
    rss_end = rss_mb()
    clients_after = connected_clients()
    growth = rss_end - rss_start
    print(f"resident memory: {rss_first:.1f} MB after the first trial, {rss_start:.1f} MB after {args.warmup} "
          f"(warm-up), {rss_end:.1f} MB at the end, peak {peak:.1f} MB; growth from the warm-up {growth:+.1f} MB "
          f"(target <= {RSS_GROWTH_LIMIT_MB:.0f} MB), from the first trial {rss_end - rss_first:+.1f} MB")
    print(f"PyBullet clients: {clients_before} before, {clients_during} while a runner is open, {clients_after} after "
          f"(target: {clients_before} after)")
    print(f"outcomes {dict(outcomes)}; arm-table contacts {contacts}; envelope violations {violations}; "
          f"{time.perf_counter() - t0:.0f} s")
    ok = growth <= RSS_GROWTH_LIMIT_MB and clients_after == clients_before
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
