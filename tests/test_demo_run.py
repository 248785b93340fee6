"""`python -m demo.run`: user errors exit 2 with one line, the report's layout, the plot, the video and the events."""
from __future__ import annotations

import json
import subprocess
import sys
import time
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


@pytest.mark.parametrize("body, needle", [("", "the file is empty; a scenario is a mapping of keys"),
                                          ("- 1\n- 2\n", "a scenario is a mapping of keys, but the file holds a list"),
                                          ("object:\n  size_m: [0.03\nname: x\n",
                                           "YAML syntax error at line 3, column 5: expected ',' or ']', but got ':'"),
                                          ("object:\n  sizee_m: 0.03\n", "sizee_m"),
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
    assert main(["off_table", "--trials", "1", "--predictor", "search-only", "--rerun", str(rrd), "--quiet",
                 "--out", str(tmp_path / "run")]) == 0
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
    assert "  grasped  " in out and "success_rate" not in out       # the summary reads as words, not keys
    data = json.loads(report.read_text())
    assert tuple(data) == REPORT_KEYS
    assert data["complete"] is True and data["trials_planned"] == 2
    assert data["scenario"] == "unreachable" and data["predictor"] == "search-only"
    assert data["success_rate"] == 0.0 and data["ask_for_help_rate"] == 1.0
    assert data["task_success_rate"] == np.mean([t["visible_at_predicted"] for t in data["trials"]])
    assert [t["seed"] for t in data["trials"]] == [s, s + 1]
    for t in data["trials"]:
        assert tuple(t) == TRIAL_KEYS
        assert t["outcome"] in ("grasped", "asked_for_help", "missed") and t["reason"] == "out_of_reach"
        assert "reach" in t["message"] and t["message"] in out     # the why, in the report and under the trial's line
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
    assert main(["off_table", "--trials", "1", "--predictor", "search-only", "--video", str(video), "--quiet",
                 "--out", str(tmp_path / "run")]) == 0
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


def _one_error_line(out) -> str:
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), out.stderr
    assert "Traceback" not in out.stderr and "Errno" not in out.stderr and ".tmp" not in out.stderr
    return lines[0]


def test_output_paths_are_refused_before_any_trial(tmp_path):
    (tmp_path / "file").write_text("x")
    cases = [(["--report", tmp_path], "is a folder; give a file path"),
             (["--report", tmp_path / "file" / "r.json"], "is a file, not a folder"),
             (["--plot", tmp_path], "is a folder"),
             (["--plot", tmp_path / "plot"], "must end in .png"),
             (["--video", tmp_path / "v.avi"], "must end in .mp4"),
             (["--events", tmp_path], "is a folder"),
             (["--out", tmp_path / "file"], "is a file; give a folder")]
    for extra, needle in cases:
        t0 = time.perf_counter()
        out = _cli("unreachable", "--trials", "1", "--predictor", "search-only", *extra)
        assert needle in _one_error_line(out), (extra, out.stderr)
        assert time.perf_counter() - t0 < 60                 # refused up front, not after the trials (~5 s each)
        assert "trials from seed" not in out.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]          # nothing left behind


def test_gui_without_a_display_fails_at_once_with_one_line():
    import os

    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    out = subprocess.run([sys.executable, "-m", "demo.run", "cube_30cm", "--gui"], capture_output=True, text=True,
                         cwd=ROOT, timeout=60, env=env)
    assert "--gui: no display: $DISPLAY is not set" in _one_error_line(out)


def test_by_default_the_run_leaves_its_report_plot_and_first_video_in_a_folder_of_its_own(tmp_path, monkeypatch,
                                                                                         capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["unreachable", "--trials", "2", "--predictor", "search-only"]) == 0
    out = capsys.readouterr()
    (folder,) = (tmp_path / "out" / "demo").iterdir()
    assert folder.name.startswith("unreachable-")
    assert sorted(p.name for p in folder.iterdir()) == ["first_trial.mp4", "report.json", "topdown.png"]
    assert f"writing to {Path('out') / 'demo' / folder.name}/" in out.out + out.err
    assert f"wrote {Path('out') / 'demo' / folder.name / 'report.json'}" in out.out
    assert "[trial " not in out.out + out.err                              # per-step lines need --verbose
    data = json.loads((folder / "report.json").read_text())
    assert data["complete"] is True and len(data["trials"]) == 2


def test_verbose_prints_every_step(tmp_path, capsys):
    assert main(["unreachable", "--trials", "1", "--predictor", "search-only", "--verbose", "--no-video",
                 "--out", str(tmp_path / "run")]) == 0
    out = capsys.readouterr()
    assert "] drop " in out.out + out.err and "] ask_for_help " in out.out + out.err


def test_ctrl_c_keeps_the_finished_trials_in_an_incomplete_report(tmp_path):
    from tests.processes import interrupt_when, start_interruptible

    report = tmp_path / "r.json"
    proc = start_interruptible([sys.executable, "-m", "demo.run", "unreachable", "--trials", "5", "--predictor",
                                "search-only", "--report", report, "--quiet"], ROOT)
    def one_trial_done() -> bool:
        return report.exists() and len(json.loads(report.read_text())["trials"]) >= 1

    stdout, stderr = interrupt_when(proc, one_trial_done)
    assert proc.returncode == 130, stderr
    data = json.loads(report.read_text())
    assert data["complete"] is False and data["trials_planned"] == 5 and 1 <= len(data["trials"]) < 5
    assert f"trials {len(data['trials'])} of 5 (interrupted)" in stdout
    assert "interrupted after" in stderr and "Traceback" not in stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "r_topdown.png"]   # no temporary file


def test_the_plot_zooms_to_the_paths():
    from types import SimpleNamespace

    from demo.plot import view_limits

    r = SimpleNamespace(true_path_xy_m=np.array([[0.50, 0.00], [0.62, 0.10]]), predicted_path_xy_m=None,
                        predicted_end_xy_m=np.array([0.60, 0.12]), true_end_xy_m=np.array([0.62, 0.10]))
    (x0, x1), (y0, y1) = view_limits([r], (0.5, 0.0), margin_m=0.05, min_span_m=0.25)
    assert (x0, x1) == pytest.approx((0.435, 0.685)) and (y0, y1) == pytest.approx((-0.065, 0.185))
