"""`python -m demo.record` on the simulated rig: its drops are the generator's drops (same seeds, same arrays), load
through the public dataset reader, train, and are accepted by `perception.finetune --data`."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import TINY_SEED

COUNT = 3


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from demo.record import main

    out = tmp_path_factory.mktemp("rec") / "recorded"
    assert main(["cube_30cm_ideal", "--drops", str(COUNT), "--out", str(out), "--seed", str(TINY_SEED), "--quiet"]) == 0
    return out


def test_recorded_drops_are_the_generated_drops(recorded, tiny_dataset):
    """The tiny dataset was generated from the same base seed: its first drops are the recorded ones, array for
    array (truth fields included: the sim rig's ground truth is the generator's record)."""
    from perception.data.format import open_dataset

    rec, gen = open_dataset(recorded), open_dataset(tiny_dataset)
    assert len(rec) == COUNT
    rejected = sorted(r["seed"] for r in gen.rejected() if r["seed"] < max(int(d.seed) for d in rec))
    for drop in rec:
        ref = gen.load(int(drop.seed))
        assert sorted(drop.keys()) == sorted(ref.keys())
        for key in drop.keys():
            if key == "split":            # the folder's split, not a drop array (3 vs 10 drops)
                continue
            a, b = np.asarray(drop[key]), np.asarray(ref[key])
            assert a.dtype == b.dtype and a.shape == b.shape, key
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), f"seed {drop.seed}: {key} differs"
    assert sorted(r["seed"] for r in rec.rejected()) == rejected          # the same seeds excluded
    assert rec.calibration.to_dict() == gen.calibration.to_dict()


def test_recorded_observations_match_and_train(recorded, tiny_dataset):
    from perception.data.observation import ObservationDataset
    from perception.learning.training import Recipe, TrainData, fit, reference_point
    from perception.models.networks import MultimodalModel

    every = ObservationDataset(recorded)
    gen = ObservationDataset(tiny_dataset)
    assert len(every) == COUNT
    for i, seed in enumerate(every.seeds):
        o = every.observation(i)
        g = gen.observation(gen.seeds.index(seed))
        np.testing.assert_array_equal(o.audio, g.audio)
        np.testing.assert_array_equal(o.observed_px, g.observed_px)
    rec = ObservationDataset(recorded, "train")
    model = MultimodalModel(ref_xy=reference_point(rec.observed_px(), rec.calibration),
                            normalizer=rec.drops.normalizer)
    data = TrainData.load(rec, model, False)
    res = fit(model, data, None, Recipe(epochs=1, batch_size=1), progress=False)
    assert np.isfinite(res.log[0]["train_loss"])


def test_a_second_run_resumes_and_the_folder_is_checked(recorded, tmp_path):
    from demo.record import main

    before = {p.name: p.stat().st_mtime_ns for p in (recorded / "drops").iterdir()}
    assert main(["cube_30cm_ideal", "--drops", str(COUNT), "--out", str(recorded), "--seed", str(TINY_SEED),
                 "--quiet"]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in (recorded / "drops").iterdir()} == before   # nothing redone
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("x")
    r = subprocess.run([sys.executable, "-m", "demo.record", "cube_30cm_ideal", "--drops", "1", "--out",
                        str(tmp_path / "junk")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("error: ")


def test_finetune_accepts_a_recorded_folder(recorded):
    """`perception.finetune --data DIR` reads the recording (the command's argument check, without training)."""
    r = subprocess.run([sys.executable, "-m", "perception.finetune", "--data", str(recorded), "--checkpoint",
                        "checkpoints/b3.pt", "--folds", "2", "--epochs", "1", "--no-progress"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]


def test_a_rig_without_ground_truth_calibrates_from_its_own_frames():
    """The mapping from one still of each camera through the rig's interfaces, at the release pose, is the
    generator's (same stills in simulation) to within 0.01 wrist px over the middle of the ceiling image."""
    from datagen.generate import calibrate_dataset
    from demo.record import rig_calibration
    from perception.vision.calibration import TablePlaneMapping
    from sim.rig import build_sim_rig
    from sim.scenario import load_scenario
    from sim.world import drop_seeds

    sc = load_scenario("cube_30cm_ideal")
    rig = build_sim_rig(sc)
    try:
        rig.world.prepare_release(drop_seeds(0)[0])
        own = rig_calibration(rig, sc.markers)
    finally:
        rig.close()
    ref = TablePlaneMapping.from_dict(calibrate_dataset(sc)["calibration"]["mapping"])
    mine = TablePlaneMapping.from_dict(own["calibration"]["mapping"])
    w, h = sc.ceiling_camera.width, sc.ceiling_camera.height
    uv = np.stack(np.meshgrid(np.linspace(0.3 * w, 0.7 * w, 5), np.linspace(0.3 * h, 0.7 * h, 5)), -1).reshape(-1, 2)
    err = np.linalg.norm(mine.ceiling_to_wrist(uv) - ref.ceiling_to_wrist(uv), axis=1)
    assert own["calibration"]["common_corners"] >= 8
    assert err.max() < 0.01, err.max()


def test_ctrl_c_keeps_the_finished_drops_and_the_same_command_resumes(tmp_path):
    from pathlib import Path

    from perception.data.format import list_drop_seeds, read_drop_file
    from tests.processes import interrupt_when, start_interruptible

    out = tmp_path / "rec"
    cmd = [sys.executable, "-m", "demo.record", "cube_30cm_ideal", "--drops", "20", "--out", out, "--seed",
           str(TINY_SEED), "--quiet"]
    proc = start_interruptible(cmd, Path(__file__).resolve().parents[1])
    _, stderr = interrupt_when(proc, lambda: (out / "drops").is_dir() and len(list_drop_seeds(out)) >= 1)
    assert proc.returncode == 130, stderr[-2000:]
    assert "run the same command again" in stderr and "Traceback" not in stderr
    seeds = list_drop_seeds(out)
    assert 1 <= len(seeds) < 20
    for s in seeds:
        read_drop_file(out / "drops" / f"drop_{s:06d}.npz")             # complete, checksummed
    assert not [p for p in (out / "drops").iterdir() if not p.name.endswith(".npz")]


def test_recording_without_ground_truth_takes_the_end_from_the_ceiling_camera(tmp_path, tiny_dataset):
    """The simulated rig with its ground truth removed records like a real one: own calibration, the end from the
    ceiling track; the drops load, and their ends lie within 1 cm of the simulator's (the generated drops')."""
    from demo.record import Recorder
    from perception.data.format import open_dataset
    from sim.rig import build_sim_rig
    from sim.scenario import load_scenario
    from sim.world import drop_seeds

    sc = load_scenario("cube_30cm_ideal")
    rig = build_sim_rig(sc)
    try:
        rig.ground_truth = None
        rig.world.prepare_release(drop_seeds(0)[0])          # the arm at the release pose for the stills
        Recorder(sc, rig, tmp_path / "real", TINY_SEED, 2, "cube_30cm_ideal", log=lambda m: None).run(progress=False)
    finally:
        rig.close()
    rec, gen = open_dataset(tmp_path / "real"), open_dataset(tiny_dataset)
    common = sorted(set(rec.seeds) & set(gen.seeds))
    assert len(rec) == 2 and len(common) >= 1
    for seed in common:
        a, b = rec.load(seed), gen.load(seed)
        assert np.linalg.norm(a.end_xy_m - b.end_xy_m) < 0.01
        np.testing.assert_array_equal(a.observed_px, b.observed_px)            # the robot's view is the same
        assert np.isnan(a.first_impact_t_s) and a.n_impacts == 0                # not known without truth
