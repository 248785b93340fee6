"""The rig calibrations: the audio-video offset estimators on synthetic taps with a known offset, the hand-eye solve on
synthetic poses with a known X and on the simulated rig (rendered ChArUco views, X known from the world), and the
commands' user errors."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from demo.calibrate import audio_onset_s, av_offset_s, solve_hand_eye, video_event_time_s


def _random_pose(rng, angle_max=np.pi, shift=0.5):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = rng.uniform(-angle_max, angle_max)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx
    T[:3, 3] = rng.uniform(-shift, shift, 3)
    return T


def _synthetic_tap(rng, t_impact, offset_s, fps=30.0, fs=48000):
    """A tapper moving at constant image speed that stops at t_impact (frames at a random phase), and a clip whose
    impulse is heard at t_impact + offset_s over white noise."""
    t0 = rng.uniform(0, 1 / fps)
    times = t0 + np.arange(30) / fps
    v = rng.uniform(200, 600) * np.array([np.cos(rng.uniform(0, 6.3)), np.sin(rng.uniform(0, 6.3))])
    p_stop = np.array([160.0, 120.0])
    track = p_stop + np.minimum(times - t_impact, 0.0)[:, None] * v
    start = -0.2
    n = int(fs * 1.5)
    x = rng.normal(0, 1e-3, (7, n)).astype(np.float32)
    k = int(np.ceil((t_impact + offset_s - start) * fs))
    decay = np.exp(-np.arange(n - k) / (0.004 * fs))
    x[:, k:] += (0.3 * decay * np.sin(2 * np.pi * 3000 * np.arange(n - k) / fs)).astype(np.float32) + 0.2 * decay
    return times, track, x, fs, start


def test_the_sync_offset_is_recovered_from_synthetic_taps():
    rng = np.random.default_rng(7)
    true_offset = 0.0375
    audio, video = [], []
    for _ in range(12):
        t_imp = rng.uniform(0.3, 0.6)
        times, track, x, fs, start = _synthetic_tap(rng, t_imp, true_offset)
        tv = video_event_time_s(times, track)
        assert tv == pytest.approx(t_imp, abs=1e-9)         # piecewise-constant velocity: exact, sub-frame
        audio.append(audio_onset_s(x, fs, start))
        video.append(tv)
    offset, spread = av_offset_s(audio, video)
    assert offset == pytest.approx(true_offset, abs=2 / 48000)
    assert spread < 1e-4


def test_the_estimators_refuse_streams_without_an_event():
    with pytest.raises(ValueError, match="no sample rises"):
        audio_onset_s(np.random.default_rng(0).normal(0, 1e-3, (7, 48000)), 48000, 0.0, factor=20)
    with pytest.raises(ValueError, match="T >= 4"):
        video_event_time_s(np.arange(3.0), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="detected neighbours"):
        video_event_time_s(np.arange(5.0), np.full((5, 2), np.nan))


def test_hand_eye_recovers_a_known_x_from_synthetic_poses():
    rng = np.random.default_rng(3)
    X = _random_pose(rng, shift=0.1)
    T_base_target = _random_pose(rng)
    A = np.stack([_random_pose(rng, angle_max=0.8) for _ in range(8)])
    B = np.stack([np.linalg.inv(X) @ np.linalg.inv(a) @ T_base_target for a in A])
    for method in ("tsai", "park", "daniilidis"):
        np.testing.assert_allclose(solve_hand_eye(A, B, method), X, atol=1e-6)
    with pytest.raises(ValueError, match="valid methods"):
        solve_hand_eye(A, B, "guess")
    with pytest.raises(ValueError, match="n >= 3"):
        solve_hand_eye(A[:2], B[:2])


def test_hand_eye_on_the_simulated_rig_recovers_the_camera_mount():
    """Rendered wrist views (1280x960) of the ChArUco boards from look-down poses 0.40-0.45 m over the drop zone at
    three yaws, each with the three wrist joints turned by up to 0.25 rad (views with fewer than 12 corners
    skipped, as the command does); X must match the robot file's camera mount (the world's camera frame in the
    flange frame) within 3 mm and 0.5 degrees."""
    from demo.calibrate import board_pose_in_camera, wrist_intrinsics
    from rig.cameras import PinholeCamera
    from sim.arm_pose import solve_look_down_pose
    from sim.scenario import load_scenario
    from sim.world import DropWorld

    sc = load_scenario("cube_30cm")
    rng = np.random.default_rng(11)
    with DropWorld(sc) as world:
        robot, flange = world.robot, world.robot.end_effector_frame
        k = wrist_intrinsics(sc, 1280, 960)
        A, B, X_true = [], [], None
        for height in (0.40, 0.45):
            for yaw in (-0.25, 0.0, 0.25):
                q = solve_look_down_pose(robot, np.array([0.5, 0.05, height]),
                                         yaw_rad=np.radians(sc.release.arm_yaw_deg) + yaw, seed_q=robot.drop_seed_q)
                for _ in range(2):
                    world.set_arm(q + rng.uniform(-1, 1, 7) * np.array([0, 0, 0, 0, 0.25, 0.25, 0.25]),
                                  robot.finger_open_m)
                    T_world_cam = world.wrist_camera().T_world_cam
                    if X_true is None:
                        X_true = np.linalg.inv(world.link_pose(flange)) @ T_world_cam
                    try:
                        B.append(board_pose_in_camera(world.render(PinholeCamera(k, T_world_cam)), k, sc.markers))
                    except ValueError:
                        continue
                    A.append(world.link_pose(flange))
    assert len(A) >= 5
    X = solve_hand_eye(np.stack(A), np.stack(B), "park")
    assert np.linalg.norm(X[:3, 3] - X_true[:3, 3]) < 0.003                       # m
    cos = (np.trace(X[:3, :3].T @ X_true[:3, :3]) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 0.5


def test_the_calibrate_command_answers_user_errors_in_one_line(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "demo.calibrate", *args], capture_output=True, text=True,
                              timeout=120)

    r = run("hand-eye", "cube_30cm", "--poses", str(tmp_path / "none.npz"), "--out", str(tmp_path / "x.yaml"))
    assert r.returncode == 2 and r.stderr.strip().startswith("error: ") and "no such file" in r.stderr
    bad = tmp_path / "bad.npz"
    np.savez(bad, images=np.zeros((2, 4, 4, 3), np.uint8))
    r = run("hand-eye", "cube_30cm", "--poses", str(bad), "--out", str(tmp_path / "x.yaml"))
    assert r.returncode == 2 and "T_base_flange" in r.stderr and r.stderr.count("\n") == 1
    r = run("sync", "cube_30cm", "--out", str(tmp_path / "x.txt"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
