"""Recovery IK against forward kinematics: view and grasp poses over many seeded random targets, typed failures."""
import numpy as np
import pytest

from recovery.errors import IKFailed
from recovery.ik import solve_grasp_pose, solve_view_pose
from robots.description import load_robot_description
from robots.kinematics import (forward_kinematics, look_down_camera_rotation, rotation_angle_rad,
                               top_down_grasp_rotation)

ROBOTS = ["gen3", "panda"]
# Reachable regions (m, world frame): annulus radius (free yaw; any given yaw), camera height above the table,
# grasp-frame height. Near the outer edge only some yaws reach (a 300-seed search confirms the misses there).
REGION = {"gen3": dict(radius=(0.30, 0.70), radius_any_yaw=(0.30, 0.60), view_h=(0.20, 0.50), grasp_z=(0.03, 0.30)),
          "panda": dict(radius=(0.30, 0.65), radius_any_yaw=(0.30, 0.55), view_h=(0.20, 0.50),
                        grasp_z=(0.03, 0.30))}
POS_TOL_M = 1e-3
ANG_TOL_RAD = np.radians(0.5)


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    return load_robot_description(request.param)


def _random_xy(rng, radius):
    r, th = rng.uniform(*radius), rng.uniform(-np.pi, np.pi)
    return np.array([r * np.cos(th), r * np.sin(th)])


def _check_limits(robot, q):
    assert robot.within_limits(q, tol_rad=1e-9)


def test_view_pose_matches_forward_kinematics_over_200_random_targets(robot):
    rng = np.random.default_rng(7)
    reg = REGION[robot.name]
    worst_pos = worst_ang = 0.0
    current = robot.drop_seed_q
    refused = 0
    for i in range(200):
        yaw = None if i % 2 == 0 else rng.uniform(-np.pi, np.pi)
        xy = _random_xy(rng, reg["radius"] if yaw is None else reg["radius_any_yaw"])
        h = rng.uniform(*reg["view_h"])
        try:
            sol = solve_view_pose(robot, xy, h, yaw_rad=yaw, current_q=current)
        except IKFailed as exc:
            # The envelope's self-collision check refuses a pose whose every IK answer folds the arm onto itself
            # (the Panda, low behind its base: link 5 on link 2, in contact on the meshes).
            assert "self_collision" in str(exc), str(exc)
            refused += 1
            continue
        T = forward_kinematics(robot, sol.q, robot.camera_frame)     # independent FK, not the solver's own pose
        want_yaw = sol.yaw_rad if yaw is None else yaw
        worst_pos = max(worst_pos, np.linalg.norm(T[:3, 3] - [xy[0], xy[1], h]))
        worst_ang = max(worst_ang, rotation_angle_rad(T[:3, :3], look_down_camera_rotation(want_yaw)))
        assert np.allclose(sol.T_world_frame, T, atol=1e-9)
        _check_limits(robot, sol.q)
        # Continuous joints unwrapped near the current configuration.
        c = robot.continuous
        assert np.all(np.abs(sol.q[c] - current[c]) <= np.pi + 1e-9)
        if i % 10 == 0:
            current = sol.q
    assert refused <= 2
    assert worst_pos < POS_TOL_M and worst_ang < ANG_TOL_RAD, (worst_pos, np.degrees(worst_ang))


def test_grasp_pose_matches_forward_kinematics_over_200_random_targets(robot):
    rng = np.random.default_rng(11)
    reg = REGION[robot.name]
    worst_pos = worst_ang = 0.0
    for i in range(200):
        xy, z = _random_xy(rng, reg["radius_any_yaw"]), rng.uniform(*reg["grasp_z"])
        yaw = rng.uniform(-np.pi / 2, np.pi / 2)
        sol = solve_grasp_pose(robot, [xy[0], xy[1], z], yaw_rad=yaw, current_q=robot.drop_seed_q)
        T = forward_kinematics(robot, sol.q, robot.grasp_frame)
        worst_pos = max(worst_pos, np.linalg.norm(T[:3, 3] - [xy[0], xy[1], z]))
        # The gripper is symmetric: yaw and yaw + pi are the same grasp.
        worst_ang = max(worst_ang, min(rotation_angle_rad(T[:3, :3], top_down_grasp_rotation(yaw + k * np.pi))
                                       for k in (0, 1)))
        _check_limits(robot, sol.q)
    assert worst_pos < POS_TOL_M and worst_ang < ANG_TOL_RAD, (worst_pos, np.degrees(worst_ang))


def _tilted_expectation(xy, tilt):
    """Independent geometry of a leaned look: optical axis (3,) from above and nearer the base towards the point."""
    u = np.array([xy[0], xy[1]]) / np.hypot(*xy)
    return np.array([np.sin(tilt) * u[0], np.sin(tilt) * u[1], -np.cos(tilt)])


