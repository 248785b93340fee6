"""The Gen3 + 2F-85 description: URDF against the user guide's DH table, PyBullet against Pinocchio, gripper stroke,
camera axis, the look-down IK and the strict yaml loader."""
from __future__ import annotations

import numpy as np
import pybullet
import pytest
from pybullet_utils.bullet_client import BulletClient

from robots.description import RobotDescriptionError, load_robot_description
from sim.arm_pose import forward_kinematics, look_down_rotation, solve_look_down_pose
from sim.errors import ReleasePoseError

DESC = load_robot_description("gen3")
FRAME_LINKS = ("end_effector_link", "tool_frame", "camera_color_frame", "grasp_frame")


def random_configurations(n: int, seed: int) -> np.ndarray:
    """(n, 7) joint angles inside the limits (continuous joints over a full turn and a bit)."""
    rng = np.random.default_rng(seed)
    lo = np.where(DESC.continuous, -1.2 * np.pi, DESC.lower_limits_rad)
    hi = np.where(DESC.continuous, 1.2 * np.pi, DESC.upper_limits_rad)
    return rng.uniform(lo, hi, size=(n, 7))


def dh_end_effector(q: np.ndarray) -> np.ndarray:
    """(4, 4) end_effector_link pose from the Gen3 user guide's classic DH table (frame 8)."""
    alpha = [np.pi] + [np.pi / 2] * 6 + [np.pi]
    d = [0.0, -0.2848, -0.0118, -0.4208, -0.0128, -0.3143, 0.0, -0.1674]
    theta = [0.0, q[0]] + [qi + np.pi for qi in q[1:]]
    T = np.eye(4)
    for al, di, th in zip(alpha, d, theta):   # classic DH: Rz(theta) Tz(d) Tx(a = 0) Rx(alpha)
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, 0.0],
                          [st, ct * ca, -ct * sa, 0.0],
                          [0.0, sa, ca, di],
                          [0.0, 0.0, 0.0, 1.0]])
    return T


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1.0) / 2.0, -1.0, 1.0)))


# ---------------------------------------------------------------------------------------- kinematics (Pinocchio)

def test_urdf_matches_user_guide_dh_table():
    pos_err, ang_err = [], []
    for q in random_configurations(300, seed=1):
        T_urdf = forward_kinematics(DESC, q, DESC.end_effector_frame)
        T_dh = dh_end_effector(q)
        pos_err.append(np.linalg.norm(T_urdf[:3, 3] - T_dh[:3, 3]))
        ang_err.append(rotation_angle(T_urdf[:3, :3], T_dh[:3, :3]))
    assert max(pos_err) < 1e-3, f"max position error {max(pos_err):.2e} m"
    assert np.degrees(max(ang_err)) < 0.1, f"max angle error {np.degrees(max(ang_err)):.3f} deg"


def test_end_effector_at_zero_configuration():
    T = forward_kinematics(DESC, np.zeros(7), DESC.end_effector_frame)
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.0249, 1.1874], atol=2e-4)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-9)   # arm straight up, flange z up


@pytest.mark.parametrize("q", [np.zeros(7), DESC.home_q, DESC.drop_seed_q, *random_configurations(20, seed=2)])
def test_camera_looks_along_the_approach_axis(q):
    T_ee = forward_kinematics(DESC, q, DESC.end_effector_frame)
    T_cam = forward_kinematics(DESC, q, DESC.camera_frame)
    np.testing.assert_allclose(T_cam[:3, 2], T_ee[:3, 2], atol=1e-12)
    # Kinova's offset: 0.05639 m along end_effector_link y, 0.00305 m behind the flange.
    np.testing.assert_allclose(T_ee[:3, :3].T @ (T_cam[:3, 3] - T_ee[:3, 3]), [0.0, 0.05639, -0.00305], atol=1e-12)


def test_tool_and_grasp_frames_on_the_approach_axis():
    q = DESC.home_q
    T_ee = forward_kinematics(DESC, q, DESC.end_effector_frame)
    for frame, depth in ((DESC.tool_frame, 0.120), (DESC.grasp_frame, 0.135)):
        T = forward_kinematics(DESC, q, frame)
        np.testing.assert_allclose(T_ee[:3, :3].T @ (T[:3, 3] - T_ee[:3, 3]), [0.0, 0.0, depth], atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], T_ee[:3, :3], atol=1e-12)


# ------------------------------------------------------------------------------------------------------ PyBullet

@pytest.fixture(scope="module")
def bullet():
    client = BulletClient(pybullet.DIRECT)
    body = client.loadURDF(str(DESC.urdf_path), useFixedBase=True)
    joints = {client.getJointInfo(body, j)[1].decode(): j for j in range(client.getNumJoints(body))}
    links = {client.getJointInfo(body, j)[12].decode(): j for j in range(client.getNumJoints(body))}
    yield client, body, joints, links
    client.disconnect()


