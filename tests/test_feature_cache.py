"""The per-drop feature cache: layout, hits and misses, damaged files, derived keys (configuration and code), checksum
verification on every read, stacking."""
from __future__ import annotations

import shutil
import sys

import numpy as np
import pytest

from perception.data import feature_cache
from perception.data.feature_cache import (FeatureCache, FeatureCacheError, cached_features, code_fingerprint,
                                           config_digest, stored_checksum)
from perception.data.format import CHECKSUM_KEY, DatasetError, drop_filename, open_dataset, read_drop_file
from perception.data.observation import ObservationDataset

CHECKSUM = "0123456789abcdef" * 4


def _feature(obs):
    return np.array([obs.audio.std(), obs.observed_px[-1, 0]], dtype=np.float64)


def test_get_computes_once_then_reads(tmp_path):
    cache = FeatureCache(tmp_path, "demo", {"a": 1}, _feature)
    calls = []

    def compute():
        calls.append(1)
        return np.arange(6, dtype=np.float32).reshape(2, 3)

    a = cache.get(12, CHECKSUM, compute)
    b = cache.get(12, CHECKSUM, compute)
    assert len(calls) == 1 and cache.hits == 1 and cache.misses == 1
    np.testing.assert_array_equal(a, b)
    assert b.dtype == np.float32 and b.shape == (2, 3)
    key = config_digest({"config": {"a": 1}, "code": code_fingerprint(_feature)[0]})
    f = tmp_path / "features" / f"demo-{key}" / "drop_000012.0123456789abcdef.npy"
    assert f.is_file() and (f.parent / "config.json").is_file()
    assert not [p for p in f.parent.iterdir() if p.name.endswith(".tmp")]


def test_damaged_file_is_recomputed(tmp_path):
    cache = FeatureCache(tmp_path, "demo", {"a": 1}, _feature)
    cache.get(3, CHECKSUM, lambda: np.ones(100))
    path = cache.file(3, CHECKSUM)
    path.write_bytes(path.read_bytes()[:40])          # truncated
    out = cache.get(3, CHECKSUM, lambda: np.full(100, 2.0))
    assert cache.misses == 2 and np.all(out == 2.0)
    assert np.all(np.load(path) == 2.0)


def test_config_and_checksum_change_the_file(tmp_path):
    a = FeatureCache(tmp_path, "demo", {"a": 1, "b": [1, 2]}, _feature)
    b = FeatureCache(tmp_path, "demo", {"b": [1, 2], "a": 1}, _feature)
    c = FeatureCache(tmp_path, "demo", {"a": 2, "b": [1, 2]}, _feature)
    assert a.path == b.path != c.path
    assert a.file(1, CHECKSUM) != a.file(1, "f" * 64)


def test_bad_inputs(tmp_path):
    with pytest.raises(FeatureCacheError, match="name"):
        FeatureCache(tmp_path, "a/b", {}, _feature)
    with pytest.raises(FeatureCacheError, match="JSON"):
        FeatureCache(tmp_path, "demo", {"x": object()}, _feature)
    cache = FeatureCache(tmp_path, "demo", {}, _feature)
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


# --- derived keys -------------------------------------------------------------------------------------------------
def test_the_code_fingerprint_follows_the_feature_codes_imports(tmp_path, monkeypatch):
    """The key covers the feature function's module and the project modules it imports (here a temporary package
    inside `perception`, so that it counts as project code); editing any of them changes the key."""
    import perception

    pkg = tmp_path / "perception"
    pkg.mkdir()
    monkeypatch.setattr(perception, "__path__", list(perception.__path__) + [str(pkg)])
    (pkg / "fc_probe_helper.py").write_text("SCALE = 2.0\n")
    (pkg / "fc_probe_feature.py").write_text("def feat(obs):\n    from perception import fc_probe_helper\n"
                                              "    return fc_probe_helper.SCALE\n")
    import importlib

    feat = importlib.import_module("perception.fc_probe_feature").feat
    first, modules = code_fingerprint(feat)
    assert "perception.fc_probe_feature" in modules and "perception.fc_probe_helper" in modules
    assert "perception.data.feature_cache" not in modules                       # nothing it does not import
    key1 = FeatureCache(tmp_path, "demo", {"a": 1}, feat).path
    feature_cache._fingerprint_of.cache_clear()
    assert FeatureCache(tmp_path, "demo", {"a": 1}, feat).path == key1           # unchanged code: same key
    (pkg / "fc_probe_helper.py").write_text("SCALE = 3.0\n")                     # an imported module edited
    feature_cache._fingerprint_of.cache_clear()
    second, _ = code_fingerprint(feat)
    assert second != first and FeatureCache(tmp_path, "demo", {"a": 1}, feat).path != key1
    feature_cache._fingerprint_of.cache_clear()
    for name in ("perception.fc_probe_feature", "perception.fc_probe_helper"):
        sys.modules.pop(name, None)


