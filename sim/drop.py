"""One simulated drop with all sensors, and the `python -m sim.drop` command that writes it to a folder.

    python -m sim.drop scenarios/cube_30cm.yaml --seed 0 --out out/drop0

writes wrist.mp4, ceiling.mp4, audio.wav (7 channels, 48 kHz, float32), trajectory.csv (t_s, x_m, y_m, z_m of the
object's centre per physics step), contacts.csv, path.png (top-down path with the wrist camera's initial view),
overview.png (frames, audio, spectrogram) and
summary.json.
"""
from __future__ import annotations

import functools
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rig.cameras import PinholeCamera
from sim.contacts import ContactLog, Impact
from sim.errors import SimError
from sim.scenario import Scenario, load_scenario

# The world (PyBullet, Pinocchio) and the audio synthesis (scipy.signal) are imported where a drop runs, so that
# `python -m sim.drop --help` and a bad argument answer at once.
if TYPE_CHECKING:
    from sim.audio.synth import AudioClip
    from sim.world import DropWorld, ReleaseDisturbance

CAMERAS = ("wrist", "ceiling")


@dataclass
class DropRecord:
    """Everything one drop produced. Times are sim seconds with the release at t = 0.

    Attributes:
        frame_times_s: (T,) render time of each video frame; wrist_frames / ceiling_frames: (T, H, W, 3) uint8 RGB
            or None when that camera was not rendered.
        t_s: (N,) physics-step times; position_m: (N, 3) object centre; quaternion_xyzw: (N, 4).
        release_camera: the wrist camera model at the release pose; ceiling_camera: the ceiling camera model.
        audio: the 7-channel clip or None.
        rest_time_s: when the object came to rest (None: not within the duration).
        left_table / hit_robot: the object fell off the table / touched the arm after the release.
        true_release_camera: the wrist camera where it really was at the release; `release_camera` is the one the
            robot's hand-eye calibration believes (the same object under `ideal`; off by the drawn error under
            `realistic`, `sim.realism.camera.believed_camera`).
        realism: what the `realistic` preset drew for this drop (`sim.realism.draw.SensorDraw`), None under `ideal`.
        lost_frames: indices (in the nominal 1/fps sequence) of the frames the stream lost; frame_times_s and the
            frames hold the others only.
    """

    scenario: Scenario
    seed: int
    disturbance: ReleaseDisturbance
    frame_times_s: np.ndarray
    wrist_frames: np.ndarray | None
    ceiling_frames: np.ndarray | None
    t_s: np.ndarray
    position_m: np.ndarray
    quaternion_xyzw: np.ndarray
    contacts: ContactLog
    audio: AudioClip | None
    release_camera: PinholeCamera
    ceiling_camera: PinholeCamera
    rest_time_s: float | None
    left_table: bool
    hit_robot: bool
    boards: list = field(default_factory=list)
    timings_s: dict = field(default_factory=dict)
    true_release_camera: PinholeCamera | None = None
    realism: object | None = None
    lost_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        if self.true_release_camera is None:
            self.true_release_camera = self.release_camera

    @property
    def end_position_m(self) -> np.ndarray:
        return self.position_m[-1]

    @functools.cached_property
    def impacts(self) -> list[Impact]:
        """The drop's impacts (`ContactLog.impacts()`), computed once."""
        return self.contacts.impacts()

    @property
    def first_impact(self) -> Impact | None:
        return self.impacts[0] if self.impacts else None

    @property
    def travel_after_first_impact_m(self) -> float:
        """Straight-line xy distance from the first impact's contact point to where the object came to rest (m)."""
        first = self.first_impact
        if first is None:
            return 0.0
        return float(np.linalg.norm(self.end_position_m[:2] - first.position_m[:2]))

    @property
    def path_length_after_first_impact_m(self) -> float:
        """Length of the centre's xy path from the first impact to the end (m)."""
        first = self.first_impact
        if first is None:
            return 0.0
        xy = self.position_m[self.t_s >= first.t_s - 1e-12, :2]
        return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())

    @property
    def ends_outside_wrist_view(self) -> bool:
        """The object's resting centre lies outside the wrist camera's initial image."""
        return not bool(self.true_release_camera.in_view(self.end_position_m[None])[0])

    @property
    def ever_left_wrist_view(self) -> bool:
        """The object's centre was outside the wrist camera's initial image at some time after the release."""
        return not bool(self.true_release_camera.in_view(self.position_m).all())


