"""Drop datasets: generate them from the simulator, open them, summarise them.

    python -m perception.dataset generate --scenario scenarios/cube_30cm_ideal.yaml --count 1404 --seed 0 --out data/S
    python -m perception.dataset stats data/S --plot data/S_fig4.png
    python -m perception.dataset verify data/S
    python -m perception.dataset import-authors AUTHORS_ARCHIVE --out data/authors [--calibration calib.json]

In Python::

    from perception.dataset import open_dataset
    ds = open_dataset("data/S")          # lazy: reads the manifest and the file list only
    drop = ds[0]                          # reads and checks one drop file
    drop.audio                            # float32 (7, 144000), full scale
    drop.observed_px, drop.complete_px    # (65, 2), (135, 2) wrist px at the release pose, absolute
    drop.end_xy_m, drop.seed, drop.split  # (2,) world m, int, 'train' / 'val' / 'test'
    ds.split("train"), ds.normalizer, ds.calibration, ds.camera("wrist")

The file format is in docs/dataset_format.md; the modules are `perception.data.format` (format and loader),
`datagen.generate` (generation), `perception.data.stats` (Fig. 4), `perception.audio.features` and
`perception.data.torch_dataset` (model inputs).

Exit codes: 0 done; 1 a drop file failed its check, the camera calibration failed, the simulation failed repeatedly or
a worker process died; 2 bad input (unknown scenario, bad numbers, a folder holding another dataset, a missing,
foreign or damaged dataset manifest) or an operating-system error (an --out/--plot/--json path that cannot be
written, a full disk: fix it and rerun, generation resumes); 130 interrupted (rerun the command to resume).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from perception.data.format import (FORMAT_VERSION, DatasetError, Drop, DropDataset, array_checksum, make_split,
                                    open_dataset, read_drop_file, read_manifest)

__all__ = ["FORMAT_VERSION", "DatasetError", "Drop", "DropDataset", "open_dataset", "read_drop_file", "read_manifest",
           "array_checksum", "make_split", "main"]


def _error(msg: str) -> None:
    print(f"error: {' '.join(str(msg).split())}", file=sys.stderr)


def _cmd_generate(args) -> int:
    # Generation needs the simulator: it lives in datagen, imported only for this command.
    from datagen.generate import GenerationConflict, GenerationInterrupted, generate
    from perception.errors import CalibrationError
    from rig.cli import CliError, check_output_dir
    from sim.errors import SimError

    try:
        check_output_dir(args.out, "--out")
    except CliError as exc:
        _error(str(exc))
        return 2
    try:
        res = generate(args.scenario, args.count, args.seed, args.out, args.workers, progress=not args.quiet)
    except GenerationInterrupted as exc:
        _error(str(exc))
        return 130
    except KeyboardInterrupt:  # outside the drop loop (calibrating, checking or finishing)
        _error("interrupted; the files written so far are complete: run the same command again to resume")
        return 130
    except (GenerationConflict, SimError) as exc:
        _error(str(exc))
        return 2
    except CalibrationError as exc:
        _error(f"calibration failed: {exc}")
        return 1
    except DatasetError as exc:
        _error(str(exc))
        return 1
    except OSError as exc:
        _error(f"{_os_error(exc)}; the files written so far are complete: fix the cause and run the same command "
               f"again to resume")
        return 2
    rate = res.processed_now / res.seconds if res.seconds > 0 else float("nan")
    print(f"{res.path}: {res.accepted} accepted drops of {res.attempted} seeds; this run simulated "
          f"{res.processed_now} seeds in {res.seconds:.1f} s ({rate:.2f} seeds/s)")
    if res.exclusions:
        print("  exclusions: " + ", ".join(f"{k} {v}" for k, v in sorted(res.exclusions.items())))
    return 0


def _os_error(exc: OSError) -> str:
    """One line for an OSError: what failed and where (the folder, for a temporary file's error)."""
    from rig.files import is_temp_name

    what = exc.strerror or str(exc) or type(exc).__name__
    where = Path(exc.filename) if exc.filename else None
    if where is not None and is_temp_name(where.name):
        where = where.parent
    return f"I/O error ({type(exc).__name__}): {what}" + (f": {where}" if where is not None else "")


def _cmd_stats(args) -> int:
    from perception.data.stats import run_stats
    from rig.cli import IMAGE_SUFFIXES, CliError, check_output_file

    try:
        if args.plot is not None:
            check_output_file(args.plot, "--plot", IMAGE_SUFFIXES)
        if args.json is not None:
            check_output_file(args.json, "--json", (".json",))
    except CliError as exc:
        _error(str(exc))
        return 2
    try:
        ds = open_dataset(args.folder)
    except DatasetError as exc:
        _error(str(exc))
        return 2
    try:
        run_stats(ds, args.plot, args.json)
    except DatasetError as exc:  # a drop file failed its check
        _error(str(exc))
        return 1
    except OSError as exc:  # e.g. --plot / --json cannot be written
        _error(_os_error(exc))
        return 2
    return 0


def _cmd_verify(args) -> int:
    try:
        ds = open_dataset(args.folder)
        errors = ds.verify()
    except DatasetError as exc:
        _error(str(exc))
        return 2
    except OSError as exc:
        _error(_os_error(exc))
        return 2
    for e in errors:
        print(f"bad: {e}", file=sys.stderr)
    print(f"{ds.path}: {len(ds) - len(errors)} of {len(ds)} drop files good")
    return 1 if errors else 0


def _cmd_import_authors(args) -> int:
    from perception.data.authors_import import import_authors, load_calibration_file

    try:
        calib = load_calibration_file(args.calibration) if args.calibration is not None else None
        import_authors(args.archive, args.out, calibration=calib, progress=not args.quiet)
    except DatasetError as exc:
        _error(str(exc))
        return 2
    except OSError as exc:
        _error(_os_error(exc))
        return 2
    return 0


def build_parser() -> argparse.ArgumentParser:
    from rig.cli import Parser, non_negative_int, positive_int

    p = Parser(prog="python -m perception.dataset", description="Generate, check and summarise drop datasets "
               "(format: docs/dataset_format.md).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    g = sub.add_parser("generate", help="simulate drops until COUNT are accepted (resumable)")
    g.add_argument("--scenario", required=True, help="scenario YAML path or bundled name (cube_30cm, cube_35cm, "
                                                     "prism_30cm)")
    g.add_argument("--count", type=positive_int, required=True, help="accepted drops wanted")
    g.add_argument("--seed", type=non_negative_int, default=0,
                   help="base seed: drops use seeds SEED, SEED+1, ... (default 0; see docs/seeds.md for the blocks)")
    g.add_argument("--out", type=Path, required=True, help="dataset folder (created; rerun to resume)")
    g.add_argument("--workers", type=positive_int, default=None, help="worker processes (default: os.cpu_count())")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate)
    s = sub.add_parser("stats", help="print summary numbers and draw the paper's Fig. 4")
    s.add_argument("folder", type=Path, help="dataset folder")
    s.add_argument("--plot", type=Path, default=None, help="image path for the figure (.png, .pdf, .svg)")
    s.add_argument("--json", type=Path, default=None, help="also write the summary as JSON")
    s.set_defaults(func=_cmd_stats)
    v = sub.add_parser("verify", help="read every drop file and check its checksum")
    v.add_argument("folder", type=Path, help="dataset folder")
    v.set_defaults(func=_cmd_verify)
    a = sub.add_parser("import-authors", help="convert the authors' published archive (dataset_archive/audio, "
                                              "obs_traj, trajectory, partition.json) into this format")
    a.add_argument("archive", type=Path, help="the archive: its folder, its dataset_archive folder, or a .zip/.tar")
    a.add_argument("--out", type=Path, required=True, help="new dataset folder")
    a.add_argument("--calibration", type=Path, default=None,
                   help="JSON calibration of the authors' setup (Calibration.to_dict() form: wrist_camera, "
                        "mic_positions_m, object_rest_height_m); without it end points in metres are unknown")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.set_defaults(func=_cmd_import_authors)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
