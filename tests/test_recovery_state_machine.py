"""The state machine against a fake arm (no physics): retries, the bounded search, giving up, parking.

`FakeArm` is a complete `ArmDriver` that lives in the tests only: trajectories jump to their last sample (the clock
advances by their duration), the wrist camera renders a red square where the test put the object (projected through
the camera's pose from forward kinematics), and the gripper holds or not as the test scripts it. Its motors hold the
rigid-body model's gravity torques, and a close may push the gripper up (a wedge), which the joint torques then show
as the Jacobian transpose of that force says. The recovery code runs unchanged on top (real IK, real Ruckig
planning, real envelope checks).
"""
from __future__ import annotations

import numpy as np
import pytest

from devices.arm import ArmDriver, ExecutionResult, GripperState, JointState, WristFrame
from devices.envelope import SafetyEnvelope
from recovery.drop_observation import DropObservation
from recovery.episode import recover
from recovery.events import EventLog
from recovery.moves import Kinematics, Mover
from recovery.prediction import SearchOnlyPredictor
from rig.cameras import Intrinsics, PinholeCamera, look_down_pose
from robots.description import load_robot_description
from robots.kinematics import forward_kinematics
from sim.scenario import RecoveryConfig, TableConfig

CUBE = 0.03


class FakeArm(ArmDriver):
    """A kinematic arm with a scripted gripper and a synthetic wrist camera (see the module docstring)."""

    def __init__(self, robot, object_xy, q0, grasp_results=(True,), pushes_n=(), torques=True):
        super().__init__(robot, SafetyEnvelope(robot))
        self.object_xy = np.asarray(object_xy, dtype=float)
        self.q = np.asarray(q0, dtype=float)
        self.t = 3.0
        self.grasp_results = list(grasp_results)
        self.pushes_n = list(pushes_n)          # upward force on the grasp frame after close k (N); 0 past the end
        self.torques = torques                  # False: a driver that measures no joint torques
        self.tau = np.zeros(7)
        self.closes = 0
        self.closed = False
        self.yaws_closed = []
        r = robot
        self.intr = Intrinsics(r.camera_width, r.camera_height, r.camera_fx, r.camera_fy, r.camera_cx,
                               r.camera_cy).scaled(320, 240)

    def connect(self):
        pass

    def disconnect(self):
        pass

    def joint_state(self):
        if not self.torques:
            return JointState(self.t, self.q, np.zeros(7))
        from devices.torque import estimator_for

        gravity = estimator_for(self.robot).model_torque_nm(self.q, np.zeros(7), np.zeros(7))
        return JointState(self.t, self.q, np.zeros(7), gravity + self.tau)

    def _execute(self, trajectory, on_state):
        self.q = np.array(trajectory.positions_rad[-1])
        self.t += trajectory.duration_s
        on_state(self.joint_state(), trajectory.duration_s)        # a teleporting arm: one state, at the end
        return ExecutionResult(True, self.joint_state(), 0.0, trajectory.duration_s)

    def wait(self, duration_s):
        self.t += duration_s

    def open_gripper(self):
        self.closed = False
        self.tau = np.zeros(7)
        return self.gripper_state()

    def close_gripper(self, force_n=None):
        import pinocchio as pin

        from robots.kinematics import arm_kinematics

        self.closed = True
        self.holding = self.grasp_results[min(self.closes, len(self.grasp_results) - 1)]
        push = self.pushes_n[self.closes] if self.closes < len(self.pushes_n) else 0.0
        kin = arm_kinematics(self.robot)
        J = pin.computeFrameJacobian(kin.model, kin.data, kin.to_pin(self.q, self.robot.finger_open_m),
                                     kin.frame_id(self.robot.grasp_frame),
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, kin.v_index]
        self.tau = -J.T @ np.array([0.0, 0.0, push, 0.0, 0.0, 0.0])   # at rest: tau = g(q) - J^T w
        self.yaws_closed.append(Kinematics(self.robot, self.envelope).grasp_yaw(self.q))
        self.closes += 1
        return self.gripper_state()

    def gripper_state(self):
        if not self.closed:
            return GripperState(2 * self.robot.finger_open_m, False)
        return GripperState(CUBE if self.holding else 0.0, bool(self.holding))

    def wrist_frame(self):
        import cv2

        cam = PinholeCamera(self.intr, forward_kinematics(self.robot, self.q, self.robot.camera_frame))
        img = np.full((240, 320, 3), 150, np.uint8)
        h = CUBE / 2
        corners = self.object_xy + np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
        uv = cam.project(np.column_stack([corners, np.full(4, CUBE)]))
        if np.all(np.isfinite(uv)):
            cv2.fillConvexPoly(img, np.round(uv).astype(np.int32), (204, 13, 13))
        return WristFrame(self.t, img, cam)


