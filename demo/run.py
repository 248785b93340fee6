"""`python -m demo.run SCENARIO.yaml`: seeded closed-loop trials of drop and recovery, with figures and files.

    python -m demo.run scenarios/cube_30cm.yaml                       # 20 trials, the shipped multimodal model
    python -m demo.run cube_30cm --trials 100 --seed 1000100 --report out/report.json --video out/run.mp4
    python -m demo.run cube_30cm --predictor search-only              # the release point instead of a prediction

Shows a progress bar (on a terminal), one line per trial (outcome, reason, end error, times) and a summary; with
--verbose also every step of every episode. Writes, under `out/demo/<scenario>-<time>/` unless told otherwise
(--out), the JSON report (`report.json`, layout in `demo.report`), the top-down plot (`topdown.png`) and the MP4 of
the first trial's wrist and ceiling cameras (`first_trial.mp4`); --report, --plot and --video put one elsewhere
(--video records every trial), --events adds every event as JSON lines. The report is rewritten after each trial:
Ctrl-C keeps every finished trial, marks the report incomplete and prints the summary so far (exit status 130).

Trial k uses seed S + k (--seed S; by default the first seed of the registry's `demo` block, `rig.seeds`, which no
dataset uses). With --rerun PATH.rrd (needs the optional extra: pip install 'dropfind[rerun]') the episodes are
also logged for the Rerun viewer.

A user error (unknown scenario or key, bad value, missing checkpoint, an output path that cannot be written, --gui
without a display, a `driver:` whose SDK is not installed, e.g. kortex without Kinova's kortex_api) prints one line on
stderr and exits with status 2, before any trial runs. The scenario's `driver:` and `devices:` sections choose the
rig (`demo.rigs.build_scenario_rig`): the simulated one, or a real arm with its wrist camera and microphones, whose
report marks the outcomes it could not verify (docs/real_robot.md).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from rig.cli import (IMAGE_SUFFIXES, CliError, Parser, check_output_dir, check_output_file, fail, non_negative_int,
                     os_error_text, positive_int)
from rig.seeds import block

DEFAULT_TRIALS = 20
"""Default trial count: about two minutes on this 2-core machine (about 4-6 s per trial)."""
DEFAULT_SEED = block("demo").start
"""First seed of the default trials: the registry's demo block, so the demo never replays a training drop."""
DEFAULT_OUT_ROOT = Path("out") / "demo"


def build_parser() -> Parser:
    p = Parser(prog="python -m demo.run", description="Drop and recover: seeded closed-loop trials of a scenario.")
    p.add_argument("scenario", help="scenario YAML path or bundled name (cube_30cm, unreachable, off_table, ...)")
    p.add_argument("--trials", type=positive_int, default=DEFAULT_TRIALS, help="number of trials")
    p.add_argument("--seed", type=non_negative_int, default=DEFAULT_SEED,
                   help=f"seed of the first trial; trial k uses seed + k (default {DEFAULT_SEED}, the registry's demo "
                        "block: no dataset's drop)")
    p.add_argument("--out", type=Path, help="folder for the run's files (default: out/demo/<scenario>-<time>)")
    p.add_argument("--report", type=Path, help="write the JSON report here (default: <out>/report.json)")
    p.add_argument("--plot", type=Path, help="write the top-down plot here (default: next to --report, else "
                                             "<out>/topdown.png)")
    p.add_argument("--video", type=Path, help="write an MP4 of every trial's cameras here (default: the first trial "
                                              "only, <out>/first_trial.mp4)")
    p.add_argument("--no-video", action="store_true", help="write no video")
    p.add_argument("--events", type=Path, help="write every event as a JSON line here (default: none)")
    p.add_argument("--predictor", default=None,
                   help="search-only, a model name, or a checkpoint path (default: the shipped multimodal model "
                        "for the scenario's sensors: multimodal, or ideal/multimodal under the ideal preset)")
    p.add_argument("--rerun", type=Path, metavar="PATH.rrd", help="also log the episodes for the Rerun viewer "
                                                                  "(default: none)")
    p.add_argument("--gui", action="store_true", help="show PyBullet's GUI (needs a display)")
    p.add_argument("--verbose", action="store_true", help="also print every step of every episode")
    p.add_argument("--quiet", action="store_true", help="no progress bar (the trial lines and the summary only)")
    return p


class RunPaths:
    """Where a run writes, every path checked before the first trial.

    Attributes:
        folder: the run's folder (None when every output was given explicitly). report, plot, video, events,
        rerun: the files (None: not written). first_trial_only: the video holds the first trial only.
    """

    def __init__(self, args, scenario_name: str):
        self.folder = None
        if args.out is not None:
            self.folder = check_output_dir(args.out, "--out")
        elif args.report is None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self.folder = check_output_dir(DEFAULT_OUT_ROOT / f"{scenario_name}-{stamp}", "--out")
        folder = self.folder
        self.report = args.report or (folder / "report.json" if folder is not None else None)
        if args.plot is not None:
            self.plot = args.plot
        elif args.report is not None:
            self.plot = args.report.with_name(args.report.stem + "_topdown.png")
        else:
            self.plot = folder / "topdown.png"
        self.first_trial_only = args.video is None
        self.video = None if args.no_video else (args.video or (folder / "first_trial.mp4" if folder else None))
        self.events, self.rerun = args.events, args.rerun
        for option, path, suffixes in (("--report", self.report, (".json",)), ("--plot", self.plot, IMAGE_SUFFIXES),
                                       ("--video", self.video, (".mp4",)), ("--events", self.events, None),
                                       ("--rerun", self.rerun, (".rrd",))):
            if path is not None:
                check_output_file(path, option, suffixes)


