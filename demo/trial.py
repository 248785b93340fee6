"""One seeded closed-loop trial: the drop, the recovery, and the metrics from simulation ground truth.

`TrialRunner` owns one world (reused over trials, `DropWorld.reset(seed)` makes each seed reproducible), a PyBullet
driver, and the recovery's kinematics and motion. `run(seed)`:

1. runs the dataset's drop in the world (`sim.episode_drop.run_episode_drop`) and lets the driver hold the arm until
   the audio clip is complete (`audio.duration_s` after the release: the robot predicts only then);
2. builds the robot's observation (`recovery.drop_observation.observe_drop`: tracker, observed track, PCM audio) and the
   calibration it has (the release camera, the ceiling camera, the microphone positions, the object's rest height);
3. runs the recovery state machine (`recovery.episode.recover`) through the driver;
4. measures from the simulator (`sim.episode_truth`), for the report only: the true end position, whether the
   object is really held, the arm-table contact steps.

The trial's outcome is "grasped" when the recovery reports a grasp and the simulator agrees, "missed" when the
recovery reports a grasp that the simulator does not confirm (a silent miss), else "asked_for_help". The two sides
are independent: the recovery's claim rests on the gripper's "object detected" (finger position, speed and motor
force, `devices.gripper`), the truth on the simulator's contacts and the object's height (`sim.episode_truth`). At
the end of every trial the gripper's own reading and the truth are kept side by side in
`TrialResult.extra["gripper_holding"]` / `["truth_held"]` (a disagreement there is reported by the tests and benches).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from perception.data.observation import Calibration, rest_height_of
from recovery.drop_observation import DropObservation, observe_drop
from recovery.episode import ASKED_FOR_HELP, ENVELOPE_VIOLATION, GRASPED, RecoveryOutcome, recover
from recovery.events import EventLog
from recovery.moves import Kinematics, Mover
from recovery.prediction import EndPredictor
from rig.mic_array import mic_positions_from_mapping
from sim.episode_drop import run_episode_drop
from sim.episode_truth import object_held, object_position_m
from sim.scenario import Scenario
from sim.world import DropWorld

MISSED = "missed"
OUTCOMES = (GRASPED, ASKED_FOR_HELP, MISSED)


@dataclass
class TrialResult:
    """One trial's figures (the report's per-trial entry) and what the plots, video and tests need besides.

    Attributes:
        seed, outcome, reason, end_error_cm, predicted_end_xy_m, true_end_xy_m, visible_at_predicted, looks,
        wall_s, sim_s: the report's fields (`report_entry`). end_error_cm: distance between the first target
        (prediction, or last detection of an object never lost) and the true end (cm).
        stepped_s: simulated time actually stepped by the physics in this trial (s).
        table_contact_steps: physics steps with a contact between the arm and the table or floor.
        envelope_violations: commands the safety envelope refused.
        held_height_m: the object's true centre height at the end (m).
        lost: the wrist camera lost the object for good during the drop.
        recovery: the state machine's outcome (events included).
        true_path_xy_m: (N, 2) the object's true path during the drop (m).
        predicted_path_xy_m: (135, 2) the predicted trajectory mapped to the table (m), or None.
        release_xy_m: (2,) the release point (m).
        time_to_grasp_s: driver time from the start of the recovery to the verified grasp (s), or None.
    """

    seed: int
    outcome: str
    reason: str
    end_error_cm: float
    predicted_end_xy_m: np.ndarray
    true_end_xy_m: np.ndarray
    visible_at_predicted: bool
    looks: int
    wall_s: float
    sim_s: float
    stepped_s: float = 0.0
    table_contact_steps: int = 0
    envelope_violations: int = 0
    held_height_m: float = float("nan")
    lost: bool = True
    recovery: RecoveryOutcome | None = None
    true_path_xy_m: np.ndarray | None = None
    predicted_path_xy_m: np.ndarray | None = None
    release_xy_m: np.ndarray | None = None
    time_to_grasp_s: float | None = None
    extra: dict = field(default_factory=dict)

    def report_entry(self) -> dict:
        """The per-trial entry of the JSON report (exactly the issue's keys)."""
        return {"seed": int(self.seed), "outcome": self.outcome, "reason": self.reason,
                "end_error_cm": float(self.end_error_cm),
                "predicted_end_xy_m": [float(v) for v in self.predicted_end_xy_m],
                "true_end_xy_m": [float(v) for v in self.true_end_xy_m],
                "visible_at_predicted": bool(self.visible_at_predicted), "looks": int(self.looks),
                "wall_s": float(self.wall_s), "sim_s": float(self.sim_s)}


def robot_calibration(scenario: Scenario, release_camera, ceiling_camera) -> Calibration:
    """What the robot knows about its sensors: the wrist camera at the release pose (at the tracking resolution),
    the ceiling camera, the microphones' positions and the dropped object's rest height."""
    d = scenario.to_dict()
    return Calibration(release_camera, ceiling_camera, None, mic_positions_from_mapping(d["microphones"]),
                       rest_height_of(d["object"]))


class TrialRunner:
    """Runs seeded trials of one scenario with one predictor in one world.

    Args:
        scenario: the validated scenario.
        predictor: where the recovery looks first.
        gui: show PyBullet's GUI.
        echo: receives each event's readable line (e.g. `print`), or None.
        events_jsonl: an open text stream for the events' JSON lines, or None.
        driver_factory: builds the driver from the world (default `PyBulletDriver(world)`; the video recorder
            passes a recording driver).
    """

    def __init__(self, scenario: Scenario, predictor: EndPredictor, gui: bool = False, echo=None,
                 events_jsonl=None, driver_factory=None):
        from sim.pybullet_arm import PyBulletDriver

        self.scenario = scenario
        self.predictor = predictor
        self.echo = echo
        self.events_jsonl = events_jsonl
        self.world = DropWorld(scenario, gui=gui)
        try:
            self.driver = (driver_factory or PyBulletDriver)(self.world)
            self.kinematics = Kinematics(self.world.robot, self.driver.envelope)
            self.rest_height_m = rest_height_of(scenario.to_dict()["object"])
        except BaseException:
            self.world.close()
            raise
        self.last_record = None
        self.last_observation: DropObservation | None = None

    def run(self, seed: int) -> TrialResult:
        """Run trial `seed` (see the module docstring)."""
        t0 = time.perf_counter()
        sc, world, driver = self.scenario, self.world, self.driver
        self.last_record = self.last_observation = None     # at most one drop's frames alive at a time
        record = run_episode_drop(world, seed)
        self.last_record = record
        true_end = np.asarray(record.end_position_m, dtype=float)
        recorder = getattr(driver, "recorder", None)
        if recorder is not None:
            recorder.add_drop(record)
            recorder.active = True
        driver.connect()
        try:
            wait = sc.audio.duration_s - world.time_s
            if wait > 0:
                driver.wait(wait)
            q_release = driver.joint_state().positions_rad
            release_xy = self.kinematics.frame_xy_m(q_release, world.robot.grasp_frame)
            calib = robot_calibration(sc, record.release_camera, record.ceiling_camera)
            obs = observe_drop(record.wrist_frames, record.frame_times_s, record.audio.samples,
                               record.audio.sample_rate, calib, release_xy)
            self.last_observation = obs
            log = EventLog(jsonl=self.events_jsonl, echo=self.echo, trial=int(seed))
            mover = Mover(driver)
            outcome = recover(driver, self.predictor, obs, sc.table, sc.recovery, self.kinematics, mover, log)
            gripper = driver.gripper_state()
            truth = object_held(world, self.rest_height_m, 0.5 * sc.recovery.lift_height_m)
        finally:
            driver.disconnect()
            if recorder is not None:
                recorder.active = False
        if outcome.outcome == GRASPED:
            result = GRASPED if truth.held else MISSED
        else:
            result = ASKED_FOR_HELP
        target = np.asarray(outcome.target_xy_m, dtype=float)
        pred_path = None
        if outcome.prediction is not None and outcome.prediction.trajectory_px is not None:
            pred_path = calib.wrist_px_to_xy(outcome.prediction.trajectory_px)
        return TrialResult(
            seed=int(seed), outcome=result, reason=outcome.reason if result != MISSED else "not_held",
            end_error_cm=float(100 * np.linalg.norm(target - true_end[:2])), predicted_end_xy_m=target,
            true_end_xy_m=true_end[:2].copy(), visible_at_predicted=bool(outcome.visible_at_predicted),
            looks=int(outcome.looks), wall_s=time.perf_counter() - t0, sim_s=float(world.time_s),
            stepped_s=float(world.steps * sc.physics.time_step_s), table_contact_steps=int(driver.table_contact_steps),
            envelope_violations=int(outcome.reason == ENVELOPE_VIOLATION), held_height_m=truth.height_m,
            lost=obs.lost, recovery=outcome, true_path_xy_m=record.position_m[:, :2].copy(),
            predicted_path_xy_m=pred_path, release_xy_m=release_xy,
            time_to_grasp_s=(outcome.end_s - outcome.start_s) if result == GRASPED else None,
            extra={"message": outcome.message, "final_object_position_m": object_position_m(world).tolist(),
                   "gripper_holding": bool(gripper.holding), "truth_held": bool(truth.held)})

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> "TrialRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["MISSED", "OUTCOMES", "TrialResult", "TrialRunner", "robot_calibration"]