def simulate_drop(scenario: Scenario, seed: int, cameras: tuple[str, ...] = CAMERAS, audio: bool = True,
                  gui: bool = False) -> DropRecord:
    """Run one seeded drop of `scenario` and record its sensors.

    Frames are depth-composited (see sim.rendering); once the object is at rest every later frame equals the last.

    Args:
        cameras: which cameras to render, from CAMERAS.
        audio: synthesise the microphone array's clip.
        gui: show the world in PyBullet's GUI (needs a display) instead of the headless client.
    """
    unknown = [c for c in cameras if c not in CAMERAS]
    if unknown:
        raise ValueError(f"unknown camera {unknown[0]!r}; valid cameras are {', '.join(CAMERAS)}")
    from sim.world import DropWorld

    t_start = time.perf_counter()
    # A fresh world per drop: Bullet keeps solver caches between steps, so a fresh world makes each drop depend on
    # its seed alone by construction (the set-up costs about as much as the physics).
    with DropWorld(scenario, gui=gui) as world:
        return run_drop_in(world, scenario, seed, cameras, audio, t_start)


def run_drop_in(world: DropWorld, scenario: Scenario, seed: int, cameras, audio: bool, t_start: float) -> DropRecord:
    """Run drop `seed` in an existing `world` built for `scenario`: release with the seed's disturbances, step the
    physics for the clip's duration while rendering `cameras` at the frame rate, synthesise the audio when `audio`.

    The loop `simulate_drop` (and so the dataset generator) and `sim.episode_drop` share; `t_start` is the
    `time.perf_counter()` at which the caller started, for the record's timing. Under the `realistic` sensor preset
    the drop's realism values are drawn from their own stream (`sim.realism.draw`) and the table material, finger
    opening, cameras and audio follow them; under `ideal` none of that code runs.
    """
    from sim.audio.synth import synthesize_drop_audio
    from sim.world import drop_seeds

    ph = scenario.physics
    rng_release, rng_audio = drop_seeds(seed)
    draw = None
    if scenario.sensors.realistic:
        from sim.realism.draw import draw_sensors
        from sim.realism.physics import apply_table_material, finger_speed_mps

        draw = draw_sensors(scenario.sensors, seed, scenario.table.center_xy_m, scenario.table.size_m)
        apply_table_material(world, draw.physics)
    disturbance = world.prepare_release(rng_release)
    if draw is None:
        world.release()
    else:
        pads_m = world.link_pose(world.robot.grasp_frame)[:3, 3].copy()   # where the gripper's click comes from
        world.release(finger_speed_mps(draw.physics))
    wrist_cam, ceiling_cam = world.release_camera, world.ceiling_camera
    t_built = time.perf_counter()

    n_steps = int(round(ph.duration_s / ph.time_step_s))
    fps = scenario.wrist_camera.fps
    n_frames = int(round(ph.duration_s * fps))
    frame_step = [int(round(k / fps / ph.time_step_s)) for k in range(n_frames)]
    realistic_cams = None
    if draw is not None and cameras:
        from sim.realism.camera import RealisticCameras

        realistic_cams = RealisticCameras(world, {c: {"wrist": wrist_cam, "ceiling": ceiling_cam}[c] for c in cameras},
                                          draw.camera, scenario.sensors.camera, frame_step, ph.time_step_s)

    t_s = np.empty(n_steps + 1)
    pos = np.empty((n_steps + 1, 3))
    quat = np.empty((n_steps + 1, 4))
    frames = {c: [] for c in cameras}
    render_s = 0.0
    state = world.object_state()
    t_s[0], pos[0], quat[0] = 0.0, state.position_m, state.quaternion_xyzw
    frame_times = []
    k_frame = 0
    settled_step = None
    for n in range(n_steps + 1):
        if n > 0:
            if settled_step is None:
                state = world.step()
                if world.at_rest:  # slower than the rest thresholds for rest_hold_s: nothing moves any more
                    settled_step = n
            t_s[n] = n * ph.time_step_s
            pos[n], quat[n] = state.position_m, state.quaternion_xyzw
        if realistic_cams is not None:
            t0 = time.perf_counter()
            realistic_cams.at_step(n, settled_step is not None)
            render_s += time.perf_counter() - t0
        while k_frame < n_frames and frame_step[k_frame] == n:
            if realistic_cams is not None:
                frame_times.append(n * ph.time_step_s)
                k_frame += 1
                continue
            t0 = time.perf_counter()
            frame_times.append(n * ph.time_step_s)
            static = settled_step is not None and k_frame > 0
            for name, cam in (("wrist", wrist_cam), ("ceiling", ceiling_cam)):
                if name in cameras:
                    frames[name].append(frames[name][-1] if static else world.render(cam))
            render_s += time.perf_counter() - t0
            k_frame += 1
    lost = np.zeros(0, dtype=np.int64)
    true_wrist_cam = wrist_cam
    if draw is not None:
        from sim.realism.camera import believed_camera

        wrist_cam = believed_camera(true_wrist_cam, draw.camera)
        if realistic_cams is not None:
            t0 = time.perf_counter()
            frames, frame_times, lost = realistic_cams.finish()
            render_s += time.perf_counter() - t0
    t_physics = time.perf_counter()

    clip = None
    if audio:
        audio_cfg, mic_cfg, effects = scenario.audio, scenario.microphones, None
        if draw is not None:
            from sim.realism.audio import AudioEffects, realistic_configs

            audio_cfg, mic_cfg = realistic_configs(audio_cfg, mic_cfg, draw, scenario.table.height_m)
            effects = AudioEffects(draw, draw.camera.av_offset_s, pads_m)
        clip = synthesize_drop_audio(world.contacts, audio_cfg, mic_cfg, world.geometry.mass_kg,
                                     world.motor_positions_m(), rng_audio, effects=effects)
    t_end = time.perf_counter()
    left_table = not world.on_table(pos[-1])
    return DropRecord(
        scenario=scenario, seed=int(seed), disturbance=disturbance, frame_times_s=np.asarray(frame_times),
        wrist_frames=np.stack(frames["wrist"]) if "wrist" in cameras else None,
        ceiling_frames=np.stack(frames["ceiling"]) if "ceiling" in cameras else None,
        t_s=t_s, position_m=pos, quaternion_xyzw=quat, contacts=world.contacts, audio=clip,
        release_camera=wrist_cam, ceiling_camera=ceiling_cam, rest_time_s=world.rest_time_s,
        left_table=left_table, hit_robot=world.hit_robot, boards=list(world.boards),
        true_release_camera=true_wrist_cam, realism=draw, lost_frames=lost,
        timings_s={"setup": t_built - t_start, "physics": t_physics - t_built - render_s, "render": render_s,
                   "audio": t_end - t_physics, "total": t_end - t_start})