def _require_rerun():
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise CliError("--rerun needs the optional rerun-sdk package, which is not installed; install it with "
                       "pip install 'dropfind[rerun]' (or pip install rerun-sdk)") from None


def _check_rig(scenario, args, paths) -> None:
    """Before any trial: a real rig (any driver but pybullet) must be buildable (its SDK and its sensors' packages
    present: one error line otherwise); the video and Rerun recordings, which render the simulated cameras, are the
    simulated rig's only (a real rig writes no default video)."""
    if scenario.driver.type == "pybullet":
        return
    if args.video is not None or paths.rerun is not None:
        raise CliError(f"driver {scenario.driver.type!r}: --video and --rerun render the simulated rig's cameras; "
                       "a real rig runs without them")
    paths.video = None
    from demo.rigs import build_scenario_rig

    build_scenario_rig(scenario)     # DriverUnavailable / DeviceError when an SDK or package is absent; opens nothing


def run(args) -> int:
    from tqdm import tqdm

    from demo.plot import plot_topdown
    from demo.report import build_report, progress_line, summary_table, write_report
    from demo.trial import TrialRunner
    from recovery.prediction import default_model_for, load_predictor
    from sim.scenario import load_scenario

    if args.gui:
        from sim.bullet import require_display

        require_display()
    if args.rerun is not None:
        _require_rerun()
    scenario = load_scenario(args.scenario)
    paths = RunPaths(args, scenario.name)
    _check_rig(scenario, args, paths)
    predictor = load_predictor(args.predictor if args.predictor is not None else
                               default_model_for(scenario.sensors.preset))
    bar = tqdm(total=args.trials, unit="trial", file=sys.stderr, disable=True if args.quiet else None,
               dynamic_ncols=True, leave=False)
    say = bar.write
    events = None
    if paths.events is not None:
        paths.events.parent.mkdir(parents=True, exist_ok=True)
        events = open(paths.events, "w")
    video = rerun_log = None
    from demo.drivers import driver_for_scenario

    def driver_factory(world):
        return driver_for_scenario(scenario, world=world)       # the scenario's driver, through the registry

    if paths.video is not None or paths.rerun is not None:
        from demo.video import RecordingDriver

        driver_factory = RecordingDriver                    # the PyBullet driver that also renders the cameras
    results, interrupted = [], False
    t0 = time.perf_counter()

    def save_report(complete: bool) -> None:
        if paths.report is not None:
            write_report(paths.report, build_report(scenario.name, predictor.name, results, args.trials, complete))

    if paths.folder is not None:
        say(f"writing to {paths.folder}/")
    try:
        with TrialRunner(scenario, predictor, gui=args.gui, echo=say if args.verbose else None, events_jsonl=events,
                         driver_factory=driver_factory) as runner:
            if paths.video is not None:
                from demo.video import EpisodeVideo

                wc, cc = scenario.wrist_camera, scenario.ceiling_camera
                video = EpisodeVideo(paths.video, (wc.width, wc.height), (cc.width, cc.height),
                                     runner.driver.recorder.fps)
            if paths.rerun is not None:
                from demo.rerun_log import RerunLog

                rerun_log = RerunLog(paths.rerun, scenario)
            say(f"{scenario.name}: {args.trials} trials from seed {args.seed}, predictor {predictor.name}, robot "
                f"{runner.driver.robot.name}")
            try:
                for k in range(args.trials):
                    seed = args.seed + k
                    result = runner.run(seed)
                    results.append(result)
                    recorder = getattr(runner.driver, "recorder", None)
                    frames = recorder.take() if recorder is not None else []
                    if video is not None and (k == 0 or not paths.first_trial_only):
                        video.add_trial(frames, runner.world.sensors.ceiling_camera, f"seed {seed} {predictor.name}",
                                        result.predicted_end_xy_m, result.true_end_xy_m, runner.rest_height_m,
                                        result.recovery.events)
                        if paths.first_trial_only and paths.rerun is None:
                            runner.driver.recorder = None       # the rest need no frames
                    if rerun_log is not None:
                        rerun_log.log_trial(runner, result, frames)
                    say(progress_line(k + 1, args.trials, result))
                    bar.update(1)
                    save_report(complete=k + 1 == args.trials)
            except KeyboardInterrupt:
                interrupted = True
    finally:
        bar.close()
        if video is not None:
            video.close()
        if rerun_log is not None:
            rerun_log.close()
        if events is not None:
            events.close()
    report = build_report(scenario.name, predictor.name, results, args.trials, not interrupted)
    if interrupted and paths.report is not None:
        write_report(paths.report, report)              # the trials finished before Ctrl-C, marked incomplete
    print(summary_table(report, results))
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    if results:
        plot_topdown(paths.plot, scenario, results, f"{scenario.name}, predictor {predictor.name}")
        for p in (paths.report, paths.plot, paths.video, paths.events, paths.rerun):
            if p is not None:
                print(f"wrote {p}")
    if interrupted:
        print(f"interrupted after {len(results)} of {args.trials} trials; the report keeps the finished ones and "
              "says it is incomplete", file=sys.stderr)
        return 130
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from devices.errors import DeviceError
    from recovery.errors import RecoveryError
    from robots.description import RobotDescriptionError
    from sim.errors import SimError

    try:
        return run(args)
    except (CliError, SimError, RecoveryError, DeviceError, RobotDescriptionError) as exc:
        return fail(exc)
    except OSError as exc:
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        return fail(f"{os_error_text(exc)}{where}")
    except KeyboardInterrupt:
        fail("interrupted before the first trial finished; nothing was written")
        return 130


if __name__ == "__main__":
    sys.exit(main())