def test_the_shipped_feature_code_is_fingerprinted_through_its_imports():
    from perception.models import b6

    _, modules = code_fingerprint(b6.impact_array)
    assert {"perception.models.b6", "perception.audio.localisation", "perception.data.observation"} <= set(modules)
    with pytest.raises(FeatureCacheError, match="at least one"):
        code_fingerprint([])


def test_a_feature_parameter_change_is_a_cache_miss(tiny_dataset, tmp_path):
    ds = ObservationDataset(tiny_dataset, split="train")
    calls = []

    def fn_of(scale):
        def fn(obs):
            calls.append(1)
            return np.array([obs.audio.std() * scale])
        return fn

    a = FeatureCache(ds.path, "scaled", {"scale": 1.0}, fn_of, cache_dir=tmp_path)
    x1 = cached_features(ds, "scaled", {"scale": 1.0}, fn_of(1.0), progress=False, cache=a)
    assert a.misses == len(ds) and a.hits == 0
    again = FeatureCache(ds.path, "scaled", {"scale": 1.0}, fn_of, cache_dir=tmp_path)
    np.testing.assert_array_equal(cached_features(ds, "", {}, fn_of(1.0), progress=False, cache=again), x1)
    assert again.hits == len(ds) and again.misses == 0 and len(calls) == len(ds)     # same code and data: hits
    b = FeatureCache(ds.path, "scaled", {"scale": 2.0}, fn_of, cache_dir=tmp_path)
    assert b.path != a.path
    x2 = cached_features(ds, "scaled", {"scale": 2.0}, fn_of(2.0), progress=False, cache=b)
    assert b.misses == len(ds) and b.hits == 0                                     # recomputed, not served
    np.testing.assert_allclose(x2, 2.0 * x1, rtol=1e-12)


# --- checksums verified on every path -------------------------------------------------------------------------------
def _edit_without_checksum(path):
    """Rewrite a drop file with other audio but its old checksum entry (an edit nobody re-signed)."""
    data = read_drop_file(path)
    data["audio"] = (data["audio"] // 2).astype(np.int16)
    np.savez(path, **data)          # the stored checksum is the old one
    assert str(np.load(path)[CHECKSUM_KEY]) == str(data[CHECKSUM_KEY])


def test_a_drop_edited_after_caching_is_refused_on_a_hit_and_on_a_miss(tiny_dataset, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(tiny_dataset, folder, ignore=shutil.ignore_patterns("features"))
    ds = ObservationDataset(folder, split=None)
    cached = cached_features(ds, "testfeat", {"v": 1}, _feature, progress=False, cache_dir=tmp_path / "c")
    seed = ds.seeds[0]
    path = folder / "drops" / drop_filename(seed)
    _edit_without_checksum(path)
    with pytest.raises(DatasetError, match="checksum mismatch") as public:
        open_dataset(folder).load(seed)                                  # the public reader refuses it
    with pytest.raises(DatasetError, match="checksum mismatch") as hit:     # every feature is cached: a hit
        cached_features(ObservationDataset(folder, split=None), "testfeat", {"v": 1}, _feature, progress=False,
                        cache_dir=tmp_path / "c")
    assert str(hit.value) == str(public.value)                           # the same error, naming the file
    with pytest.raises(DatasetError, match="checksum mismatch"):        # a new configuration: a miss
        cached_features(ObservationDataset(folder, split=None), "testfeat", {"v": 2}, _feature, progress=False,
                        cache_dir=tmp_path / "c")
    with pytest.raises(DatasetError, match="checksum mismatch"):
        stored_checksum(path)                                            # the torch dataset's cache key
    assert cached.shape == (len(ds), 2)


def test_feature_code_without_a_source_file_is_fingerprinted_by_its_code(monkeypatch):
    """Features defined in `python -c` or a notebook (a module with no file) are keyed by their compiled code."""
    import types

    mod = types.ModuleType("fc_no_source")
    monkeypatch.setitem(sys.modules, "fc_no_source", mod)
    exec("def f(obs):\n    return 1.0\n\ndef g(obs):\n    return 2.0\n", mod.__dict__)
    assert code_fingerprint(mod.f)[0] == code_fingerprint(mod.f)[0] != code_fingerprint(mod.g)[0]
    assert code_fingerprint(mod.f)[1] == []
