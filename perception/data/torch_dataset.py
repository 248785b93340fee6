"""A torch `Dataset` of model inputs over a drop dataset folder, with the audio features cached on disk.

    ds = DropTorchDataset("data/S", split="train")                       # the paper's features, fitted normaliser
    ds = DropTorchDataset("data/S", split="val", features=AudioFeatureConfig.cheap())
    item = ds[0]
    item["audio"]     # float32 (559, 257, 14) paper features (perception.audio.features)
    item["observed"]  # float32 (65, 2)  normalised relative observed track
    item["complete"]  # float32 (135, 2) normalised relative complete track (the target)

Tracks are made relative with `perception.vision.trajectory.make_relative` (first point minus every point) and min-max
scaled
with a `TrackNormalizer`: by default the one fitted on the train split's relative complete tracks and stored in the
dataset manifest (so val/test use the train statistics); `normalizer="paper"` uses the paper's fixed ranges rescaled to
the wrist frame width; a `TrackNormalizer` may also be given. `item["origin_px"]` (the absolute first point) and
`ds.normalizer` invert the transform: `from_relative(normalizer.inverse_transform(pred), origin_px)`.

Feature cache: `<dataset>/features/<config_hash>/drop_<seed>.<checksum>.npy` (`cache_dtype`, float16 by default; the
checksum part is the first 16 hex digits of the drop file's `checksum`) with the config in `config.json` next to it; a
feature file is computed once, written atomically, and read on every later access (a damaged cache file is recomputed).
Because the name carries the drop's checksum, a rebuilt drop, or another dataset sharing a `cache_dir`, never gets the
features of different audio; files of replaced drops are left behind (delete the features folder to reclaim them).
`cache_dir` puts the cache elsewhere (e.g. when the dataset is read-only).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from perception.audio.features import AudioFeatureConfig, audio_features, config_hash
from perception.data.feature_cache import stored_checksum
from perception.data.format import (FEATURES_DIR, SPLITS, DatasetError, atomic_write_bytes, atomic_write_json,
                                    drop_filename, open_dataset)
from perception.vision.trajectory import TrackNormalizer, make_relative


class DropTorchDataset(Dataset):
    """Model inputs of one split of a dataset folder.

    Args:
        path: the dataset folder (`python -m perception.dataset generate`).
        split: 'train', 'val', 'test' or None (all drops).
        features: the audio feature configuration (default: the paper's).
        normalizer: 'dataset' (fitted on train, from the manifest), 'paper', or a `TrackNormalizer`.
        cache: keep the features on disk; False computes them on every access.
        cache_dir: the cache root (default `<path>/features`).

    Attributes:
        cache_hits, cache_misses: feature reads from the cache and computations in this process.
    """

    def __init__(self, path, split: str | None = "train", features: AudioFeatureConfig | None = None,
                 normalizer="dataset", cache: bool = True, cache_dir=None):
        self.drops = open_dataset(path)
        if split is not None and split not in SPLITS:
            raise DatasetError(f"split {split!r} is not valid; choose one of {', '.join(SPLITS)} or None")
        self.split = split
        self.subset = self.drops.split(split) if split is not None else self.drops
        self.features = features or AudioFeatureConfig()
        if isinstance(normalizer, TrackNormalizer):
            self.normalizer = normalizer
        elif normalizer == "dataset":
            self.normalizer = self.drops.normalizer
        elif normalizer == "paper":
            self.normalizer = TrackNormalizer.paper(int(self.drops.manifest["cameras"]["wrist"]["width"]))
        else:
            raise DatasetError(f"normalizer {normalizer!r} is not valid; use 'dataset', 'paper' or a TrackNormalizer")
        self.cache = cache
        self.hash = config_hash(self.features)
        root = Path(cache_dir) if cache_dir is not None else self.drops.path / FEATURES_DIR
        self.cache_path = root / self.hash
        self.cache_hits = 0
        self.cache_misses = 0
        if cache:
            self.cache_path.mkdir(parents=True, exist_ok=True)
            cfg_file = self.cache_path / "config.json"
            if not cfg_file.exists():
                atomic_write_json(cfg_file, {"config_hash": self.hash, "features": self.features.to_dict()})

    def __len__(self) -> int:
        return len(self.subset)

    @property
    def seeds(self) -> list[int]:
        return list(self.subset.seeds)

    @property
    def feature_shape(self) -> tuple[int, ...] | None:
        """(T, F, C) when `n_frames` fixes T, else None."""
        f = self.features
        return (f.n_frames, f.n_bins, f.n_channels) if f.n_frames is not None else None

    def stored_checksum(self, seed: int) -> str:
        """The `checksum` entry of drop `seed`'s file, verified against the file's arrays (the whole file is read:
        `perception.data.feature_cache.stored_checksum`).

        Raises:
            DatasetError: the file is missing, unreadable, or edited without its checksum.
        """
        return stored_checksum(self.drops.drop_path(seed))

    def feature_file(self, seed: int, checksum: str | None = None) -> Path:
        """The cache file of the features of drop `seed` whose drop file has `checksum` (default: its stored one)."""
        if checksum is None:
            checksum = self.stored_checksum(seed)
        return self.cache_path / f"{Path(drop_filename(seed)).stem}.{checksum[:16]}.npy"

    def _features(self, drop) -> np.ndarray:
        if not self.cache:
            self.cache_misses += 1
            return audio_features(drop.audio, self.features)
        path = self.feature_file(drop.seed, drop.checksum)
        if path.exists():
            try:
                arr = np.load(path, allow_pickle=False)
                shape = self.feature_shape
                if arr.dtype == np.dtype(self.features.cache_dtype) and arr.ndim == 3 and \
                        (shape is None or arr.shape == shape):
                    self.cache_hits += 1
                    return arr.astype(np.float32)
            except (ValueError, OSError, EOFError):
                pass  # damaged cache file: recompute below
        feat = audio_features(drop.audio, self.features)
        stored = feat.astype(self.features.cache_dtype)
        atomic_write_bytes(path, lambda f: np.save(f, stored, allow_pickle=False))
        self.cache_misses += 1
        return stored.astype(np.float32)

    def __getitem__(self, index: int) -> dict:
        drop = self.subset[index]
        observed = np.asarray(drop.observed_px, dtype=float)
        complete = np.asarray(drop.complete_px, dtype=float)
        obs = self.normalizer.transform(make_relative(observed))
        comp = self.normalizer.transform(make_relative(complete))
        return {
            "audio": torch.from_numpy(self._features(drop)),
            "observed": torch.from_numpy(obs.astype(np.float32)),
            "complete": torch.from_numpy(comp.astype(np.float32)),
            "origin_px": torch.from_numpy(complete[0].astype(np.float32)),
            "end_xy_m": torch.from_numpy(np.asarray(drop.end_xy_m, dtype=np.float32)),
            "seed": int(drop.seed),
        }

    def warm_cache(self, progress: bool = False) -> int:
        """Compute every missing feature file of this split; returns how many were computed."""
        before = self.cache_misses
        seeds = self.subset.seeds
        it = range(len(seeds))
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc=f"features {self.hash}", unit="drop")
        for i in it:
            if not self.feature_file(seeds[i]).exists():
                self._features(self.subset[i])
        return self.cache_misses - before

    def describe(self) -> str:
        return json.dumps({"path": str(self.drops.path), "split": self.split, "n": len(self),
                           "features": self.features.to_dict(), "cache": str(self.cache_path)})
