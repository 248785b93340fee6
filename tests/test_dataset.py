"""Drop datasets: generation (resume, worker independence), the on-disk format and its checks, the loader, the split,
the CLI's bad-input handling, the stats figure and the torch Dataset with its feature cache.

One small dataset (6 accepted drops of cube_30cm) is generated once per module; every other generation is compared
against it.
"""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from perception.dataset import (FORMAT_VERSION, DatasetError, GenerationInterrupted, array_checksum, generate,
                                make_split, open_dataset, read_drop_file)
from perception.dataset_format import DROP_KEYS, drop_filename

ROOT = Path(__file__).resolve().parent.parent
COUNT = 6
SCENARIO = "cube_30cm"


def _quiet(msg):
    pass


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "S"
    res = generate(SCENARIO, COUNT, 0, out, workers=1, progress=False, log=_quiet)
    assert res.complete and res.accepted == COUNT
    return out


def _fingerprint(folder: Path) -> dict:
    ds = open_dataset(folder)
    return {"seeds": ds.seeds, "split": json.loads((folder / "split.json").read_text()),
            "checksums": [d.checksum for d in ds],
            "rejected": sorted(p.name for p in (folder / "rejected").iterdir()),
            "normalizer": ds.manifest["normalizer"], "summary": ds.manifest["summary"]}


def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "perception.dataset", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def _stderr_lines(proc) -> list[str]:
    # PyBullet's C code prints build banners; ignore them.
    return [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith(("argv[", "pybullet build"))]


# --- generation --------------------------------------------------------------------------------------------------
def test_first_count_accepted_seeds_and_records(small):
    ds = open_dataset(small)
    assert len(ds) == COUNT
    rejected = sorted(int(p.stem.split("_")[1]) for p in (small / "rejected").glob("seed_*.json"))
    done = sorted(ds.seeds + rejected)
    # Every seed from the base seed to the last accepted one is accounted for exactly once, nothing after it.
    assert done == list(range(0, ds.seeds[-1] + 1))
    assert not set(ds.seeds) & set(rejected)
    m = ds.manifest
    assert m["state"] == "complete" and m["count"] == COUNT and m["base_seed"] == 0
    assert m["summary"]["attempted"] == len(done)
    assert sum(m["summary"]["exclusions"].values()) == len(rejected)
    for r in ds.rejected():
        assert r["exclusion_reason"] in r["exclusion_reasons"]
    assert not list(small.rglob("*.tmp"))


def test_stop_and_resume_with_other_worker_count_equals_uninterrupted(small, tmp_path):
    out = tmp_path / "S"
    with pytest.raises(GenerationInterrupted, match="run the same command again"):
        generate(SCENARIO, COUNT, 0, out, workers=1, progress=False, stop_after=3, log=_quiet)
    assert len(list((out / "drops").glob("*.npz"))) + len(list((out / "rejected").glob("*.json"))) == 3
    with pytest.raises(DatasetError, match="not complete"):
        open_dataset(out)
    # What a killed process leaves behind: a half-written temporary file.
    (out / "drops" / ".drop_000099.npz.abcd.tmp").write_bytes(b"PK\x03\x04 half a file")
    res = generate(SCENARIO, COUNT, 0, out, workers=2, progress=False, log=_quiet)
    assert res.complete and res.accepted == COUNT
    assert not list(out.rglob("*.tmp"))
    assert _fingerprint(out) == _fingerprint(small)
    # A rerun of a complete dataset does nothing.
    res2 = generate(SCENARIO, COUNT, 0, out, workers=1, progress=False, log=_quiet)
    assert res2.complete and res2.processed_now == 0
    # A deleted (e.g. corrupt) drop is rebuilt, identically, by rerunning the command.
    (out / "drops" / drop_filename(open_dataset(out).seeds[2])).unlink()
    res3 = generate(SCENARIO, COUNT, 0, out, workers=1, progress=False, log=_quiet)
    assert res3.complete and res3.processed_now == 1
    assert _fingerprint(out) == _fingerprint(small)


