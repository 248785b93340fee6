"""Import of the authors' published layout: a small archive written here in that layout round-trips into a dataset
that open_dataset and ObservationDataset read, keeping their partition."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.io import wavfile

from perception.data.authors_import import import_authors, load_calibration_file
from perception.data.format import DatasetError, open_dataset
from perception.data.observation import Calibration, ObservationDataset, ObservationError
from rig.cameras import Intrinsics, PinholeCamera, look_down_pose
from rig.mic_array import mic_positions_from_mapping

IDS = {"train": [1, 2, 3, 5, 8], "val": [4], "test": [7]}


def _archive(root: Path, float_wav_id: int = 5) -> Path:
    rng = np.random.default_rng(0)
    base = root / "dataset_archive"
    for sub in ("audio", "obs_traj", "trajectory"):
        (base / sub).mkdir(parents=True)
    for i in sorted(sum(IDS.values(), [])):
        n = 48000
        t = np.arange(n) / 48000
        x = rng.normal(0, 3e-4, (n, 7))
        for ti in (0.2, 0.35, 0.5):
            x += (0.3 * np.exp(-np.clip(t - ti, 0, None) / 0.004) * np.sin(2 * np.pi * 3000 * (t - ti)) *
                  (t >= ti))[:, None]
        if i == float_wav_id:
            wavfile.write(base / "audio" / f"audio{i}.wav", 48000, x.astype(np.float32))
        else:
            wavfile.write(base / "audio" / f"audio{i}.wav", 48000, np.round(x * 32767).astype(np.int16))
        obs = np.column_stack([np.linspace(300, 340, 65), np.linspace(200, 260, 65)]) + i
        post_len = 50 + 10 * (i % 4)                        # shorter and longer than 70 after the observed part
        post = obs[-1] + np.column_stack([np.linspace(1, 80, post_len), np.linspace(1, 30, post_len)])
        np.save(base / "obs_traj" / f"obs_traj{i}.npy", obs)
        np.save(base / "trajectory" / f"traj{i}.npy", np.concatenate([obs, post]))
    (root / "partition.json").write_text(json.dumps(IDS))
    return root


def _calibration() -> Calibration:
    cam = PinholeCamera(Intrinsics.from_hfov(640, 480, np.radians(60)), look_down_pose([0.5, 0.0, 0.5]))
    return Calibration(cam, mic_positions_m=mic_positions_from_mapping({}), object_rest_height_m=0.015)


def test_round_trip_with_a_calibration(tmp_path):
    src = _archive(tmp_path / "arch")
    calib_file = tmp_path / "calib.json"
    calib_file.write_text(json.dumps(_calibration().to_dict()))
    out = import_authors(src, tmp_path / "ds", calibration=load_calibration_file(calib_file), log=lambda m: None,
                         progress=False)
    ds = open_dataset(out)
    assert ds.seeds == [1, 2, 3, 4, 5, 7, 8]
    assert json.loads((out / "split.json").read_text()) == IDS
    assert [d.seed for d in ds.split("val")] == [4]
    d = ds[ds.index_of(2)]
    obs = np.load(src / "dataset_archive" / "obs_traj" / "obs_traj2.npy")
    traj = np.load(src / "dataset_archive" / "trajectory" / "traj2.npy")   # 65 + 70 rows: kept as is
    np.testing.assert_array_equal(d.observed_px, obs)
    np.testing.assert_array_equal(d.complete_px, traj[:135])
    d1 = ds[ds.index_of(1)]                                                  # 65 + 60 rows: end-padded
    t1 = np.load(src / "dataset_archive" / "trajectory" / "traj1.npy")
    np.testing.assert_array_equal(d1.complete_px[-1], t1[-1])
    assert d1.n_post == 60 and np.all(d1.complete_px[125:] == t1[-1])
    pcm = wavfile.read(src / "dataset_archive" / "audio" / "audio2.wav")[1]
    np.testing.assert_array_equal(d.audio_pcm, pcm.T)
    assert d.bounce_duration_s == pytest.approx(0.30, abs=0.003)
    assert np.isnan(d.audio_start_time_s) and d.n_impacts == -1 and d.true_position_m.shape == (0, 3)
    obs_ds = ObservationDataset(out, "train")
    assert len(obs_ds) == 5
    c = obs_ds.calibration
    np.testing.assert_allclose(c.wrist_camera.T_world_cam, _calibration().wrist_camera.T_world_cam)
    np.testing.assert_allclose(c.mic_positions_m, _calibration().mic_positions_m)
    end = obs_ds.end_xy_m()
    comp = obs_ds.complete_px()
    np.testing.assert_allclose(end, c.wrist_px_to_xy(comp[:, -1]))
    o = obs_ds.observation(0)
    assert o.audio.shape == (7, 48000) and o.observed_px.shape == (65, 2)
    # B1 runs on the imported drops
    from perception.models.b1 import B1

    preds = B1().predict_batch([obs_ds.observation(i) for i in range(len(obs_ds))], c)
    assert all(np.all(np.isfinite(p.end_xy_m)) for p in preds)


def test_without_calibration_and_from_a_zip(tmp_path):
    src = _archive(tmp_path / "arch")
    z = tmp_path / "authors.zip"
    with zipfile.ZipFile(z, "w") as f:
        for p in src.rglob("*"):
            if p.is_file():
                f.write(p, p.relative_to(src))
    out = import_authors(z, tmp_path / "ds", log=lambda m: None, progress=False)
    man = json.loads((out / "dataset.json").read_text())
    assert man["calibration_known"] is False and man["source"] == "authors"
    ds = open_dataset(out)
    assert len(ds) == 7 and np.all(np.isnan(ds[0].end_xy_m))
    with pytest.raises(ObservationError, match="T_world_cam"):
        ObservationDataset(out)


def test_bad_archives(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        import_authors(tmp_path / "none", tmp_path / "o1", log=lambda m: None)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="not the authors' layout"):
        import_authors(tmp_path / "empty", tmp_path / "o2", log=lambda m: None)
    src = _archive(tmp_path / "arch")
    (src / "dataset_archive" / "obs_traj" / "obs_traj3.npy").unlink()
    with pytest.raises(DatasetError, match="obs_traj3.npy: track file is missing"):
        import_authors(src, tmp_path / "o3", log=lambda m: None, progress=False)
    src2 = _archive(tmp_path / "arch2")
    (src2 / "partition.json").write_text(json.dumps({"train": [1, 2], "val": [2], "test": []}))
    with pytest.raises(DatasetError, match="ID 2 is in both"):
        import_authors(src2, tmp_path / "o4", log=lambda m: None, progress=False)


def test_cli(tmp_path):
    src = _archive(tmp_path / "arch")
    ok = subprocess.run([sys.executable, "-m", "perception.dataset", "import-authors", str(src), "--out",
                         str(tmp_path / "ds"), "--quiet"], capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert open_dataset(tmp_path / "ds").seeds == [1, 2, 3, 4, 5, 7, 8]
    bad = subprocess.run([sys.executable, "-m", "perception.dataset", "import-authors", str(tmp_path / "nope"),
                          "--out", str(tmp_path / "ds2")], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "does not exist" in bad.stderr
    badcal = subprocess.run([sys.executable, "-m", "perception.dataset", "import-authors", str(src), "--out",
                             str(tmp_path / "ds3"), "--calibration", str(tmp_path / "nocal.json")],
                            capture_output=True, text=True, timeout=300)
    assert badcal.returncode == 2 and "calibration file does not exist" in badcal.stderr
