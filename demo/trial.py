"""One seeded closed-loop trial through the rig: the drop, the recovery, and the metrics from ground truth if any.

`TrialRunner` owns one rig (`devices.rig.Rig`; by default the simulated rig of the scenario, `demo.rigs.build_rig`,
whose world is reused over trials: each seed is reproducible) and the recovery's kinematics and motion. `run(seed)`:

1. drops through the rig (`Rig.prepare(seed)`, `Rig.drop()`: the gripper opens at the release pose while the wrist
   camera, the ceiling camera and the microphones record the capture window; the simulated rig runs the dataset's
   seeded drop underneath and returns when the audio clip is complete, the robot predicts only then);
2. builds the robot's observation from the captured frames and clip (`recovery.drop_observation.observe_capture`:
   tracker, observed track, PCM audio) and the calibration it has (the release camera, the ceiling camera, the
   microphone positions, the object's rest height);
3. runs the recovery state machine (`recovery.episode.recover`) through the rig's driver;
4. measures through the rig's `GroundTruth` when it has one (the simulated rig), for the report only: the true end
   position, whether the object is really held, the arm-table contact steps.

The trial's outcome is "grasped" when the recovery reports a grasp and the ground truth agrees, "missed" when the
recovery reports a grasp that the ground truth does not confirm (a silent miss), else "asked_for_help". The two sides
are independent: the recovery's claim rests on the gripper's "object detected" (finger position, speed and motor
force, `devices.gripper`), the truth on the simulator's contacts and the object's height (`sim.episode_truth`). At
the end of every trial the gripper's own reading and the truth are kept side by side in
`TrialResult.extra["gripper_holding"]` / `["truth_held"]`. A rig without ground truth (a real arm) cannot verify a
grasp: its outcome is "grasped_unverified", and the end error and true end are unknown (NaN here, null in the
report; `UNVERIFIED_FIELDS` lists what is not verified).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from perception.data.observation import Calibration, rest_height_of
from recovery.drop_observation import DropObservation, observe_capture
from recovery.episode import ASKED_FOR_HELP, ENVELOPE_VIOLATION, GRASPED, RecoveryOutcome, recover
from recovery.events import EventLog
from recovery.moves import Kinematics, Mover
from recovery.prediction import EndPredictor
from devices.rig import DropCapture, Rig
from rig.mic_array import mic_positions_from_mapping

MISSED = "missed"
GRASPED_UNVERIFIED = "grasped_unverified"
OUTCOMES = (GRASPED, ASKED_FOR_HELP, MISSED, GRASPED_UNVERIFIED)
UNVERIFIED_FIELDS = ("outcome (grasped_unverified: the gripper's word only)", "end_error_cm", "true_end_xy_m",
                     "held_height_m", "table_contact_steps", "true_path_xy_m")
"""What a trial on a rig without ground truth cannot verify (its report marks them)."""


def _nan_to_none(x):
    x = float(x)
    return x if np.isfinite(x) else None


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

    @property
    def message(self) -> str:
        """The recovery's words for a trial that asked for help ("" for a grasp); for a miss, what the truth says."""
        if self.outcome == ASKED_FOR_HELP:
            return str(self.extra.get("message", ""))
        if self.outcome == MISSED:
            return "the recovery reported a grasp, but the object is not between the fingers (ground truth)"
        return ""

    def report_entry(self) -> dict:
        """The per-trial entry of the JSON report (exactly the issue's keys)."""
        true_end = [float(v) for v in self.true_end_xy_m]
        return {"seed": int(self.seed), "outcome": self.outcome, "reason": self.reason, "message": self.message,
                "end_error_cm": _nan_to_none(self.end_error_cm),
                "predicted_end_xy_m": [float(v) for v in self.predicted_end_xy_m],
                "true_end_xy_m": true_end if np.all(np.isfinite(true_end)) else None,
                "visible_at_predicted": bool(self.visible_at_predicted), "looks": int(self.looks),
                "wall_s": float(self.wall_s), "sim_s": float(self.sim_s)}


def robot_calibration(scenario, release_camera, ceiling_camera) -> Calibration:
    """What the robot knows about its sensors (`scenario`: a `sim.scenario.Scenario`, whichever rig runs it): the
    wrist camera at the release pose (at the tracking resolution), the ceiling camera, the microphones' positions and
    the dropped object's rest height."""
    d = scenario.to_dict()
    return Calibration(release_camera, ceiling_camera, None, mic_positions_from_mapping(d["microphones"]),
                       rest_height_of(d["object"]))


