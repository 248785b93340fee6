"""The on-disk drop dataset (format version 1): manifest, drop files with checksums, split, and the lazy loader.

Layout of a dataset folder (documented for readers without this code in docs/dataset_format.md)::

    dataset.json              manifest: format_version, scenario, base seed, count, calibration, cameras, normaliser...
    split.json                {"train": [seeds], "val": [...], "test": [...]}, written when generation completes
    drops/drop_000123.npz     one accepted drop, named by its seed (numpy .npz, zip-deflated, no pickled objects)
    rejected/seed_000124.json one excluded drop: its seed and exclusion reason(s)
    features/<hash>/...       audio-feature cache of perception.data.torch_dataset (optional)

Every drop file carries `checksum`: the sha256 over its other arrays in sorted key order (see `array_checksum`). The
loader checks it, the keys, the exact dtypes and shapes and the format version of each file when it reads it; any
failure to read or parse a file raises `DatasetError` naming the file.
"""
from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from perception.errors import PerceptionError
from rig.files import atomic_output, is_temp_name

FORMAT_NAME = "dropfind-drop-dataset"
FORMAT_VERSION = 1
MANIFEST_NAME = "dataset.json"
SPLIT_NAME = "split.json"
DROPS_DIR = "drops"
REJECTED_DIR = "rejected"
FEATURES_DIR = "features"
SPLITS = ("train", "val", "test")
AUDIO_SCALE = 32767.0  # float full scale 1.0 <-> int16 32767

_DROP_RE = re.compile(r"^drop_(\d{6,})\.npz$")
_REJECTED_RE = re.compile(r"^seed_(\d{6,})\.json$")

# key -> (exact dtype, shape); every drop file holds exactly these keys plus `checksum`. A shape entry is a fixed length
# or a letter naming a length that must be the same wherever the letter appears within one file: T video frames,
# N audio samples, M true-trajectory samples, P audio peaks. Strings ("U") may have any length.
_I8, _F8, _F4 = "<i8", "<f8", "<f4"
DROP_KEYS: dict[str, tuple[str, tuple]] = {
    "format_version": (_I8, ()),
    "seed": (_I8, ()),
    "scenario_name": ("U", ()),
    "exclusion_reason": ("U", ()),
    "audio": ("<i2", (7, "N")),              # int16 (7, samples) PCM, channels first
    "sample_rate": (_I8, ()),
    "audio_start_time_s": (_F8, ()),
    "frame_times_s": (_F8, ("T",)),
    "wrist_track_px": (_F8, ("T", 2)),
    "ceiling_track_px": (_F8, ("T", 2)),
    "observed_px": (_F8, (65, 2)),
    "post_px": (_F8, (70, 2)),
    "complete_px": (_F8, (135, 2)),
    "last_wrist_frame": (_I8, ()),
    "n_observed": (_I8, ()),
    "n_post": (_I8, ()),
    "true_t_s": (_F4, ("M",)),
    "true_position_m": (_F4, ("M", 3)),
    "end_position_m": (_F8, (3,)),
    "end_xy_m": (_F8, (2,)),
    "end_wrist_px": (_F8, (2,)),
    "ends_outside_wrist_view": ("|b1", ()),
    "n_impacts": (_I8, ()),
    "first_impact_t_s": (_F8, ()),
    "first_impact_xy_m": (_F8, (2,)),
    "last_impact_t_s": (_F8, ()),
    "travel_after_first_impact_m": (_F8, ()),
    "path_after_first_impact_m": (_F8, ()),
    "rest_time_s": (_F8, ()),
    "audio_peak_times_s": (_F8, ("P",)),
    "bounce_duration_s": (_F8, ()),
    "true_bounce_duration_s": (_F8, ()),
}
CHECKSUM_KEY = "checksum"


class DatasetError(PerceptionError):
    """A dataset folder or drop file is missing, of another format version, corrupt, truncated or foreign."""