def test_ctrl_c_exits_cleanly_and_resume_equals_uninterrupted(small, tmp_path):
    out = tmp_path / "S"
    args = [sys.executable, "-m", "perception.dataset", "generate", "--scenario", SCENARIO, "--count", str(COUNT),
            "--seed", "0", "--out", str(out), "--workers", "1", "--quiet"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        while time.time() - t0 < 120:
            n = len(list((out / "rejected").glob("*.json"))) + len(list((out / "drops").glob("*.npz"))) \
                if out.exists() else 0
            if n >= 2 or proc.poll() is not None:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "run the same command again to resume" in err
    assert not list(out.rglob("*.tmp"))
    res = generate(SCENARIO, COUNT, 0, out, workers=1, progress=False, log=_quiet)
    assert res.complete
    assert _fingerprint(out) == _fingerprint(small)


# --- format and loader --------------------------------------------------------------------------------------------
def test_loader_api_shapes_and_dtypes(small):
    ds = open_dataset(small)
    assert len(ds) == COUNT and len(list(ds)) == COUNT
    assert ds[-1].seed == ds.seeds[-1]
    with pytest.raises(IndexError):
        ds[COUNT]
    d = ds[0]
    assert d.audio.dtype == np.float32 and d.audio.shape[0] == 7 and d.audio.shape[1] == 144000
    assert np.abs(d.audio).max() <= 1.0
    assert d.audio_pcm.dtype == np.int16 and d.audio_pcm.shape == d.audio.shape
    assert d.sample_rate == 48000 and isinstance(d.sample_rate, int)
    assert d.observed_px.shape == (65, 2) and d.post_px.shape == (70, 2) and d.complete_px.shape == (135, 2)
    assert np.array_equal(d.complete_px[:65], d.observed_px) and np.array_equal(d.complete_px[65:], d.post_px)
    assert np.isfinite(d.complete_px).all()
    T = len(d.frame_times_s)
    assert d.wrist_track_px.shape == (T, 2) and d.ceiling_track_px.shape == (T, 2)
    assert d.end_xy_m.shape == (2,) and np.allclose(d.end_xy_m, d.end_position_m[:2])
    assert np.allclose(d.true_position_m[-1], d.end_position_m, atol=1e-6)
    assert d.true_t_s.dtype == np.float32 and abs(np.median(np.diff(d.true_t_s)) - 1 / 250) < 1e-5
    assert isinstance(d.seed, int) and d.split in ("train", "val", "test")
    assert d["seed"] == d.seed and d["split"] == d.split
    assert d.exclusion_reason == "" and d.scenario_name == SCENARIO
    assert d.n_impacts >= 1 and d.first_impact_t_s > 0
    assert d.travel_after_first_impact_m > 0
    assert 0 < d.bounce_duration_s < 3 and np.isfinite(d.rest_time_s)
    assert abs(d.audio_peak_times_s[0] - d.first_impact_t_s) < 0.02  # the first audio peak is the first impact
    m = ds.manifest
    assert m["format_version"] == FORMAT_VERSION
    for key in ("scenario", "base_seed", "count", "calibration", "cameras", "normalizer", "software"):
        assert key in m
    assert np.asarray(m["calibration"]["mapping"]["H_wrist_from_ceiling"]).shape == (3, 3)
    assert m["calibration"]["common_corners"] >= 4
    assert ds.calibration.wrist_size == (ds.camera("wrist").intrinsics.width, ds.camera("wrist").intrinsics.height)
    # The stored true end point projects near the tracked end of the complete trajectory (same wrist frame).
    assert np.linalg.norm(d.end_wrist_px - d.complete_px[-1]) < 6.0


def test_split_is_8_1_1_deterministic_and_complete(small):
    ds = open_dataset(small)
    split = json.loads((small / "split.json").read_text())
    assert sorted(split["train"] + split["val"] + split["test"]) == ds.seeds
    assert split == make_split(ds.seeds, 0)
    assert [len(split[k]) for k in ("train", "val", "test")] == [4, 1, 1]
    assert [len(ds.split(k)) for k in ("train", "val", "test")] == [4, 1, 1]
    big = make_split(range(1404), 0)
    assert [len(big[k]) for k in ("train", "val", "test")] == [1124, 140, 140]
    assert big == make_split(list(reversed(range(1404))), 0)
    assert big != make_split(range(1404), 1)
    ten = make_split(range(10, 20), 5)
    assert [len(ten[k]) for k in ("train", "val", "test")] == [8, 1, 1]


def _copy(small: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(small, dst, ignore=shutil.ignore_patterns("features"))
    return dst


def test_corrupt_truncated_and_foreign_drop_files_are_named(small, tmp_path):
    folder = _copy(small, tmp_path)
    ds = open_dataset(folder)
    seeds = ds.seeds
    # bytes flipped in the middle of the file
    p0 = folder / "drops" / drop_filename(seeds[0])
    raw = bytearray(p0.read_bytes())
    for i in range(len(raw) // 2, len(raw) // 2 + 64):
        raw[i] ^= 0xFF
    p0.write_bytes(bytes(raw))
    # truncated
    p1 = folder / "drops" / drop_filename(seeds[1])
    p1.write_bytes(p1.read_bytes()[: p1.stat().st_size // 3])
    # a foreign npz under a drop's name
    p2 = folder / "drops" / drop_filename(seeds[2])
    np.savez(p2, x=np.zeros(3))
    # a valid npz with one array changed but the old checksum kept
    p3 = folder / "drops" / drop_filename(seeds[3])
    data = dict(np.load(p3))
    data["end_xy_m"] = data["end_xy_m"] + 0.01
    np.savez_compressed(p3, **data)
    # a .npy array renamed to .npz
    p4 = folder / "drops" / drop_filename(seeds[4])
    with open(p4, "wb") as f:
        np.save(f, np.zeros(3))
    for i, p in enumerate((p0, p1, p2, p3, p4)):
        with pytest.raises(DatasetError) as exc:
            ds[i]
        assert p.name in str(exc.value)
    with pytest.raises(DatasetError, match="checksum"):
        read_drop_file(p3)
    errors = ds.verify()
    assert len(errors) == 5 and ds[5].seed == seeds[5]
    r = _cli("verify", str(folder))
    assert r.returncode == 1 and p0.name in r.stderr


def test_checksum_definition_is_reproducible(small):
    path = small / "drops" / drop_filename(open_dataset(small).seeds[0])
    with np.load(path) as npz:
        data = {k: npz[k] for k in npz.files}
    assert set(data) == set(DROP_KEYS) | {"checksum"}
    assert str(data["checksum"]) == array_checksum(data)
    assert data["audio"].dtype == np.int16 and data["audio"].shape[0] == 7


def test_open_dataset_errors(small, tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        open_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="dataset.json"):
        open_dataset(tmp_path / "empty")
    folder = _copy(small, tmp_path)
    m = json.loads((folder / "dataset.json").read_text())
    m["format_version"] = 99
    (folder / "dataset.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="format_version 99"):
        open_dataset(folder)
    m["format_version"] = FORMAT_VERSION
    (folder / "dataset.json").write_text(json.dumps(m))
    seed = open_dataset(folder).seeds[2]
    (folder / "drops" / drop_filename(seed)).unlink()
    with pytest.raises(DatasetError, match=drop_filename(seed)):
        open_dataset(folder)


# --- CLI ----------------------------------------------------------------------------------------------------------
def test_cli_unknown_scenario_is_one_line_exit_2(tmp_path):
    r = _cli("generate", "--scenario", str(tmp_path / "no_such.yaml"), "--count", "3", "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    lines = _stderr_lines(r)
    assert len(lines) == 1 and lines[0].startswith("error:") and "no_such.yaml" in lines[0]


@pytest.mark.parametrize("flag, value", [("--count", "-5"), ("--workers", "0"), ("--seed", "-1")])
def test_cli_bad_numbers_are_one_line_exit_2(tmp_path, flag, value):
    args = {"--count": "3", "--workers": "1", "--seed": "0", flag: value}
    r = _cli("generate", "--scenario", SCENARIO, *[x for kv in args.items() for x in kv], "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    lines = _stderr_lines(r)
    assert len(lines) == 1 and flag in lines[0] and value in lines[0]
    assert not (tmp_path / "x").exists()


def test_cli_refuses_a_folder_of_another_dataset(small, tmp_path):
    folder = _copy(small, tmp_path)
    before = sorted(p.name for p in (folder / "drops").iterdir())
    for args in (["--scenario", SCENARIO, "--seed", "7"], ["--scenario", "prism_30cm", "--seed", "0"]):
        r = _cli("generate", *args, "--count", str(COUNT), "--out", str(folder))
        assert r.returncode == 2, r.stderr
        lines = _stderr_lines(r)
        assert len(lines) == 1 and lines[0].startswith("error:") and "another dataset" in lines[0]
    assert sorted(p.name for p in (folder / "drops").iterdir()) == before
    r = _cli("stats", str(tmp_path / "missing"))
    assert r.returncode == 2 and len(_stderr_lines(r)) == 1


# --- stats --------------------------------------------------------------------------------------------------------
def test_stats_summary_and_figure(small, tmp_path):
    from perception.dataset_stats import run_stats

    png = tmp_path / "fig4.png"
    lines = []
    s = run_stats(small, plot=png, log=lines.append)
    assert png.is_file() and png.stat().st_size > 10_000
    assert s["accepted"] == COUNT and s["attempted"] == open_dataset(small).manifest["summary"]["attempted"]
    assert s["exclusions"] == open_dataset(small).manifest["summary"]["exclusions"]
    assert s["travel_after_first_impact_cm"]["median"] > 0
    assert s["bounce_duration_audio_s"]["median"] > 0
    assert 0.0 <= s["fraction_ending_outside_initial_view"] <= 1.0
    assert "travel after first impact" in lines[0]


# --- torch dataset ------------------------------------------------------------------------------------------------
def test_torch_dataset_shapes_normalisation_and_cache(small, tmp_path):
    import torch

    from perception.audio_features import AudioFeatureConfig
    from perception.torch_dataset import DropTorchDataset
    from perception.trajectory import TrackNormalizer, from_relative

    cache = tmp_path / "cache"
    cfg = AudioFeatureConfig.cheap()
    td = DropTorchDataset(small, split="train", features=cfg, cache_dir=cache)
    assert len(td) == 4
    item = td[0]
    assert item["audio"].shape == (280, 96, 13) and item["audio"].dtype == torch.float32
    assert item["observed"].shape == (65, 2) and item["complete"].shape == (135, 2)
    assert item["observed"].dtype == torch.float32
    assert td.cache_misses == 1 and td.cache_hits == 0
    f = td.feature_file(item["seed"])
    assert f.is_file() and np.load(f).dtype == np.float16
    # train tracks lie in [0, 1] under the normaliser fitted on train
    comp = torch.stack([td[i]["complete"] for i in range(len(td))])
    assert float(comp.min()) >= -1e-6 and float(comp.max()) <= 1 + 1e-6
    # the transform inverts to the stored absolute track
    drop = open_dataset(small).load(item["seed"])
    back = from_relative(td.normalizer.inverse_transform(item["complete"].numpy().astype(float)),
                         item["origin_px"].numpy().astype(float))
    assert np.allclose(back, drop.complete_px, atol=1e-3)
    # a second dataset object reuses the cache
    td2 = DropTorchDataset(small, split="train", features=cfg, cache_dir=cache)
    again = td2[0]
    assert td2.cache_hits == 1 and td2.cache_misses == 0
    assert torch.equal(again["audio"], item["audio"])
    # a damaged cache file is recomputed, not used
    f.write_bytes(b"junk")
    td3 = DropTorchDataset(small, split="train", features=cfg, cache_dir=cache)
    assert torch.equal(td3[0]["audio"], item["audio"]) and td3.cache_misses == 1
    # the paper normaliser and the other splits
    val = DropTorchDataset(small, split="val", features=cfg, cache_dir=cache, normalizer="paper")
    assert len(val) == 1 and isinstance(val.normalizer, TrackNormalizer)
    loader = torch.utils.data.DataLoader(td, batch_size=2)
    batch = next(iter(loader))
    assert batch["audio"].shape == (2, 280, 96, 13) and batch["complete"].shape == (2, 135, 2)


def test_torch_dataset_paper_features_default(small, tmp_path):
    from perception.torch_dataset import DropTorchDataset

    td = DropTorchDataset(small, split="test", cache_dir=tmp_path / "cache")
    item = td[0]
    assert tuple(item["audio"].shape) == (559, 257, 14)
    assert td.feature_file(item["seed"]).stat().st_size < 5_000_000
