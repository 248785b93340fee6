"""Drop datasets: generation (resume, worker independence), the on-disk format and its checks, the loader, the split,
the CLI's bad-input handling, the stats figure and the torch Dataset with its feature cache.

One small dataset (6 accepted drops of cube_30cm) is generated once per module; every other generation is compared
against it.
"""
from __future__ import annotations

import errno
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import datagen.generate as dataset_generate
from datagen.generate import GenerationConflict, GenerationInterrupted, generate
import perception.data.format as dataset_format
from perception.data.format import DROP_KEYS, drop_filename, write_drop_file
import perception.dataset as dataset_cli
from perception.dataset import FORMAT_VERSION, DatasetError, array_checksum, make_split, open_dataset, read_drop_file
from rig.files import is_temp_name
from tests.processes import interrupt_when, start_interruptible

ROOT = Path(__file__).resolve().parent.parent
COUNT = 6
SCENARIO = "cube_30cm_ideal"   # the paper's sensors (the bundled cube_30cm is realistic)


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
    assert not [q for q in small.rglob("*") if is_temp_name(q.name)]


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
    assert not [q for q in out.rglob("*") if is_temp_name(q.name)]
    assert _fingerprint(out) == _fingerprint(small)
    # A rerun of a complete dataset does nothing.
    res2 = generate(SCENARIO, COUNT, 0, out, workers=1, progress=False, log=_quiet)
    assert res2.complete and res2.processed_now == 0
    # A deleted (e.g. corrupt) drop is rebuilt, identically, by rerunning the command; a rebuild with changed code
    # (here: a manifest made by other code) is warned about and recorded.
    (out / "drops" / drop_filename(open_dataset(out).seeds[2])).unlink()
    m = json.loads((out / "dataset.json").read_text())
    current = m["code_fingerprint"]
    m["code_fingerprint"] = "0123456789abcdef"
    (out / "dataset.json").write_text(json.dumps(m))
    logs = []
    res3 = generate(SCENARIO, COUNT, 0, out, workers=1, progress=False, log=logs.append)
    assert res3.complete and res3.processed_now == 1
    assert any("code changed" in line and "0123456789abcdef" in line for line in logs), logs
    m = json.loads((out / "dataset.json").read_text())
    assert m["code_fingerprint"] == current and m["code_fingerprints_seen"] == [current]
    assert _fingerprint(out) == _fingerprint(small)


