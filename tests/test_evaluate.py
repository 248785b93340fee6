"""The evaluation CLI on the tiny dataset with tiny checkpoints: report layout, metrics against the metric functions,
plots, and bad input (one line on stderr, exit status 2)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from perception import evaluate
from perception.data.observation import ObservationDataset
from perception.learning.checkpoint import save_checkpoint
from perception.learning.metrics import displacement_error_cm
from perception.models.b1 import B1

ENTRY_KEYS = ["task_success_rate", "task_success_by_height", "tde_cm_mean", "tde_cm_std", "tde_cm_median",
              "p_value_vs_multimodal", "n"]


@pytest.fixture(scope="module")
def ckpt_dir(tiny_dataset, tmp_path_factory):
    from perception.models import b6

    out = tmp_path_factory.mktemp("ckpts")
    model, info = b6.fit(ObservationDataset(tiny_dataset, "train"), None, config="tiny", log=lambda *a: None,
                         progress=False)
    save_checkpoint(out / "b6.pt", model, info)
    # a stand-in reference so that the p-value path runs (the networks' own tests use the real multimodal model)
    save_checkpoint(out / "multimodal.pt", B1(velocity_points=4))
    return out


def test_report_and_plots(tiny_dataset, ckpt_dir, tmp_path, capsys):
    rc = evaluate.main(["--data", str(tiny_dataset), "--checkpoints", str(ckpt_dir), "--report",
                        str(tmp_path / "t.json"), "--markdown", str(tmp_path / "t.md"), "--split", "all",
                        "--plots", str(tmp_path / "plots"), "--quiet"])
    assert rc == 0
    rep = json.loads((tmp_path / "t.json").read_text())
    assert list(rep) == ["view_height_m", "models"] and rep["view_height_m"] == 0.30
    assert list(rep["models"]) == ["multimodal", "b1", "b6"]
    for name, m in rep["models"].items():
        assert list(m) == ENTRY_KEYS
        assert m["n"] == 10
        assert list(m["task_success_by_height"]) == ["0.25", "0.30", "0.35", "0.45"]
        assert m["task_success_rate"] == m["task_success_by_height"]["0.30"]
        assert 0.0 <= m["task_success_rate"] <= 1.0 and m["tde_cm_median"] >= 0
    assert rep["models"]["multimodal"]["p_value_vs_multimodal"] is None
    assert 0.0 <= rep["models"]["b1"]["p_value_vs_multimodal"] <= 1.0
    # B1's figures equal the metric applied to B1's own predictions
    ds = ObservationDataset(tiny_dataset)
    preds = B1().predict_batch([ds.observation(i) for i in range(len(ds))], ds.calibration)
    err = displacement_error_cm(np.array([p.end_xy_m for p in preds]), ds.end_xy_m())
    assert rep["models"]["b1"]["tde_cm_mean"] == pytest.approx(err.mean())
    assert rep["models"]["b1"]["tde_cm_std"] == pytest.approx(err.std())
    md = (tmp_path / "t.md").read_text()
    assert "| b6 |" in md and "10 drops" in md
    for f in ("fig5_trajectories.png", "errors_b1.png", "errors_b6.png", "errors_multimodal.png", "paired_b1.png",
              "paired_b6.png"):
        assert (tmp_path / "plots" / f).stat().st_size > 1000
    assert not (tmp_path / "plots" / "paired_multimodal.png").exists()
    out = capsys.readouterr().out
    assert "| b1 |" in out


def test_models_filter_and_test_split(tiny_dataset, ckpt_dir, tmp_path):
    rc = evaluate.main(["--data", str(tiny_dataset), "--checkpoints", str(ckpt_dir), "--report",
                        str(tmp_path / "t.json"), "--models", "b1", "b6", "--quiet"])
    assert rc == 0
    rep = json.loads((tmp_path / "t.json").read_text())
    assert list(rep["models"]) == ["b1", "b6"] and rep["models"]["b6"]["n"] == 1
    assert rep["models"]["b6"]["p_value_vs_multimodal"] is None


def _bad(args, capsys, match):
    assert evaluate.main(args + ["--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err


def test_bad_input(tiny_dataset, ckpt_dir, tmp_path, capsys):
    base = ["--data", str(tiny_dataset), "--checkpoints", str(ckpt_dir)]
    _bad(["--data", str(tmp_path / "nope"), "--checkpoints", str(ckpt_dir)], capsys, "does not exist")
    _bad(["--data", str(tiny_dataset), "--checkpoints", str(tmp_path / "nope")], capsys, "checkpoint folder")
    empty = tmp_path / "empty"
    empty.mkdir()
    _bad(["--data", str(tiny_dataset), "--checkpoints", str(empty)], capsys, "no checkpoint")
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "b6.pt").write_bytes(b"not a checkpoint at all")
    _bad(["--data", str(tiny_dataset), "--checkpoints", str(corrupt)], capsys, "not a readable checkpoint")
    _bad(base + ["--split", "holdout"], capsys, "--split 'holdout' is not valid")
    _bad(base + ["--models", "b9"], capsys, "no checkpoint for b9")
