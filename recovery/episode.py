"""The recovery state machine: drop -> predict -> plan -> move -> look -> re-centre -> grasp -> verify.

`recover` runs one episode from the moment the robot knows the drop (`recovery.drop_observation.DropObservation`) until
the object is held or the robot has asked for help. Each step is an event of the episode's `EventLog` (one JSON line,
one readable line):

- drop: what the wrist camera saw (lost for good, or still in view).
- predict: a lost object's predicted end location (the predictor's, or the release point for `search-only`); an
  object still in view needs no prediction, and the target is its last detection.
- plan: the target checked by `recovery.reachability` (off the table, base keep-out, out of reach -> ask for help).
  A *predicted* spot that fails only the keep-out or the reach check but that the camera can look at gets one look
  first (a prediction a few centimetres off should not make the robot give up on an object it could pick up): the
  object seen there is checked again by the re-centring; not seen, the robot asks for help with the plan's reason.
- move / look: the bounded search (`recovery.recentre.find_object`); nothing found -> ask for help (`not_found`).
- recentre: the visual servo; the object seen somewhere the arm may not go -> ask for help with that reason.
- grasp / verify: up to `recovery.grasp_attempts` grasps (`recovery.grasp`), re-centring again before a retry;
  all failed -> ask for help (`grasp_failed`).
- ask_for_help: the reason and the location; then park: the arm moves to its safe pose (the robot file's home).
- done: the outcome.

Only the driver interface and the predictor are used; a driver fault or an envelope violation ends the episode with
the reasons `driver_fault` / `envelope_violation` (after which the arm is not moved again).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.arm import ArmDriver
from devices.errors import DriverError, EnvelopeViolation
from perception.vision.tracking import ColorTracker
from recovery.context import RecoveryContext, Sighting
from recovery.drop_observation import DropObservation
from recovery.errors import GraspFailed, IKFailed, ObjectNotFound, TargetUnreachable
from recovery.events import EventLog
from recovery.grasp import GraspResult, grasp_once
from recovery.prediction import EndPredictor, PredictedEnd
from recovery.reachability import OFF_TABLE, check_spot
from recovery.recentre import find_object, look_from, recentre

GRASPED = "grasped"
ASKED_FOR_HELP = "asked_for_help"
NOT_FOUND = "not_found"
GRASP_FAILED = "grasp_failed"
ENVELOPE_VIOLATION = "envelope_violation"
DRIVER_FAULT = "driver_fault"
HELP_REASONS = ("off_table", "base_keepout", "out_of_reach", NOT_FOUND, GRASP_FAILED, ENVELOPE_VIOLATION,
                DRIVER_FAULT)
"""Every reason an episode can ask for help with."""


@dataclass(frozen=True, eq=False)
class RecoveryOutcome:
    """How one recovery episode ended.

    Attributes:
        outcome: "grasped" or "asked_for_help".
        reason: "" when grasped, else one of `HELP_REASONS`.
        message: a readable explanation.
        location_xy_m: (2,) where the object is believed to be (the last sighting, else the target), m.
        target_xy_m: (2,) the first target (the prediction, or the last detection of an object never lost), m.
        prediction: the predictor's answer, or None when the object was never lost.
        visible_at_predicted: the object was in the wrist image at the first look.
        looks: wrist images analysed.
        grasp_attempts: grasps tried.
        grasp: the verified grasp, or None.
        start_s, end_s: the driver clock at the start and the end of the recovery (s).
        events: the episode's events.
    """

    outcome: str
    reason: str
    message: str
    location_xy_m: np.ndarray | None
    target_xy_m: np.ndarray
    prediction: PredictedEnd | None
    visible_at_predicted: bool
    looks: int
    grasp_attempts: int
    grasp: GraspResult | None
    start_s: float
    end_s: float
    events: list


class _Help(Exception):
    """Internal: end the episode by asking for help."""

    def __init__(self, reason: str, message: str, location=None, park: bool = True):
        super().__init__(message)
        self.reason, self.message, self.location, self.park = reason, message, location, park


def recover(driver: ArmDriver, predictor: EndPredictor, observation: DropObservation, table, config,
            kinematics, mover, log: EventLog, tracker: ColorTracker | None = None) -> RecoveryOutcome:
    """Run one recovery episode (see the module docstring).

    Args:
        driver: a connected arm driver, the arm still at the release pose.
        predictor: where to look first for a lost object.
        observation: the drop as the robot saw and heard it.
        table: the scenario's table section. config: the scenario's recovery section.
        kinematics, mover: `recovery.moves.Kinematics` / `Mover` for this driver's robot.
        log: receives the events.
        tracker: the colour tracker (default settings).
    """
    ctx = RecoveryContext(driver, kinematics, mover, tracker or ColorTracker(), table, config,
                          float(observation.calibration.object_rest_height_m), log)
    mover.log = log
    start = ctx.now_s
    state = {"target": None, "prediction": None, "visible": False, "location": None, "attempts": 0}
    try:
        grasp = _run(ctx, predictor, observation, state)
        log.emit("done", ctx.now_s, outcome=GRASPED, looks=ctx.looks, attempts=state["attempts"])
        return RecoveryOutcome(GRASPED, "", "object held", state["location"], state["target"], state["prediction"],
                               state["visible"], ctx.looks, state["attempts"], grasp, start, ctx.now_s,
                               list(log.events))
    except _Help as h:
        location = h.location if h.location is not None else state["location"]
        if location is None:
            location = state["target"]
        log.emit("ask_for_help", ctx.now_s, reason=h.reason, location_xy_m=location, message=h.message)
        if h.park:
            _park(ctx)
        log.emit("done", ctx.now_s, outcome=ASKED_FOR_HELP, reason=h.reason, looks=ctx.looks,
                 attempts=state["attempts"])
        return RecoveryOutcome(ASKED_FOR_HELP, h.reason, h.message, location, state["target"], state["prediction"],
                               state["visible"], ctx.looks, state["attempts"], None, start, ctx.now_s,
                               list(log.events))


def _park(ctx: RecoveryContext) -> None:
    """Move to the robot file's home pose; a failure is logged, never raised (the arm then holds where it is)."""
    try:
        ctx.mover.move_to(np.asarray(ctx.driver.robot.home_q, dtype=float), purpose="park")
        ctx.log.emit("park", ctx.now_s, parked=True)
    except (EnvelopeViolation, DriverError) as exc:
        ctx.log.emit("park", ctx.now_s, parked=False, error=str(exc))


