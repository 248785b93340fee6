"""Import the authors' published drop dataset (Bu & Huang, doi 10.7281/T1/EP0W7Y) into our dataset format (version 1).

Their layout, as their loader reads it (`shared/facts/paper.md`)::

    ARCHIVE/dataset_archive/audio/audio{ID}.wav          7-channel WAV, samples x channels
    ARCHIVE/dataset_archive/obs_traj/obs_traj{ID}.npy    observed wrist-camera track, (65, 2) px
    ARCHIVE/dataset_archive/trajectory/traj{ID}.npy      complete track in wrist px, cut or padded to 135 rows
    ARCHIVE/partition.json                               {"train": [IDs], "val": [IDs], "test": [IDs]}

ARCHIVE may be that folder, the `dataset_archive` folder itself (partition.json inside it or next to it), or a .zip /
.tar(.gz) file holding either. `import_authors(archive, out, calibration=...)` writes a complete dataset folder that
`perception.dataset.open_dataset` and `perception.data.observation.ObservationDataset` read like a generated one:

- one `drops/drop_<ID>.npz` per ID of the partition, the ID as the seed; `split.json` is their partition;
- `audio`: the WAV as int16 (7, N) (float WAVs scaled by 32767 and clipped, int32 shifted to 16 bits), resampled to
  48 kHz when the file has another rate (`scipy.signal.resample_poly`);
- `observed_px` = obs_traj (absolute wrist px, as the files hold them); `complete_px` = traj cut or end-padded (last
  point repeated) to 135 rows, `post_px` its last 70 rows; `end_wrist_px` its last point; `n_post` the rows of the
  file after the 65th (at most 70); `ends_outside_wrist_view` from that point and the wrist image size;
- `audio_peak_times_s` / `bounce_duration_s`: `detect_bounce_peaks` on the audio, in seconds **from the clip's first
  sample** (the release time is unknown); this is what the paper calls the bounce duration;
- with a calibration: `end_xy_m` / `end_position_m` = the last trajectory point mapped onto the object's rest plane
  (`Calibration.wrist_px_to_xy`), `travel_after_first_impact_m` unknown;
- everything else the simulator alone knows is unknown: NaN for floats (`audio_start_time_s`, impact times, the
  first impact's xy, travel and path lengths, rest time, `true_bounce_duration_s`; `end_xy_m` / `end_position_m`
  without a calibration), -1 for counts and indices (`n_impacts`, `last_wrist_frame`, `n_observed`), empty arrays for
  the per-frame tracks and the true trajectory (T = 0 video frames, M = 0 samples).

The manifest (docs/dataset_format.md, "Imported datasets") records `source: "authors"` and `calibration_known`. A
calibration is a JSON file in `Calibration.to_dict()` form: `wrist_camera` {width, height, K (3x3), T_world_cam (4x4,
OpenCV camera frame -> world)}, `mic_positions_m` (7x3, channel order of the WAVs), `object_rest_height_m`;
`ceiling_camera` and `mapping` may be null. The authors published none (their wrist camera was 640x480 at a pose
not given), so a user must measure it for metric results: without `--calibration` the camera entries are null-filled
(`K` and `T_world_cam` of nulls), `end_xy_m` is NaN, `open_dataset` reads the drops (pixel-space training works) and
`ObservationDataset` refuses the folder (a calibration needs a finite camera pose).
"""
from __future__ import annotations

import datetime
import json
import tarfile
import tempfile
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from perception.audio.features import detect_bounce_peaks
from perception.data.format import (DROPS_DIR, FORMAT_NAME, FORMAT_VERSION, MANIFEST_NAME, SPLIT_NAME, SPLITS,
                                    DatasetError, atomic_write_json, drop_filename, write_drop_file)
from perception.data.observation import N_CHANNELS, SAMPLE_RATE_HZ, Calibration, ObservationError
from perception.vision.trajectory import (COMPLETE_LEN, OBSERVED_LEN, POST_LEN, TrackNormalizer, keep_first,
                                          make_relative)

AUTHORS_FRAME_SIZE = (640, 480)
SOURCE = "authors"


