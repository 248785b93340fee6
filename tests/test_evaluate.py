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
              "p_value_vs_multimodal", "p_value_vs_multimodal_holm", "n"]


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
    assert rep["models"]["multimodal"]["p_value_vs_multimodal_holm"] is None
    assert 0.0 <= rep["models"]["b1"]["p_value_vs_multimodal"] <= 1.0
    raw = {k: m["p_value_vs_multimodal"] for k, m in rep["models"].items()}
    assert {k: m["p_value_vs_multimodal_holm"] for k, m in rep["models"].items()} == evaluate.holm_adjust(raw)
    # B1's figures equal the metric applied to B1's own predictions
    ds = ObservationDataset(tiny_dataset)
    preds = B1().predict_batch([ds.observation(i) for i in range(len(ds))], ds.calibration)
    err = displacement_error_cm(np.array([p.end_xy_m for p in preds]), ds.end_xy_m())
    assert rep["models"]["b1"]["tde_cm_mean"] == pytest.approx(err.mean())
    assert rep["models"]["b1"]["tde_cm_std"] == pytest.approx(err.std())
    md = (tmp_path / "t.md").read_text()
    assert "| b6 |" in md and "10 drops" in md and "| p (Holm) |" in md
    b1_row = next(r for r in md.splitlines() if r.startswith("| b1 |")).split(" | ")
    assert b1_row[-2] == evaluate.format_p(rep["models"]["b1"]["p_value_vs_multimodal_holm"])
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


def test_holm_against_a_hand_computed_example():
    # sorted: d .005 a .01 c .03 b .031 e .6 f .5 -> times 6 5 4 3 2 1: .03 .05 .12 .093 1.2 .5
    # running max, capped at 1: .03 .05 .12 .12 1 1
    raw = {"a": 0.01, "b": 0.031, "c": 0.03, "d": 0.005, "e": 0.6, "f": 0.5, "multimodal": None}
    adj = evaluate.holm_adjust(raw)
    assert list(adj) == list(raw) and adj["multimodal"] is None
    expected = {"a": 0.05, "b": 0.12, "c": 0.12, "d": 0.03, "e": 1.0, "f": 1.0}
    for k, v in expected.items():
        assert adj[k] == pytest.approx(v, abs=1e-12), k
    assert evaluate.holm_adjust({"x": None}) == {"x": None}
    assert evaluate.holm_adjust({"x": 0.02}) == {"x": 0.02}                  # a family of one: unchanged


def test_holm_against_its_definition():
    """Adjusted p's are >= raw, <= 1, in the raw order, and p~ <= alpha exactly for the hypotheses Holm's step-down
    procedure rejects at level alpha (reject H_(i) iff p_(j) <= alpha / (m - j + 1) for every j <= i)."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        m = int(rng.integers(1, 8))
        p = rng.uniform(0, 1, m) ** rng.uniform(0.5, 4)
        if rng.random() < 0.3:
            p[rng.integers(0, m)] = p[0]                                     # ties
        names = [f"m{i}" for i in range(m)]
        adj = evaluate.holm_adjust(dict(zip(names, p.tolist())))
        a = np.array([adj[n] for n in names])
        assert np.all(a >= p - 1e-15) and np.all(a <= 1.0)
        order = np.argsort(p, kind="stable")
        assert np.all(np.diff(a[order]) >= -1e-15)
        for alpha in (0.001, 0.01, 0.05, 0.2, 0.5):
            rejected = set()
            for j, i in enumerate(order):
                if p[i] <= alpha / (m - j):
                    rejected.add(names[i])
                else:
                    break
            assert {n for n in names if adj[n] <= alpha * (1 + 1e-12)} == rejected


def test_holm_refuses_a_bad_p_value():
    with pytest.raises(evaluate.EvaluationError, match="p-value of 'b2'"):
        evaluate.holm_adjust({"b2": 1.5})
    with pytest.raises(evaluate.EvaluationError, match="number in"):
        evaluate.holm_adjust({"b2": float("nan")})