def _run(ctx: RecoveryContext, predictor: EndPredictor, obs: DropObservation, state: dict) -> GraspResult:
    try:
        return _steps(ctx, predictor, obs, state)
    except EnvelopeViolation as exc:
        raise _Help(ENVELOPE_VIOLATION, str(exc), park=False) from None
    except DriverError as exc:
        raise _Help(DRIVER_FAULT, str(exc), park=False) from None
    except IKFailed as exc:
        raise _Help("out_of_reach", f"no joint configuration for a pose the recovery needs: {exc}") from None


def _steps(ctx: RecoveryContext, predictor: EndPredictor, obs: DropObservation, state: dict) -> GraspResult:
    log, cfg = ctx.log, ctx.config
    n = len(obs.wrist_track_px)
    log.emit("drop", ctx.now_s, lost=obs.lost, frames=n, last_seen_frame=obs.last_seen_frame,
             last_seen_px=obs.last_seen_px, release_xy_m=obs.release_xy_m)
    # --- predict ------------------------------------------------------------------------------------------------
    if obs.lost:
        pred = predictor.predict(obs)
        state["prediction"] = pred
        target = np.asarray(pred.end_xy_m, dtype=float)
        log.emit("predict", ctx.now_s, predictor=predictor.name, source=pred.source, end_xy_m=target,
                 seconds=pred.seconds, fallback_reason=pred.fallback_reason)
    else:
        target = np.asarray(obs.last_seen_xy_m, dtype=float)
        log.emit("predict", ctx.now_s, predictor="none", source="still_in_view", end_xy_m=target, seconds=0.0)
    state["target"] = target
    # --- plan ---------------------------------------------------------------------------------------------------
    q_now = ctx.driver.joint_state().positions_rad
    check = check_spot(target, ctx.kinematics, ctx.table, cfg, ctx.rest_height_m, current_q=q_now)
    look_first = not check.ok and obs.lost and check.reason != OFF_TABLE and _viewable(ctx, target, q_now)
    log.emit("plan", ctx.now_s, target_xy_m=target, reachable=check.ok, reason=check.reason, message=check.message,
             look_first=look_first)
    if not check.ok and not look_first:
        raise _Help(check.reason, check.message, location=target)
    # --- move, look, search ---------------------------------------------------------------------------------------
    if look_first:
        # A predicted spot the arm may not grasp at, but can look at: the prediction may be off by a few
        # centimetres, so look once before asking for help; what is seen decides (re-centring checks it again).
        seen = look_from(ctx, target, cfg.view_height_m, "first_look")
        if seen is None:
            raise _Help(check.reason, f"{check.message}; the object is not in view there either", location=target)
        sighting, first = seen, True
    else:
        try:
            sighting, first = find_object(ctx, target)
        except ObjectNotFound as exc:
            raise _Help(NOT_FOUND, str(exc), location=target) from None
    state["visible"] = first
    state["location"] = sighting.xy_m
    # --- re-centre, grasp, verify ----------------------------------------------------------------------------------
    last_error = ""
    for attempt in range(1, cfg.grasp_attempts + 1):
        sighting = _recentre_or_help(ctx, sighting, state)
        state["attempts"] = attempt
        try:
            return grasp_once(ctx, sighting, attempt)
        except TargetUnreachable as exc:
            raise _Help(exc.reason, str(exc), location=state["location"]) from None
        except GraspFailed as exc:
            last_error = str(exc)
            log.emit("grasp", ctx.now_s, attempt=attempt, phase="failed", error=last_error)
        if attempt < cfg.grasp_attempts:
            sighting = _look_again(ctx, sighting, state)
    raise _Help(GRASP_FAILED, f"{cfg.grasp_attempts} grasp attempts failed; last: {last_error}",
                location=state["location"])


