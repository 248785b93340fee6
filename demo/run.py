"""`python -m demo.run SCENARIO.yaml`: seeded closed-loop trials of drop and recovery, with figures and files.

    python -m demo.run scenarios/cube_30cm.yaml                       # 20 trials, the shipped multimodal model
    python -m demo.run cube_30cm --trials 100 --seed 1000100 --report out/report.json --video out/run.mp4
    python -m demo.run cube_30cm --predictor search-only              # the release point instead of a prediction

Prints every step of every episode as one line (unless --quiet), a progress line per trial (outcome, reason, end
error, times) and a summary table; writes the JSON report (--report, layout in `demo.report`), the top-down plot
(--plot, by default next to the report), the MP4 of both cameras (--video) and the events as JSON lines (--events).
Trial k uses seed S + k (--seed S; by default the first seed of the registry's `demo` block, `rig.seeds`, which no
dataset uses). With --rerun PATH.rrd (needs the optional extra: pip install 'dropfind[rerun]')
the episodes are also logged for the Rerun viewer.

A user error (unknown scenario or key, bad value, missing checkpoint, bad --trials) prints one line on stderr and
exits with status 2.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rig.seeds import block

DEFAULT_TRIALS = 20
"""Default trial count: about two minutes on this 2-core machine while it also generates data (about 6 s per
trial)."""
DEFAULT_SEED = block("demo").start
"""First seed of the default trials: the registry's demo block, so the demo never replays a training drop."""


class _UserError(Exception):
    """A bad argument: reported as one line on stderr, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not argparse's usage block
        raise _UserError(message)


def _integer_at_least(least: int, what: str):
    """An argparse type: an integer >= `least`, else an error naming `what` was expected."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {what}, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"expected a {what}, got {value}")
        return value

    return parse


_positive_int = _integer_at_least(1, "positive integer")
_seed = _integer_at_least(0, "non-negative integer")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m demo.run", description="Drop and recover: seeded closed-loop trials of a scenario.")
    p.add_argument("scenario", help="scenario YAML path or bundled name (cube_30cm, unreachable, off_table, ...)")
    p.add_argument("--trials", type=_positive_int, default=DEFAULT_TRIALS,
                   help=f"number of trials (default {DEFAULT_TRIALS})")
    p.add_argument("--seed", type=_seed, default=DEFAULT_SEED,
                   help=f"seed of the first trial; trial k uses seed + k (default {DEFAULT_SEED}, the registry's demo "
                        "block: no dataset's drop)")
    p.add_argument("--report", type=Path, help="write the JSON report here")
    p.add_argument("--plot", type=Path, help="write the top-down plot here (default: next to --report)")
    p.add_argument("--video", type=Path, help="write an MP4 of the wrist and ceiling cameras here")
    p.add_argument("--events", type=Path, help="write every event as a JSON line here")
    p.add_argument("--predictor", default=None,
                   help="search-only, a model name, or a checkpoint path (default: the shipped multimodal model)")
    p.add_argument("--rerun", type=Path, metavar="PATH.rrd", help="also log the episodes for the Rerun viewer")
    p.add_argument("--gui", action="store_true", help="show PyBullet's GUI (needs a display)")
    p.add_argument("--quiet", action="store_true", help="no per-step event lines (progress and summary only)")
    return p


def _require_rerun():
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise _UserError("--rerun needs the optional rerun-sdk package, which is not installed; install it with "
                         "pip install 'dropfind[rerun]' (or pip install rerun-sdk)") from None


def run(args) -> int:
    from demo.plot import plot_topdown
    from demo.report import build_report, progress_line, summary_table, write_report
    from demo.trial import TrialRunner
    from recovery.prediction import load_predictor
    from sim.scenario import load_scenario

    if args.rerun is not None:
        _require_rerun()
    scenario = load_scenario(args.scenario)
    predictor = load_predictor(args.predictor)
    events = None
    if args.events is not None:
        args.events.parent.mkdir(parents=True, exist_ok=True)
        events = open(args.events, "w")
    echo = None if args.quiet else print
    video = rerun_log = None
    driver_factory = None
    if args.video is not None or args.rerun is not None:
        from demo.video import RecordingDriver

        driver_factory = RecordingDriver
    results = []
    t0 = time.perf_counter()
    try:
        with TrialRunner(scenario, predictor, gui=args.gui, echo=echo, events_jsonl=events,
                         driver_factory=driver_factory) as runner:
            if args.video is not None:
                from demo.video import EpisodeVideo

                wc, cc = scenario.wrist_camera, scenario.ceiling_camera
                video = EpisodeVideo(args.video, (wc.width, wc.height), (cc.width, cc.height),
                                     runner.driver.recorder.fps)
            if args.rerun is not None:
                from demo.rerun_log import RerunLog

                rerun_log = RerunLog(args.rerun, scenario)
            print(f"{scenario.name}: {args.trials} trials from seed {args.seed}, predictor {predictor.name}, "
                  f"robot {runner.world.robot.name}", flush=True)
            for k in range(args.trials):
                seed = args.seed + k
                result = runner.run(seed)
                results.append(result)
                frames = runner.driver.recorder.take() if driver_factory is not None else []
                if video is not None:
                    video.add_trial(frames, runner.world.sensors.ceiling_camera, f"seed {seed} {predictor.name}",
                                    result.predicted_end_xy_m, result.true_end_xy_m, runner.rest_height_m,
                                    result.recovery.events)
                if rerun_log is not None:
                    rerun_log.log_trial(runner, result, frames)
                print(progress_line(k + 1, args.trials, result), flush=True)
    finally:
        if video is not None:
            video.close()
        if rerun_log is not None:
            rerun_log.close()
        if events is not None:
            events.close()
    report = build_report(scenario.name, predictor.name, results)
    print(summary_table(report, results))
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    if args.report is not None:
        print(f"wrote {write_report(args.report, report)}")
    plot_path = args.plot or (args.report.with_name(args.report.stem + "_topdown.png") if args.report else None)
    if plot_path is not None:
        print(f"wrote {plot_topdown(plot_path, scenario, results, f'{scenario.name}, predictor {predictor.name}')}")
    if args.video is not None:
        print(f"wrote {args.video} ({video.frames_written} frames)")
    if args.rerun is not None:
        print(f"wrote {args.rerun}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from devices.errors import DeviceError
    from recovery.errors import RecoveryError
    from robots.description import RobotDescriptionError
    from sim.errors import SimError

    try:
        args = build_parser().parse_args(argv)
        return run(args)
    except (_UserError, SimError, RecoveryError, DeviceError, RobotDescriptionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
