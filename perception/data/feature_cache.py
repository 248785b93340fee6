"""An on-disk cache of per-drop features of any kind, keyed by feature name, configuration and the drop's checksum.

    cache = FeatureCache("data/S", "b6-audio", {"window_ms": 3.0, "version": 2})
    x = cache.get(seed, checksum, lambda: compute_features(observation))      # computed once, then read

    X = cached_features(ObservationDataset("data/S", "train"), "b6-audio", config, fn)   # (n, ...) stacked

Layout (the same pattern as `perception.data.torch_dataset`'s audio-feature cache)::

    <dataset>/features/<name>-<config hash>/config.json                      {"name", "config_hash", "config"}
    <dataset>/features/<name>-<config hash>/drop_<seed>.<checksum[:16]>.npy  one drop's features

The config hash is the first 12 hex digits of the sha256 of the configuration's sorted JSON form, so a change of any
setting (put a version number in the configuration when the code that computes the features changes) gives a new
folder. The file name carries the first 16 hex digits of the drop file's checksum, so a rebuilt drop or another
dataset sharing a `cache_dir` never gets the features of different audio. Files are written through a temporary file
and `os.replace` (`perception.data.format.atomic_write_bytes`): a killed process leaves no half-written feature
file; a damaged or unreadable one (truncated, not an .npy, an object array) is recomputed and rewritten.

What goes into a cache must be computed from a drop's `Observation` only (the audio and the observed track): never
from its truth fields. Calibration-dependent values belong in the configuration (they are constant per dataset) or,
better, are computed after the cache from the cached observation-only features.
"""
from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any, Callable

import numpy as np

from perception.data.format import (CHECKSUM_KEY, FEATURES_DIR, DatasetError, atomic_write_bytes,
                                    atomic_write_json, drop_filename, read_drop_file)
from perception.errors import PerceptionError

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.]*$")


class FeatureCacheError(PerceptionError, ValueError):
    """A feature cache was set up with a bad name or configuration, or a feature computation returned no array."""


