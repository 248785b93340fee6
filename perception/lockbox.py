"""Lockbox sets: one per scenario under `realistic` sensors, generated once, scored once, at the end.

    python -m perception.lockbox status
    python -m perception.lockbox generate cube_30cm [--out data/lockbox/cube_30cm] [--workers N]
    python -m perception.lockbox score cube_30cm --checkpoints checkpoints --report R.json [--markdown R.md] --final

A lockbox is a dataset whose figures no choice was made on: no training, no early stopping, no model variant, no
hyper-parameter, no preset. The rule (docs/results.md, "Lockboxes") is enforced here, not left to a convention:

- `generate` simulates the lockbox's `LockboxSpec` (the bundled scenario, which must use the `realistic` preset; the
  seeds of its `rig.seeds` lockbox block; a fixed count) with a lockbox marker in the manifest (the "lockbox" key),
  and records the dataset's digests in the committed registry `docs/lockbox.json`. A lockbox the registry already
  holds is not generated again (an interrupted generation resumes: nothing is recorded before it completes).
- `perception.evaluate` refuses a folder with the marker (`refusal`); only `score` scores it.
- `score` refuses without `--final` (the acknowledgement that the checkpoints are the models to be compared, trained
  and chosen), refuses a set whose digests differ from the recorded ones (a regenerated, extended or edited set),
  whose marker names another lockbox, or whose scenario's `sensors:` section has changed since (the preset was not
  final), and refuses a second scoring: the registry records when, with which checkpoint
  files (sha256) and code commit, and the result; the folder gets `lockbox_scored.json` too. An attempt that started
  but did not finish (a crash, Ctrl-C: no figure was printed) may be repeated with the very same checkpoint files only.

The digests (`dataset_digests`): `manifest_sha256` over `dataset.json`'s bytes; `content_sha256` over `dataset.json`,
`split.json` and every drop file's name and stored checksum in seed order (each drop file's checksum covers its
arrays and is verified when the drop is read, so an edited drop fails either its own check or the digest).

Exit status: 0 done; 1 a drop file failed its check or the generation failed (see `perception.dataset`); 2 refused
or bad input (one line on stderr: a refusal says why); 130 interrupted.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from perception.errors import PerceptionError

ROOT = Path(__file__).resolve().parent.parent
REGISTRY_PATH = ROOT / "docs" / "lockbox.json"
"""The committed registry of lockbox events (generated, scored); `main(registry=...)` points tests elsewhere."""
REGISTRY_FORMAT = "dropfind-lockbox-registry"
REGISTRY_VERSION = 1
MARKER_KEY = "lockbox"
"""The manifest key that marks a lockbox folder."""
SCORED_FILE = "lockbox_scored.json"
"""Written into a lockbox folder when it is scored (a second record beside the registry's)."""
DEFAULT_DATA_ROOT = Path("data") / "lockbox"
REQUIRED_PRESET = "realistic"


class LockboxError(PerceptionError):
    """A lockbox refusal (generated already, scored already, altered, not final) or bad input; one line."""


@dataclass(frozen=True)
class LockboxSpec:
    """What a lockbox is: fixed before it exists, so that no figure can choose it.

    Attributes:
        name: the registry key. scenario: the bundled scenario (name or path) it is simulated from. block: its
        `rig.seeds` block (seeds from the block's start). count: accepted drops. preset: the sensor preset the
        scenario must have.
    """

    name: str
    scenario: str
    block: str
    count: int
    preset: str = REQUIRED_PRESET

    def marker(self) -> dict:
        """The manifest's lockbox marker (part of the dataset's identity, so a plain generate cannot extend it)."""
        from rig.seeds import block

        b = block(self.block)
        return {"name": self.name, "seed_block": self.block, "seeds": [b.start, b.stop], "count": int(self.count),
                "preset": self.preset, "scored_by": "python -m perception.lockbox score"}


LOCKBOXES: dict[str, LockboxSpec] = {
    # 400 drops each: as W, whose per-drop differences (sd about 1.5 cm) resolve a 0.15 cm margin at 95 %.
    "cube_30cm": LockboxSpec("cube_30cm", "cube_30cm", "lockbox_cube_30cm", 400),
    "cube_35cm": LockboxSpec("cube_35cm", "cube_35cm", "lockbox_cube_35cm", 400),
    "prism_30cm": LockboxSpec("prism_30cm", "prism_30cm", "lockbox_prism_30cm", 400),
    # The three above were scored with the checkpoints of 2026-12-21; models trained after them are scored here.
    "cube_30cm_2": LockboxSpec("cube_30cm_2", "cube_30cm", "lockbox2_cube_30cm", 400),
    # cube_30cm_2 was scored with the checkpoints of 2026-12-21 evening; the baselines retrained after it are here.
    "cube_30cm_3": LockboxSpec("cube_30cm_3", "cube_30cm", "lockbox3_cube_30cm", 400),
}
"""The project's lockboxes, one per scenario (docs/seeds.md's lockbox blocks)."""


# --- the registry ---------------------------------------------------------------------------------------------------
def empty_registry() -> dict:
    return {"format": REGISTRY_FORMAT, "version": REGISTRY_VERSION,
            "rule": "a lockbox is generated once, with the final realistic preset, and scored once, with the final "
                    "checkpoints, by python -m perception.lockbox (docs/results.md, Lockboxes); never edit by hand",
            "lockboxes": {}}


def read_registry(path: Path = REGISTRY_PATH) -> dict:
    """The registry (an empty one if the file does not exist yet).

    Raises:
        LockboxError: unreadable, or not a registry of this format.
    """
    path = Path(path)
    if not path.exists():
        return empty_registry()
    try:
        reg = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LockboxError(f"{path}: unreadable lockbox registry ({exc})") from None
    if (not isinstance(reg, dict) or reg.get("format") != REGISTRY_FORMAT or reg.get("version") != REGISTRY_VERSION
            or not isinstance(reg.get("lockboxes"), dict)):
        raise LockboxError(f"{path}: not a {REGISTRY_FORMAT} version {REGISTRY_VERSION} file")
    return reg


def write_registry(reg: dict, path: Path = REGISTRY_PATH) -> None:
    from rig.files import atomic_output

    with atomic_output(Path(path), durable=True) as tmp:
        Path(tmp).write_text(json.dumps(reg, indent=2) + "\n")


def spec_of(name: str, specs: dict | None = None) -> LockboxSpec:
    specs = LOCKBOXES if specs is None else specs
    if name not in specs:
        raise LockboxError(f"no lockbox {name!r}; lockboxes: {', '.join(specs)}")
    return specs[name]


# --- digests and the marker -----------------------------------------------------------------------------------------
def dataset_digests(folder) -> dict:
    """{"manifest_sha256", "content_sha256", "n_drops"} of a complete dataset folder (see the module docstring).

    Raises:
        DatasetError: not a complete dataset, or a drop file without a readable checksum.
    """
    import numpy as np

    from perception.data.format import CHECKSUM_KEY, MANIFEST_NAME, SPLIT_NAME, DatasetError, open_dataset

    ds = open_dataset(folder)                       # checks the manifest, the split and that every drop file exists
    manifest_bytes = (ds.path / MANIFEST_NAME).read_bytes()
    h = hashlib.sha256()
    h.update(b"dataset.json\0" + manifest_bytes + b"\0split.json\0" + (ds.path / SPLIT_NAME).read_bytes() + b"\0")
    for seed in ds.seeds:
        path = ds.drop_path(seed)
        try:
            with np.load(path, allow_pickle=False) as npz:
                checksum = str(npz[CHECKSUM_KEY])
        except Exception as exc:  # noqa: BLE001 - zipfile/numpy raise many types for damaged bytes
            raise DatasetError(f"{path}: no readable checksum ({type(exc).__name__}: {exc})") from None
        h.update(path.name.encode() + b"\0" + checksum.encode() + b"\0")
    return {"manifest_sha256": hashlib.sha256(manifest_bytes).hexdigest(), "content_sha256": h.hexdigest(),
            "n_drops": len(ds.seeds)}


def marker_of(manifest: dict) -> dict | None:
    """The lockbox marker of a dataset manifest, or None for an ordinary dataset."""
    return manifest.get(MARKER_KEY) if isinstance(manifest, dict) else None


def refusal(manifest: dict, folder) -> str | None:
    """Why a command other than `score` must not read this dataset (a lockbox), or None for an ordinary one."""
    m = marker_of(manifest)
    if m is None:
        return None
    name = m.get("name", "?") if isinstance(m, dict) else "?"
    return (f"{folder} is the lockbox {name!r}; it is scored once, at the end, only by `python -m perception.lockbox "
            f"score {name} --checkpoints DIR --report R.json --final` (docs/results.md, Lockboxes)")


def refuse_lockbox(dataset, what: str, error=None) -> None:
    """Raise `error` (default DatasetError) with `refusal`'s message when `dataset` (an ObservationDataset or a
    DropDataset) is a lockbox: every reader but `score` calls this before it looks at a drop."""
    drops = getattr(dataset, "drops", dataset)
    why_not = refusal(drops.manifest, what)
    if why_not:
        if error is None:
            from perception.data.format import DatasetError as error
        raise error(why_not)


# --- generate -------------------------------------------------------------------------------------------------------
def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _display_path(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(Path(path).resolve())


def _resolve_recorded(text: str) -> Path:
    p = Path(text)
    return p if p.is_absolute() else ROOT / p


def generate_lockbox(name: str, out=None, workers: int | None = None, *, registry: Path = REGISTRY_PATH,
                     specs: dict | None = None, progress: bool = True, log=None) -> dict:
    """Generate (or resume) the lockbox `name` and record it; returns its registry entry.

    Raises:
        LockboxError: the registry holds it already, the scenario's preset is not the spec's, the block is too small.
        datagen.generate.GenerationConflict, GenerationInterrupted, DatasetError, SimError, CalibrationError: as
            `perception.dataset generate`.
    """
    from datagen.generate import generate  # the simulator: only for this command
    from rig.seeds import block
    from sim.scenario import load_scenario

    spec = spec_of(name, specs)
    reg = read_registry(registry)
    if name in reg["lockboxes"]:
        e = reg["lockboxes"][name]["generated"]
        raise LockboxError(f"lockbox {name!r} was generated on {e['utc']} ({e['path']}, content digest "
                           f"{e['content_sha256'][:16]}...); a lockbox is generated once")
    scenario = load_scenario(spec.scenario)
    if scenario.sensors.preset != spec.preset:
        raise LockboxError(f"scenario {spec.scenario!r} has sensors preset {scenario.sensors.preset!r}; lockbox "
                           f"{name!r} needs {spec.preset!r}")
    seeds = block(spec.block)
    out = Path(out) if out is not None else ROOT / DEFAULT_DATA_ROOT / name
    res = generate(scenario, spec.count, seeds.start, out, workers, progress=progress, log=log,
                   lockbox=spec.marker())
    from perception.data.format import read_manifest

    manifest = read_manifest(out)
    if manifest.get("last_seed", seeds.stop) >= seeds.stop:
        raise LockboxError(f"{out}: the last accepted seed {manifest.get('last_seed')} lies outside block "
                           f"{spec.block!r} ({seeds.start}-{seeds.stop - 1})")
    digests = dataset_digests(out)
    entry = {"generated": {"utc": _utc_now(), "path": _display_path(out), "scenario": spec.scenario,
                           "scenario_name": manifest.get("scenario_name"), "preset": spec.preset,
                           "seed_block": spec.block, "base_seed": seeds.start, "last_seed": manifest["last_seed"],
                           "count": spec.count, "attempted": res.attempted,
                           "code_fingerprint": manifest.get("code_fingerprint"),
                           "git_commit": manifest.get("software", {}).get("git_commit"), **digests},
             "scored": None}
    # Read again: the generation takes hours, and another lockbox may have been generated or scored meanwhile (its
    # record must not be overwritten with the registry as it was when this one started).
    reg = read_registry(registry)
    if name in reg["lockboxes"]:
        raise LockboxError(f"lockbox {name!r} was recorded by another process while this one generated it; "
                           f"{out} was left as it is, the registry's record kept")
    reg["lockboxes"][name] = entry
    write_registry(reg, registry)
    return entry


# --- score ----------------------------------------------------------------------------------------------------------
def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _git_commit() -> dict:
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=5, check=False)
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return {}
    if head.returncode != 0:
        return {}
    return {"git_commit": head.stdout.strip(), "git_dirty": bool(dirty.stdout.strip())}


def check_scorable(name: str, data, registry: Path = REGISTRY_PATH, specs: dict | None = None) -> tuple[dict, Path]:
    """(registry entry, dataset folder) of a lockbox that may be scored now, else the refusal.

    Raises:
        LockboxError: unknown or not generated, scored already, the folder's marker or digests differ, the folder
            says it was scored.
    """
    spec_of(name, specs)
    reg = read_registry(registry)
    entry = reg["lockboxes"].get(name)
    if entry is None:
        raise LockboxError(f"lockbox {name!r} has not been generated (`python -m perception.lockbox generate "
                           f"{name}`); nothing to score")
    scored = entry.get("scored")
    if scored is not None and scored.get("state") == "complete":
        raise LockboxError(f"lockbox {name!r} was scored on {scored['utc']} with checkpoints "
                           f"{', '.join(sorted(scored['checkpoints']))}; a lockbox is scored once (the result is in "
                           f"{registry})")
    gen = entry["generated"]
    folder = Path(data) if data is not None else _resolve_recorded(gen["path"])
    from perception.data.format import DatasetError, read_manifest

    try:
        manifest = read_manifest(folder)
    except DatasetError as exc:
        raise LockboxError(f"lockbox {name!r}: {exc}") from None
    marker = marker_of(manifest)
    if not isinstance(marker, dict) or marker.get("name") != name:
        raise LockboxError(f"{folder}: not the lockbox {name!r} (its manifest's lockbox marker is {marker!r})")
    _check_sensors_unchanged(spec_of(name, specs), manifest, folder)
    if (folder / SCORED_FILE).exists():
        raise LockboxError(f"{folder}: holds {SCORED_FILE}: this lockbox was scored already")
    try:
        digests = dataset_digests(folder)
    except DatasetError as exc:
        raise LockboxError(f"lockbox {name!r}: {exc}") from None
    if digests["manifest_sha256"] != gen["manifest_sha256"]:
        raise LockboxError(f"{folder}: its manifest's digest {digests['manifest_sha256'][:16]}... differs from the "
                           f"recorded {gen['manifest_sha256'][:16]}... (regenerated, extended or edited); refused")
    if digests["content_sha256"] != gen["content_sha256"]:
        raise LockboxError(f"{folder}: its content digest {digests['content_sha256'][:16]}... differs from the "
                           f"recorded {gen['content_sha256'][:16]}... (a drop file or the split changed); refused")
    return entry, folder


def _check_sensors_unchanged(spec: LockboxSpec, manifest: dict, folder: Path) -> None:
    """Refuse a lockbox whose scenario's `sensors:` section (the preset and its ranges) is no longer the one its
    drops were simulated with: its figures would describe another simulator than the models are shipped for."""
    from sim.scenario import load_scenario

    now = json.loads(json.dumps(load_scenario(spec.scenario).to_dict().get("sensors")))
    then = manifest.get("scenario", {}).get("sensors")
    if now != then:
        keys = sorted(k for k in set(now or {}) | set(then or {}) if (now or {}).get(k) != (then or {}).get(k))
        raise LockboxError(f"{folder}: scenario {spec.scenario!r}'s sensors section changed since lockbox "
                           f"{spec.name!r} was generated (differing: {', '.join(keys) or 'the section'}); a lockbox is "
                           f"generated with the final preset, so this one measures another simulator: refused")


def score_lockbox(name: str, checkpoints, report, markdown=None, data=None, final: bool = False, *,
                  registry: Path = REGISTRY_PATH, specs: dict | None = None, progress: bool = True) -> dict:
    """Score the lockbox `name` once with every checkpoint of a folder (and B1); returns the written report.

    Raises:
        LockboxError: not `final`, or any refusal of `check_scorable`, or a repeat of an unfinished attempt with
            other checkpoint files. EvaluationError, CheckpointError, DatasetError: as `perception.evaluate`.
    """
    from perception import evaluate as ev
    from perception.data.observation import ObservationDataset
    from rig.files import atomic_output

    if not final:
        raise LockboxError("scoring a lockbox happens once: pass --final to acknowledge that the checkpoints are the "
                           "final models to be compared (trained, chosen and shipped)")
    entry, folder = check_scorable(name, data, registry, specs)
    files = ev.find_checkpoints(checkpoints)
    ckpt_digests = {f.name: file_sha256(f) for f in files}
    attempt = entry.get("scored")
    if attempt is not None and attempt.get("checkpoints") != ckpt_digests:
        raise LockboxError(f"lockbox {name!r}: an attempt started on {attempt['utc']} with other checkpoint files "
                           f"did not finish; only the same files ({', '.join(sorted(attempt['checkpoints']))}) may "
                           f"repeat it")
    ds = ObservationDataset(folder, split=None)
    view_h, half = ev.scoring_settings(ds)
    models = ev.load_models(files)                 # a bad checkpoint is refused before the lockbox is touched
    reg = read_registry(registry)
    started = {"state": "started", "utc": _utc_now(), "checkpoints": ckpt_digests,
               "checkpoint_folder": _display_path(Path(checkpoints)), **_git_commit()}
    reg["lockboxes"][name]["scored"] = started
    write_registry(reg, registry)
    result = ev.evaluate(ds, models, view_h, half, progress=progress)
    out = {"lockbox": name, "dataset": _display_path(folder), "content_sha256": entry["generated"]["content_sha256"],
           "checkpoints": ckpt_digests, **{k: v for k, v in started.items() if k.startswith("git")},
           **result["report"]}
    table = ev.markdown_table(result["report"], {**result["info"], "dataset": f"lockbox {name} ({out['dataset']})"})
    with atomic_output(Path(report)) as tmp:
        Path(tmp).write_text(json.dumps(out, indent=2) + "\n")
    if markdown is not None:
        with atomic_output(Path(markdown)) as tmp:
            Path(tmp).write_text(table)
    done = {**started, "state": "complete", "utc": _utc_now(), "started_utc": started["utc"],
            "report": _display_path(Path(report)), "result": result["report"]}
    reg = read_registry(registry)
    reg["lockboxes"][name]["scored"] = done
    write_registry(reg, registry)
    with atomic_output(folder / SCORED_FILE) as tmp:
        Path(tmp).write_text(json.dumps({k: done[k] for k in ("utc", "checkpoints", "report")}, indent=2) + "\n")
    print(table, end="")
    return out


# --- status and the CLI ---------------------------------------------------------------------------------------------
def status_table(registry: Path = REGISTRY_PATH, specs: dict | None = None) -> str:
    """The lockboxes as a Markdown table: spec, generated (when, digest), scored (when)."""
    from rig.seeds import block

    reg = read_registry(registry)
    rows = ["| lockbox | scenario | seeds | count | generated | scored |", "| --- | --- | --- | --- | --- | --- |"]
    for name, spec in (LOCKBOXES if specs is None else specs).items():
        b = block(spec.block)
        e = reg["lockboxes"].get(name) or {}
        gen = e.get("generated")
        sc = e.get("scored")
        rows.append(f"| {name} | {spec.scenario} ({spec.preset}) | {spec.block} ({b.start}-{b.stop - 1}) | "
                    f"{spec.count} | "
                    + (f"{gen['utc']}, content {gen['content_sha256'][:12]}" if gen else "not yet") + " | "
                    + (f"{sc['state']} {sc['utc']}" if sc else "not yet") + " |")
    return "\n".join(rows) + "\n"


def build_parser():
    from rig.cli import Parser, description_of, positive_int

    p = Parser(prog="python -m perception.lockbox", description=description_of(__doc__))
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    sub.add_parser("status", help="print every lockbox: its spec, when it was generated and scored")
    g = sub.add_parser("generate", help="generate a lockbox once (resumable) and record its digests")
    g.add_argument("name", help=f"lockbox: {', '.join(LOCKBOXES)}")
    g.add_argument("--out", type=Path, default=None, help="dataset folder (default: data/lockbox/NAME)")
    g.add_argument("--workers", type=positive_int, default=None, help="worker processes (default: os.cpu_count())")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    s = sub.add_parser("score", help="score a lockbox once with the final checkpoints")
    s.add_argument("name", help=f"lockbox: {', '.join(LOCKBOXES)}")
    s.add_argument("--checkpoints", type=Path, required=True, help="folder of the final *.pt checkpoints")
    s.add_argument("--report", type=Path, required=True, help="JSON report path")
    s.add_argument("--markdown", type=Path, default=None, help="markdown table path")
    s.add_argument("--data", type=Path, default=None, help="the lockbox folder (default: the recorded path)")
    s.add_argument("--final", action="store_true",
                   help="acknowledge that these checkpoints are the final models (required)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None, registry: Path | None = None, specs: dict | None = None) -> int:
    """The CLI; `registry` and `specs` replace the committed registry and the lockbox table (tests only)."""
    from rig.cli import CliError, check_output_file, fail

    args = build_parser().parse_args(argv)
    registry = REGISTRY_PATH if registry is None else Path(registry)
    if args.command == "status":
        try:
            print(status_table(registry, specs), end="")
        except LockboxError as exc:
            return fail(exc)
        return 0
    if args.command == "generate":
        return _cmd_generate(args, registry, specs)
    from perception.data.format import DatasetError
    from perception.evaluate import EvaluationError

    try:
        check_output_file(args.report, "--report", (".json",))
        if args.markdown is not None:
            check_output_file(args.markdown, "--markdown", (".md",))
        score_lockbox(args.name, args.checkpoints, args.report, args.markdown, args.data, args.final,
                      registry=registry, specs=specs, progress=not args.quiet)
    except (CliError, LockboxError, EvaluationError, DatasetError, PerceptionError) as exc:
        return fail(exc)
    except OSError as exc:
        from rig.cli import os_error_text

        return fail(f"I/O error: {os_error_text(exc)}{': ' + str(exc.filename) if exc.filename else ''}")
    return 0


def _cmd_generate(args, registry: Path, specs: dict | None) -> int:
    from rig.cli import CliError, check_output_dir, fail

    try:
        if args.out is not None:
            check_output_dir(args.out, "--out")
        from datagen.generate import GenerationConflict, GenerationInterrupted
        from perception.data.format import DatasetError
        from perception.errors import CalibrationError
        from sim.errors import SimError
    except CliError as exc:
        return fail(exc)
    try:
        entry = generate_lockbox(args.name, args.out, args.workers, registry=registry, specs=specs,
                                 progress=not args.quiet, log=lambda msg: print(msg, file=sys.stderr))
    except GenerationInterrupted as exc:
        fail(exc)
        return 130
    except KeyboardInterrupt:
        fail("interrupted; the files written so far are complete: run the same command again to resume")
        return 130
    except (LockboxError, GenerationConflict, SimError) as exc:
        return fail(exc)
    except CalibrationError as exc:
        fail(f"calibration failed: {exc}")
        return 1
    except DatasetError as exc:
        fail(exc)
        return 1
    except OSError as exc:
        from rig.cli import os_error_text

        return fail(f"I/O error: {os_error_text(exc)}{': ' + str(exc.filename) if exc.filename else ''}")
    g = entry["generated"]
    print(f"lockbox {args.name}: {g['count']} drops in {g['path']} (seeds {g['base_seed']}-{g['last_seed']}), "
          f"content digest {g['content_sha256']}; recorded in {_display_path(registry)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
