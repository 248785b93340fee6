"""The per-drop feature cache: layout, hits and misses, damaged files, configuration hashing, stacking."""
from __future__ import annotations

import numpy as np
import pytest

from perception.data.feature_cache import FeatureCache, FeatureCacheError, cached_features, config_digest
from perception.data.observation import ObservationDataset

CHECKSUM = "0123456789abcdef" * 4


def test_get_computes_once_then_reads(tmp_path):
    cache = FeatureCache(tmp_path, "demo", {"a": 1})
    calls = []

    def compute():
        calls.append(1)
        return np.arange(6, dtype=np.float32).reshape(2, 3)

    a = cache.get(12, CHECKSUM, compute)
    b = cache.get(12, CHECKSUM, compute)
    assert len(calls) == 1 and cache.hits == 1 and cache.misses == 1
    np.testing.assert_array_equal(a, b)
    assert b.dtype == np.float32 and b.shape == (2, 3)
    f = tmp_path / "features" / f"demo-{config_digest({'a': 1})}" / "drop_000012.0123456789abcdef.npy"
    assert f.is_file() and (f.parent / "config.json").is_file()
    assert not [p for p in f.parent.iterdir() if p.name.endswith(".tmp")]


def test_damaged_file_is_recomputed(tmp_path):
    cache = FeatureCache(tmp_path, "demo", {"a": 1})
    cache.get(3, CHECKSUM, lambda: np.ones(100))
    path = cache.file(3, CHECKSUM)
    path.write_bytes(path.read_bytes()[:40])          # truncated
    out = cache.get(3, CHECKSUM, lambda: np.full(100, 2.0))
    assert cache.misses == 2 and np.all(out == 2.0)
    assert np.all(np.load(path) == 2.0)


def test_config_and_checksum_change_the_file(tmp_path):
    a = FeatureCache(tmp_path, "demo", {"a": 1, "b": [1, 2]})
    b = FeatureCache(tmp_path, "demo", {"b": [1, 2], "a": 1})
    c = FeatureCache(tmp_path, "demo", {"a": 2, "b": [1, 2]})
    assert a.path == b.path != c.path
    assert a.file(1, CHECKSUM) != a.file(1, "f" * 64)


def test_bad_inputs(tmp_path):
    with pytest.raises(FeatureCacheError, match="name"):
        FeatureCache(tmp_path, "a/b", {})
    with pytest.raises(FeatureCacheError, match="JSON"):
        FeatureCache(tmp_path, "demo", {"x": object()})
    cache = FeatureCache(tmp_path, "demo", {})
    with pytest.raises(FeatureCacheError, match="checksum"):
        cache.get(1, "xyz", lambda: np.zeros(1))
    with pytest.raises(FeatureCacheError, match="numeric"):
        cache.get(1, CHECKSUM, lambda: np.array(["a"]))


def test_cached_features_over_a_dataset(tiny_dataset, tmp_path):
    ds = ObservationDataset(tiny_dataset, split="train")
    seen = []

    def fn(obs):
        seen.append(1)
        return np.array([obs.audio.std(), obs.observed_px[-1, 0]], dtype=np.float64)

    first = cached_features(ds, "testfeat", {"v": 1}, fn, progress=False, cache_dir=tmp_path)
    assert first.shape == (len(ds), 2) and len(seen) == len(ds)
    again = cached_features(ds, "testfeat", {"v": 1}, fn, progress=False, cache_dir=tmp_path)
    assert len(seen) == len(ds)                                           # all hits
    np.testing.assert_array_equal(first, again)
    np.testing.assert_allclose(first[:, 1], ds.observed_px()[:, -1, 0])
