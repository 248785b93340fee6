"""`python -m demo.record SCENARIO --drops N --out DIR`: record drops on a rig in the dataset format, resumable.

    python -m demo.record cube_30cm --drops 50 --out data/recorded --seed 1100000

Each drop: `Rig.prepare(seed)` (a real arm must hold the object at the release pose), `Rig.drop()` (the gripper opens
while the cameras and microphones record), then the generator's processing of the captured streams: the colour
tracker on the wrist and ceiling frames, the exclusion rules, the complete trajectory through the dataset's ceiling ->
wrist mapping, the int16 PCM, and the drop file (`perception.data.format`, docs/dataset_format.md). The fields only a
simulator knows come from the rig's `GroundTruth` when it has one (the simulated rig: drops identical to
`python -m datagen.generate`'s of the same seeds); without one (a real rig) the end and path come from the ceiling
camera (its track back-projected onto the object's rest plane), rest is inferred from the ceiling track, impact
fields are NaN and "hit the robot" is not known (False).

The output folder is checked first; a folder holding an earlier recording of the same scenario and seeds resumes it
(seeds with a drop or a rejection record are not recorded again). The progress bar counts accepted drops; Ctrl-C stops
after the drop in progress, keeping every finished one (exit 130: run the same command to go on). Seeds label the
drops (`rig.seeds`: use the `development` block or your own; the default is the first seed of `development`).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from rig.cli import CliError, Parser, check_output_dir, fail, non_negative_int, os_error_text, positive_int
from rig.seeds import block

DEFAULT_SEED = block("development").start


def build_parser() -> Parser:
    p = Parser(prog="python -m demo.record", description="Record drops on a rig in the dataset format.")
    p.add_argument("scenario", help="scenario YAML path or bundled name (cube_30cm, cube_35cm, prism_30cm)")
    p.add_argument("--drops", type=positive_int, required=True, help="accepted drops to record")
    p.add_argument("--out", type=Path, required=True, help="dataset folder: new, empty, or this recording's (resumes)")
    p.add_argument("--seed", type=non_negative_int, default=DEFAULT_SEED,
                   help=f"seed of the first drop; drop k uses seed + k (default {DEFAULT_SEED})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def captured_record(scenario, seed: int, capture, truth, rest_height_m: float):
    """A `sim.drop.DropRecord` of a captured drop, so that the generator's `drop_arrays` writes it unchanged: the
    frames and audio from `capture` (`devices.rig.DropCapture`), the true motion from `truth`
    (`devices.ground_truth.DropTruth`), or from the ceiling camera when `truth` is None."""
    from sim.drop import DropRecord

    if truth is None:
        truth = ceiling_truth(scenario, capture, rest_height_m)
    rec = DropRecord(scenario=scenario, seed=int(seed), disturbance=None, frame_times_s=capture.wrist.times_s,
                     wrist_frames=capture.wrist.images,
                     ceiling_frames=None if capture.ceiling is None else capture.ceiling.images,
                     t_s=np.asarray(truth.t_s), position_m=np.asarray(truth.position_m),
                     quaternion_xyzw=np.asarray(truth.quaternion_xyzw), contacts=None, audio=capture.audio,
                     release_camera=capture.release_camera, ceiling_camera=capture.ceiling_camera,
                     rest_time_s=truth.rest_time_s, left_table=truth.left_table, hit_robot=truth.hit_robot)
    rec.__dict__["impacts"] = list(truth.impacts)         # the cached `impacts`, from the truth (no contact log)
    return rec


def ceiling_truth(scenario, capture, rest_height_m: float):
    """The drop's motion as the ceiling camera saw it (a rig without ground truth): its track back-projected onto
    the rest plane (the last detection held over missing frames), at rest unknown (inferred later from the track),
    the end off the table when outside the table's outline, no impacts.

    Raises:
        devices.errors.DeviceError: no ceiling camera, or the ceiling camera never saw the object.
    """
    from devices.errors import DeviceError
    from devices.ground_truth import DropTruth
    from perception.vision.tracking import ColorTracker

    if capture.ceiling is None or capture.ceiling_camera is None:
        raise DeviceError("recording on a rig without ground truth needs a ceiling camera (the end position and the "
                          "complete track come from it)")
    track = ColorTracker().track_frames(capture.ceiling.images)
    ok = np.all(np.isfinite(track), axis=1)
    if not ok.any():
        raise DeviceError("the ceiling camera never saw the object: no end position")
    idx = np.maximum.accumulate(np.where(ok, np.arange(len(ok)), -1))
    idx[idx < 0] = int(np.argmax(ok))
    xyz_frames = capture.ceiling_camera.ray_plane(track[idx], rest_height_m)
    # On the physics step grid, as a simulator's truth is (the format's true track is decimated from it).
    dt = scenario.physics.time_step_s
    t_s = np.arange(int(round(capture.ceiling.times_s[-1] / dt)) + 1) * dt
    xyz = np.column_stack([np.interp(t_s, capture.ceiling.times_s, xyz_frames[:, k]) for k in range(3)])
    t = scenario.table
    half = np.asarray(t.size_m) / 2
    on_table = bool(np.all(np.abs(xyz[-1, :2] - np.asarray(t.center_xy_m)) <= half))
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(xyz), 1))      # orientation unknown: identity
    return DropTruth(t_s, xyz, quat, None, not on_table, False, ())


def rig_calibration(rig, markers) -> dict:
    """The manifest's `calibration` and `cameras` sections from the rig's own cameras: one still of each
    (`Camera.still`), the arm at the release pose, the ChArUco corners both see mapped by a homography
    (`perception.vision.calibration`), rescaled to the cameras' frame (tracking) resolution. A rig without ground
    truth records with this.

    Raises:
        perception.errors.CalibrationError: fewer than 4 corners common to both frames (the message says how many).
    """
    from datagen.generate import _camera_dict, detection_summary
    from perception.vision.calibration import calibrate_from_detections, detect_charuco_corners

    (w_frame, _), (c_frame, _) = rig.wrist_camera.still(), rig.ceiling_camera.still()
    w_det = detect_charuco_corners(w_frame.image_rgb, markers, "wrist still")
    c_det = detect_charuco_corners(c_frame.image_rgb, markers, "ceiling still")
    wk, ck = rig.wrist_camera.intrinsics, rig.ceiling_camera.intrinsics
    mapping = calibrate_from_detections(w_det, c_det).rescaled((wk.width, wk.height), (ck.width, ck.height))
    calibration = {
        "mapping": mapping.to_dict(),
        **detection_summary(mapping, w_det, c_det),
        "note": "from one still of each of the rig's cameras at the release pose (python -m demo.record); "
                "H_wrist_from_ceiling maps ceiling px -> wrist px at the tracking resolutions",
    }
    cameras = {"wrist": _camera_dict(rig.wrist_camera.model()), "ceiling": _camera_dict(rig.ceiling_camera.model()),
               "note": "wrist = the wrist camera at the release pose (forward kinematics x hand-eye)"}
    return {"calibration": calibration, "cameras": cameras}


class Recorder:
    """Records drops of one scenario on one rig into one dataset folder (see the module docstring)."""

    def __init__(self, scenario, rig, out: Path, base_seed: int, count: int, scenario_arg: str, log=print):
        from datagen.generate import GenerationOptions, prepare_folder
        from perception.data.observation import rest_height_of
        from perception.vision.calibration import TablePlaneMapping
        from perception.vision.tracking import ColorTracker

        self.scenario, self.rig, self.out = scenario, rig, Path(out)
        self.base_seed, self.count = int(base_seed), int(count)
        from devices.errors import DeviceError

        if rig.ceiling_camera is None:
            raise DeviceError("recording needs a ceiling camera: the dataset's complete track and, without ground "
                              "truth, the end position come from it")
        self.options = GenerationOptions()
        # The simulated rig calibrates as the generator does (its drops are the generator's); a real rig from its
        # own frames, the arm at the release pose.
        calibrate = None if rig.ground_truth is not None else (lambda sc: rig_calibration(rig, sc.markers))
        self.manifest = prepare_folder(self.out, scenario, count, base_seed, self.options, scenario_arg, log=log,
                                       calibrate=calibrate)
        self.manifest.setdefault("recorded_with", "python -m demo.record (rig: "
                                 f"{type(rig).__name__}, ground truth: {rig.ground_truth is not None})")
        self.mapping = TablePlaneMapping.from_dict(self.manifest["calibration"]["mapping"])
        self.tracker = ColorTracker()
        self.rest_height_m = rest_height_of(scenario.to_dict()["object"])
        self.log = log

    def record_seed(self, seed: int) -> dict:
        """Drop, process and write seed `seed`; returns {"seed", "accepted", "reason"}."""
        from datagen.generate import drop_arrays, pcm_bounce_peaks, primary_reason
        from perception.data.format import (DROPS_DIR, REJECTED_DIR, atomic_write_json, drop_filename,
                                            quantise_audio, rejected_filename, write_drop_file)
        from perception.vision.trajectory import build_trajectory, exclusion_reasons, valid_frames

        rig = self.rig
        try:
            rig.prepare(seed)
            capture = rig.drop()
        finally:
            rig.disconnect()
        truth = rig.ground_truth.last_drop() if rig.ground_truth is not None else None
        wrist = self.tracker.track_frames(capture.wrist.images)
        ceiling = self.tracker.track_frames(capture.ceiling.images)
        if truth is None and not valid_frames(ceiling).any():
            # No truth and the ceiling camera never saw it: no end position; the exclusion rules say why.
            reasons = exclusion_reasons(wrist, ceiling, max_post_gap_frames=self.options.max_post_gap_frames)
            reasons = reasons or ("lost_by_ceiling_camera",)
            atomic_write_json(self.out / REJECTED_DIR / rejected_filename(seed),
                              {"seed": int(seed), "exclusion_reason": primary_reason(reasons),
                               "exclusion_reasons": list(reasons), "ceiling_frames_seen": 0,
                               "wrist_frames_seen": int(valid_frames(wrist).sum()), "n_frames": int(len(wrist))})
            return {"seed": int(seed), "accepted": False, "reason": primary_reason(reasons)}
        record = captured_record(self.scenario, seed, capture, truth, self.rest_height_m)
        at_rest = (record.rest_time_s is not None) if truth is not None else None
        reasons = exclusion_reasons(wrist, ceiling, left_table=record.left_table, at_rest=at_rest,
                                    hit_robot=record.hit_robot, max_post_gap_frames=self.options.max_post_gap_frames)
        pcm = quantise_audio(capture.audio.samples)
        if not reasons:
            traj = build_trajectory(wrist, ceiling, self.mapping)
            write_drop_file(self.out / DROPS_DIR / drop_filename(seed),
                            drop_arrays(record, wrist, ceiling, traj, self.options, pcm=pcm))
            return {"seed": int(seed), "accepted": True, "reason": ""}
        reason = primary_reason(reasons)
        peaks = pcm_bounce_peaks(pcm, capture.audio, self.options)
        info = {"seed": int(seed), "exclusion_reason": reason, "exclusion_reasons": list(reasons),
                "left_table": bool(record.left_table), "hit_robot": bool(record.hit_robot), "at_rest": at_rest,
                "rest_time_s": record.rest_time_s, "n_impacts": len(record.impacts),
                "travel_after_first_impact_m": float(record.travel_after_first_impact_m),
                "end_position_m": [float(v) for v in record.end_position_m],
                "ends_outside_wrist_view": bool(record.ends_outside_wrist_view),
                "wrist_frames_seen": int(valid_frames(wrist).sum()),
                "ceiling_frames_seen": int(valid_frames(ceiling).sum()), "n_frames": int(len(wrist)),
                "bounce_duration_s": float(peaks.duration_s) if np.isfinite(peaks.duration_s) else None}
        atomic_write_json(self.out / REJECTED_DIR / rejected_filename(seed), info)
        return {"seed": int(seed), "accepted": False, "reason": reason}

    def done(self) -> dict[int, bool]:
        """Seeds already recorded (True: accepted) at or after the base seed."""
        from perception.data.format import list_drop_seeds, list_rejected_seeds

        done = {s: False for s in list_rejected_seeds(self.out) if s >= self.base_seed}
        done.update({s: True for s in list_drop_seeds(self.out) if s >= self.base_seed})
        return done

    def run(self, progress: bool = True) -> bool:
        """Record until `count` drops are accepted; True when complete, False when interrupted (Ctrl-C)."""
        from tqdm import tqdm

        from datagen.generate import _finish, _read_reason

        done = self.done()
        seed, accepted = self.base_seed, 0
        bar = tqdm(total=self.count, unit="drop", file=sys.stderr, disable=not progress, leave=False)
        try:
            while True:
                if seed in done:
                    accepted += done[seed]
                else:
                    res = self.record_seed(seed)
                    done[seed] = res["accepted"]
                    accepted += res["accepted"]
                    if not res["accepted"]:
                        bar.write(f"seed {seed}: excluded ({res['reason']})")
                bar.n = accepted
                bar.refresh()
                if accepted == self.count:
                    break
                seed += 1
        except KeyboardInterrupt:
            return False
        finally:
            bar.close()
        reasons: dict[str, int] = {}
        for s, ok in done.items():
            if not ok and s <= seed:
                r = _read_reason(self.out, s)
                reasons[r] = reasons.get(r, 0) + 1
        _finish(self.out, self.manifest, self.count, self.base_seed, seed,
                sum(1 for s in done if s <= seed), reasons, self.log)
        return True


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from devices.errors import DeviceError
    from perception.data.format import DatasetError
    from robots.description import RobotDescriptionError
    from sim.errors import SimError

    t0 = time.perf_counter()
    rig = None
    try:
        out = check_output_dir(args.out, "--out")
        from demo.rigs import build_rig
        from sim.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        rig = build_rig(scenario)
        recorder = Recorder(scenario, rig, out, args.seed, args.drops, args.scenario)
        complete = recorder.run(progress=not args.quiet)
    except (CliError, SimError, DeviceError, DatasetError, RobotDescriptionError) as exc:
        return fail(exc)
    except OSError as exc:
        return fail(f"--out {args.out}: {os_error_text(exc)}")
    except KeyboardInterrupt:
        complete = False
    finally:
        if rig is not None:
            rig.close()
    if not complete:
        print(f"interrupted: the finished drops are kept in {args.out}; run the same command again to go on",
              file=sys.stderr)
        return 130
    print(f"recorded {args.drops} drops into {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
