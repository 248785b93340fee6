"""`python -m demo.calibrate`: the rig's calibrations.

    python -m demo.calibrate sync cube_30cm --taps 10 --out sync.yaml
    python -m demo.calibrate hand-eye cube_30cm --poses poses.npz --out hand_eye.yaml

sync: the audio-video offset (audio time minus video time of one event), from drops (taps) seen by the wrist camera
and heard by the microphones: per tap the first impact's onset in the audio (`audio_onset_s`, less the sound's travel
from the drop point to the nearest microphone) against the moment the object's image track changes velocity
(`video_event_time_s`, sub-frame), the median over the taps. The rig applies it as `av_offset_s`. On the simulated rig
the streams are synchronous by construction, so the command measures the estimator's own error.

hand-eye: the wrist camera in the flange frame, X in A X = X B, from n >= 3 poses of the arm over the ChArUco boards:
poses.npz holds `T_base_flange` (n, 4, 4) from the arm's forward kinematics and `images` (n, H, W, 3) RGB wrist frames
taken there; the boards' pose in each image comes from their corners (`perception.vision.calibration`) by PnP, and
X from `cv2.calibrateHandEye` (Tsai-Lenz by default). Collecting the poses is the operator's: jog the arm to n
well-spread orientations (rotations about different axes, 20-40 degrees apart) with the boards in view.

A user error prints one `error: ...` line and exits 2.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from rig.cli import CliError, Parser, check_output_file, fail, os_error_text, positive_int


# --- sync: pure estimators ------------------------------------------------------------------------------------------
def audio_onset_s(samples: np.ndarray, sample_rate: int, start_time_s: float, noise_s: float = 0.05,
                  factor: float = 8.0) -> float:
    """Time (s, the clip's clock) of the first sample whose magnitude on any channel exceeds `factor` times the noise
    (the rms of the first `noise_s` seconds), linearly interpolated between that sample and the one before.

    Raises:
        ValueError: the clip is shorter than its noise window, or nothing rises above the threshold.
    """
    x = np.abs(np.atleast_2d(np.asarray(samples, dtype=float))).max(axis=0)
    n_noise = int(round(noise_s * sample_rate))
    if len(x) <= n_noise + 1:
        raise ValueError(f"audio: {len(x)} samples, fewer than the {n_noise}-sample noise window")
    noise = float(np.sqrt(np.mean(np.square(np.atleast_2d(samples)[:, :n_noise])))) + 1e-12
    thr = factor * noise
    above = np.flatnonzero(x[n_noise:] > thr)
    if len(above) == 0:
        raise ValueError(f"audio: no sample rises above {factor} x the noise rms ({thr:.3g})")
    k = n_noise + int(above[0])
    frac = (thr - x[k - 1]) / (x[k] - x[k - 1]) if x[k] > x[k - 1] else 0.0
    return float(start_time_s + (k - 1 + np.clip(frac, 0.0, 1.0)) / sample_rate)


def video_event_time_s(times_s: np.ndarray, track_px: np.ndarray) -> float:
    """Time (s) at which a tracked point's velocity changes most (an object hitting the table: it stops or bounces).

    The interval i whose neighbours' velocities differ most (|v[i+1] - v[i-1]|) holds the event; the constant-velocity
    lines through frames (i-1, i) and (i+1, i+2) are then closest at the event time (sub-frame), clipped to the
    interval. Missing detections (NaN) are not bridged.

    Raises:
        ValueError: fewer than 4 frames, or no interval with detected neighbours.
    """
    t = np.asarray(times_s, dtype=float)
    p = np.asarray(track_px, dtype=float)
    if len(t) < 4 or p.shape != (len(t), 2):
        raise ValueError(f"video: need (T >= 4,) times and (T, 2) track, got {t.shape} and {p.shape}")
    v = np.diff(p, axis=0) / np.diff(t)[:, None]
    jump = np.full(len(v), -1.0)
    jump[1:-1] = np.linalg.norm(v[2:] - v[:-2], axis=1)
    jump[~np.isfinite(jump)] = -1.0
    i = int(np.argmax(jump))
    if jump[i] < 0:
        raise ValueError("video: the track has no interval with detected neighbours")
    a_pre, b_pre = p[i] - v[i - 1] * t[i], v[i - 1]          # p(t) = a + b t
    a_post, b_post = p[i + 1] - v[i + 1] * t[i + 1], v[i + 1]
    da, db = a_pre - a_post, b_pre - b_post
    t_star = -float(np.dot(da, db) / np.dot(db, db)) if np.dot(db, db) > 0 else 0.5 * (t[i] + t[i + 1])
    return float(np.clip(t_star, t[i], t[i + 1]))


def av_offset_s(audio_event_s, video_event_s) -> tuple[float, float]:
    """(median, MAD-based spread) of audio minus video event times over taps (s)."""
    d = np.asarray(audio_event_s, dtype=float) - np.asarray(video_event_s, dtype=float)
    med = float(np.median(d))
    return med, float(1.4826 * np.median(np.abs(d - med)))


# --- hand-eye: pure solver ------------------------------------------------------------------------------------------
def solve_hand_eye(T_base_flange, T_cam_target, method: str = "tsai") -> np.ndarray:
    """(4, 4) T_flange_cam from n >= 3 pairs of poses (cv2.calibrateHandEye).

    Args:
        T_base_flange: (n, 4, 4) the flange in the arm's base frame (forward kinematics).
        T_cam_target: (n, 4, 4) the board (target) in the camera frame (PnP).
        method: tsai, park, horaud, andreff or daniilidis.

    Raises:
        ValueError: fewer than 3 poses, mismatched counts, or an unknown method.
    """
    import cv2

    methods = {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK,
               "horaud": cv2.CALIB_HAND_EYE_HORAUD, "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
               "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}
    if method not in methods:
        raise ValueError(f"hand-eye method {method!r} is not known; valid methods are {', '.join(methods)}")
    A, B = np.asarray(T_base_flange, dtype=float), np.asarray(T_cam_target, dtype=float)
    if A.ndim != 3 or A.shape[1:] != (4, 4) or B.shape != A.shape or len(A) < 3:
        raise ValueError(f"hand-eye: need n >= 3 pose pairs of (4, 4), got {A.shape} and {B.shape}")
    R, t = cv2.calibrateHandEye([a[:3, :3] for a in A], [a[:3, 3] for a in A], [b[:3, :3] for b in B],
                                [b[:3, 3] for b in B], method=methods[method])
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, np.asarray(t).ravel()
    return X


def board_pose_in_camera(image: np.ndarray, intrinsics, markers, min_corners: int = 12) -> np.ndarray:
    """(4, 4) T_cam_table: the table frame (the boards' world frame, z = top of the plates) in the camera frame,
    from the ChArUco corners seen in `image` (PnP over every detected corner of the four boards).

    Raises:
        ValueError: fewer than `min_corners` corners seen (a few corners of one board give a poor pose).
    """
    import cv2

    from perception.vision.calibration import detect_charuco_corners
    from rig.charuco import board_corners_xy

    det = detect_charuco_corners(image, markers, "hand-eye image")
    if len(det) < min_corners:
        raise ValueError(f"hand-eye image: {len(det)} ChArUco corners seen, at least {min_corners} are needed")
    xy = np.vstack([board_corners_xy(markers, k) for k in range(4)])
    obj = np.column_stack([xy[det.ids], np.full(len(det.ids), markers.top_z_m)])
    ok, rvec, tvec = cv2.solvePnP(obj, det.uv.astype(np.float64), intrinsics.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ValueError("hand-eye image: PnP failed")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return T


def wrist_intrinsics(scenario, width: int, height: int):
    """The wrist camera's lens (the robot description's calibration) at `width` x `height` px."""
    from rig.cameras import Intrinsics
    from robots.description import load_robot_description

    r = load_robot_description(scenario.robot)
    return Intrinsics(r.camera_width, r.camera_height, r.camera_fx, r.camera_fy, r.camera_cx,
                      r.camera_cy).scaled(width, height)


def _write_yaml(path: Path, data: dict) -> None:
    import yaml

    from rig.files import atomic_output

    with atomic_output(path) as tmp:
        tmp.write_text(yaml.safe_dump(data, sort_keys=False))


# --- commands -------------------------------------------------------------------------------------------------------
def sync_from_rig(rig, scenario, taps: int, first_seed: int, log=print) -> dict:
    """Drop `taps` times on `rig` and estimate the offset (see the module docstring); returns the result mapping."""
    from perception.vision.tracking import ColorTracker
    from rig.mic_array import mic_positions_m

    tracker = ColorTracker()
    mics = mic_positions_m(scenario.microphones)
    c = scenario.audio.speed_of_sound_mps
    audio_t, video_t = [], []
    for k in range(taps):
        try:
            rig.prepare(first_seed + k)
            cap = rig.drop()
        finally:
            rig.disconnect()
        track = tracker.track_frames(cap.wrist.images)
        try:
            tv = video_event_time_s(cap.wrist.times_s, track)
            a = cap.audio
            ta = audio_onset_s(a.samples, a.sample_rate, a.start_time_s)
        except ValueError as exc:
            log(f"tap {k + 1}: skipped ({exc})")
            continue
        release = cap.release_camera.T_world_cam[:3, 3]
        travel = float(np.min(np.linalg.norm(mics[:, :2] - release[:2], axis=1))) / c
        audio_t.append(ta - travel)
        video_t.append(tv)
        log(f"tap {k + 1}: audio {1000 * (ta - travel):.1f} ms, video {1000 * tv:.1f} ms")
    if len(audio_t) < max(1, taps // 2):
        raise CliError(f"only {len(audio_t)} of {taps} taps were both seen and heard; check the camera's view and "
                       "the microphones")
    offset, spread = av_offset_s(audio_t, video_t)
    return {"av_offset_s": offset, "spread_s": spread, "taps": len(audio_t),
            "note": "audio time minus video time of one event; the rig subtracts it from the audio stamps"}


def build_parser() -> Parser:
    p = Parser(prog="python -m demo.calibrate", description="Calibrate the rig: audio-video sync, hand-eye.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sync", help="the audio-video offset from taps seen and heard")
    s.add_argument("scenario", help="scenario YAML path or bundled name")
    s.add_argument("--taps", type=positive_int, default=10, help="number of taps (drops)")
    s.add_argument("--seed", type=int, default=None, help="first tap's seed (default: the development block's)")
    s.add_argument("--out", type=Path, required=True, help="YAML file for the offset")
    h = sub.add_parser("hand-eye", help="the wrist camera in the flange frame from ChArUco views")
    h.add_argument("scenario", help="scenario YAML path or bundled name (its markers and wrist camera)")
    h.add_argument("--poses", type=Path, required=True, help=".npz with T_base_flange (n,4,4) and images (n,H,W,3)")
    h.add_argument("--method", default="tsai", help="tsai, park, horaud, andreff or daniilidis")
    h.add_argument("--out", type=Path, required=True, help="YAML file for T_flange_cam")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from devices.errors import DeviceError
    from perception.errors import PerceptionError
    from sim.errors import SimError

    rig = None
    try:
        out = check_output_file(args.out, "--out", (".yaml", ".yml"))
        from sim.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        if args.command == "sync":
            from demo.rigs import build_rig
            from rig.seeds import block

            rig = build_rig(scenario)
            seed = block("development").start if args.seed is None else args.seed
            result = sync_from_rig(rig, scenario, args.taps, seed)
            print(f"audio-video offset {1000 * result['av_offset_s']:.2f} ms (spread {1000 * result['spread_s']:.2f} "
                  f"ms over {result['taps']} taps)")
        else:
            if not args.poses.is_file():
                raise CliError(f"--poses {args.poses}: no such file")
            try:
                data = np.load(args.poses)
                A, images = np.asarray(data["T_base_flange"], dtype=float), np.asarray(data["images"])
            except (KeyError, ValueError, OSError) as exc:
                raise CliError(f"--poses {args.poses}: needs arrays T_base_flange (n,4,4) and images (n,H,W,3) "
                               f"({exc})") from None
            if images.ndim != 4 or len(images) != len(A):
                raise CliError(f"--poses {args.poses}: {len(A)} poses but images of shape {images.shape}")
            k = wrist_intrinsics(scenario, images.shape[2], images.shape[1])
            B = np.stack([board_pose_in_camera(img, k, scenario.markers) for img in images])
            X = solve_hand_eye(A, B, args.method)
            result = {"T_flange_cam": X.tolist(), "poses": int(len(A)), "method": args.method}
            print(f"T_flange_cam translation {np.round(X[:3, 3], 4).tolist()} m from {len(A)} poses")
        _write_yaml(out, result)
        print(f"wrote {out}")
    except (CliError, SimError, DeviceError, PerceptionError, ValueError) as exc:
        return fail(exc)
    except OSError as exc:
        return fail(os_error_text(exc))
    finally:
        if rig is not None:
            rig.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