def test_tilted_view_and_grasp_poses_match_forward_kinematics_beyond_the_top_down_reach():
    """Gen3 spots 0.74-0.88 m out (beyond its 0.70 m top-down reach) at 30-60 deg leans: FK of the answer within
    1 mm / 0.5 deg of the intended pose, the lean pointing away from the base, the grasp's closing axis level."""
    robot = load_robot_description("gen3")
    rng = np.random.default_rng(5)
    worst_pos = worst_ang = 0.0
    solved = 0
    for i in range(60):
        tilt = np.radians(rng.choice([30.0, 45.0, 60.0]))
        xy = _random_xy(rng, (0.74, 0.88))
        h = 0.30
        axis = _tilted_expectation(xy, tilt)
        try:
            view = solve_view_pose(robot, xy, h, current_q=robot.drop_seed_q, tilt_rad=tilt)
        except IKFailed:
            continue
        T = forward_kinematics(robot, view.q, robot.camera_frame)
        worst_pos = max(worst_pos, np.linalg.norm(T[:3, 3] - (np.array([xy[0], xy[1], 0.0]) - h * axis)))
        worst_ang = max(worst_ang, np.arccos(np.clip(T[:3, 2] @ axis, -1, 1)))
        # The table point lies on the optical axis, the view height away.
        assert np.linalg.norm(np.cross(T[:3, 2], np.array([xy[0], xy[1], 0.0]) - T[:3, 3])) < 1e-3
        _check_limits(robot, view.q)
        yaw = float(np.arctan2(xy[1], xy[0]) + np.pi / 2 + rng.uniform(-0.4, 0.4))
        z = 0.03
        try:
            grasp = solve_grasp_pose(robot, [xy[0], xy[1], z], yaw_rad=yaw, current_q=view.q, tilt_rad=tilt)
        except IKFailed:
            continue
        G = forward_kinematics(robot, grasp.q, robot.grasp_frame)
        worst_pos = max(worst_pos, np.linalg.norm(G[:3, 3] - [xy[0], xy[1], z]))
        closing = G[:3, 0]
        assert abs(closing[2]) < 1e-3                                   # level: the pads close on vertical faces
        assert abs(abs(closing[:2] @ [np.cos(yaw), np.sin(yaw)]) - 1.0) < 1e-4
        lean = np.degrees(np.arccos(np.clip(-G[2, 2], -1, 1)))
        worst_ang = max(worst_ang, np.radians(abs(lean - np.degrees(tilt))))
        assert G[:2, 2] @ xy > 0.0                                      # leaning away from the base
        _check_limits(robot, grasp.q)
        solved += 1
    assert solved >= 40
    assert worst_pos < POS_TOL_M and worst_ang < ANG_TOL_RAD, (worst_pos, np.degrees(worst_ang))


def test_a_spot_beyond_the_top_down_reach_needs_a_lean():
    robot = load_robot_description("gen3")
    xy = [0.80, 0.10]
    with pytest.raises(IKFailed, match="out_of_reach"):
        solve_grasp_pose(robot, [xy[0], xy[1], 0.03], current_q=robot.drop_seed_q)
    sol = solve_grasp_pose(robot, [xy[0], xy[1], 0.03], current_q=robot.drop_seed_q, tilt_rad=np.radians(45))
    assert np.linalg.norm(forward_kinematics(robot, sol.q, robot.grasp_frame)[:3, 3] - [*xy, 0.03]) < POS_TOL_M
    with pytest.raises(IKFailed, match="invalid_target"):
        solve_view_pose(robot, xy, 0.3, tilt_rad=np.radians(95))


def test_free_yaw_prefers_the_current_yaw(robot):
    xy, h = np.array([0.45, 0.1]), 0.3
    first = solve_view_pose(robot, xy, h, yaw_rad=0.6, current_q=robot.drop_seed_q)
    again = solve_view_pose(robot, xy + [0.02, 0.0], h, current_q=first.q)
    assert abs((again.yaw_rad - 0.6 + np.pi) % (2 * np.pi) - np.pi) < 1e-3


def test_unreachable_targets_raise_with_the_right_reason(robot):
    with pytest.raises(IKFailed) as far:
        solve_view_pose(robot, [1.6, 0.0], 0.3)
    assert far.value.reason == "out_of_reach" and "1.6" in str(far.value)
    # Inside the reach sphere of the camera frame, but not looking down from there: the wrist centre would sit above
    # the camera (Gen3 0.17 m, Panda 0.15 m) and farther from the shoulder than the upper arm and forearm reach.
    high_xyz = {"gen3": (0.75, 0.55), "panda": (0.85, 0.55)}[robot.name]
    with pytest.raises(IKFailed) as high:
        solve_view_pose(robot, [high_xyz[0], 0.0], high_xyz[1])
    assert high.value.reason == "out_of_reach"
    with pytest.raises(IKFailed) as nan:
        solve_grasp_pose(robot, [np.nan, 0.0, 0.1])
    assert nan.value.reason == "invalid_target"
    with pytest.raises(IKFailed) as below:
        solve_view_pose(robot, [0.5, 0.0], -0.1)
    assert below.value.reason == "invalid_target"


def test_a_grasp_into_the_table_is_refused_by_the_keep_out(robot):
    with pytest.raises(IKFailed) as low:
        solve_grasp_pose(robot, [0.5, 0.0, 0.002], yaw_rad=0.0)     # pads would reach below the table top
    assert low.value.reason == "keep_out"


def test_joint_limits_reason_when_only_configurations_beyond_the_limits_reach():
    """A robot file whose joint_2 range is shrunk around its drop seed cannot lean out far enough."""
    import dataclasses

    gen3 = load_robot_description("gen3")
    lo, hi = gen3.lower_limits_rad.copy(), gen3.upper_limits_rad.copy()
    lo[1], hi[1] = -0.2, 0.2
    narrow = dataclasses.replace(gen3, lower_limits_rad=lo, upper_limits_rad=hi,
                                 drop_seed_q=np.array([0, 0, np.pi, -1.8, 0, 1.2, 0.0]),
                                 home_q=np.array([0, 0, np.pi, -1.8, 0, 1.2, 0.0]))
    with pytest.raises(IKFailed) as exc:
        solve_view_pose(narrow, [0.65, 0.0], 0.25)
    assert exc.value.reason == "joint_limits"
    assert "beyond the limits" in str(exc.value)
