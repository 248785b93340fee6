"""Closed-loop episodes end to end: the drop is the dataset's, outcomes are right, the arm stays safe.

Metrics come from the simulator's ground truth (`sim.episode_truth`, the true end position), never from what the
recovery believes. Every episode here is also checked for zero arm-table contacts and zero envelope violations.
Seeds come from the registry's `ci` block (`rig.seeds`): no episode replays a drop a model was trained on.
"""
from __future__ import annotations

import numpy as np
import pytest

from demo.trial import TrialRunner
from recovery.prediction import PredictorUnavailable, load_predictor
from recovery.reachability import check_spot
from rig.seeds import block
from sim.drop import simulate_drop
from sim.episode_drop import run_episode_drop
from sim.scenario import load_scenario
from sim.world import DropWorld

CI = block("ci").seeds(100)


def _assert_safe(result):
    assert result.table_contact_steps == 0, f"seed {result.seed}: the arm touched the table"
    assert result.envelope_violations == 0, f"seed {result.seed}: {result.extra['message']}"
    assert result.outcome != "missed", f"seed {result.seed}: a grasp the simulator does not confirm"


def _assert_parked(runner, result):
    robot = runner.world.robot
    d = runner.world.arm.joint_positions() - robot.home_q
    d = np.where(robot.continuous, (d + np.pi) % (2 * np.pi) - np.pi, d)     # continuous joints: whole turns
    assert np.abs(d).max() < 0.02, f"seed {result.seed}: not parked at home"


def test_the_episode_drop_is_the_dataset_drop():
    """Same frames, audio and path as `simulate_drop` (the dataset generator's), even in a reused world."""
    sc = load_scenario("cube_30cm_ideal")
    with DropWorld(sc) as world:
        run_episode_drop(world, CI[5])
        for _ in range(300):
            world.step()
        rec = run_episode_drop(world, CI[2])
    ref = simulate_drop(sc, CI[2])
    assert np.array_equal(rec.position_m, ref.position_m)
    assert np.array_equal(rec.audio.samples, ref.audio.samples)
    assert np.array_equal(rec.wrist_frames, ref.wrist_frames)
    assert np.array_equal(rec.ceiling_frames, ref.ceiling_frames)


@pytest.mark.parametrize("name, reason", [("unreachable_ideal", "out_of_reach"), ("off_table_ideal", "off_table")])
def test_every_trial_asks_for_help_with_the_right_reason(name, reason):
    sc = load_scenario(name)
    with TrialRunner(sc, load_predictor("search-only")) as runner:
        for seed in CI[:6]:
            r = runner.run(seed)
            _assert_safe(r)
            assert (r.outcome, r.reason) == ("asked_for_help", reason), f"{name} seed {seed}: {r.extra['message']}"
            names = [e.name for e in r.recovery.events]
            # The arm never went for a grasp: at most it looked (a lost object), then it asked and parked.
            assert "grasp" not in names
            before = r.recovery.events[:names.index("ask_for_help")]
            assert {e.data["purpose"] for e in before if e.name == "move"} <= {"first_look", "recentre"}
            assert names[-4:] == ["ask_for_help", "move", "park", "done"]
            _assert_parked(runner, r)
            assert r.recovery.location_xy_m is not None and np.all(np.isfinite(r.recovery.location_xy_m))
            if name == "off_table_ideal":
                # Ground truth agrees: the object is on the floor, or its centre within the edge margin.
                edge = sc.table.size_m[1] / 2 - abs(r.true_end_xy_m[1] - sc.table.center_xy_m[1])
                assert r.extra["final_object_position_m"][2] < -0.5 or edge < sc.recovery.table_edge_margin_m
            else:
                assert np.hypot(*r.true_end_xy_m) > 0.70


def test_leaning_grasps_reach_the_unreachable_drops():
    """The `unreachable` drops (0.70-0.76 m out, beyond the top-down reach) with leaning allowed (the default
    max_tilt_deg): grasped, leaning away from the base, safely."""
    import dataclasses

    sc = load_scenario("unreachable_ideal")
    sc = dataclasses.replace(sc, recovery=dataclasses.replace(sc.recovery, max_tilt_deg=60.0))
    with TrialRunner(sc, load_predictor("search-only")) as runner:
        for seed in (CI[0], CI[2], CI[3]):      # CI[1] ends 0.721 m out, where a top-down grasp still reaches
            r = runner.run(seed)
            _assert_safe(r)
            assert r.outcome == "grasped", f"seed {seed}: {r.reason} {r.extra['message']}"
            assert r.held_height_m > runner.rest_height_m + 0.5 * sc.recovery.lift_height_m
            assert r.recovery.grasp.tilt_rad > 0.0
            approach = [e for e in r.recovery.events if e.name == "grasp" and e.data.get("phase") == "approach"]
            assert approach[-1].data["tilt_deg"] > 0.0


