"""The oracle probe (`perception.oracle_probe`): its truth columns against the drops' own truth and the materials
table, its report, and its refusal of an ideal-sensor dataset."""
from __future__ import annotations

import json

import numpy as np
import pytest

from perception.data.observation import ObservationDataset
from perception.oracle_probe import (ORACLES, ProbeError, audible_impact_times, av_offsets, impact_columns, main,
                                     table_columns)
from sim.realism.materials import MATERIALS


@pytest.fixture(scope="module")
def realistic_dataset(tmp_path_factory):
    from datagen.generate import generate

    out = tmp_path_factory.mktemp("realistic") / "ds"
    res = generate("cube_30cm", 6, 70_200, out, workers=1, progress=False, log=lambda msg: None)
    assert res.complete
    return out


def test_table_columns_name_one_material_with_its_factors(realistic_dataset):
    ds = ObservationDataset(realistic_dataset)
    cols, names = table_columns(ds)
    assert cols.shape == (len(ds), 6) and len(names) == 6
    materials = sorted(MATERIALS)
    for row in cols:
        assert row[:4].sum() == 1.0
        m = MATERIALS[materials[int(np.argmax(row[:4]))]]
        assert (row[4], row[5]) == (m.friction_factor, m.restitution_factor)


def test_impact_columns_are_the_truth_in_the_track_frame(realistic_dataset):
    ds = ObservationDataset(realistic_dataset)
    rng = np.random.default_rng(0)
    last = rng.uniform(0.3, 0.6, (len(ds), 2))
    ang = rng.uniform(-np.pi, np.pi, len(ds))
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    offsets = av_offsets(ds)
    assert np.all(np.abs(offsets) <= 0.03) and np.any(offsets != 0)        # the realistic preset's +-30 ms
    cols, names = impact_columns(ds, last, d, offsets)
    assert cols.shape == (len(ds), 7) and names[-1] == "n_heard"
    side = lambda i: np.array([-d[i, 1], d[i, 0]])                         # noqa: E731
    for i in range(len(ds)):
        f = ds.truth(i).fields
        xy = last[i] + cols[i, 0] * d[i] + cols[i, 1] * side(i)             # back to the world
        np.testing.assert_allclose(xy, np.asarray(f["first_impact_xy_m"])[:2], atol=1e-12)
        t_frame = np.asarray(f["frame_times_s"])[int(f["n_observed"]) - 1]
        assert cols[i, 2] == pytest.approx(f["first_impact_t_s"] - t_frame, abs=1e-12)
        heard = audible_impact_times(f, offsets[i])
        assert cols[i, 6] == len(heard) and cols[i, 5] == pytest.approx(heard[-1] - t_frame, abs=1e-12)
        # the last heard impact is on the true path at that time: between two samples of the trajectory
        xy = last[i] + cols[i, 3] * d[i] + cols[i, 4] * side(i)
        t, p = np.asarray(f["true_t_s"]), np.asarray(f["true_position_m"])[:, :2]
        k = int(np.searchsorted(t, heard[-1]))
        assert np.linalg.norm(xy - p[k - 1]) + np.linalg.norm(xy - p[k]) == pytest.approx(
            np.linalg.norm(p[k] - p[k - 1]), abs=1e-9)


def test_audible_impacts_are_the_recorded_peaks_without_the_click_in_sim_time():
    fields = {"audio_peak_times_s": np.array([0.004, 0.2535, 0.4015, 0.5215]), "first_impact_t_s": 0.245}
    np.testing.assert_allclose(audible_impact_times(fields, 0.0075), [0.246, 0.394, 0.514], atol=1e-12)
    np.testing.assert_allclose(audible_impact_times(fields, -0.0025), [0.256, 0.404, 0.524], atol=1e-12)
    assert len(audible_impact_times({"audio_peak_times_s": np.array([0.1]), "first_impact_t_s": 0.245})) == 0


def test_the_probe_reports_every_row(realistic_dataset, tmp_path, capsys):
    report, md = tmp_path / "probe.json", tmp_path / "probe.md"
    assert main(["--data", str(realistic_dataset), "--eval", str(realistic_dataset), "--folds", "3",
                 "--report", str(report), "--markdown", str(md)]) == 0
    result = json.loads(report.read_text())
    assert [r["oracle"] for r in result["rows"]] == list(ORACLES)
    widths = [r["n_features"] for r in result["rows"]]
    assert widths[1] == widths[0] + 6 and widths[2] == widths[0] + 7 and widths[3] == widths[0] + 13
    for r in result["rows"]:
        assert len(r["cv_errors_cm"]) == 6 and np.isfinite(r["cv_tde_cm_mean"])
        assert r["eval_tde_cm_mean"] == pytest.approx(np.mean(r["eval_errors_cm"]))
    assert md.read_text() in capsys.readouterr().out
    # how far the object ends from its place at the last heard impact, straight from the truth
    ds = ObservationDataset(realistic_dataset)
    gaps = []
    for i, off in enumerate(av_offsets(ds)):
        f = ds.truth(i).fields
        t = audible_impact_times(f, off)[-1]
        xy = [np.interp(t, f["true_t_s"], np.asarray(f["true_position_m"])[:, k]) for k in (0, 1)]
        gaps.append(100 * np.linalg.norm(np.subtract(xy, f["end_xy_m"])))
    for key in ("data", "eval"):
        assert result["after_last_heard_cm"][key]["median"] == pytest.approx(np.median(gaps), abs=1e-9)
        assert result["after_last_heard_cm"][key]["mean"] == pytest.approx(np.mean(gaps), abs=1e-9)


def test_an_ideal_dataset_is_refused(tiny_dataset, capsys):
    with pytest.raises(ProbeError, match="ideal"):
        table_columns(ObservationDataset(tiny_dataset))
    assert main(["--data", str(tiny_dataset)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and err[-1].startswith("error:") and "ideal" in err[-1]


def test_a_missing_checkpoint_is_a_user_error(tiny_dataset, tmp_path, capsys):
    assert main(["--data", str(tiny_dataset), "--checkpoints", str(tmp_path)]) == 2
    assert "b6.pt" in capsys.readouterr().err