def test_ctrl_c_exits_cleanly_and_resume_equals_uninterrupted(small, tmp_path):
    out = tmp_path / "S"
    out.mkdir()
    # What a process killed during its first manifest write leaves: the folder is still taken as empty.
    (out / ".dataset.json.k1ll3d.tmp").write_text('{"format": "dropfi')
    args = [sys.executable, "-m", "perception.dataset", "generate", "--scenario", SCENARIO, "--count", str(COUNT),
            "--seed", "0", "--out", str(out), "--workers", "1", "--quiet"]
    proc = start_interruptible(args, ROOT)

    def two_seeds_done() -> bool:
        if not out.exists():
            return False
        return len(list((out / "rejected").glob("*.json"))) + len(list((out / "drops").glob("*.npz"))) >= 2

    _, err = interrupt_when(proc, two_seeds_done, wait_s=120, exit_timeout_s=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "run the same command again to resume" in err
    assert not [q for q in out.rglob("*") if is_temp_name(q.name)]
    res = generate(SCENARIO, COUNT, 0, out, workers=1, progress=False, log=_quiet)
    assert res.complete
    assert _fingerprint(out) == _fingerprint(small)


def _checksums(folder: Path) -> dict[int, str]:
    ds = open_dataset(folder, allow_incomplete=True)
    return {s: ds.load(s).checksum for s in ds.seeds}


def test_extending_the_count_keeps_the_drops_and_warns_how_many_changed_split(small, tmp_path):
    folder = _copy(small, tmp_path)
    before = _checksums(folder)
    logs = []
    # in_process: no worker start-up (the audio of the new drops may differ from a worker's in the last bit, which
    # does not matter here).
    res = generate(SCENARIO, COUNT + 2, 0, folder, progress=False, log=logs.append, in_process=True)
    assert res.complete and res.accepted == COUNT + 2
    ds = open_dataset(folder)
    after = _checksums(folder)
    assert {s: after[s] for s in before} == before  # the earlier drops are kept as they were
    assert len(ds) == COUNT + 2 and ds.seeds[:COUNT] == sorted(before)
    split = json.loads((folder / "split.json").read_text())
    assert split == make_split(ds.seeds, 0)  # the split of a dataset depends only on its count (and base seed)
    moved = dataset_generate.split_changes(split, ds.seeds, 0, COUNT)
    old = make_split(ds.seeds[:COUNT], 0)
    assert sum(moved.values()) == sum(1 for k in old for s in old[k] if s not in split[k])
    assert any(line.startswith("WARNING: extending") and f"from {COUNT} to {COUNT + 2}" in line for line in logs)
    warned = [line for line in logs if line.startswith("WARNING: the split changed")]
    assert len(warned) == 1 and f"{sum(moved.values())} of the {COUNT} earlier drops changed split" in warned[0]
    assert "extended_from_count" not in ds.manifest and ds.manifest["count"] == COUNT + 2


def test_a_smaller_count_is_refused_and_nothing_changes(small, tmp_path):
    folder = _copy(small, tmp_path)
    before = _fingerprint(folder)
    with pytest.raises(GenerationConflict, match="smaller count"):
        generate(SCENARIO, COUNT - 1, 0, folder, workers=1, progress=False, log=_quiet)
    assert _fingerprint(folder) == before
    r = _cli("generate", "--scenario", SCENARIO, "--count", str(COUNT - 1), "--out", str(folder))
    assert r.returncode == 2 and len(_stderr_lines(r)) == 1 and "smaller count" in r.stderr


class _BrokenPool:
    """Stands in for ProcessPoolExecutor: the pool is broken (a worker was killed) when `submit` is called, or its
    futures fail with BrokenProcessPool."""

    def __init__(self, at_submit: bool):
        self.at_submit = at_submit

    def submit(self, fn, *args):
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        if self.at_submit:
            raise BrokenProcessPool("A child process terminated abruptly, the process pool is not usable anymore")
        fut = Future()
        fut.set_exception(BrokenProcessPool("A process in the process pool was terminated abruptly"))
        return fut

    def shutdown(self, wait=True, cancel_futures=False):
        pass


@pytest.mark.parametrize("at_submit", [True, False], ids=["at_submit", "at_result"])
def test_a_killed_worker_is_a_dataset_error(small, tmp_path, monkeypatch, at_submit):
    folder = _copy(small, tmp_path)
    monkeypatch.setattr(dataset_generate, "ProcessPoolExecutor", lambda **kwargs: _BrokenPool(at_submit))
    with pytest.raises(DatasetError, match="a worker process died.*rerun the command to resume"):
        generate(SCENARIO, COUNT + 1, 0, folder, workers=1, progress=False, log=_quiet)


def test_a_write_error_propagates_and_leaves_no_rejection_record(small, tmp_path, monkeypatch):
    folder = _copy(small, tmp_path)
    drops_before = sorted(p.name for p in (folder / "drops").iterdir())
    real_write = dataset_format.atomic_write_bytes

    def disk_full(path, writer):
        if Path(path).parent.name == "drops":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_write(path, writer)

    monkeypatch.setattr(dataset_format, "atomic_write_bytes", disk_full)
    with pytest.raises(OSError, match="No space left"):
        generate(SCENARIO, COUNT + 1, 0, folder, progress=False, log=_quiet, in_process=True)
    # The seed whose drop could not be written has no file at all (no simulation_error record), so a rerun retries it.
    assert sorted(p.name for p in (folder / "drops").iterdir()) == drops_before
    assert all(r["exclusion_reason"] != "simulation_error" for r in open_dataset(folder, allow_incomplete=True)
               .rejected())
    monkeypatch.setattr(dataset_format, "atomic_write_bytes", real_write)
    res = generate(SCENARIO, COUNT + 1, 0, folder, progress=False, log=_quiet, in_process=True)
    assert res.complete and res.accepted == COUNT + 1 and res.processed_now == 1


def test_every_exclusion_reason_has_a_priority():
    from perception.vision.trajectory import EXCLUSION_REASONS

    assert set(EXCLUSION_REASONS) <= set(dataset_generate.REASON_PRIORITY)
    assert dataset_generate.primary_reason(("lost_by_ceiling_camera", "left_table")) == "left_table"
    with pytest.raises(ValueError, match="REASON_PRIORITY"):
        dataset_generate.primary_reason(("made_up",))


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


def _arrays(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a good drop file, checksum left out (to be changed and written again)."""
    return {k: v for k, v in read_drop_file(path).items() if k != "checksum"}


def _flip_reads(src: Path, dst: Path, offsets, original_checksum: str) -> int:
    """Read `src` with one byte flipped at each offset (written to `dst`); every read must fail with a DatasetError
    naming the file or return the original data (a flip in a zip field nothing checks, e.g. a time stamp). Returns
    how many failed."""
    raw = src.read_bytes()
    failed = 0
    for i in offsets:
        bad = bytearray(raw)
        bad[i] ^= 0xFF
        dst.write_bytes(bytes(bad))
        try:
            data = read_drop_file(dst)
        except DatasetError as exc:
            assert dst.name in str(exc), (i, str(exc))
            failed += 1
        else:
            assert str(data["checksum"]) == original_checksum, i
    return failed


def test_byte_flips_anywhere_give_a_dataset_error_naming_the_file(small, tmp_path):
    real = small / "drops" / drop_filename(open_dataset(small).seeds[0])
    checksum = str(read_drop_file(real)["checksum"])
    # A real drop with its audio cut to 200 samples: the same zip layout (33 members, headers, central directory) in
    # 15 kB, so that many offsets can be tried. Every byte of its start (local header, .npy header), a stride through
    # the middle, and every byte of the central directory at the end.
    arrays = _arrays(real)
    arrays["audio"] = arrays["audio"][:, :200]
    short = tmp_path / "short" / drop_filename(0)
    short.parent.mkdir()
    write_drop_file(short, arrays)
    short_checksum = str(read_drop_file(short)["checksum"])
    n = short.stat().st_size
    offsets = sorted(set(range(0, 160)) | set(range(160, n - 2600, 37)) | set(range(n - 2600, n, 2)))
    # Most flips must be caught; the rest hit zip fields nothing reads (local-header copies, time stamps) and must
    # give back the original data.
    assert _flip_reads(short, tmp_path / drop_filename(1), offsets, short_checksum) > 0.5 * len(offsets)
    # The real file at its start, a stride through the deflated audio, and its end.
    n = real.stat().st_size
    offsets = sorted(set(range(0, 40, 3)) | set(range(n // 7, n, n // 7)) | set(range(n - 1500, n, 97)))
    assert _flip_reads(real, tmp_path / drop_filename(2), offsets, checksum) > 0.5 * len(offsets)


def test_fields_need_their_exact_dtype_and_shape(small, tmp_path):
    src = small / "drops" / drop_filename(open_dataset(small).seeds[0])
    good = _arrays(src)
    T = len(good["frame_times_s"])
    changes = {"audio": good["audio"].astype(np.int32), "observed_px": good["observed_px"][1:],
               "post_px": good["post_px"].astype(np.float32), "complete_px": good["complete_px"][:, :1],
               "end_xy_m": good["end_position_m"], "seed": np.int32(good["seed"]),
               "wrist_track_px": good["wrist_track_px"][:T - 1]}
    changes["audio_channels_last"] = good["audio"].T.copy()
    for key, value in changes.items():
        field = "audio" if key == "audio_channels_last" else key
        arrays = dict(good, **{field: value})
        with pytest.raises(DatasetError, match=repr(field)):
            write_drop_file(tmp_path / drop_filename(9), arrays)
        # The same arrays written by another program, with a correct checksum: the reader refuses them too.
        path = tmp_path / drop_filename(8)
        np.savez_compressed(path, checksum=np.asarray(array_checksum(arrays)), **arrays)
        with pytest.raises(DatasetError, match=repr(field)) as exc:
            read_drop_file(path)
        assert path.name in str(exc.value)


def test_checksum_definition_in_the_format_doc_reproduces_a_real_file(small, tmp_path):
    doc = (ROOT / "docs" / "dataset_format.md").read_text()
    section = doc[doc.index("### Checksum"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    # The doc's standalone snippet, run as written against a real drop file (only the file name is swapped).
    path = small / "drops" / drop_filename(open_dataset(small).seeds[0])
    name = re.search(r'np\.load\("([^"]+)"\)', code).group(1)
    namespace: dict = {}
    exec(code.replace(f'"{name}"', repr(str(path))), namespace)
    data = namespace["data"]
    assert set(data) == set(DROP_KEYS) | {"checksum"}
    assert namespace["checksum"](data) == array_checksum(data) == str(data["checksum"])
    assert data["audio"].dtype == np.int16 and data["audio"].shape[0] == 7
    # ... and it does catch a changed array.
    tampered = tmp_path / drop_filename(0)
    np.savez_compressed(tampered, **dict(data, end_xy_m=data["end_xy_m"] + 0.01))
    with pytest.raises(AssertionError):
        exec(code.replace(f'"{name}"', repr(str(tampered))), {})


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


@pytest.mark.parametrize("key", ["count", "base_seed", "calibration", "calibration.mapping.H_wrist_from_ceiling",
                                 "cameras.wrist.K", "cameras.ceiling", "cameras.ceiling.T_world_cam", "normalizer"])
def test_a_manifest_without_a_required_key_is_a_dataset_error_naming_it(small, tmp_path, key):
    folder = tmp_path / "m"
    folder.mkdir()
    m = json.loads((small / "dataset.json").read_text())
    node = m
    *parents, last = key.split(".")
    for part in parents:
        node = node[part]
    del node[last]
    (folder / "dataset.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=re.escape(repr(key))) as exc:
        open_dataset(folder)
    assert "dataset.json" in str(exc.value)


def test_a_manifest_key_of_the_wrong_type_is_a_dataset_error(small, tmp_path):
    folder = tmp_path / "m"
    folder.mkdir()
    m = json.loads((small / "dataset.json").read_text())
    m["count"] = "6"
    (folder / "dataset.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="'count'.*integer"):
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


def test_cli_stats_of_a_missing_folder_is_one_line_exit_2(tmp_path):
    r = _cli("stats", str(tmp_path / "missing"))
    assert r.returncode == 2 and len(_stderr_lines(r)) == 1


def test_cli_stats_creates_output_folders_and_reports_unwritable_paths(small, tmp_path, capsys):
    out = tmp_path / "a" / "b" / "summary.json"
    assert dataset_cli.main(["stats", str(small), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["accepted"] == COUNT
    (tmp_path / "file").write_text("")
    capsys.readouterr()
    assert dataset_cli.main(["stats", str(small), "--json", str(tmp_path / "file" / "x.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    bad = tmp_path / "file" / "x.json"
    assert len(err) == 1 and err[0] == f"error: --json {bad}: {tmp_path / 'file'} is a file, not a folder"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "file"]          # refused before any work


@pytest.mark.parametrize("exc, code, words", [
    (KeyboardInterrupt(), 130, "interrupted; the files written so far are complete"),
    (OSError(errno.ENOSPC, "No space left on device", "/data/S/drops/.drop_000007.npz.x.tmp"), 2,
     "No space left on device: /data/S/drops; the files"),
    (DatasetError("a worker process died (...)"), 1, "a worker process died")])
def test_cli_generate_errors_are_one_line_with_their_exit_code(tmp_path, monkeypatch, capsys, exc, code, words):
    def fail(*args, **kwargs):
        raise exc

    monkeypatch.setattr(dataset_generate, "generate", fail)
    assert dataset_cli.main(["generate", "--scenario", SCENARIO, "--count", "3", "--out", str(tmp_path / "x")]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and words in err[0]
    assert "before any drop" not in err[0]


# --- stats --------------------------------------------------------------------------------------------------------
def test_stats_summary_and_figure(small, tmp_path):
    from perception.data.stats import run_stats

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

    from perception.audio.features import AudioFeatureConfig
    from perception.data.torch_dataset import DropTorchDataset
    from perception.vision.trajectory import TrackNormalizer, from_relative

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
    from perception.data.torch_dataset import DropTorchDataset

    td = DropTorchDataset(small, split="test", cache_dir=tmp_path / "cache")
    item = td[0]
    assert tuple(item["audio"].shape) == (559, 257, 14)
    assert td.feature_file(item["seed"]).stat().st_size < 5_000_000


def test_feature_cache_is_keyed_by_the_drop_files_checksum(small, tmp_path):
    from perception.audio.features import AudioFeatureConfig, audio_features
    from perception.data.torch_dataset import DropTorchDataset

    folder = _copy(small, tmp_path)
    cache = tmp_path / "shared_cache"
    cfg = AudioFeatureConfig.cheap()
    td = DropTorchDataset(folder, split=None, features=cfg, cache_dir=cache)
    seed = td.seeds[0]
    first = td[0]["audio"].numpy()
    old_file = td.feature_file(seed)
    assert old_file.is_file() and old_file.name.startswith(Path(drop_filename(seed)).stem + ".")
    # The drop is rebuilt with other audio (new checksum): its cached features must not be served.
    path = folder / "drops" / drop_filename(seed)
    arrays = _arrays(path)
    arrays["audio"] = (arrays["audio"] // 2).astype(np.int16)
    write_drop_file(path, arrays)
    td2 = DropTorchDataset(folder, split=None, features=cfg, cache_dir=cache)
    second = td2[0]["audio"].numpy()
    assert td2.cache_misses == 1 and td2.cache_hits == 0
    assert td2.feature_file(seed) != old_file and old_file.is_file()
    assert not np.array_equal(first, second)
    expected = audio_features(open_dataset(folder).load(seed).audio, cfg).astype(np.float16).astype(np.float32)
    assert np.array_equal(second, expected)
    # The original dataset, sharing the cache folder, still gets its own features.
    td3 = DropTorchDataset(small, split=None, features=cfg, cache_dir=cache)
    assert np.array_equal(td3[td3.seeds.index(seed)]["audio"].numpy(), first) and td3.cache_hits == 1


def test_the_code_fingerprint_covers_files_that_exist_and_changes_with_them(tmp_path, monkeypatch):
    """A module moved or renamed must not drop out of the fingerprint unnoticed."""
    root = Path(dataset_generate.__file__).resolve().parents[1]
    for name in dataset_generate.FINGERPRINT_FILES:
        assert (root / name).is_file(), name
    for sub, pattern in dataset_generate.FINGERPRINT_TREES:
        assert any((root / sub).glob(pattern)), sub
    before = dataset_generate.code_fingerprint()
    monkeypatch.setattr(dataset_generate, "FINGERPRINT_FILES", dataset_generate.FINGERPRINT_FILES[:-1])
    assert dataset_generate.code_fingerprint() != before
