"""Generating a drop dataset: seeded drops in parallel processes, resumable, deterministic in the worker count.

Drop seeds are `base_seed, base_seed + 1, ...`. Each seed is simulated (`sim.drop.simulate_drop`, both cameras and the
microphone array), both videos are tracked (`perception.vision.tracking.ColorTracker`), the paper's exclusion rules
are applied
(`perception.vision.trajectory.exclusion_reasons` with the simulator's left-table / hit-robot / at-rest flags) and the
drop is
written either as an accepted `drops/drop_<seed>.npz` or as a `rejected/seed_<seed>.json` record. The dataset is the
first `count` accepted seeds in seed order, whatever the number of workers; seeds after the `count`-th accepted one that
parallel workers finished anyway are deleted at the end. Every file is written atomically (temporary file in the same
folder, fsync, os.replace), so an interrupted run (Ctrl-C, a killed process, a power cut) leaves only complete
files, and rerunning the same command skips every seed that has a file and finishes the job.

The table-plane calibration is done once per dataset, at the release pose before the release (the arm's release pose
is the same for every drop of a scenario): one still per camera, the wrist camera's at 640x480 and the ceiling camera's
at `sim.markers.calibration_still_intrinsics` (1280x960 for the bundled scenarios), `calibrate_table_plane`, rescaled
to the tracking resolutions and stored in the manifest.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version as package_version
from pathlib import Path
from typing import Any

import numpy as np

from perception.audio.features import PeakPickerConfig, detect_bounce_peaks
from perception.data.format import (AUDIO_SCALE, DROPS_DIR, FORMAT_NAME, FORMAT_VERSION, MANIFEST_NAME,
                                    REJECTED_DIR, SPLIT_NAME, DatasetError, atomic_write_json, drop_filename,
                                    is_temp_name, list_drop_seeds, list_rejected_seeds, make_split,
                                    read_drop_file, read_manifest, rejected_filename, remove_temp_files,
                                    quantise_audio, write_drop_file)

TRUE_TRAJECTORY_RATE_HZ = 250.0  # every 4th step of the 1 ms physics
SIMULATION_ERROR = "simulation_error"
# The primary exclusion reason of a drop is the first of its reasons in this order (simulator flags first: a drop that
# fell off the table is also lost by the ceiling camera, and "left_table" is the cause).
REASON_PRIORITY = ("left_table", "hit_robot", "not_at_rest", "never_left_wrist_view", "not_seen_by_wrist_camera",
                   "lost_by_ceiling_camera", SIMULATION_ERROR)
CALIBRATION_WRIST_STILL = (640, 480)


class GenerationConflict(DatasetError):
    """The output folder holds another dataset (other scenario, base seed or settings), or another process writes it."""


class GenerationInterrupted(DatasetError):
    """Generation stopped before `count` accepted drops existed (Ctrl-C or a stop hook); rerun to resume."""


@dataclass(frozen=True)
class GenerationOptions:
    """Settings that shape the data (stored in the manifest; a resumed run must use the same)."""

    true_trajectory_rate_hz: float = TRUE_TRAJECTORY_RATE_HZ
    max_post_gap_frames: int = 15
    peak_picker: PeakPickerConfig = PeakPickerConfig()

    def to_dict(self) -> dict:
        from perception.vision.tracking import ColorTracker

        return {"true_trajectory_rate_hz": self.true_trajectory_rate_hz,
                "max_post_gap_frames": self.max_post_gap_frames,
                "peak_picker": self.peak_picker.to_dict(),
                "tracker": dataclasses.asdict(ColorTracker()),
                "audio": {"dtype": "int16", "layout": "channels_first (7, samples)", "scale": AUDIO_SCALE},
                "reason_priority": list(REASON_PRIORITY)}


@dataclass
class GenerationResult:
    """What a generate call did.

    Attributes:
        complete: the dataset holds `count` accepted drops and its split/normaliser were written.
        accepted, attempted: accepted drops and processed seeds in the dataset's seed range.
        exclusions: primary exclusion reason -> number of rejected seeds.
        processed_now: seeds simulated by this call.
        seconds: wall time of this call.
    """

    path: Path
    complete: bool
    accepted: int
    attempted: int
    exclusions: dict[str, int] = field(default_factory=dict)
    processed_now: int = 0
    seconds: float = 0.0
    seed_seconds: float = 0.0  # summed wall time of the seeds processed by this call, inside their workers


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def software_info() -> dict:
    info: dict[str, Any] = {"name": "dropfind", "python": sys.version.split()[0], "numpy": np.__version__}
    try:
        info["version"] = package_version("dropfind")
    except PackageNotFoundError:  # not installed: keep going
        info["version"] = "unknown"
    try:
        info["pybullet"] = package_version("pybullet")
    except PackageNotFoundError:
        pass
    try:
        root = Path(__file__).resolve().parent.parent
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            info["git_commit"] = out.stdout.strip()
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=5)
            info["git_dirty"] = bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return info


FINGERPRINT_TREES = (("sim", "**/*.py"), ("rig", "*.py"), ("robots", "**/*"), ("scenarios", "*.yaml"))
"""The source trees that shape a drop, as (folder, glob) under the project root."""
FINGERPRINT_FILES = ("perception/vision/tracking.py", "perception/vision/trajectory.py",
                     "perception/vision/calibration.py", "perception/audio/features.py", "perception/data/format.py",
                     "datagen/generate.py")
"""The perception and generation modules that shape a drop file (a test checks that each exists)."""


def code_fingerprint() -> str:
    """sha256 (16 hex digits) over the source files that shape a drop: `FINGERPRINT_TREES` and `FINGERPRINT_FILES`
    (paths and contents, sorted)."""
    import hashlib

    root = Path(__file__).resolve().parent.parent
    files = [root / f for f in FINGERPRINT_FILES]
    for sub, pattern in FINGERPRINT_TREES:
        files += [p for p in (root / sub).glob(pattern) if p.is_file() and "__pycache__" not in p.parts]
    h = hashlib.sha256()
    for p in sorted(set(files)):
        if p.suffix != ".pyc":
            h.update(str(p.relative_to(root)).encode() + b"\0")
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


# --- calibration ----------------------------------------------------------------------------------------------------
def _camera_dict(camera) -> dict:
    k = camera.intrinsics
    return {"width": int(k.width), "height": int(k.height), "K": k.K.tolist(),
            "T_world_cam": np.asarray(camera.T_world_cam, dtype=float).tolist()}


def detection_summary(mapping, w_det, c_det) -> dict:
    """The manifest's record of a ceiling-to-wrist calibration: corners and boards each camera saw, the corners both
    saw, and the mapping's residuals (wrist px)."""
    return {"wrist_corners": len(w_det), "wrist_boards": list(w_det.boards),
            "ceiling_corners": len(c_det), "ceiling_boards": list(c_det.boards),
            "common_corners": int(len(np.intersect1d(w_det.ids, c_det.ids))),
            "rms_px": mapping.rms_px, "max_error_px": mapping.max_error_px}


