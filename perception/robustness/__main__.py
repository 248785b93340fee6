"""Every shipped model's task success and TDE under perturbations of each drop's recording and on shifted datasets.

    python -m perception.robustness --data data/D150 --checkpoints checkpoints --report R.json --markdown R.md \
        [--models multimodal b6 b3] [--conditions clean white_noise_40dB ...] [--count N] \
        [--shift other_room=data/ROOM --shift other_table=data/TABLE]

The conditions (`perception.robustness.perturbations`, which defines each one and its level exactly) are applied at
evaluation time to every drop of `--data` (all its drops, or the first `--count`), seeded per condition and drop;
'clean' is always included. Each `--shift NAME=DIR` evaluates another dataset (another room, another table) as it is,
as the condition NAME. Models and metrics as in `perception.evaluate` (B1 is added unless a b1.pt is there).

JSON report: {"data", "count", "view_height_m", "models": [...], "conditions": {name: {"description", "kind",
"dataset", "view_height_m", "models": {model: {"task_success_rate", "task_success_by_height", "tde_cm_mean",
"tde_cm_std", "tde_cm_median", "n_drops", "n_answered", "n_refused", "refusals": {reason: n},
"refusal_messages": {reason: first message}, "p_value_vs_multimodal", "p_value_vs_multimodal_holm"}}}}}.
TDE is over the answered drops (null when none); task success over all drops (a refused drop fails).

Exit status: 0 done; 2 bad input (a missing or foreign dataset or checkpoint folder, an unknown model or condition, a
malformed --shift, an unwritable output), one line on stderr.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

CONDITION_NAMES = ("clean",
                   *(f"white_noise_{lv}dB" for lv in (60, 50, 40, 30, 20, 10)),
                   *(f"room_noise_{lv}dB" for lv in (60, 50, 40, 30, 20, 10)),
                   "dead_mic_centre", "dead_mic_ring", "mic_mismatch_1x", "mic_mismatch_3x", "av_offset_+20ms",
                   "av_offset_-20ms", "frames_lost_10pct", "frames_lost_30pct", "track_noise_1px", "track_noise_3px",
                   "track_cut_half")
"""The built-in conditions' names (the same as `perturbations.CONDITIONS`, listed here so that --help imports nothing
heavy; a test checks they agree)."""


def build_parser():
    from rig.cli import Parser, description_of, positive_int

    p = Parser(prog="python -m perception.robustness", description=description_of(__doc__))
    p.add_argument("--data", type=Path, required=True, help="dataset folder whose drops are perturbed")
    p.add_argument("--checkpoints", type=Path, required=True, help="folder of *.pt checkpoints")
    p.add_argument("--report", type=Path, default=None, help="JSON report path")
    p.add_argument("--markdown", type=Path, default=None, help="markdown tables path")
    p.add_argument("--models", nargs="+", default=None, help="only these models (checkpoint stems, b1); default all")
    p.add_argument("--conditions", nargs="+", default=None,
                   help=f"only these conditions ('clean' is always added); default all: {', '.join(CONDITION_NAMES)}")
    p.add_argument("--split", default="all", choices=("all", "train", "val", "test"),
                   help="which split of --data to perturb (default all; val to choose on a training set's own "
                        "development split)")
    p.add_argument("--count", type=positive_int, default=None, help="use only the first N drops of each dataset "
                   "(default: all)")
    p.add_argument("--shift", action="append", default=[], metavar="NAME=DIR",
                   help="another dataset evaluated as it is as condition NAME (repeatable; default: none)")
    p.add_argument("--chunk", type=positive_int, default=16, help="drops per predict_batch call")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _parse_shifts(items: list[str]) -> list[tuple[str, Path]]:
    import re

    from rig.cli import CliError, check_existing_dir

    out, seen = [], set()
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep or not folder:
            raise CliError(f"--shift {item!r}: expected NAME=DIR (e.g. other_room=data/ROOM)")
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_.+-]*", name):
            raise CliError(f"--shift {item!r}: NAME must be letters, digits, '_', '.', '+' or '-', starting with a "
                           f"letter")
        if name in CONDITION_NAMES or name in seen:
            raise CliError(f"--shift {item!r}: the name {name!r} is already a condition; choose another")
        seen.add(name)
        out.append((name, check_existing_dir(Path(folder), f"--shift {name}")))
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from rig.cli import CliError, check_existing_dir, check_output_file, fail, os_error_text

    try:
        for option, path, suffixes in (("--report", args.report, (".json",)), ("--markdown", args.markdown, (".md",))):
            if path is not None:
                check_output_file(path, option, suffixes)
        check_existing_dir(args.data, "--data")
        check_existing_dir(args.checkpoints, "--checkpoints")
        shifts = _parse_shifts(args.shift)
        selected = list(CONDITION_NAMES) if args.conditions is None else args.conditions
        unknown = [c for c in selected if c not in CONDITION_NAMES]
        if unknown:
            raise CliError(f"--conditions: unknown {', '.join(repr(c) for c in unknown)}; valid: "
                           f"{', '.join(CONDITION_NAMES)}")
    except CliError as exc:
        return fail(exc)

    from perception.data.format import DatasetError
    from perception.data.observation import ObservationDataset
    from perception.errors import PerceptionError
    from perception.evaluate import find_checkpoints, load_models, scoring_settings
    from perception.robustness.evaluation import DatasetRun, markdown_report, run_all
    from perception.lockbox import refuse_lockbox
    from perception.robustness.perturbations import CONDITIONS
    from rig.files import atomic_output

    try:
        names = ["clean"] + [c for c in CONDITION_NAMES if c in selected and c != "clean"]
        ds = ObservationDataset(args.data, None if args.split == "all" else args.split)
        refuse_lockbox(ds, args.data)
        if len(ds) == 0:
            raise DatasetError(f"--data {args.data}: the dataset holds no drops"
                               + ("" if args.split == "all" else f" in its {args.split} split"))
        runs = [DatasetRun(ds, [CONDITIONS[c] for c in names], None, args.count)]
        for name, folder in shifts:
            sds = ObservationDataset(folder)
            refuse_lockbox(sds, folder)
            if len(sds) == 0:
                raise DatasetError(f"--shift {name}: {folder} holds no drops")
            runs.append(DatasetRun(sds, [CONDITIONS["clean"]], name, args.count))
        scoring = {str(r.ds.path): scoring_settings(r.ds) for r in runs}
        models = load_models(find_checkpoints(args.checkpoints), args.models)
        report = run_all(runs, models, scoring, chunk=args.chunk, progress=not args.quiet)
        report = {"data": str(args.data), "split": args.split, "count": runs[0].n,
                  "view_height_m": scoring[str(ds.path)][0], **report}
        caption = (f"Robustness on {args.data}{'' if args.split == 'all' else ' (' + args.split + ' split)'} "
                   f"({runs[0].n} drops"
                   + "".join(f"; {n}: {f}, {r.n} drops" for (n, f), r in zip(shifts, runs[1:])) + ").")
        table = markdown_report(report, caption)
        if args.report is not None:
            with atomic_output(args.report) as tmp:
                tmp.write_text(json.dumps(report, indent=2) + "\n")
        if args.markdown is not None:
            with atomic_output(args.markdown) as tmp:
                tmp.write_text(table)
    except (DatasetError, PerceptionError) as exc:          # EvaluationError and CheckpointError included
        return fail(exc)
    except OSError as exc:
        return fail(f"I/O error: {os_error_text(exc)}{': ' + str(exc.filename) if exc.filename else ''}")
    print(table, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
