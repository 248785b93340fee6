"""Output paths of the sim and dataset commands: checked before the work, one line and exit 2 when unusable,
written whole with the umask's permissions, and nothing left behind when refused."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, umask: int | None = None) -> subprocess.CompletedProcess:
    pre = (lambda: os.umask(umask)) if umask is not None else None
    return subprocess.run([sys.executable, "-m", *map(str, args)], capture_output=True, text=True, cwd=ROOT,
                          timeout=300, preexec_fn=pre)


def _one_line(proc, needle: str) -> None:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert needle in lines[0] and "Errno" not in lines[0] and ".tmp" not in lines[0], lines[0]


def test_a_drop_rerun_replaces_the_whole_folder_with_the_umasks_modes(tmp_path):
    out = tmp_path / "drop"
    first = _run("sim.drop", "cube_30cm", "--seed", "3", "--no-video", "--out", out, umask=0o027)
    assert first.returncode == 0, first.stderr
    (out / "wrist.mp4").write_bytes(b"an earlier run's video")
    again = _run("sim.drop", "cube_30cm", "--seed", "3", "--no-video", "--out", out, umask=0o027)
    assert again.returncode == 0, again.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == ["audio.wav", "contacts.csv", "overview.png", "path.png", "summary.json", "trajectory.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drop"]            # no temporary folder left
    for p in out.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o640, p              # 0o666 under umask 027, not mkstemp's 0600
    assert stat.S_IMODE(out.stat().st_mode) == 0o750


def test_a_drop_is_not_written_over_other_files_or_into_a_file(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    _one_line(_run("sim.drop", "cube_30cm", "--no-video", "--out", tmp_path), "holds other files (notes.txt)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    _one_line(_run("sim.drop", "cube_30cm", "--no-video", "--out", tmp_path / "notes.txt"), "is a file")


def test_plot_paths_are_refused_before_the_drops(tmp_path):
    _one_line(_run("sim.drop_stats", "cube_30cm", "--drops", "2", "--plot", tmp_path), "is a folder")
    _one_line(_run("sim.drop_stats", "cube_30cm", "--drops", "2", "--plot", tmp_path / "x"), "must end in .png")
    assert list(tmp_path.iterdir()) == []                                  # no .plotdir.* or other leftover


def test_generate_refuses_a_file_and_a_foreign_folder_leaving_nothing(tmp_path, tiny_dataset):
    (tmp_path / "file").write_text("x")
    _one_line(_run("perception.dataset", "generate", "--scenario", "cube_30cm", "--count", "2", "--out",
                   tmp_path / "file"), "is a file; give a folder")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    _one_line(_run("perception.dataset", "generate", "--scenario", "cube_30cm", "--count", "2", "--out", foreign),
              "not empty and not a dataset folder")
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]      # no .lock
    _one_line(_run("perception.dataset", "stats", tiny_dataset, "--plot", tmp_path), "is a folder")
    _one_line(_run("perception.dataset", "stats", tiny_dataset, "--json", tmp_path / "file" / "s.json"),
              "is a file, not a folder")