def calibrate_dataset(scenario) -> dict:
    """Calibrate the ceiling -> wrist table-plane mapping at the scenario's release pose (before the release).

    Returns the manifest's `calibration` and `cameras` sections: {"calibration": {...}, "cameras": {...}}.

    Raises:
        perception.errors.CalibrationError: fewer than 4 ChArUco corners common to both stills (the arm may hide
            boards from the ceiling camera); the message says how many each camera found.
    """
    from perception.vision.calibration import calibrate_from_detections, detect_charuco_corners
    from rig.cameras import PinholeCamera
    from sim.world import drop_seeds
    from rig.charuco import calibration_still_intrinsics
    from sim.world import DropWorld

    if not scenario.markers.enabled:
        raise DatasetError(f"scenario {scenario.name!r}: markers.enabled is false; the dataset needs the ChArUco "
                           f"boards to map the ceiling track into the wrist frame")
    with DropWorld(scenario) as world:
        world.prepare_release(drop_seeds(0)[0])  # the arm's release pose does not depend on the seed
        wrist_cam, ceiling_cam = world.release_camera, world.ceiling_camera
        wrist_still = PinholeCamera(world.wrist_intrinsics.scaled(*CALIBRATION_WRIST_STILL), wrist_cam.T_world_cam)
        height = float(ceiling_cam.T_world_cam[2, 3])
        ceiling_still = PinholeCamera(calibration_still_intrinsics(ceiling_cam.intrinsics, height, scenario.markers),
                                      ceiling_cam.T_world_cam)
        w_img = world.render(wrist_still)
        c_img = world.render(ceiling_still)
    w_det = detect_charuco_corners(w_img, scenario.markers, "wrist still")
    c_det = detect_charuco_corners(c_img, scenario.markers, "ceiling still")
    still = calibrate_from_detections(w_det, c_det)
    mapping = still.rescaled((wrist_cam.intrinsics.width, wrist_cam.intrinsics.height),
                             (ceiling_cam.intrinsics.width, ceiling_cam.intrinsics.height))
    calibration = {
        "mapping": mapping.to_dict(),
        "still_mapping": still.to_dict(),
        "wrist_still_size": list(still.wrist_size),
        "ceiling_still_size": list(still.ceiling_size),
        **detection_summary(mapping, w_det, c_det),
        "note": "H_wrist_from_ceiling maps ceiling px -> wrist px (homogeneous, pixel (0,0) = centre of the top-left "
                "pixel) at the tracking resolutions wrist_size / ceiling_size; rms_px in wrist px",
    }
    cameras = {"wrist": _camera_dict(wrist_cam), "ceiling": _camera_dict(ceiling_cam),
               "note": "wrist = the wrist camera at the release pose; K at the tracking resolution; T_world_cam maps "
                       "OpenCV camera-frame points (x right, y down, z forward) to world points (m)"}
    return {"calibration": calibration, "cameras": cameras}


# --- one seed -------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WorkerContext:
    """What a worker needs to process seeds (picklable)."""

    scenario: Any  # sim.scenario.Scenario (pickled as is: its dict form need not round-trip through the loader)
    mapping_dict: dict
    out: str
    options: GenerationOptions