def _viewable(ctx: RecoveryContext, xy, q_now) -> bool:
    """Whether the wrist camera can look at `xy` from the view height, at one of the scenario's tilts."""
    try:
        ctx.kinematics.solve_view_tilts(np.asarray(xy, dtype=float), ctx.config.view_height_m, ctx.config.tilts_rad(),
                                        current_q=q_now)
        return True
    except IKFailed:
        return False


def _recentre_or_help(ctx: RecoveryContext, sighting: Sighting, state: dict) -> Sighting:
    try:
        s = recentre(ctx, sighting)
    except TargetUnreachable as exc:
        raise _Help(exc.reason, str(exc), location=state["location"]) from None
    except ObjectNotFound as exc:
        raise _Help(NOT_FOUND, str(exc), location=state["location"]) from None
    state["location"] = s.xy_m
    return s


def _look_again(ctx: RecoveryContext, last: Sighting, state: dict) -> Sighting:
    """After a failed grasp: look from the view height over the last estimate, searching again if it moved."""
    xy = np.asarray(last.xy_m, dtype=float)
    try:
        seen = look_from(ctx, xy, ctx.config.view_height_m, "after_failed_grasp")
    except IKFailed as exc:
        raise _Help("out_of_reach", f"no view pose over the last estimate after a failed grasp: {exc}",
                    location=xy) from None
    if seen is not None:
        state["location"] = seen.xy_m
        return seen
    try:
        seen, _ = find_object(ctx, xy)
    except ObjectNotFound as exc:
        raise _Help(NOT_FOUND, f"after a failed grasp: {exc}", location=xy) from None
    state["location"] = seen.xy_m
    return seen


__all__ = ["GRASPED", "ASKED_FOR_HELP", "HELP_REASONS", "RecoveryOutcome", "recover"]