def test_a_prism_squeezed_across_its_sloping_face_is_grasped_across_its_ends():
    """The prism lying on a long face: the first close (across the sloping face) pushes the gripper up by far more
    than the wedge limit, so it is let go and grasped along the other edge, where the push is near zero; the lift
    then completes (no external-torque stop) and the simulator confirms the held prism. CI[1] and CI[2] are such
    drops; CI[0] is grasped at the first close."""
    from recovery.grasp import WEDGE_PUSH_FRACTION

    sc = load_scenario("prism_30cm_ideal")
    limit = WEDGE_PUSH_FRACTION * sc.recovery.grasp_force_n
    with TrialRunner(sc, load_predictor("search-only")) as runner:
        for seed, wedges in ((CI[1], 1), (CI[2], 1), (CI[0], 0)):
            r = runner.run(seed)
            _assert_safe(r)
            assert r.outcome == "grasped", f"seed {seed}: {r.reason} {r.extra['message']}"
            assert r.held_height_m > runner.rest_height_m + 0.5 * sc.recovery.lift_height_m
            grasp = [e.data for e in r.recovery.events if e.name == "grasp"]
            pushes = [g["push_n"] for g in grasp if g["phase"] == "closed"]
            assert sum(g["phase"] == "wedge" for g in grasp) == wedges, pushes
            assert all(p > 1.4 * limit for p in pushes[:-1]) and abs(pushes[-1]) < 0.3 * limit, pushes
            yaws = [g["yaw_deg"] for g in grasp if g["phase"] == "approach"]
            if wedges:
                turn = abs(yaws[-1] - yaws[-2]) % 180.0
                assert abs(min(turn, 180.0 - turn) - 90.0) < 1.0
            lifts = [e.data for e in r.recovery.events if e.name == "move" and e.data["purpose"] == "lift"]
            assert len(lifts) == 1 and lifts[0]["completed"]


def test_the_same_seed_gives_the_same_episode():
    sc = load_scenario("cube_30cm_ideal")
    with TrialRunner(sc, load_predictor("search-only")) as runner:
        a = runner.run(CI[1])
        runner.run(CI[3])
        b = runner.run(CI[1])
    with TrialRunner(sc, load_predictor("search-only")) as fresh:
        c = fresh.run(CI[1])
    for other in (b, c):
        assert other.outcome == a.outcome and other.sim_s == a.sim_s
        assert [e.name for e in other.recovery.events] == [e.name for e in a.recovery.events]
        assert np.array_equal(other.extra["final_object_position_m"], a.extra["final_object_position_m"])
    _assert_safe(a)
    assert a.outcome == "grasped"


def _success_regression(predictor_name: str, seeds: range) -> list:
    sc = load_scenario("cube_30cm_ideal")
    results = []
    with TrialRunner(sc, load_predictor(predictor_name)) as runner:
        rest = runner.rest_height_m
        for seed in seeds:
            r = runner.run(seed)
            _assert_safe(r)
            if r.outcome == "grasped":
                assert r.held_height_m > rest + 0.5 * sc.recovery.lift_height_m, f"seed {seed}: not lifted"
            else:
                assert r.reason, f"seed {seed}: asked for help without a reason"
            # Ground truth: is the true end a place the arm may go at all?
            truth = check_spot(r.true_end_xy_m, runner.kinematics, sc.table, sc.recovery, rest)
            results.append((r, truth))
    return results


@pytest.mark.slow
def test_success_rate_regression_search_only():
    """20 seeded cube_30cm trials with the release point as the prediction.

    A few cube_30cm drops end where the arm may not go even leaning (beyond about 0.9 m, or inside the base
    keep-out), where asking for help is the right outcome; the grasp rate is asserted over the trials whose true end
    is reachable, and the others must ask for help with the matching reason.
    """
    results = _success_regression("search-only", CI[:20])
    reachable = [r for r, truth in results if truth.ok]
    grasped = [r for r in reachable if r.outcome == "grasped"]
    assert len(reachable) >= 15
    assert len(grasped) / len(reachable) >= 0.90, [(r.seed, r.reason) for r in reachable if r.outcome != "grasped"]
    for r, truth in results:
        if not truth.ok:
            assert r.outcome == "asked_for_help" and r.reason in ("out_of_reach", "base_keepout", "off_table"), \
                f"seed {r.seed}: true end {truth.reason}, outcome {r.outcome} ({r.reason})"


def _model_or_skip():
    try:
        return load_predictor(None)
    except PredictorUnavailable as exc:
        pytest.skip(f"the shipped multimodal checkpoint is not there yet: {exc}")


@pytest.mark.slow
def test_success_rate_regression_multimodal():
    """The same 20 trials with the shipped multimodal model (skipped while its checkpoint is not shipped)."""
    _model_or_skip()
    results = _success_regression(None, CI[:20])
    reachable = [r for r, truth in results if truth.ok]
    assert sum(r.outcome == "grasped" for r in reachable) / len(reachable) >= 0.90
    lost = [r for r, _ in results if r.lost]
    assert sum(r.visible_at_predicted for r in lost) / max(1, len(lost)) >= 0.8


@pytest.mark.parametrize("model", ["b1", "multimodal"])
def test_a_lost_object_is_predicted_by_the_model(model):
    """The model path through `perception.predictor`: B1 needs no checkpoint; the multimodal model is skipped while
    its checkpoint is not shipped."""
    predictor = load_predictor(model) if model == "b1" else _model_or_skip()
    sc = load_scenario("cube_30cm_ideal")
    with TrialRunner(sc, predictor) as runner:
        r = runner.run(CI[0])                               # leaves the wrist view
    assert r.lost
    predict = next(e for e in r.recovery.events if e.name == "predict")
    assert predict.data["predictor"] == predictor.name and predict.data["source"] == predictor.name
    assert r.predicted_path_xy_m is not None and r.predicted_path_xy_m.shape == (135, 2)
    assert np.allclose(r.predicted_end_xy_m, predict.data["end_xy_m"])
    _assert_safe(r)
    assert r.outcome == "grasped", r.extra["message"]