_CTX: dict[str, Any] = {}


def _init_worker(ctx: WorkerContext, ignore_sigint: bool = True) -> None:
    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and lets running drops finish
    from perception.vision.calibration import TablePlaneMapping
    from perception.vision.tracking import ColorTracker
    _CTX["scenario"] = ctx.scenario
    _CTX["mapping"] = TablePlaneMapping.from_dict(ctx.mapping_dict)
    _CTX["tracker"] = ColorTracker()
    _CTX["out"] = Path(ctx.out)
    _CTX["options"] = ctx.options


def primary_reason(reasons) -> str:
    """The first of `reasons` in REASON_PRIORITY (which lists every reason `exclusion_reasons` can return)."""
    for r in REASON_PRIORITY:
        if r in reasons:
            return r
    raise ValueError(f"no exclusion reason of {list(reasons)} is in REASON_PRIORITY {REASON_PRIORITY}")


def _decimated_indices(n: int, time_step_s: float, rate_hz: float) -> np.ndarray:
    step = max(1, int(round(1.0 / (rate_hz * time_step_s))))
    idx = np.arange(0, n, step)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    return idx


def pcm_bounce_peaks(pcm: np.ndarray, clip, options: GenerationOptions):
    """The audio peaks of a drop, found in its stored PCM (accepted drops and rejection records alike)."""
    return detect_bounce_peaks(pcm.astype(np.float32) / np.float32(AUDIO_SCALE), clip.sample_rate, clip.start_time_s,
                               options.peak_picker)