def set_joints(bullet, q, finger_m=0.0):
    client, body, joints, _ = bullet
    for name, value in zip(DESC.arm_joint_names, q):
        client.resetJointState(body, joints[name], float(value))
    for name in DESC.finger_joint_names:
        client.resetJointState(body, joints[name], float(finger_m))


def link_pose(bullet, link: str) -> np.ndarray:
    client, body, _, links = bullet
    state = client.getLinkState(body, links[link], computeForwardKinematics=True)
    T = np.eye(4)
    T[:3, :3] = np.array(client.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    T[:3, 3] = state[4]
    return T


def test_every_link_has_its_inertial(bullet):
    client, body, _, links = bullet
    masses = {name: client.getDynamicsInfo(body, index)[0] for name, index in links.items()}
    for name in FRAME_LINKS:
        assert 0.0 < masses[name] < 1e-3, f"{name}: {masses[name]} kg"
    for name, mass in masses.items():
        assert mass != pytest.approx(1.0), f"{name} has PyBullet's default 1 kg mass (no <inertial>?)"
    assert masses["shoulder_link"] == pytest.approx(1.3773)
    assert masses["robotiq_base_link"] == pytest.approx(0.227)
    assert masses["left_finger_link"] + masses["left_pad"] == pytest.approx(0.068)
    free = BulletClient(pybullet.DIRECT)   # a fixed base reports mass 0: load free once for the base
    try:
        free_body = free.loadURDF(str(DESC.urdf_path), useFixedBase=False)
        assert free.getDynamicsInfo(free_body, -1)[0] == pytest.approx(1.697)
    finally:
        free.disconnect()


def test_pybullet_link_frames_match_pinocchio(bullet):
    worst = 0.0
    for q in [np.zeros(7), DESC.home_q, *random_configurations(30, seed=3)]:
        set_joints(bullet, q)
        for frame in (DESC.end_effector_frame, DESC.camera_frame, DESC.grasp_frame):
            T_pb, T_pin = link_pose(bullet, frame), forward_kinematics(DESC, q, frame)
            worst = max(worst, np.linalg.norm(T_pb[:3, 3] - T_pin[:3, 3]))
            assert rotation_angle(T_pb[:3, :3], T_pin[:3, :3]) < 1e-5
    assert worst < 1e-6, f"max position difference {worst:.2e} m"


def test_fingers_give_the_85_mm_stroke(bullet):
    thickness = DESC.pad_size_m[1]
    q = DESC.drop_seed_q
    gaps = {}
    for label, finger_m in (("closed", DESC.finger_closed_m), ("open", DESC.finger_open_m)):
        set_joints(bullet, q, finger_m)
        T_ee, T_left, T_right = (link_pose(bullet, n) for n in (DESC.end_effector_frame, "left_pad", "right_pad"))
        left = T_ee[:3, :3].T @ (T_left[:3, 3] - T_ee[:3, 3])
        right = T_ee[:3, :3].T @ (T_right[:3, 3] - T_ee[:3, 3])
        gaps[label] = np.linalg.norm(left - right) - thickness
        # pads close along end_effector_link x (away from the camera at +y), centred 0.135 m along z
        assert abs(left[1]) < 1e-4 and abs(right[1]) < 1e-4
        assert left[2] == pytest.approx(0.135, abs=1e-6) and right[2] == pytest.approx(0.135, abs=1e-6)
        assert left[0] > 0 > right[0]
        np.testing.assert_allclose((left + right) / 2, [0.0, 0.0, 0.135], atol=1e-6)   # grasp_frame
    assert gaps["closed"] == pytest.approx(0.0, abs=1e-6)
    assert gaps["open"] == pytest.approx(DESC.gripper_stroke_m, abs=1e-3)


def test_no_self_collision_at_home_and_drop_poses():
    """Non-adjacent links keep clear at the poses the arm holds (the bracelet / gripper gap is 2 mm by design)."""
    client = BulletClient(pybullet.DIRECT)
    try:
        body = client.loadURDF(str(DESC.urdf_path), useFixedBase=True, flags=pybullet.URDF_USE_SELF_COLLISION)
        n = client.getNumJoints(body)
        parent = {j: client.getJointInfo(body, j)[16] for j in range(n)}
        bullet = (client, body, {client.getJointInfo(body, j)[1].decode(): j for j in range(n)}, {})
        for q in (DESC.home_q, DESC.drop_seed_q):
            set_joints(bullet, q, DESC.finger_open_m)
            for a in range(-1, n):
                for b in range(a + 1, n):
                    if parent[b] == a:
                        continue
                    close = client.getClosestPoints(body, body, 1e-3, a, b)
                    assert not close, f"links {a} and {b} within 1 mm at q = {q}"
    finally:
        client.disconnect()


# ------------------------------------------------------------------------------------------------------------ IK

TABLE_TARGETS = [((0.50, 0.0, 0.315), 0.0), ((0.35, -0.2, 0.30), 0.0), ((0.60, 0.2, 0.35), 0.0), ((0.35, 0.2, 0.50), 0.0),
                 ((0.45, 0.1, 0.40), 0.7), ((0.55, -0.15, 0.35), -1.2), ((0.40, 0.0, 0.45), np.pi)]


@pytest.mark.parametrize("xyz, yaw", TABLE_TARGETS)
def test_look_down_pose_reaches_targets_over_the_table(xyz, yaw):
    q = solve_look_down_pose(DESC, xyz, yaw)
    assert DESC.within_limits(q)
    T = forward_kinematics(DESC, q, DESC.grasp_frame)
    assert np.linalg.norm(T[:3, 3] - xyz) < 1e-4
    approach_err = np.arccos(np.clip(-T[2, 2], -1.0, 1.0))
    assert approach_err < 1e-3
    assert rotation_angle(T[:3, :3], look_down_rotation(yaw)) < 1e-3


def test_look_down_pose_matches_camera_convention():
    from rig.cameras import look_down_pose
    q = solve_look_down_pose(DESC, (0.5, 0.0, 0.315), yaw_rad=0.4)
    T_cam = forward_kinematics(DESC, q, DESC.camera_frame)
    np.testing.assert_allclose(T_cam[:3, :3], look_down_pose(T_cam[:3, 3], 0.4)[:3, :3], atol=1e-4)


def test_drop_seed_is_the_stored_drop_pose():
    T = forward_kinematics(DESC, DESC.drop_seed_q, DESC.grasp_frame)
    np.testing.assert_allclose(T[:3, 3], [0.50, 0.0, 0.315], atol=1e-4)
    assert -T[2, 2] > np.cos(1e-3)
    q = solve_look_down_pose(DESC, (0.50, 0.0, 0.315), seed_q=DESC.drop_seed_q)
    assert np.max(np.abs(q - DESC.drop_seed_q)) < 1e-3


def test_unreachable_target_raises():
    with pytest.raises(ReleasePoseError, match="out of reach"):
        solve_look_down_pose(DESC, (2.0, 0.0, 0.3))
    # Within the arm's reach, but looking straight down there needs joint_6 beyond its limit.
    with pytest.raises(ReleasePoseError, match="joints beyond their limits"):
        solve_look_down_pose(DESC, (0.6, 0.0, 0.5))


# ------------------------------------------------------------------------------------------------------- loader

def test_description_fields():
    assert DESC.urdf_path.is_absolute() and DESC.urdf_path.is_file()
    assert DESC.arm_joint_names == tuple(f"joint_{i}" for i in range(1, 8))
    assert list(DESC.continuous) == [True, False, True, False, True, False, True]
    assert np.all(np.isinf(DESC.lower_limits_rad[DESC.continuous]))
    assert DESC.upper_limits_rad[1] == pytest.approx(2.24 - 0.05)
    assert DESC.within_limits(DESC.home_q)
    assert (DESC.camera_width, DESC.camera_height, DESC.camera_fx, DESC.camera_fps) == (640, 480, 653.7, 30)
    for array in (DESC.home_q, DESC.jerk_limits_rad_s3, DESC.lower_limits_rad):
        assert array.shape == (7,) and not array.flags.writeable


def test_loader_accepts_a_path():
    assert load_robot_description(DESC.urdf_path.parent.parent / "gen3.yaml").arm_joint_names == DESC.arm_joint_names


def _write_variant(tmp_path, old: str, new: str):
    text = (DESC.urdf_path.parent.parent / "gen3.yaml").read_text()
    assert old in text
    path = tmp_path / "variant.yaml"
    path.write_text(text.replace(old, new))
    return path


def test_loader_rejects_unknown_key(tmp_path):
    path = _write_variant(tmp_path, "frames:", "colour: red\nframes:")
    with pytest.raises(RobotDescriptionError, match="unknown key.*colour.*valid keys"):
        load_robot_description(path)


def test_loader_rejects_missing_key(tmp_path):
    path = _write_variant(tmp_path, "  fps: 30", "")
    with pytest.raises(RobotDescriptionError, match="camera: missing key.*fps"):
        load_robot_description(path)


def test_loader_rejects_wrong_length(tmp_path):
    path = _write_variant(tmp_path, "[1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0]", "[1.0, 1.0]")
    with pytest.raises(RobotDescriptionError, match="acceleration_limits_rad_s2: expected a list of 7"):
        load_robot_description(path)


def test_loader_rejects_missing_file(tmp_path):
    with pytest.raises(RobotDescriptionError, match="no such file.*valid names are gen3"):
        load_robot_description(tmp_path / "nope.yaml")
    with pytest.raises(RobotDescriptionError, match="'kuka'.*valid names are gen3"):
        load_robot_description("kuka")