@pytest.fixture(scope="module")
def gen3():
    return load_robot_description("gen3")


def _release_q(robot):
    from recovery.ik import solve_view_pose

    return solve_view_pose(robot, [0.5, 0.0], 0.45, current_q=robot.drop_seed_q).q


def _episode(robot, object_xy, grasp_results=(True,), config=RecoveryConfig(), **arm_options):
    arm = FakeArm(robot, object_xy, _release_q(robot), grasp_results, **arm_options)
    cam = PinholeCamera(arm.intr, look_down_pose([0.5, 0.0, 0.45]))
    from perception.data.observation import Calibration

    obs = DropObservation(np.full((90, 2), np.nan), np.arange(90) / 30.0, None, 48000, None, True, None, None,
                          Calibration(cam, object_rest_height_m=CUBE / 2), np.array([0.5, 0.0]))
    log = EventLog()
    out = recover(arm, SearchOnlyPredictor(), obs, TableConfig(), config, Kinematics(robot, arm.envelope),
                  Mover(arm), log)
    return arm, out, log


def _q_near(robot, q, target):
    d = np.asarray(q) - target
    d = np.where(robot.continuous, (d + np.pi) % (2 * np.pi) - np.pi, d)
    return np.abs(d).max() < 1e-6


def test_grasp_at_the_first_look(gen3):
    arm, out, log = _episode(gen3, [0.53, 0.04])
    assert out.outcome == "grasped" and out.visible_at_predicted and out.grasp_attempts == 1
    assert np.linalg.norm(out.grasp.xyz_m[:2] - [0.53, 0.04]) < 2e-3         # centred on the true position
    names = log.names()
    assert names[:5] == ["drop", "predict", "plan", "move", "look"] and names[-2:] == ["verify", "done"]
    moves = [e.data["purpose"] for e in log.events if e.name == "move"]
    assert moves[-3:] == ["pre_grasp", "descend", "lift"]


def test_one_failed_grasp_is_retried(gen3):
    arm, out, log = _episode(gen3, [0.45, -0.05], grasp_results=(False, True))
    assert out.outcome == "grasped" and out.grasp_attempts == 2 and arm.closes == 2
    failed = [e for e in log.events if e.name == "grasp" and e.data.get("phase") == "failed"]
    assert len(failed) == 1
    assert any(e.name == "look" and e.data["purpose"] == "after_failed_grasp" for e in log.events)


def test_two_failed_grasps_ask_for_help_and_park(gen3):
    arm, out, log = _episode(gen3, [0.45, -0.05], grasp_results=(False, False))
    assert (out.outcome, out.reason) == ("asked_for_help", "grasp_failed") and arm.closes == 2
    assert np.linalg.norm(out.location_xy_m - [0.45, -0.05]) < 2e-3
    assert log.names()[-4:] == ["ask_for_help", "move", "park", "done"]
    assert _q_near(gen3, arm.q, gen3.home_q)