class TrialRunner:
    """Runs seeded trials of one scenario with one predictor on one rig.

    Args:
        scenario: the validated scenario.
        predictor: where the recovery looks first.
        gui: show PyBullet's GUI (simulated rig).
        echo: receives each event's readable line (e.g. `print`), or None.
        events_jsonl: an open text stream for the events' JSON lines, or None.
        driver_factory: builds the simulated rig's driver from the world (default `PyBulletDriver(world)`; the video
            recorder passes a recording driver).
        rig: the rig to run on (default: `demo.rigs.build_rig(scenario, ...)`); the runner closes it.

    Attributes:
        rig, driver: the rig and its arm driver. world: the simulated rig's world, or None on a real rig.
        last_capture, last_observation: the last drop's sensor capture and observation. last_record: the simulated
        rig's last drop record (videos), or None.
    """

    def __init__(self, scenario, predictor: EndPredictor, gui: bool = False, echo=None,
                 events_jsonl=None, driver_factory=None, rig: Rig | None = None):
        from demo.rigs import build_scenario_rig

        self.scenario = scenario
        self.predictor = predictor
        self.echo = echo
        self.events_jsonl = events_jsonl
        self.rig = rig if rig is not None else build_scenario_rig(scenario, gui=gui,
                                                                     driver_factory=driver_factory)
        self.world = getattr(self.rig, "world", None)
        try:
            self.driver = self.rig.driver
            self.kinematics = Kinematics(self.driver.robot, self.driver.envelope)
            self.rest_height_m = rest_height_of(scenario.to_dict()["object"])
        except BaseException:
            self.close()
            raise
        self.last_capture: DropCapture | None = None
        self.last_observation: DropObservation | None = None

    @property
    def last_record(self):
        return getattr(self.rig, "last_record", None)

    def _on_drop(self, record) -> None:
        recorder = getattr(self.driver, "recorder", None)
        if recorder is not None:
            recorder.add_drop(record)
            recorder.active = True

    def run(self, seed: int) -> TrialResult:
        """Run trial `seed` (see the module docstring)."""
        t0 = time.perf_counter()
        sc, rig, driver = self.scenario, self.rig, self.driver
        truth_src = rig.ground_truth
        self.last_capture = self.last_observation = None     # at most one drop's frames alive at a time
        if hasattr(rig, "on_drop"):
            rig.on_drop = self._on_drop
        recorder = getattr(driver, "recorder", None)
        try:
            rig.prepare(seed)
            capture = rig.drop()
            self.last_capture = capture
            q_release = driver.joint_state().positions_rad
            release_xy = self.kinematics.frame_xy_m(q_release, driver.robot.grasp_frame)
            calib = robot_calibration(sc, capture.release_camera, capture.ceiling_camera)
            obs = observe_capture(capture, calib, release_xy)
            self.last_observation = obs
            log = EventLog(jsonl=self.events_jsonl, echo=self.echo, trial=int(seed))
            mover = Mover(driver)
            outcome = recover(driver, self.predictor, obs, sc.table, sc.recovery, self.kinematics, mover, log)
            held = (truth_src.object_held(self.rest_height_m, 0.5 * sc.recovery.lift_height_m)
                    if truth_src is not None else None)
            gripper = driver.gripper_state()
        finally:
            rig.disconnect()
            if recorder is not None:
                recorder.active = False
        nan2 = np.full(2, np.nan)
        if truth_src is not None:
            drop_truth = truth_src.last_drop()
            true_end = np.asarray(drop_truth.end_position_m, dtype=float)[:2].copy()
            true_path = np.asarray(drop_truth.position_m)[:, :2].copy()
            contacts = truth_src.arm_table_contact_steps()
            final_pos = truth_src.object_position_m().tolist()
        else:
            true_end, true_path, contacts, final_pos = nan2, None, 0, None
        if outcome.outcome == GRASPED:
            result = (GRASPED if held.held else MISSED) if held is not None else GRASPED_UNVERIFIED
        else:
            result = ASKED_FOR_HELP
        target = np.asarray(outcome.target_xy_m, dtype=float)
        pred_path = None
        if outcome.prediction is not None and outcome.prediction.trajectory_px is not None:
            pred_path = calib.wrist_px_to_xy(outcome.prediction.trajectory_px)
        world = self.world
        sim_s = float(world.time_s) if world is not None else time.perf_counter() - t0   # a real arm: real time
        return TrialResult(
            seed=int(seed), outcome=result, reason=outcome.reason if result != MISSED else "not_held",
            end_error_cm=float(100 * np.linalg.norm(target - true_end)), predicted_end_xy_m=target,
            true_end_xy_m=true_end, visible_at_predicted=bool(outcome.visible_at_predicted),
            looks=int(outcome.looks), wall_s=time.perf_counter() - t0, sim_s=sim_s,
            stepped_s=float(world.steps * sc.physics.time_step_s) if world is not None else 0.0,
            table_contact_steps=int(contacts),
            envelope_violations=int(outcome.reason == ENVELOPE_VIOLATION),
            held_height_m=held.height_m if held is not None else float("nan"),
            lost=obs.lost, recovery=outcome, true_path_xy_m=true_path,
            predicted_path_xy_m=pred_path, release_xy_m=release_xy,
            time_to_grasp_s=(outcome.end_s - outcome.start_s) if result in (GRASPED, GRASPED_UNVERIFIED) else None,
            extra={"message": outcome.message, "final_object_position_m": final_pos,
                   "unverified": [] if truth_src is not None else list(UNVERIFIED_FIELDS),
                   "gripper_holding": bool(gripper.holding),
                   "truth_held": None if held is None else bool(held.held)})

    def close(self) -> None:
        self.rig.close()

    def __enter__(self) -> "TrialRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["MISSED", "GRASPED_UNVERIFIED", "UNVERIFIED_FIELDS", "OUTCOMES", "TrialResult", "TrialRunner",
           "robot_calibration"]