def _find_root(folder: Path) -> tuple[Path, Path]:
    """(dataset_archive folder, partition.json) inside an extracted archive."""
    candidates = [folder / "dataset_archive", folder]
    candidates += [p / "dataset_archive" for p in sorted(folder.iterdir()) if p.is_dir()] if folder.is_dir() else []
    for root in candidates:
        if (root / "audio").is_dir() and (root / "obs_traj").is_dir() and (root / "trajectory").is_dir():
            for part in (root / "partition.json", root.parent / "partition.json", folder / "partition.json"):
                if part.is_file():
                    return root, part
            raise DatasetError(f"{folder}: found {root} but no partition.json in it or next to it")
    raise DatasetError(f"{folder}: not the authors' layout (expected dataset_archive/audio, obs_traj, trajectory and "
                       f"partition.json)")


def _read_partition(path: Path) -> dict[str, list[int]]:
    try:
        data = json.loads(path.read_text())
        split = {name: sorted(int(i) for i in data[name]) for name in SPLITS}
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: unreadable partition (needs lists 'train', 'val', 'test' of IDs: {exc})") \
            from None
    seen: dict[int, str] = {}
    for name in SPLITS:
        for i in split[name]:
            if i in seen:
                raise DatasetError(f"{path}: ID {i} is in both {seen[i]!r} and {name!r}")
            if i < 0:
                raise DatasetError(f"{path}: ID {i} is negative")
            seen[i] = name
    if not seen:
        raise DatasetError(f"{path}: the partition lists no IDs")
    return split