# --- atomic files ---------------------------------------------------------------------------------------------------
def atomic_write_bytes(path: Path, writer) -> None:
    """Write `path` durably and atomically (`rig.files.atomic_output`, fsync'd): `writer(file)` fills a temporary
    sibling, which then replaces `path`. A crash leaves the old file, no file, or a temporary file (removed by
    `remove_temp_files`), never a half-written `path`; the file gets the umask's mode (datasets are shared)."""
    with atomic_output(path, durable=True) as tmp, open(tmp, "wb") as f:
        writer(f)


def atomic_write_json(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=2, sort_keys=False) + "\n"
    atomic_write_bytes(path, lambda f: f.write(text.encode()))


def remove_temp_files(folder: Path) -> int:
    """Delete leftovers of interrupted atomic writes (`rig.files.is_temp_name`) in `folder` (not its sub-folders);
    returns how many."""
    n = 0
    if folder.is_dir():
        for p in folder.iterdir():
            if is_temp_name(p.name) and p.is_file():
                try:
                    p.unlink()
                    n += 1
                except OSError:
                    pass
    return n


# --- drop files -----------------------------------------------------------------------------------------------------
def drop_filename(seed: int) -> str:
    return f"drop_{int(seed):06d}.npz"


def rejected_filename(seed: int) -> str:
    return f"seed_{int(seed):06d}.json"


def array_checksum(arrays: dict[str, np.ndarray]) -> str:
    """sha256 hex digest over the arrays in sorted key order, `checksum` itself left out.

    Per key: the key (utf-8), a NUL byte, the dtype string (`arr.dtype.str`, e.g. '<i2'), a NUL byte, the shape as
    comma-separated integers, a NUL byte, then the array's C-order bytes.
    """
    h = hashlib.sha256()
    for key in sorted(arrays):
        if key == CHECKSUM_KEY:
            continue
        arr = np.ascontiguousarray(arrays[key])
        h.update(key.encode("utf-8") + b"\0")
        h.update(arr.dtype.str.encode() + b"\0")
        h.update(",".join(str(int(n)) for n in arr.shape).encode() + b"\0")
        h.update(arr.tobytes())
    return h.hexdigest()


def check_drop_arrays(arrays: dict[str, np.ndarray]) -> str | None:
    """None when `arrays` (the keys of DROP_KEYS, `checksum` optional) have the exact dtypes and shapes of the format,
    else a message naming the first bad field."""
    lengths: dict[str, int] = {}
    for key, (dtype, shape) in DROP_KEYS.items():
        arr = arrays[key]
        if dtype == "U":
            ok_dtype = arr.dtype.kind == "U"
        else:
            ok_dtype = arr.dtype == np.dtype(dtype)
        ok_shape = arr.ndim == len(shape)
        if ok_shape:
            for n, want in zip(arr.shape, shape):
                if isinstance(want, str):
                    want = lengths.setdefault(want, int(n))
                if int(n) != want:
                    ok_shape = False
                    break
        if not (ok_dtype and ok_shape):
            dims = ", ".join(str(d) for d in shape) + ("," if len(shape) == 1 else "")
            expected = "str" if dtype == "U" else np.dtype(dtype).name
            same = [f"{d}={lengths[d]}" for d in shape if isinstance(d, str) and d in lengths]
            return (f"field {key!r} has dtype {arr.dtype} and shape {tuple(arr.shape)}, expected {expected} ({dims})"
                    + (f" with {', '.join(same)} as in the other fields" if same and ok_dtype else ""))
    return None


