"""`python -m demo.run`: user errors exit 2 with one line, the report's layout, the plot, the video and the events."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demo.report import REPORT_KEYS, TRIAL_KEYS
from demo.run import main
from rig.seeds import block

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "demo.run", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


@pytest.mark.parametrize("args, needle", [
    (["no_such_scenario"], "not found"),
    (["cube_30cm", "--trials", "0"], "--trials"),
    (["cube_30cm", "--trials", "-3"], "--trials"),
    (["cube_30cm", "--trials", "many"], "--trials"),
    (["cube_30cm", "--seed", "-1"], "--seed"),
    (["cube_30cm", "--predictor", "/no/such/checkpoint.pt"], "/no/such/checkpoint.pt"),
    (["cube_30cm", "--bogus"], "unrecognized arguments"),
])
def test_user_errors_exit_2_with_one_line(args, needle):
    out = _cli(*args)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.parametrize("body, needle", [("object:\n  sizee_m: 0.03\n", "sizee_m"),
                                          ("object:\n  size_m: big\n", "object.size_m"),
                                          ("recovery:\n  servo_tolerance_px: -1\n", "servo_tolerance_px"),
                                          ("recovery:\n  grasp_attempts: 2.5\n", "grasp_attempts")])
def test_bad_scenario_files_exit_2(tmp_path, body, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(body)
    out = _cli(path)
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and needle in out.stderr


def test_rerun_without_the_package_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)          # import rerun now raises ImportError
    assert main(["cube_30cm", "--rerun", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'dropfind[rerun]'" in err[0]
    assert not (tmp_path / "x.rrd").exists()


def test_rerun_recording_holds_the_episode(tmp_path, capsys):
    pytest.importorskip("rerun", reason="the optional rerun extra is not installed")
    rrd = tmp_path / "run.rrd"
    assert main(["off_table", "--trials", "1", "--predictor", "search-only", "--rerun", str(rrd), "--quiet"]) == 0
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=120)
    for entity in ("trial/0/wrist", "trial/0/ceiling", "trial/0/world/arm", "trial/0/world/object",
                   "trial/0/audio/ch6", "trial/0/world/true_path", "trial/0/world/predicted_end", "trial/0/events"):
        assert entity in out.stdout, entity


def test_report_layout_plot_and_events(tmp_path, capsys):
    report, events = tmp_path / "out" / "report.json", tmp_path / "out" / "events.jsonl"
    s = block("ci").start + 3
    assert main(["unreachable", "--trials", "2", "--seed", str(s), "--predictor", "search-only", "--report",
                 str(report), "--events", str(events), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert f"[1/2] seed {s}: asked_for_help (out_of_reach)" in out and f"[2/2] seed {s + 1}" in out
    assert "grasped (success_rate)" in out
    data = json.loads(report.read_text())
    assert tuple(data) == REPORT_KEYS
    assert data["scenario"] == "unreachable" and data["predictor"] == "search-only"
    assert data["success_rate"] == 0.0 and data["ask_for_help_rate"] == 1.0
    assert data["task_success_rate"] == np.mean([t["visible_at_predicted"] for t in data["trials"]])
    assert [t["seed"] for t in data["trials"]] == [s, s + 1]
    for t in data["trials"]:
        assert tuple(t) == TRIAL_KEYS
        assert t["outcome"] in ("grasped", "asked_for_help", "missed") and t["reason"] == "out_of_reach"
        assert isinstance(t["visible_at_predicted"], bool) and isinstance(t["looks"], int)
        assert len(t["predicted_end_xy_m"]) == 2 and len(t["true_end_xy_m"]) == 2
        err = 100 * np.linalg.norm(np.subtract(t["predicted_end_xy_m"], t["true_end_xy_m"]))
        assert t["end_error_cm"] == pytest.approx(err)
        assert t["wall_s"] > 0 and t["sim_s"] >= 3.0
    assert (tmp_path / "out" / "report_topdown.png").stat().st_size > 10_000
    rows = [json.loads(line) for line in events.read_text().splitlines()]
    assert {r["trial"] for r in rows} == {s, s + 1}
    assert [r["event"] for r in rows if r["trial"] == s][:3] == ["drop", "predict", "plan"]


def test_video_has_both_cameras_side_by_side(tmp_path, capsys):
    import cv2

    video = tmp_path / "run.mp4"
    assert main(["off_table", "--trials", "1", "--predictor", "search-only", "--video", str(video), "--quiet"]) == 0
    cap = cv2.VideoCapture(str(video))
    n, size = 0, None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n, size = n + 1, frame.shape
    cap.release()
    # 3 s of drop plus the park move at 10 fps; wrist 320x240 beside the ceiling view scaled to 240 rows.
    assert n >= 40 and size == (240, 640, 3)
