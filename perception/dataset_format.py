"""The on-disk drop dataset (format version 1): manifest, drop files with checksums, split, and the lazy loader.

Layout of a dataset folder (documented for readers without this code in docs/dataset_format.md)::

    dataset.json              manifest: format_version, scenario, base seed, count, calibration, cameras, normaliser...
    split.json                {"train": [seeds], "val": [...], "test": [...]}, written when generation completes
    drops/drop_000123.npz     one accepted drop, named by its seed (numpy .npz, zip-deflated, no pickled objects)
    rejected/seed_000124.json one excluded drop: its seed and exclusion reason(s)
    features/<hash>/...       audio-feature cache of perception.torch_dataset (optional)

Every drop file carries `checksum`: the sha256 over its other arrays in sorted key order (see `array_checksum`). The
loader checks it, the keys, the dtypes and the format version of each file when it reads it; any failure raises
`DatasetError` naming the file.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import zipfile
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from perception.errors import PerceptionError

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

# key -> (dtype kind(s) accepted, number of dimensions); every drop file holds exactly these keys plus `checksum`.
DROP_KEYS: dict[str, tuple[str, int]] = {
    "format_version": ("i", 0),
    "seed": ("i", 0),
    "scenario_name": ("U", 0),
    "exclusion_reason": ("U", 0),
    "audio": ("i", 2),                       # int16 (7, samples) PCM, channels first
    "sample_rate": ("i", 0),
    "audio_start_time_s": ("f", 0),
    "frame_times_s": ("f", 1),
    "wrist_track_px": ("f", 2),
    "ceiling_track_px": ("f", 2),
    "observed_px": ("f", 2),
    "post_px": ("f", 2),
    "complete_px": ("f", 2),
    "last_wrist_frame": ("i", 0),
    "n_observed": ("i", 0),
    "n_post": ("i", 0),
    "true_t_s": ("f", 1),
    "true_position_m": ("f", 2),
    "end_position_m": ("f", 1),
    "end_xy_m": ("f", 1),
    "end_wrist_px": ("f", 1),
    "ends_outside_wrist_view": ("b", 0),
    "n_impacts": ("i", 0),
    "first_impact_t_s": ("f", 0),
    "first_impact_xy_m": ("f", 1),
    "last_impact_t_s": ("f", 0),
    "travel_after_first_impact_m": ("f", 0),
    "path_after_first_impact_m": ("f", 0),
    "rest_time_s": ("f", 0),
    "audio_peak_times_s": ("f", 1),
    "bounce_duration_s": ("f", 0),
    "true_bounce_duration_s": ("f", 0),
}
CHECKSUM_KEY = "checksum"


class DatasetError(PerceptionError):
    """A dataset folder or drop file is missing, of another format version, corrupt, truncated or foreign."""


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


# --- atomic files ---------------------------------------------------------------------------------------------------
def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, writer) -> None:
    """Write `path` through a temporary file in the same folder: `writer(file)` fills it, then fsync + os.replace.

    A crash leaves either the old file, no file, or a `*.tmp` file (removed by `remove_temp_files`), never a
    half-written `path`.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; datasets are meant to be shared
        with os.fdopen(fd, "wb") as f:
            writer(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


def atomic_write_json(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=2, sort_keys=False) + "\n"
    atomic_write_bytes(path, lambda f: f.write(text.encode()))


def remove_temp_files(folder: Path) -> int:
    """Delete leftovers of interrupted atomic writes (`.*.tmp`) in `folder`; returns how many."""
    n = 0
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name.startswith(".") and p.name.endswith(".tmp"):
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


def write_drop_file(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Check `arrays` against DROP_KEYS, add the checksum and write them atomically as a compressed .npz."""
    missing = [k for k in DROP_KEYS if k not in arrays]
    extra = [k for k in arrays if k not in DROP_KEYS]
    if missing or extra:
        raise DatasetError(f"{path}: drop arrays do not match the format (missing {missing}, unexpected {extra})")
    data = {k: np.asarray(arrays[k]) for k in DROP_KEYS}
    data[CHECKSUM_KEY] = np.asarray(array_checksum(data))
    atomic_write_bytes(Path(path), lambda f: np.savez_compressed(f, **data))


def read_drop_file(path: Path) -> dict[str, np.ndarray]:
    """All arrays of one drop file, checked (keys, dtypes, format version, checksum).

    Raises:
        DatasetError: the file is missing, not an .npz, truncated, foreign (other keys), of another format version
            or its checksum does not match; the message names the file.
    """
    path = Path(path)
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array, not an .npz archive")
        with npz:
            keys = set(npz.files)
            data = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise DatasetError(f"{path}: drop file is missing") from None
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError, zlib.error) as exc:
        raise DatasetError(f"{path}: not a readable drop file (corrupt or truncated: {type(exc).__name__}: {exc})") \
            from None
    expected = set(DROP_KEYS) | {CHECKSUM_KEY}
    if keys != expected:
        missing = sorted(expected - keys)
        extra = sorted(keys - expected)
        raise DatasetError(f"{path}: not a drop file of this format (missing keys {missing[:6]}"
                           f"{'...' if len(missing) > 6 else ''}, unexpected keys {extra[:6]})")
    version = data["format_version"]
    if version.shape != () or version.dtype.kind != "i" or int(version) != FORMAT_VERSION:
        raise DatasetError(f"{path}: drop file format_version {version!r}, this code reads version {FORMAT_VERSION}")
    for key, (kind, ndim) in DROP_KEYS.items():
        arr = data[key]
        if arr.dtype.kind != kind or arr.ndim != ndim:
            raise DatasetError(f"{path}: key {key!r} has dtype {arr.dtype} and {arr.ndim} dimensions, expected kind "
                               f"{kind!r} with {ndim}")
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
    return manifest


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
    def scenario(self):
        from sim.scenario import scenario_from_dict

        return scenario_from_dict(self.manifest["scenario"])

    @property
    def calibration(self):
        """The ceiling -> wrist `TablePlaneMapping` at the tracking resolutions."""
        from perception.calibration import TablePlaneMapping

        return TablePlaneMapping.from_dict(self.manifest["calibration"]["mapping"])

    @property
    def normalizer(self):
        """The `TrackNormalizer` fitted on the train split's relative complete tracks."""
        from perception.trajectory import TrackNormalizer

        if "normalizer" not in self.manifest:
            raise DatasetError(f"{self.path / MANIFEST_NAME}: no normaliser (generation not complete)")
        return TrackNormalizer.from_dict(self.manifest["normalizer"])

    def camera(self, name: str):
        """The `sim.cameras.PinholeCamera` 'wrist' (at the release pose) or 'ceiling', at the tracking resolution."""
        from sim.cameras import Intrinsics, PinholeCamera

        try:
            c = self.manifest["cameras"][name]
        except KeyError:
            raise DatasetError(f"{self.path / MANIFEST_NAME}: no camera {name!r}; cameras are wrist, ceiling") from None
        K = np.asarray(c["K"], dtype=float)
        intr = Intrinsics(int(c["width"]), int(c["height"]), K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        return PinholeCamera(intr, np.asarray(c["T_world_cam"], dtype=float))


def open_dataset(path, allow_incomplete: bool = False) -> DropDataset:
    """Open a dataset folder: a lazy sequence of its accepted drops in seed order (see `DropDataset`, `Drop`).

    Raises:
        DatasetError: a missing folder or manifest, another format version, a missing split or drop file.
    """
    return DropDataset(Path(path), allow_incomplete=allow_incomplete)