def write_drop_file(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Check `arrays` against DROP_KEYS (keys, exact dtypes and shapes), add the checksum and write them atomically as
    a compressed .npz.

    Raises:
        DatasetError: the arrays do not match the format. OSError: the file could not be written (e.g. disk full).
    """
    missing = [k for k in DROP_KEYS if k not in arrays]
    extra = [k for k in arrays if k not in DROP_KEYS]
    if missing or extra:
        raise DatasetError(f"{path}: drop arrays do not match the format (missing {missing}, unexpected {extra})")
    data = {k: np.asarray(arrays[k]) for k in DROP_KEYS}
    problem = check_drop_arrays(data)
    if problem:
        raise DatasetError(f"{path}: drop arrays do not match the format: {problem}")
    data[CHECKSUM_KEY] = np.asarray(array_checksum(data))
    atomic_write_bytes(Path(path), lambda f: np.savez_compressed(f, **data))


def read_drop_file(path: Path) -> dict[str, np.ndarray]:
    """All arrays of one drop file, checked (keys, exact dtypes and shapes, format version, checksum).

    Raises:
        DatasetError: the file is missing, unreadable, not an .npz, truncated or otherwise damaged, foreign (other
            keys), of another format version, has a field of the wrong dtype or shape, or its checksum does not match;
            the message names the file. No other exception escapes for a bad file.
    """
    path = Path(path)
    try:
        return _read_drop_file(path)
    except DatasetError:
        raise
    except FileNotFoundError:
        raise DatasetError(f"{path}: drop file is missing") from None
    except Exception as exc:  # noqa: BLE001 - zipfile/zlib/numpy raise many types for damaged bytes
        raise DatasetError(f"{path}: not a readable drop file (corrupt or truncated: {type(exc).__name__}: {exc})") \
            from None


def _read_drop_file(path: Path) -> dict[str, np.ndarray]:
    npz = np.load(path, allow_pickle=False)
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise ValueError("a single .npy array, not an .npz archive")
    with npz:
        keys = set(npz.files)
        expected = set(DROP_KEYS) | {CHECKSUM_KEY}
        if keys != expected:
            missing = sorted(expected - keys)
            extra = sorted(keys - expected)
            raise DatasetError(f"{path}: not a drop file of this format (missing keys {missing[:6]}"
                               f"{'...' if len(missing) > 6 else ''}, unexpected keys {extra[:6]})")
        data = {k: npz[k] for k in npz.files}
    version = data["format_version"]
    if version.shape != () or version.dtype.kind != "i" or int(version) != FORMAT_VERSION:
        raise DatasetError(f"{path}: drop file format_version {version!r}, this code reads version {FORMAT_VERSION}")
    problem = check_drop_arrays(data)
    if problem:
        raise DatasetError(f"{path}: {problem}")
    stored = data[CHECKSUM_KEY]
    if stored.dtype.kind != "U" or stored.shape != ():
        raise DatasetError(f"{path}: checksum entry is not a string")
    actual = array_checksum(data)
    if str(stored) != actual:
        raise DatasetError(f"{path}: checksum mismatch (stored {str(stored)[:16]}..., computed {actual[:16]}...); "
                           f"the file is corrupt: delete it and rerun the generate command to rebuild it")
    return data


# --- manifest and split ---------------------------------------------------------------------------------------------
def read_manifest(folder: Path) -> dict:
    """The manifest of a dataset folder, format-checked.

    Raises:
        DatasetError: no folder, no manifest, unreadable JSON, another format or version.
    """
    folder = Path(folder)
    if not folder.exists():
        raise DatasetError(f"{folder}: dataset folder does not exist")
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a folder")
    path = folder / MANIFEST_NAME
    if not path.is_file():
        raise DatasetError(f"{folder}: no {MANIFEST_NAME} manifest; not a dataset folder (create one with "
                           f"`python -m perception.dataset generate`)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: unreadable manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        found = manifest.get("format") if isinstance(manifest, dict) else None
        raise DatasetError(f"{path}: not a {FORMAT_NAME} manifest (format {found!r})")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(f"{path}: format_version {version!r}; this code reads version {FORMAT_VERSION} "
                           f"(regenerate the dataset or use a matching software version)")
    problem = _manifest_problem(manifest)
    if problem:
        raise DatasetError(f"{path}: damaged manifest: {problem}")
    return manifest


# Keys every manifest has (dotted: nested) with their JSON type; a complete one also has MANIFEST_COMPLETE_KEYS.
_NUMBER = (int, float)
MANIFEST_REQUIRED_KEYS: dict[str, type | tuple[type, ...]] = {
    "state": str, "base_seed": int, "count": int, "scenario": dict, "generation": dict,
    "calibration": dict, "calibration.mapping": dict, "calibration.mapping.H_wrist_from_ceiling": list,
    "calibration.mapping.n_corners": int, "calibration.mapping.rms_px": _NUMBER,
    "calibration.mapping.max_error_px": _NUMBER, "calibration.mapping.wrist_size": list,
    "calibration.mapping.ceiling_size": list,
    "cameras": dict,
    "cameras.wrist": dict, "cameras.wrist.width": int, "cameras.wrist.height": int, "cameras.wrist.K": list,
    "cameras.wrist.T_world_cam": list,
    "cameras.ceiling": dict, "cameras.ceiling.width": int, "cameras.ceiling.height": int, "cameras.ceiling.K": list,
    "cameras.ceiling.T_world_cam": list,
}
MANIFEST_COMPLETE_KEYS: dict[str, type | tuple[type, ...]] = {
    "normalizer": dict, "normalizer.x_range_px": list, "normalizer.y_range_px": list}
_JSON_TYPE_NAMES = {dict: "an object", list: "an array", str: "a string", int: "an integer", _NUMBER: "a number"}


def _manifest_problem(manifest: dict) -> str | None:
    """None, or what is wrong with the keys of a parsed manifest (the first missing or mistyped key, dotted)."""
    required = dict(MANIFEST_REQUIRED_KEYS)
    if manifest.get("state") == "complete":
        required.update(MANIFEST_COMPLETE_KEYS)
    for dotted, types in required.items():
        node: Any = manifest
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                return f"required key {dotted!r} is missing"
            node = node[part]
        if isinstance(node, bool) or not isinstance(node, types):
            return f"key {dotted!r} is {json.dumps(node)[:40]}, expected {_JSON_TYPE_NAMES[types]}"
    if manifest["count"] < 1:
        return f"key 'count' is {manifest['count']}, expected at least 1"
    return None


def make_split(seeds: Sequence[int], base_seed: int, fractions=(0.8, 0.1, 0.1)) -> dict[str, list[int]]:
    """Seeded 8:1:1 split of drop seeds: val and test get round(n * 0.1) each (at least 1 when n >= 3), train the rest.

    The seeds are sorted, permuted with numpy's default_rng(SeedSequence([base_seed, 0x5911])), then cut train | val |
    test; each list is sorted. The result depends only on the set of seeds and the base seed.
    """
    s = np.sort(np.asarray(list(seeds), dtype=np.int64))
    n = len(s)
    n_val = int(round(n * fractions[1]))
    n_test = int(round(n * fractions[2]))
    if n >= 3:
        n_val, n_test = max(1, n_val), max(1, n_test)
    perm = np.random.default_rng(np.random.SeedSequence([int(base_seed), 0x5911])).permutation(n)
    p = s[perm]
    n_train = n - n_val - n_test
    return {"train": sorted(int(v) for v in p[:n_train]),
            "val": sorted(int(v) for v in p[n_train:n_train + n_val]),
            "test": sorted(int(v) for v in p[n_train + n_val:])}


def list_drop_seeds(folder: Path) -> list[int]:
    d = Path(folder) / DROPS_DIR
    if not d.is_dir():
        return []
    return sorted(int(m.group(1)) for p in d.iterdir() if (m := _DROP_RE.match(p.name)))


def list_rejected_seeds(folder: Path) -> list[int]:
    d = Path(folder) / REJECTED_DIR
    if not d.is_dir():
        return []
    return sorted(int(m.group(1)) for p in d.iterdir() if (m := _REJECTED_RE.match(p.name)))


# --- the loader -----------------------------------------------------------------------------------------------------
_SCALAR_TYPES = {"i": int, "f": float, "b": bool, "U": str}


class Drop:
    """One accepted drop as read from its file. Fields are attributes (and `drop["key"]`):

    `audio` float32 (7, samples) full scale (int16 / 32767), `sample_rate` (48000), `observed_px` (65, 2),
    `post_px` (70, 2), `complete_px` (135, 2), `end_xy_m` (2,), `seed`, `split` ('train'/'val'/'test' or None),
    and every other key of the file (docs/dataset_format.md); 0-d arrays come back as Python scalars. `audio_pcm` is the
    stored int16 array.
    """

    __slots__ = ("_data", "split", "path")

    def __init__(self, data: dict[str, np.ndarray], split: str | None, path: Path):
        self._data = data
        self.split = split
        self.path = path

    def keys(self) -> list[str]:
        return [k for k in DROP_KEYS if k != "audio"] + ["audio", "audio_pcm", "split"]

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        data = object.__getattribute__(self, "_data")
        if name == "audio":
            return data["audio"].astype(np.float32) / np.float32(AUDIO_SCALE)
        if name == "audio_pcm":
            return data["audio"]
        if name == CHECKSUM_KEY:
            return str(data[CHECKSUM_KEY])
        if name not in data:
            raise AttributeError(f"drop has no field {name!r}; fields are {', '.join(self.keys())}")
        arr = data[name]
        if arr.ndim == 0:
            return _SCALAR_TYPES[arr.dtype.kind](arr.item())
        return arr

    def __getitem__(self, name: str) -> Any:
        if name == "split":
            return self.split
        try:
            return getattr(self, name)
        except AttributeError as exc:
            raise KeyError(str(exc)) from None

    def __repr__(self) -> str:
        return (f"Drop(seed={self.seed}, split={self.split!r}, audio={tuple(self._data['audio'].shape)} int16, "
                f"end_xy_m={np.round(self.end_xy_m, 4).tolist()})")


class DropDataset(Sequence):
    """The accepted drops of one dataset folder, in seed order; each is read (and checked) when indexed.

    Attributes:
        path: the folder. manifest: the parsed dataset.json. seeds: (n,) seeds, ascending.
        split_of: seed -> 'train'/'val'/'test'.
    """

    def __init__(self, path: Path, seeds: list[int] | None = None, allow_incomplete: bool = False):
        self.path = Path(path)
        self.manifest = read_manifest(self.path)
        complete = self.manifest.get("state") == "complete"
        if not complete and not allow_incomplete:
            command = self.manifest.get("command", "see dataset.json")
            raise DatasetError(f"{self.path}: generation is not complete ({self.manifest.get('state')!r}); finish it "
                               f"by rerunning its generate command ({command})")
        on_disk = list_drop_seeds(self.path)
        self.split_of: dict[int, str] = {}
        split_path = self.path / SPLIT_NAME
        if complete:
            if not split_path.is_file():
                raise DatasetError(f"{split_path}: split file is missing")
            try:
                split = json.loads(split_path.read_text())
                for name in SPLITS:
                    for s in split[name]:
                        if int(s) in self.split_of:
                            raise DatasetError(f"{split_path}: seed {s} appears in more than one split")
                        self.split_of[int(s)] = name
            except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise DatasetError(f"{split_path}: unreadable split file ({exc})") from None
            expected = sorted(self.split_of)
            if len(expected) != int(self.manifest["count"]):
                raise DatasetError(f"{split_path}: lists {len(expected)} drops, the manifest says "
                                   f"{self.manifest['count']}")
            missing = sorted(set(expected) - set(on_disk))
            if missing:
                raise DatasetError(f"{self.path / DROPS_DIR / drop_filename(missing[0])}: drop file is missing "
                                   f"({len(missing)} of {len(expected)} missing)")
            all_seeds = expected
        else:
            all_seeds = on_disk
        self.seeds = list(all_seeds if seeds is None else seeds)

    # Sequence protocol
    def __len__(self) -> int:
        return len(self.seeds)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return DropDataset._subset(self, self.seeds[index])
        n = len(self.seeds)
        if not -n <= index < n:
            raise IndexError(f"drop index {index} out of range for {n} drops")
        return self.load(self.seeds[index])

    def __iter__(self) -> Iterator[Drop]:
        for seed in self.seeds:
            yield self.load(seed)

    def __repr__(self) -> str:
        return f"DropDataset({str(self.path)!r}, {len(self)} drops, scenario {self.scenario_name!r})"

    def _subset(self, seeds: list[int]) -> "DropDataset":
        sub = object.__new__(DropDataset)
        sub.path, sub.manifest, sub.split_of, sub.seeds = self.path, self.manifest, self.split_of, list(seeds)
        return sub

    # access
    def drop_path(self, seed: int) -> Path:
        return self.path / DROPS_DIR / drop_filename(seed)

    def load(self, seed: int) -> Drop:
        """The drop of `seed`, checked (DatasetError naming the file on any problem)."""
        path = self.drop_path(seed)
        data = read_drop_file(path)
        if int(data["seed"]) != int(seed):
            raise DatasetError(f"{path}: holds seed {int(data['seed'])}, its name says {seed}")
        return Drop(data, self.split_of.get(int(seed)), path)

    def split(self, name: str) -> "DropDataset":
        """The drops of one split ('train', 'val' or 'test')."""
        if name not in SPLITS:
            raise DatasetError(f"split {name!r} is not valid; choose one of {', '.join(SPLITS)}")
        return self._subset([s for s in self.seeds if self.split_of.get(s) == name])

    def index_of(self, seed: int) -> int:
        return self.seeds.index(int(seed))

    def verify(self) -> list[DatasetError]:
        """Read every drop; returns the errors found (empty when all files are good)."""
        errors = []
        for seed in self.seeds:
            try:
                self.load(seed)
            except DatasetError as exc:
                errors.append(exc)
        return errors

    def rejected(self) -> list[dict]:
        """The exclusion records of the rejected seeds (each a dict with at least seed and exclusion_reason)."""
        out = []
        for seed in list_rejected_seeds(self.path):
            p = self.path / REJECTED_DIR / rejected_filename(seed)
            try:
                out.append(json.loads(p.read_text()))
            except (OSError, json.JSONDecodeError) as exc:
                raise DatasetError(f"{p}: unreadable rejection record ({exc})") from None
        return out

    # manifest views
    @property
    def scenario_name(self) -> str:
        return str(self.manifest.get("scenario", {}).get("name", "?"))

    @property
    def calibration(self):
        """The ceiling -> wrist `TablePlaneMapping` at the tracking resolutions."""
        from perception.vision.calibration import TablePlaneMapping

        return TablePlaneMapping.from_dict(self.manifest["calibration"]["mapping"])

    @property
    def normalizer(self):
        """The `TrackNormalizer` fitted on the train split's relative complete tracks."""
        from perception.vision.trajectory import TrackNormalizer

        if "normalizer" not in self.manifest:
            raise DatasetError(f"{self.path / MANIFEST_NAME}: no normaliser (generation not complete)")
        return TrackNormalizer.from_dict(self.manifest["normalizer"])

    def camera(self, name: str):
        """The `rig.cameras.PinholeCamera` 'wrist' (at the release pose) or 'ceiling', at the tracking resolution."""
        from rig.cameras import Intrinsics, PinholeCamera

        try:
            c = self.manifest["cameras"][name]
        except KeyError:
            raise DatasetError(f"{self.path / MANIFEST_NAME}: no camera {name!r}; cameras are wrist, ceiling") from None
        K = np.asarray(c["K"], dtype=float)
        intr = Intrinsics(int(c["width"]), int(c["height"]), K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        return PinholeCamera(intr, np.asarray(c["T_world_cam"], dtype=float))


def quantise_audio(samples: np.ndarray) -> np.ndarray:
    """The stored int16 PCM of a float clip (full scale 1.0 <-> 32767, clipped to +-1)."""
    return np.round(np.clip(samples, -1.0, 1.0) * AUDIO_SCALE).astype(np.int16)


def open_dataset(path, allow_incomplete: bool = False) -> DropDataset:
    """Open a dataset folder: a lazy sequence of its accepted drops in seed order (see `DropDataset`, `Drop`).

    Raises:
        DatasetError: a missing folder or manifest, another format version, a missing split or drop file.
    """
    return DropDataset(Path(path), allow_incomplete=allow_incomplete)