def drop_arrays(record, wrist_track: np.ndarray, ceiling_track: np.ndarray, trajectory, options: GenerationOptions,
                reason: str = "", pcm: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The arrays of one drop file (see docs/dataset_format.md) from a `sim.drop.DropRecord` and its tracks."""
    clip = record.audio
    pcm = quantise_audio(clip.samples) if pcm is None else pcm
    peaks = pcm_bounce_peaks(pcm, clip, options)
    impacts = record.impacts
    first = impacts[0] if impacts else None
    idx = _decimated_indices(len(record.t_s), record.scenario.physics.time_step_s, options.true_trajectory_rate_hz)
    end = np.asarray(record.end_position_m, dtype=float)
    nan = float("nan")
    return {
        "format_version": np.int64(FORMAT_VERSION),
        "seed": np.int64(record.seed),
        "scenario_name": np.str_(record.scenario.name),
        "exclusion_reason": np.str_(reason),
        "audio": pcm,
        "sample_rate": np.int64(clip.sample_rate),
        "audio_start_time_s": np.float64(clip.start_time_s),
        "frame_times_s": np.asarray(record.frame_times_s, dtype=np.float64),
        "wrist_track_px": np.asarray(wrist_track, dtype=np.float64),
        "ceiling_track_px": np.asarray(ceiling_track, dtype=np.float64),
        "observed_px": np.asarray(trajectory.observed, dtype=np.float64),
        "post_px": np.asarray(trajectory.post, dtype=np.float64),
        "complete_px": np.asarray(trajectory.complete, dtype=np.float64),
        "last_wrist_frame": np.int64(trajectory.last_wrist_frame),
        "n_observed": np.int64(trajectory.n_observed),
        "n_post": np.int64(trajectory.n_post),
        "true_t_s": np.asarray(record.t_s[idx], dtype=np.float32),
        "true_position_m": np.asarray(record.position_m[idx], dtype=np.float32),
        "end_position_m": end.astype(np.float64),
        "end_xy_m": end[:2].astype(np.float64),
        "end_wrist_px": np.asarray(record.true_release_camera.project(end[None])[0], dtype=np.float64),
        "ends_outside_wrist_view": np.bool_(record.ends_outside_wrist_view),
        "n_impacts": np.int64(len(impacts)),
        "first_impact_t_s": np.float64(first.t_s if first else nan),
        "first_impact_xy_m": np.asarray(first.position_m[:2] if first else [nan, nan], dtype=np.float64),
        "last_impact_t_s": np.float64(impacts[-1].t_s if impacts else nan),
        "travel_after_first_impact_m": np.float64(record.travel_after_first_impact_m),
        "path_after_first_impact_m": np.float64(record.path_length_after_first_impact_m),
        "rest_time_s": np.float64(record.rest_time_s if record.rest_time_s is not None else nan),
        "audio_peak_times_s": peaks.times_s.astype(np.float64),
        "bounce_duration_s": np.float64(peaks.duration_s),
        "true_bounce_duration_s": np.float64(impacts[-1].t_s - first.t_s if first else nan),
    }


def _finite_or_none(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def process_seed(seed: int) -> dict:
    """Simulate, track, judge and write one seed (in a worker initialised by `_init_worker`); returns a summary.

    An exception raised by the simulation, the tracking or the trajectory building is recorded as a
    `simulation_error` rejection; an error while writing the seed's file (OSError such as a full disk, or DatasetError)
    propagates, so no record is left and a rerun retries the seed.
    """
    from perception.vision.trajectory import build_trajectory, exclusion_reasons, valid_frames
    from sim.drop import simulate_drop

    sc, mapping, tracker, out, options = (_CTX["scenario"], _CTX["mapping"], _CTX["tracker"], _CTX["out"],
                                          _CTX["options"])
    t0 = time.perf_counter()
    arrays = None
    try:
        record = simulate_drop(sc, int(seed))
        wrist = tracker.track_frames(record.wrist_frames)
        ceiling = tracker.track_frames(record.ceiling_frames)
        at_rest = record.rest_time_s is not None
        reasons = exclusion_reasons(wrist, ceiling, left_table=record.left_table, at_rest=at_rest,
                                    hit_robot=record.hit_robot, max_post_gap_frames=options.max_post_gap_frames)
        pcm = quantise_audio(record.audio.samples)
        if not reasons:
            traj = build_trajectory(wrist, ceiling, mapping)
            arrays = drop_arrays(record, wrist, ceiling, traj, options, pcm=pcm)
        else:
            reason = primary_reason(reasons)
            impacts = record.impacts
            end = record.end_position_m
            peaks = pcm_bounce_peaks(pcm, record.audio, options)
            info = {"seed": int(seed), "exclusion_reason": reason, "exclusion_reasons": list(reasons),
                    "left_table": bool(record.left_table), "hit_robot": bool(record.hit_robot), "at_rest": at_rest,
                    "rest_time_s": record.rest_time_s, "n_impacts": len(impacts),
                    "travel_after_first_impact_m": float(record.travel_after_first_impact_m),
                    "end_position_m": [float(v) for v in end],
                    "ends_outside_wrist_view": bool(record.ends_outside_wrist_view),
                    "wrist_frames_seen": int(valid_frames(wrist).sum()),
                    "ceiling_frames_seen": int(valid_frames(ceiling).sum()),
                    "n_frames": int(len(wrist)),
                    "bounce_duration_s": _finite_or_none(peaks.duration_s)}
    except Exception as exc:  # noqa: BLE001 - recorded, counted, and the run stops after too many
        reason = SIMULATION_ERROR
        info = {"seed": int(seed), "exclusion_reason": reason, "exclusion_reasons": [reason],
                "error": f"{type(exc).__name__}: {exc}"}
    # Writing is outside the catch: an I/O error must not become a permanent rejection.
    if arrays is not None:
        write_drop_file(out / DROPS_DIR / drop_filename(seed), arrays)
        return {"seed": int(seed), "accepted": True, "reason": "", "seconds": time.perf_counter() - t0}
    atomic_write_json(out / REJECTED_DIR / rejected_filename(seed), info)
    return {"seed": int(seed), "accepted": False, "reason": reason, "error": info.get("error"),
            "seconds": time.perf_counter() - t0}


# --- the run --------------------------------------------------------------------------------------------------------
# Scenario sections that do not shape a drop: a dataset stays the same dataset when they change.
NON_DROP_SECTIONS = ("recovery", "driver", "devices")


def _identity(manifest: dict) -> dict:
    scenario = manifest.get("scenario")
    if isinstance(scenario, dict):
        scenario = {k: v for k, v in scenario.items() if k not in NON_DROP_SECTIONS}
    return {"format_version": manifest.get("format_version"), "scenario": scenario,
            "base_seed": manifest.get("base_seed"), "generation": manifest.get("generation"),
            "lockbox": manifest.get("lockbox")}


def _differences(old: dict, new: dict) -> list[str]:
    out = []
    if old["format_version"] != new["format_version"]:
        out.append(f"format_version {old['format_version']} vs {new['format_version']}")
    if old["base_seed"] != new["base_seed"]:
        out.append(f"base seed {old['base_seed']} vs {new['base_seed']}")
    if old["scenario"] != new["scenario"]:
        a, b = old["scenario"] or {}, new["scenario"] or {}
        keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        name_a, name_b = a.get("name", "?"), b.get("name", "?")
        out.append(f"scenario {name_a!r} vs {name_b!r} (sections differing: {', '.join(keys)})")
    if old["generation"] != new["generation"]:
        out.append("generation settings (tracker, exclusion, audio or peak-picker settings)")
    if old["lockbox"] != new["lockbox"]:
        out.append(f"lockbox marker {old['lockbox']!r} vs {new['lockbox']!r} (a lockbox is made and resumed only by "
                   f"`python -m perception.lockbox generate`)")
    return out


class _Lock:
    """An exclusive lock on `<out>/.lock` for the run (POSIX flock)."""

    def __init__(self, folder: Path):
        self.path = folder / ".lock"
        self.fd: int | None = None
        self.created = False
        self.remove_if_new = False       # set by the holder: delete the lock file on release if this run made it

    def __enter__(self):
        import fcntl

        self.created = not self.path.exists()
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
            raise GenerationConflict(f"{self.path.parent}: another generate process is writing this folder "
                                     f"(lock {self.path} is held)") from None
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            import fcntl

            if self.remove_if_new and self.created:
                self.path.unlink(missing_ok=True)
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


def _command_line(scenario_arg: str, count: int, seed: int, out: Path, lockbox: dict | None = None) -> str:
    if lockbox is not None:
        return f"python -m perception.lockbox generate {lockbox['name']} --out {out}"
    return (f"python -m perception.dataset generate --scenario {scenario_arg} --count {count} --seed {seed} "
            f"--out {out}")


def _check_new_dataset_folder(out: Path) -> None:
    """Refuse a folder without a manifest that is not empty (only a dataset's own leftovers are allowed).

    Raises:
        GenerationConflict: `out` is a file, or holds other things (named).
    """
    if out.exists() and not out.is_dir():
        raise GenerationConflict(f"{out}: is a file; give a folder for the dataset")
    if not out.is_dir() or (out / MANIFEST_NAME).exists():
        return
    others = [p.name for p in out.iterdir() if p.name not in (".lock", DROPS_DIR, REJECTED_DIR)
              and not is_temp_name(p.name)]
    if others or list_drop_seeds(out) or list_rejected_seeds(out):
        what = ", ".join(sorted(others)[:5]) or "drop files without a manifest"
        raise GenerationConflict(f"{out}: not empty and not a dataset folder (holds {what}); choose a new --out folder")


def prepare_folder(out: Path, scenario, count: int, base_seed: int, options: GenerationOptions,
                   scenario_arg: str, log=print, calibrate=None, lockbox: dict | None = None) -> dict:
    """Create or check the output folder and its manifest; returns the manifest (calibrating a new dataset with
    `calibrate(scenario)`, default `calibrate_dataset`: `demo.record` passes its rig's own calibration). `lockbox`:
    the marker `perception.lockbox` stores under the manifest's "lockbox" key (part of the dataset's identity).

    Raises:
        GenerationConflict: the folder holds another dataset (other scenario, base seed, settings or format), or a
            smaller count than it was made for, or is not a dataset folder but not empty either.
    """
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / MANIFEST_NAME
    new_identity = {"format_version": FORMAT_VERSION, "scenario": scenario.to_dict(), "base_seed": int(base_seed),
                    "generation": options.to_dict(), "lockbox": lockbox}
    # Round-trip through JSON so tuples/lists compare as the stored manifest does.
    new_identity = json.loads(json.dumps(new_identity))
    if manifest_path.exists():
        try:
            manifest = read_manifest(out)
        except DatasetError as exc:
            raise GenerationConflict(f"{out}: holds a dataset this code cannot extend ({exc})") from None
        diffs = _differences(_identity(manifest), _identity(new_identity))
        if diffs:
            raise GenerationConflict(f"{out}: holds another dataset ({'; '.join(diffs)}); choose a new --out folder "
                                     f"or rerun its own command: {manifest.get('command', '?')}")
        old_count = int(manifest["count"])
        if count < old_count:
            raise GenerationConflict(f"{out}: was made for --count {old_count}, not {count}; a smaller count "
                                     f"would delete drops: use a new --out folder")
        # A complete dataset with a missing (e.g. deleted corrupt) drop goes back to in_progress first, so that the
        # code-fingerprint check below sees that drops will be written again.
        n_on_disk = len(list_drop_seeds(out))
        if manifest.get("state") == "complete" and count == old_count and n_on_disk != count:
            log(f"{out}: complete, but holds {n_on_disk} drop files instead of {count}: rebuilding the missing ones")
            manifest["state"] = "in_progress"
            atomic_write_json(manifest_path, manifest)
        fp = code_fingerprint()
        if manifest.get("code_fingerprint") != fp and (manifest.get("state") != "complete" or count != old_count):
            log(f"warning: the simulation/perception code changed since this dataset was started (code fingerprint "
                f"{manifest.get('code_fingerprint')} -> {fp}); drops written before and after may differ")
            manifest.setdefault("code_fingerprints_seen", []).append(fp)
            manifest["code_fingerprint"] = fp
            atomic_write_json(manifest_path, manifest)
        if count != old_count:
            if manifest.get("state") == "complete":
                # Its split was published; the split for the new count differs, and _finish says by how much.
                manifest["extended_from_count"] = old_count
                log(f"WARNING: extending {out} from {old_count} to {count} accepted drops recomputes the 8:1:1 "
                    f"split for {count} drops: some of the {old_count} earlier drops will change split (earlier "
                    f"test and val drops may move into train); the number is reported when generation completes")
            manifest["count"] = int(count)
            manifest["state"] = "in_progress"
            manifest["command"] = _command_line(scenario_arg, count, base_seed, out, lockbox)
            manifest.pop("normalizer", None)
            (out / SPLIT_NAME).unlink(missing_ok=True)
            atomic_write_json(manifest_path, manifest)
        return manifest
    _check_new_dataset_folder(out)
    log(f"calibrating the cameras of scenario {scenario.name!r} at the release pose ...")
    cal = (calibrate or calibrate_dataset)(scenario)
    c = cal["calibration"]
    log(f"  {c['common_corners']} common ChArUco corners (wrist boards {c['wrist_boards']}, ceiling boards "
        f"{c['ceiling_boards']}), rms {c['rms_px']:.3f} wrist px")
    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "state": "in_progress",
        "created_utc": _utc_now(),
        "software": software_info(),
        "code_fingerprint": code_fingerprint(),
        "command": _command_line(scenario_arg, count, base_seed, out, lockbox),
        "scenario_name": scenario.name,
        "scenario": new_identity["scenario"],
        "base_seed": int(base_seed),
        "count": int(count),
        "generation": new_identity["generation"],
        **({"lockbox": new_identity["lockbox"]} if lockbox is not None else {}),
        **cal,
    }
    atomic_write_json(manifest_path, manifest)
    return manifest


class _Progress:
    """tqdm bar of accepted drops with attempted seeds and exclusion counts."""

    def __init__(self, count: int, accepted: int, attempted: int, exclusions: dict, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=count, initial=min(accepted, count), desc="accepted", unit="drop",
                            dynamic_ncols=True, file=sys.stderr)
        self.count = count
        self.update(accepted, attempted, exclusions)

    def update(self, accepted: int, attempted: int, exclusions: dict) -> None:
        if self.bar is None:
            return
        self.bar.n = min(accepted, self.count)
        excl = " ".join(f"{k}={v}" for k, v in sorted(exclusions.items()) if v)
        self.bar.set_postfix_str(f"attempted={attempted}" + (f" excluded: {excl}" if excl else ""), refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                "VECLIB_MAXIMUM_THREADS")


class _StopOnSigint:
    """While active, the first SIGINT (Ctrl-C) only sets `requested` (the drops in progress finish and are written);
    a second one raises KeyboardInterrupt as usual. Inactive outside the main thread."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def _handler(self, signum, frame):
        self.requested = True
        signal.signal(signal.SIGINT, self._previous or signal.default_int_handler)

    def __enter__(self):
        import threading

        if threading.current_thread() is threading.main_thread():
            prev = signal.getsignal(signal.SIGINT)
            if prev is not signal.SIG_IGN:
                self._previous = prev
                signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def generate(scenario_arg, count: int, base_seed: int, out, workers: int | None = None, *, progress: bool = True,
             stop_after: int | None = None, max_errors: int = 20, options: GenerationOptions | None = None,
             log=None, in_process: bool = False, lockbox: dict | None = None) -> GenerationResult:
    """Generate (or resume) a dataset of `count` accepted drops in folder `out`. See the module docstring.

    Args:
        scenario_arg: a scenario YAML path or bundled name (or a `sim.scenario.Scenario`).
        workers: worker processes (default os.cpu_count()). Seeds always run in spawned worker processes with one
            BLAS/OpenMP thread each, so a drop does not depend on the worker count or on the caller's thread settings
            (the audio synthesis' matrix products round differently with more threads).
        in_process: run the seeds in this process instead (debugging; the audio may then differ in the last bit).

    Workers are started with multiprocessing's "spawn" method, which re-imports the calling script: call `generate`
    from a script under `if __name__ == "__main__":` (the CLI and the benchmark do).
        stop_after: stop (as if interrupted) after this many seeds were processed by this call (tests, benchmarks).
        max_errors: abort after this many seeds raised inside the simulation in this call.
        lockbox: a lockbox marker for the manifest (`perception.lockbox` only; None for every other dataset).

    Raises:
        GenerationConflict: the folder holds another dataset. GenerationInterrupted: Ctrl-C or `stop_after`.
        sim.errors.ScenarioError: bad scenario. perception.errors.CalibrationError: calibration failed.
        DatasetError: too many simulation errors, or a drop file failed its check at the end.
    """
    from sim.scenario import Scenario, load_scenario

    log = log or (lambda msg: print(msg, file=sys.stderr))
    t_start = time.perf_counter()
    if count < 1:
        raise DatasetError(f"--count must be at least 1, got {count}")
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        raise DatasetError(f"--workers must be at least 1, got {workers}")
    options = options or GenerationOptions()
    if isinstance(scenario_arg, Scenario):
        scenario, scenario_arg = scenario_arg, scenario_arg.name
    else:
        scenario = load_scenario(scenario_arg)
    out = Path(out)
    _check_new_dataset_folder(out)             # before anything is made in it: a refused folder is left as it was
    made_folder = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        with _Lock(out) as lock:
            try:
                remove_temp_files(out)  # e.g. a killed first manifest write
                manifest = prepare_folder(out, scenario, count, base_seed, options, str(scenario_arg), log,
                                          lockbox=lockbox)
            except GenerationConflict:
                lock.remove_if_new = True           # a refused folder keeps no lock file of ours
                raise
            for sub in (DROPS_DIR, REJECTED_DIR):
                (out / sub).mkdir(exist_ok=True)
                remove_temp_files(out / sub)
            if manifest.get("state") == "complete":
                log(f"{out}: already complete ({count} accepted drops)")
                summ = manifest.get("summary", {})
                return GenerationResult(out, True, count, int(summ.get("attempted", 0)),
                                        dict(summ.get("exclusions", {})), 0, time.perf_counter() - t_start)
            return _run(out, manifest, scenario, count, base_seed, workers, options, progress, stop_after,
                        max_errors, log, t_start, in_process)
    except GenerationConflict:
        if made_folder and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise


def _run(out, manifest, scenario, count, base_seed, workers, options, progress, stop_after, max_errors, log,
         t_start, in_process=False) -> GenerationResult:
    done: dict[int, bool] = {}
    reasons: dict[int, str] = {}
    for s in list_rejected_seeds(out):
        if s >= base_seed:
            done[s] = False
            reasons[s] = _read_reason(out, s)
    for s in list_drop_seeds(out):
        if s >= base_seed:
            done[s] = True
            reasons.pop(s, None)
    state = {"frontier": base_seed, "prefix_accepted": 0, "last": None}

    def advance() -> None:
        while state["last"] is None and state["frontier"] in done:
            if done[state["frontier"]]:
                state["prefix_accepted"] += 1
                if state["prefix_accepted"] == count:
                    state["last"] = state["frontier"]
                    break
            state["frontier"] += 1

    def counts() -> tuple[int, int, dict]:
        limit = state["last"] if state["last"] is not None else None
        acc = sum(1 for s, a in done.items() if a and (limit is None or s <= limit))
        att = sum(1 for s in done if limit is None or s <= limit)
        excl: dict[str, int] = {}
        for s, r in reasons.items():
            if limit is None or s <= limit:
                excl[r] = excl.get(r, 0) + 1
        return acc, att, excl

    advance()
    acc, att, excl = counts()
    if att:
        log(f"resuming: {acc} accepted of {att} seeds already done")
    bar = _Progress(count, acc, att, excl, progress)
    processed = 0
    seed_time = [0.0]
    errors = 0

    def record(res: dict) -> None:
        nonlocal processed, errors
        s = res["seed"]
        done[s] = bool(res["accepted"])
        if not res["accepted"]:
            reasons[s] = res["reason"]
            if res["reason"] == SIMULATION_ERROR:
                errors += 1
                log(f"seed {s}: simulation error: {res.get('error')}")
        processed += 1
        seed_time[0] += float(res.get("seconds", 0.0))
        advance()
        bar.update(*counts())

    def next_seeds():
        s = state["frontier"]
        while True:
            if s not in done:
                yield s
            s += 1

    def enough_submitted(next_seed: int) -> bool:
        # The count-th accepted seed is known to lie below next_seed once that many accepted seeds are below it.
        return sum(1 for s, a in done.items() if a and s < next_seed) >= count

    ctx = WorkerContext(scenario, manifest["calibration"]["mapping"], str(out), options)
    try:
        with _StopOnSigint() as stopper:
            if in_process:
                _init_worker(ctx, ignore_sigint=False)
                for seed in next_seeds():
                    if state["last"] is not None:
                        break
                    if stopper.requested or (stop_after is not None and processed >= stop_after):
                        break
                    if errors >= max_errors:
                        break
                    record(process_seed(seed))
            else:
                _run_pool(ctx, workers, state, stopper, next_seeds(), enough_submitted, record, lambda: errors,
                          max_errors, stop_after)
    except KeyboardInterrupt:
        pass  # a second Ctrl-C: files on disk are complete; report below
    finally:
        bar.close()
    if errors >= max_errors and state["last"] is None:
        raise DatasetError(f"{out}: stopped after {errors} seeds failed in the simulation (see the `error` field of "
                           f"{out / REJECTED_DIR}/seed_*.json with exclusion_reason {SIMULATION_ERROR!r}); fix the "
                           f"cause, delete those records and rerun to retry them")
    acc, att, excl = counts()
    if state["last"] is None:
        # Workers may have finished drops after the last recorded result: count what is on disk.
        n_acc = sum(1 for s in list_drop_seeds(out) if s >= base_seed)
        n_rej = sum(1 for s in list_rejected_seeds(out) if s >= base_seed)
        raise GenerationInterrupted(f"interrupted: {n_acc} of {count} accepted drops written ({n_acc + n_rej} seeds "
                                    f"done); run the same command again to resume: {manifest.get('command')}")
    _finish(out, manifest, count, base_seed, state["last"], att, excl, log)
    return GenerationResult(out, True, count, att, excl, processed, time.perf_counter() - t_start, seed_time[0])


def _run_pool(ctx, workers, state, stopper, seeds, enough_submitted, record, n_errors, max_errors, stop_after) -> None:
    """Process seeds from the iterator `seeds` in `workers` spawned processes until the count-th accepted seed is
    known, Ctrl-C, too many errors or `stop_after` submissions; `record` takes each result."""
    import multiprocessing as mp

    # One thread per worker process for the numeric libraries: the workers already use the cores, and the results
    # must not depend on the thread count. Spawned children read these at import; ProcessPoolExecutor starts them on
    # demand, so the variables stay set until the pool is shut down.
    saved_env = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ[k] = "1"
    inflight: dict = {}
    next_seed = state["frontier"]
    submitted = 0
    try:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                   initargs=(ctx,))
        try:
            while state["last"] is None and not stopper.requested:
                while (len(inflight) < 2 * workers and not enough_submitted(next_seed) and n_errors() < max_errors
                       and (stop_after is None or submitted < stop_after)):
                    seed = next(seeds)
                    next_seed = seed + 1
                    inflight[pool.submit(process_seed, seed)] = seed
                    submitted += 1
                if not inflight:
                    break
                finished, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                for fut in finished:
                    inflight.pop(fut)
                    record(fut.result())
        except BrokenProcessPool as exc:  # from submit() or result(): a worker was killed
            raise DatasetError(f"a worker process died ({exc}); the files written so far are complete: rerun the "
                               f"command to resume") from None
        finally:
            # Seeds not yet handed to a worker are cancelled; the few already handed over (about one per worker)
            # finish and are written.
            pool.shutdown(wait=True, cancel_futures=True)
    finally:
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _read_reason(out: Path, seed: int) -> str:
    p = out / REJECTED_DIR / rejected_filename(seed)
    try:
        return str(json.loads(p.read_text()).get("exclusion_reason", "unknown"))
    except (OSError, json.JSONDecodeError):
        # A record is written atomically, so this is outside damage: forget it and redo the seed.
        p.unlink(missing_ok=True)
        return "unknown"


def split_changes(new_split: dict, seeds: list[int], base_seed: int, old_count: int) -> dict[tuple[str, str], int]:
    """(old split, new split) -> number of the first `old_count` seeds that moved between them when a dataset of
    `old_count` drops was extended to the accepted `seeds` (its old split was make_split(seeds[:old_count]))."""
    old_split = make_split(sorted(seeds)[:old_count], base_seed)
    new_of = {s: name for name, ss in new_split.items() for s in ss}
    moves: dict[tuple[str, str], int] = {}
    for name, ss in old_split.items():
        for s in ss:
            if new_of[s] != name:
                moves[(name, new_of[s])] = moves.get((name, new_of[s]), 0) + 1
    return moves


def _warn_split_change(split, seeds, base_seed, old_count, count, log) -> None:
    moves = split_changes(split, seeds, base_seed, old_count)
    n = sum(moves.values())
    detail = ", ".join(f"{a} -> {b} {k}" for (a, b), k in sorted(moves.items()))
    log(f"WARNING: the split changed with the extension from {old_count} to {count} drops: {n} of the {old_count} "
        f"earlier drops changed split" + (f" ({detail})" if detail else "") + "; results on the earlier test/val "
        "split are not comparable with the new one")


def _finish(out: Path, manifest: dict, count: int, base_seed: int, last_seed: int, attempted: int, exclusions: dict,
            log) -> None:
    """Prune seeds after the count-th accepted one, check every drop, write split.json and complete the manifest."""
    from perception.vision.trajectory import TrackNormalizer, make_relative

    pruned = 0
    for s in list_drop_seeds(out):
        if s > last_seed or s < base_seed:
            (out / DROPS_DIR / drop_filename(s)).unlink(missing_ok=True)
            pruned += 1
    for s in list_rejected_seeds(out):
        if s > last_seed or s < base_seed:
            (out / REJECTED_DIR / rejected_filename(s)).unlink(missing_ok=True)
            pruned += 1
    seeds = list_drop_seeds(out)
    if len(seeds) != count:
        raise DatasetError(f"{out}: expected {count} accepted drops after seed {last_seed}, found {len(seeds)}")
    split = make_split(seeds, base_seed)
    train = set(split["train"])
    complete_train = []
    bad = []
    for s in seeds:
        try:
            data = read_drop_file(out / DROPS_DIR / drop_filename(s))
        except DatasetError as exc:
            bad.append(str(exc))
            continue
        if s in train:
            complete_train.append(data["complete_px"])
    if bad:
        raise DatasetError(f"{len(bad)} drop file(s) failed their check: {bad[0]}" + (" ..." if len(bad) > 1 else ""))
    # make_split leaves at least one seed in train for any count >= 1.
    normalizer = TrackNormalizer.fit(make_relative(np.stack(complete_train)))
    if "extended_from_count" in manifest:
        _warn_split_change(split, seeds, base_seed, int(manifest.pop("extended_from_count")), count, log)
    atomic_write_json(out / SPLIT_NAME, split)
    manifest["state"] = "complete"
    manifest["completed_utc"] = _utc_now()
    manifest["last_seed"] = int(last_seed)
    manifest["summary"] = {"accepted": int(count), "attempted": int(attempted),
                           "acceptance_rate": count / attempted if attempted else None,
                           "exclusions": dict(sorted(exclusions.items()))}
    manifest["split"] = {"file": SPLIT_NAME, "sizes": {k: len(v) for k, v in split.items()},
                         "method": "numpy default_rng(SeedSequence([base_seed, 0x5911])).permutation of the sorted "
                                   "seeds, cut train|val|test with val = test = round(0.1 n) (>= 1 for n >= 3)"}
    manifest["normalizer"] = normalizer.to_dict()
    manifest["normalizer_note"] = ("TrackNormalizer fitted (per-axis min/max) on make_relative(complete_px) = "
                                   "complete_px[0] - complete_px of the train split, wrist px")
    atomic_write_json(out / MANIFEST_NAME, manifest)
    log(f"{out}: complete: {count} accepted of {attempted} seeds (last seed {last_seed}"
        f"{f', {pruned} extra seeds pruned' if pruned else ''}); split {manifest['split']['sizes']}")