def _read_wav(path: Path) -> np.ndarray:
    """(7, N) int16 at 48 kHz from a 7-channel WAV file."""
    from scipy import signal
    from scipy.io import wavfile

    try:
        rate, data = wavfile.read(path)
    except FileNotFoundError:
        raise DatasetError(f"{path}: audio file is missing") from None
    except Exception as exc:  # noqa: BLE001 - scipy raises ValueError and others for bad WAVs
        raise DatasetError(f"{path}: not a readable WAV file ({type(exc).__name__}: {exc})") from None
    if data.ndim != 2 or data.shape[1] != N_CHANNELS:
        raise DatasetError(f"{path}: expected {N_CHANNELS} channels (samples x channels), got shape {data.shape}")
    x = data.T
    if x.dtype == np.int16:
        pcm = x.astype(np.int16)
        fx = None
    elif x.dtype == np.int32:
        pcm = None
        fx = x.astype(np.float64) / 2147483648.0
    elif x.dtype.kind == "f":
        pcm = None
        fx = x.astype(np.float64)
    elif x.dtype == np.uint8:
        pcm = None
        fx = (x.astype(np.float64) - 128.0) / 128.0
    else:
        raise DatasetError(f"{path}: unsupported WAV sample type {x.dtype}")
    if int(rate) != SAMPLE_RATE_HZ:
        if fx is None:
            fx = pcm.astype(np.float64) / 32767.0
        g = np.gcd(int(rate), SAMPLE_RATE_HZ)
        fx = signal.resample_poly(fx, SAMPLE_RATE_HZ // g, int(rate) // g, axis=1)
    if fx is not None:
        pcm = np.round(np.clip(fx, -1.0, 1.0) * 32767.0).astype(np.int16)
    if pcm.shape[1] < 1024:
        raise DatasetError(f"{path}: only {pcm.shape[1]} samples")
    return np.ascontiguousarray(pcm.astype("<i2"))


def _read_track(path: Path, rows: int | None) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DatasetError(f"{path}: track file is missing") from None
    except Exception as exc:  # noqa: BLE001
        raise DatasetError(f"{path}: not a readable .npy track ({type(exc).__name__}: {exc})") from None
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < 1:
        raise DatasetError(f"{path}: expected an (N, 2) pixel track, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise DatasetError(f"{path}: the track holds NaN or infinite values")
    if rows is not None and len(a) != rows:
        raise DatasetError(f"{path}: expected ({rows}, 2), got {a.shape}")
    return a


def load_calibration_file(path) -> Calibration:
    """A `Calibration` from a JSON file in `Calibration.to_dict()` form.

    Raises:
        DatasetError: unreadable JSON or a calibration that does not check.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        calib = Calibration.from_dict(data)
    except FileNotFoundError:
        raise DatasetError(f"{path}: calibration file does not exist") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: unreadable calibration JSON ({exc})") from None
    except (ObservationError, ValueError, TypeError) as exc:
        raise DatasetError(f"{path}: not a valid calibration ({exc}); expected Calibration.to_dict() form: "
                           f"wrist_camera {{width, height, K, T_world_cam}}, mic_positions_m (7x3), "
                           f"object_rest_height_m") from None
    return calib


def _drop_arrays(i: int, audio: np.ndarray, obs: np.ndarray, traj: np.ndarray, calib: Calibration | None,
                 size: tuple[int, int]) -> dict[str, np.ndarray]:
    nan = np.float64(np.nan)
    # the authors' complete track: their file cut or end-padded to 135 rows (its first 65 are their observed track)
    complete = keep_first(traj, COMPLETE_LEN)
    end_px = complete[-1]
    peaks = detect_bounce_peaks(audio.astype(np.float32) / np.float32(32767.0), SAMPLE_RATE_HZ)
    w, h = size
    outside = not (-0.5 <= end_px[0] <= w - 0.5 and -0.5 <= end_px[1] <= h - 0.5)
    if calib is not None:
        end_xy = calib.wrist_px_to_xy(end_px[None])[0]
        end_pos = np.array([end_xy[0], end_xy[1], calib.object_rest_height_m])
    else:
        end_xy = np.full(2, nan)
        end_pos = np.full(3, nan)
    return {
        "format_version": np.int64(FORMAT_VERSION), "seed": np.int64(i), "scenario_name": np.str_(SOURCE),
        "exclusion_reason": np.str_(""), "audio": audio, "sample_rate": np.int64(SAMPLE_RATE_HZ),
        "audio_start_time_s": nan, "frame_times_s": np.zeros(0), "wrist_track_px": np.zeros((0, 2)),
        "ceiling_track_px": np.zeros((0, 2)), "observed_px": np.ascontiguousarray(obs, dtype="<f8"),
        "post_px": np.ascontiguousarray(complete[OBSERVED_LEN:], dtype="<f8"),
        "complete_px": np.ascontiguousarray(complete, dtype="<f8"), "last_wrist_frame": np.int64(-1),
        "n_observed": np.int64(-1), "n_post": np.int64(min(POST_LEN, max(0, len(traj) - OBSERVED_LEN))),
        "true_t_s": np.zeros(0, dtype="<f4"), "true_position_m": np.zeros((0, 3), dtype="<f4"),
        "end_position_m": end_pos.astype("<f8"), "end_xy_m": np.asarray(end_xy, dtype="<f8"),
        "end_wrist_px": end_px.astype("<f8"), "ends_outside_wrist_view": np.bool_(outside),
        "n_impacts": np.int64(-1), "first_impact_t_s": nan, "first_impact_xy_m": np.full(2, nan),
        "last_impact_t_s": nan, "travel_after_first_impact_m": nan, "path_after_first_impact_m": nan,
        "rest_time_s": nan, "audio_peak_times_s": peaks.times_s.astype("<f8"),
        "bounce_duration_s": np.float64(peaks.duration_s), "true_bounce_duration_s": nan,
    }


def _null_camera(width: int, height: int) -> dict:
    return {"width": int(width), "height": int(height), "K": [[None] * 3 for _ in range(3)],
            "T_world_cam": [[None] * 4 for _ in range(4)]}


def _camera_entry(cam) -> dict:
    k = cam.intrinsics
    return {"width": int(k.width), "height": int(k.height), "K": k.K.tolist(), "T_world_cam": cam.T_world_cam.tolist()}


def _extract(archive: Path, tmp: Path) -> Path:
    if zipfile.is_zipfile(archive):
        with zipfile.ZipFile(archive) as z:
            for name in z.namelist():
                if name.startswith("/") or ".." in Path(name).parts:
                    raise DatasetError(f"{archive}: refuses the unsafe member path {name!r}")
            z.extractall(tmp)
        return tmp
    if tarfile.is_tarfile(archive):
        with tarfile.open(archive) as t:
            t.extractall(tmp, filter="data")
        return tmp
    raise DatasetError(f"{archive}: neither a folder nor a .zip / .tar archive")


def import_authors(archive, out, calibration: Calibration | None = None, log: Callable[[str], None] = print,
                   progress: bool = True) -> Path:
    """Convert the authors' archive into a dataset folder `out` (see the module docstring); returns `out`.

    Raises:
        DatasetError: not the authors' layout, a missing or damaged file, an ID listed twice, `out` not empty.
    """
    archive, out = Path(archive), Path(out)
    if not archive.exists():
        raise DatasetError(f"{archive}: archive does not exist")
    if out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out}: output folder exists and is not empty; give a new folder")
    with tempfile.TemporaryDirectory(prefix="dropfind-authors-") as tmpdir:
        folder = archive if archive.is_dir() else _extract(archive, Path(tmpdir))
        root, part_path = _find_root(folder)
        split = _read_partition(part_path)
        ids = sorted(i for name in SPLITS for i in split[name])
        size = AUTHORS_FRAME_SIZE
        if calibration is not None:
            size = (calibration.wrist_camera.intrinsics.width, calibration.wrist_camera.intrinsics.height)
        out.mkdir(parents=True, exist_ok=True)
        (out / DROPS_DIR).mkdir(exist_ok=True)
        it = ids
        if progress:
            from tqdm import tqdm

            it = tqdm(ids, desc="import", unit="drop")
        complete_rel = []
        for i in it:
            audio = _read_wav(root / "audio" / f"audio{i}.wav")
            obs = _read_track(root / "obs_traj" / f"obs_traj{i}.npy", OBSERVED_LEN)
            traj = _read_track(root / "trajectory" / f"traj{i}.npy", None)
            arrays = _drop_arrays(i, audio, obs, traj, calibration, size)
            write_drop_file(out / DROPS_DIR / drop_filename(i), arrays)
            if i in set(split["train"]):
                complete_rel.append(make_relative(arrays["complete_px"]))
    norm = TrackNormalizer.fit(np.array(complete_rel) if complete_rel else
                               np.zeros((1, COMPLETE_LEN, 2))).to_dict()
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    w, h = size
    if calibration is not None:
        wrist = _camera_entry(calibration.wrist_camera)
        ceiling = _camera_entry(calibration.ceiling_camera) if calibration.ceiling_camera is not None \
            else _null_camera(w, h)
        scenario = {"name": SOURCE, "object": {"shape": "cube", "size_m": 2 * calibration.object_rest_height_m}}
    else:
        wrist, ceiling = _null_camera(w, h), _null_camera(w, h)
        scenario = {"name": SOURCE, "object": {"shape": "cube", "size_m": 0.03}}
    manifest = {
        "format": FORMAT_NAME, "format_version": FORMAT_VERSION, "state": "complete", "source": SOURCE,
        "source_archive": str(archive), "calibration_known": calibration is not None,
        "created_utc": now, "completed_utc": now, "command": f"python -m perception.dataset import-authors "
                                                             f"{archive} --out {out}",
        "scenario_name": SOURCE, "scenario": scenario, "base_seed": int(ids[0]), "count": len(ids),
        "last_seed": int(ids[-1]),
        "generation": {"source": SOURCE, "peak_picker": "perception.audio.features.PeakPickerConfig defaults, times "
                                                        "from the clip's first sample"},
        "calibration": {"mapping": {"H_wrist_from_ceiling": np.eye(3).tolist(), "n_corners": 0, "rms_px": 0.0,
                                    "max_error_px": 0.0, "wrist_size": [w, h], "ceiling_size": [w, h],
                                    "note": "identity: the authors' post track is already in wrist px"}},
        "cameras": {"wrist": wrist, "ceiling": ceiling},
        "summary": {"accepted": len(ids), "attempted": len(ids), "acceptance_rate": 1.0, "exclusions": {}},
        "split": {"file": SPLIT_NAME, "sizes": {k: len(v) for k, v in split.items()}, "method": "the authors' "
                  "partition.json"},
        "normalizer": norm,
    }
    if calibration is not None and calibration.mic_positions_m is not None:
        manifest["calibration"]["mic_positions_m"] = calibration.mic_positions_m.tolist()
    atomic_write_json(out / SPLIT_NAME, split)
    atomic_write_json(out / MANIFEST_NAME, manifest)
    log(f"{out}: imported {len(ids)} drops ({', '.join(f'{k} {len(v)}' for k, v in split.items())}); calibration "
        f"{'given' if calibration is not None else 'unknown (metric end points are NaN)'}")
    return out