def config_digest(config: dict) -> str:
    """12 hex digits naming a JSON-serialisable configuration (sha256 of its sorted, compact JSON form).

    Raises:
        FeatureCacheError: the configuration is not a dict or not JSON-serialisable.
    """
    if not isinstance(config, dict):
        raise FeatureCacheError(f"feature config must be a dict, got {type(config).__name__}")
    try:
        text = json.dumps(config, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise FeatureCacheError(f"feature config is not JSON-serialisable ({exc}); use numbers, strings, lists and "
                                f"dicts only") from None
    return hashlib.sha256(text.encode()).hexdigest()[:12]


class FeatureCache:
    """Per-drop feature files of one feature kind and configuration for one dataset folder.

    Args:
        dataset_path: the dataset folder (the cache lives in `<dataset_path>/features/` unless `cache_dir` is given).
        name: the feature kind, letters, digits, '_' and '.' (e.g. 'b6_audio'); part of the folder name.
        config: every setting the features depend on, JSON-serialisable (hashed into the folder name).
        cache_dir: another root folder for the cache (e.g. when the dataset is read-only).

    Attributes:
        path: the folder of this name and configuration. hits, misses: reads from the cache and computations in this
        process.
    """

    def __init__(self, dataset_path, name: str, config: dict, cache_dir=None):
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise FeatureCacheError(f"feature cache name {name!r} is not valid; use letters, digits, '_' and '.', "
                                    f"starting with a letter or digit")
        self.name = name
        self.config = dict(config) if isinstance(config, dict) else config
        self.hash = config_digest(config)
        root = Path(cache_dir) if cache_dir is not None else Path(dataset_path) / FEATURES_DIR
        self.path = root / f"{name}-{self.hash}"
        self.hits = 0
        self.misses = 0
        self._ready = False

    def _prepare(self) -> None:
        if self._ready:
            return
        self.path.mkdir(parents=True, exist_ok=True)
        cfg_file = self.path / "config.json"
        if not cfg_file.exists():
            atomic_write_json(cfg_file, {"name": self.name, "config_hash": self.hash, "config": self.config})
        self._ready = True

    def file(self, seed: int, checksum: str) -> Path:
        """The cache file of drop `seed` whose drop file has `checksum` (hex)."""
        if not isinstance(checksum, str) or len(checksum) < 16 or not re.fullmatch(r"[0-9a-f]+", checksum):
            raise FeatureCacheError(f"checksum {checksum!r} is not a hex digest of at least 16 digits")
        return self.path / f"{Path(drop_filename(seed)).stem}.{checksum[:16]}.npy"

    def get(self, seed: int, checksum: str, compute: Callable[[], np.ndarray]) -> np.ndarray:
        """The features of drop `seed` (with drop-file `checksum`): read from the cache, or `compute()`d and stored.

        Args:
            seed: the drop's seed.
            checksum: the drop file's `checksum` entry (hex sha256).
            compute: called without arguments on a miss; returns the features as a numeric numpy array (any shape).

        Returns:
            The features, with the dtype and shape `compute` gave.

        Raises:
            FeatureCacheError: `compute` returned something that is not a numeric array.
        """
        path = self.file(seed, checksum)
        if path.exists():
            try:
                arr = np.load(path, allow_pickle=False)
                if isinstance(arr, np.ndarray) and arr.dtype.kind in "biuf":
                    self.hits += 1
                    return arr
            except (ValueError, OSError, EOFError):
                pass  # damaged file: recompute and overwrite below
        value = np.asarray(compute())
        if value.dtype.kind not in "biuf":
            raise FeatureCacheError(f"feature {self.name!r} of drop {seed}: compute() returned dtype {value.dtype}; "
                                    f"a numeric array is required")
        value = np.ascontiguousarray(value)
        self._prepare()
        atomic_write_bytes(path, lambda f: np.save(f, value, allow_pickle=False))
        self.misses += 1
        return value

    def __repr__(self) -> str:
        return f"FeatureCache({str(self.path)!r}, hits={self.hits}, misses={self.misses})"


def stored_checksum(drop_path: Path) -> str:
    """The `checksum` entry of a drop file, read alone (a damaged file falls back to the full, checked read).

    Raises:
        DatasetError: the file is missing or fails its check.
    """
    try:
        with np.load(drop_path, allow_pickle=False) as npz:
            value = npz[CHECKSUM_KEY]
        if value.dtype.kind == "U" and value.shape == ():
            return str(value)
    except Exception:  # noqa: BLE001 - any damage: let the checked reader name it
        pass
    return str(read_drop_file(drop_path)[CHECKSUM_KEY])


def cached_features(ds, name: str, config: dict, fn: Callable[[Any], np.ndarray], progress: bool = True,
                    cache_dir=None, cache: FeatureCache | None = None) -> np.ndarray:
    """(n, ...) features of every drop of an `ObservationDataset` (in its order), each computed from its Observation.

    A drop is read (audio included) only on a cache miss; on a hit only its checksum entry is read.

    Args:
        ds: a `perception.data.observation.ObservationDataset` (any split).
        name, config: the feature kind and its settings (see `FeatureCache`).
        fn: `Observation -> np.ndarray`, the same shape for every drop. It must use the observation only.
        progress: show a tqdm bar.
        cache_dir: another cache root (default `<dataset>/features`).
        cache: an existing `FeatureCache` to use (its counters then count these reads); overrides name/config.

    Returns:
        The stacked features, (n,) + the per-drop shape; (0,) for an empty dataset.

    Raises:
        FeatureCacheError: drops gave features of different shapes. DatasetError: a drop file is missing or damaged.
    """
    from perception.data.observation import observation_of

    fc = cache if cache is not None else FeatureCache(ds.path, name, config, cache_dir=cache_dir)
    subset = ds.subset
    seeds = list(subset.seeds)
    it = range(len(seeds))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"features {fc.name}", unit="drop", leave=False)
    out: list[np.ndarray] = []
    for i in it:
        seed = seeds[i]
        checksum = stored_checksum(subset.drop_path(seed))

        def compute(seed=seed):
            drop = subset.load(seed)
            return fn(observation_of(drop))

        value = fc.get(seed, checksum, compute)
        if out and value.shape != out[0].shape:
            raise FeatureCacheError(f"feature {fc.name!r}: drop {seed} gave shape {value.shape}, drop {seeds[0]} gave "
                                    f"{out[0].shape}; features must have one shape per dataset")
        out.append(value)
    if not out:
        return np.zeros((0,))
    return np.stack(out)


__all__ = ["FeatureCache", "FeatureCacheError", "cached_features", "config_digest", "stored_checksum", "DatasetError"]