def main(argv: list[str] | None = None) -> int:
    from rig.cli import CliError, Parser, check_output_dir, fail, non_negative_int, os_error_text

    parser = Parser(prog="python -m sim.drop", description="Simulate one drop and write its files.")
    parser.add_argument("scenario", help="scenario YAML path or bundled name (cube_30cm, cube_35cm, prism_30cm)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="drop seed")
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder: new, empty, or an earlier drop's (replaced whole)")
    parser.add_argument("--no-video", action="store_true", help="skip rendering and the videos")
    parser.add_argument("--gui", action="store_true", help="show PyBullet's GUI while simulating (needs a display)")
    args = parser.parse_args(argv)
    from sim.bullet import require_display
    from sim.export import check_drop_folder, write_drop

    try:
        if args.gui:
            require_display()
        check_output_dir(args.out, "--out")
        check_drop_folder(args.out)
        scenario = load_scenario(args.scenario)
        record = simulate_drop(scenario, args.seed, cameras=() if args.no_video else CAMERAS, gui=args.gui)
        files = write_drop(record, args.out)
    except (CliError, SimError, ValueError) as exc:
        return fail(exc)
    except OSError as exc:
        return fail(f"--out {args.out}: {os_error_text(exc)}")
    t = record.timings_s
    print(f"drop {scenario.name} seed {args.seed}: {len(record.impacts)} impacts, "
          f"rest at {record.rest_time_s if record.rest_time_s is not None else float('nan'):.2f} s, "
          f"travel after first impact {100 * record.travel_after_first_impact_m:.1f} cm, "
          f"ends {'outside' if record.ends_outside_wrist_view else 'inside'} the wrist view; "
          f"{t['total']:.2f} s wall")
    for f in files:
        print(f"  wrote {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