def _turn_deg(a, b):
    """|a - b| modulo 180 deg (the gripper is symmetric), in [0, 90]."""
    d = abs(np.degrees(a - b)) % 180.0
    return min(d, 180.0 - d)


def test_a_wedge_is_let_go_and_grasped_along_the_other_edge(gen3):
    """A close that pushes the gripper up by 30 N (more than a quarter of the 40 N grip) is not lifted: the fingers
    open, the arm goes back up and closes again turned by 90 degrees, and that grasp is lifted."""
    arm, out, log = _episode(gen3, [0.45, -0.05], pushes_n=(30.0, 0.5))
    assert out.outcome == "grasped" and out.grasp_attempts == 1 and arm.closes == 2
    closed = [e.data for e in log.events if e.name == "grasp" and e.data.get("phase") == "closed"]
    assert [round(c["push_n"], 6) for c in closed] == [30.0, 0.5]          # the fake's forces, recovered
    wedge = [e.data for e in log.events if e.name == "grasp" and e.data.get("phase") == "wedge"]
    assert len(wedge) == 1 and wedge[0]["limit_n"] == pytest.approx(10.0)
    assert abs(_turn_deg(arm.yaws_closed[0], arm.yaws_closed[1]) - 90.0) < 1.0
    moves = [e.data["purpose"] for e in log.events if e.name == "move"]
    assert moves.count("lift") == 1
    first_close = moves.index("descend")
    assert moves[first_close + 1:first_close + 4] == ["retreat", "pre_grasp", "descend"]
    assert _turn_deg(out.grasp.yaw_rad, arm.yaws_closed[1]) < 1.0          # the grasp reported is the second


def test_a_wedge_along_both_edges_is_never_lifted(gen3):
    arm, out, log = _episode(gen3, [0.45, -0.05], pushes_n=(30.0,) * 8)
    assert (out.outcome, out.reason) == ("asked_for_help", "grasp_failed")
    assert arm.closes == 4                                   # two attempts, each along both edge directions
    moves = [e.data["purpose"] for e in log.events if e.name == "move"]
    assert "lift" not in moves
    assert "wedge" in out.message and "both edge directions" in out.message
    assert _q_near(gen3, arm.q, gen3.home_q)


def test_a_push_just_under_the_limit_is_lifted_and_no_torques_means_no_wedge_check(gen3):
    arm, out, log = _episode(gen3, [0.45, -0.05], pushes_n=(9.9,))
    assert out.outcome == "grasped" and arm.closes == 1
    arm, out, log = _episode(gen3, [0.45, -0.05], pushes_n=(30.0,), torques=False)
    assert out.outcome == "grasped" and arm.closes == 1
    closed = [e.data for e in log.events if e.name == "grasp" and e.data.get("phase") == "closed"]
    assert closed[0]["push_n"] is None


def test_the_search_finds_an_object_off_the_first_view(gen3):
    arm, out, log = _episode(gen3, [0.30, 0.05])              # 20 cm from the release point: not in the first view
    assert out.outcome == "grasped" and not out.visible_at_predicted
    looks = [e for e in log.events if e.name == "look"]
    assert not looks[0].data["seen"] and looks[0].data["purpose"] == "first_look"
    assert any(e.data["seen"] for e in looks[1:3])            # the higher look or the first ring look
    assert np.linalg.norm(out.grasp.xyz_m[:2] - [0.30, 0.05]) < 2e-3


def test_an_object_beyond_the_search_is_not_found_after_a_bounded_search(gen3):
    cfg = RecoveryConfig()
    arm, out, log = _episode(gen3, [0.45, 0.45], config=cfg)   # on the table, 0.45 m from the release point
    assert (out.outcome, out.reason) == ("asked_for_help", "not_found")
    assert out.looks <= 2 + cfg.search_ring_points
    assert log.names()[-4:] == ["ask_for_help", "move", "park", "done"] and arm.closes == 0
