"""`python -m sim.drop` writes one drop's files, readable by standard tools."""
import csv
import json
import subprocess
import sys

import cv2
import numpy as np
from scipy.io import wavfile


def test_drop_cli_writes_videos_wav_trajectory_and_plots(tmp_path):
    out = tmp_path / "drop"
    proc = subprocess.run([sys.executable, "-m", "sim.drop", "cube_30cm", "--seed", "5", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == ""            # no library banners or warnings on a clean run

    rate, samples = wavfile.read(out / "audio.wav")
    assert rate == 48000 and samples.shape == (3 * 48000, 7) and samples.dtype == np.float32
    assert np.abs(samples).max() <= 1.0 and np.abs(samples).max() > 0.01    # the impacts are heard

    with open(out / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "x_m", "y_m", "z_m"]
    traj = np.array(rows[1:], dtype=float)
    assert len(traj) >= 90 and np.all(np.diff(traj[:, 0]) > 0)               # finer than the 30 fps frames
    assert traj[0, 3] > 0.30 and abs(traj[-1, 3] - 0.015) < 2e-3             # released at 0.30 m, rests on a face

    for name in ("wrist.mp4", "ceiling.mp4"):
        cap = cv2.VideoCapture(str(out / name))
        n = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            assert frame.shape == (240, 320, 3)
            n += 1
        assert n == 90, name

    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 5 and summary["impacts"] >= 1
    assert np.allclose(summary["end_position_m"], traj[-1, 1:], atol=1e-6)
    for name in ("path.png", "overview.png", "contacts.csv"):
        assert (out / name).stat().st_size > 0
