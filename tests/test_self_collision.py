"""The envelope's self-collision check (Pinocchio's collision model of the URDF's collision geometry) against an
independent collision library on the same shapes: Bullet's closest points between the arm's own links."""
import numpy as np
import pybullet as pb
import pytest

from devices.arm import JointTrajectory
from devices.envelope import EnvelopeConfig, SafetyEnvelope
from devices.errors import EnvelopeViolation
from rig.seeds import block
from robots.description import load_robot_description

GEN3 = load_robot_description("gen3")
FOLDED = GEN3.home_q.copy()
FOLDED[3] = 2.3          # the elbow folded so far that the gripper comes back onto the upper arm
FOLDED[5] = 2.0


@pytest.fixture(scope="module")
def bullet_arm():
    """The Gen3 URDF alone in a DIRECT Bullet client: (client, body, link index by name, joint index by name)."""
    c = pb.connect(pb.DIRECT)
    body = pb.loadURDF(str(GEN3.urdf_path), useFixedBase=True, physicsClientId=c)
    links = {pb.getBodyInfo(body, physicsClientId=c)[0].decode(): -1}
    joints = {}
    for j in range(pb.getNumJoints(body, physicsClientId=c)):
        info = pb.getJointInfo(body, j, physicsClientId=c)
        links[info[12].decode()] = j
        joints[info[1].decode()] = j
    yield c, body, links, joints
    pb.disconnect(c)


def _bullet_distance(bullet_arm, q, pairs) -> float:
    """Least signed distance (m, < 0 = penetration) over the link pairs at q, fingers open (searched up to 1 cm)."""
    c, body, links, joints = bullet_arm
    for name, qi in zip(GEN3.arm_joint_names, q):
        pb.resetJointState(body, joints[name], float(qi), physicsClientId=c)
    for name in GEN3.finger_joint_names:
        pb.resetJointState(body, joints[name], GEN3.finger_open_m, physicsClientId=c)
    d = np.inf
    for a, b in pairs:
        for p in pb.getClosestPoints(body, body, 0.01, links[a], links[b], physicsClientId=c):
            d = min(d, p[8])
    return d


def test_only_adjacent_links_are_left_out_and_none_touch_at_home():
    env = SafetyEnvelope(GEN3)
    pairs = set(env.collision_pairs)
    links = {a for a, _ in pairs} | {b for _, b in pairs}
    assert {"base_link", "half_arm_1_link", "forearm_link", "bracelet_link", "left_pad", "right_pad"} <= links
    # Links a joint connects are not tested; links two joints apart are.
    assert ("half_arm_1_link", "shoulder_link") in env.excluded_adjacent_pairs
    assert ("base_link", "shoulder_link") in env.excluded_adjacent_pairs
    assert ("base_link", "half_arm_1_link") in pairs and ("half_arm_1_link", "bracelet_link") in pairs
    assert not pairs & set(env.excluded_adjacent_pairs)
    for q in (GEN3.home_q, GEN3.drop_seed_q, np.zeros(7)):
        assert env.self_collision(q) is None


def test_a_folded_arm_is_refused_naming_the_links_and_the_sample(bullet_arm):
    env = SafetyEnvelope(GEN3)
    assert _bullet_distance(bullet_arm, FOLDED, env.collision_pairs) < 0.0     # ground truth: it does touch
    with pytest.raises(EnvelopeViolation) as exc:
        env.check_target(FOLDED)
    assert exc.value.kind == "self_collision" and "half_arm_1_link" in exc.value.links
    # A trajectory folding the elbow step by step: refused at the first sample that touches, named by index and time.
    n = 200
    s = np.linspace(0.0, 1.0, n)[:, None]
    q = GEN3.home_q + s * (FOLDED - GEN3.home_q)
    traj = JointTrajectory(np.arange(n) * 0.05, q, np.zeros((n, 7)), np.zeros((n, 7)))
    with pytest.raises(EnvelopeViolation) as exc:
        env.check_trajectory(traj)
    k = exc.value.sample
    assert exc.value.kind == "self_collision" and 0 < k < n
    assert exc.value.time_s == pytest.approx(traj.times_s[k])
    assert f"sample {k}" in str(exc.value) and exc.value.links[0] in str(exc.value)
    assert all(env.self_collision(qk) is None for qk in q[:k])
    margin = EnvelopeConfig().self_collision_margin_m
    assert _bullet_distance(bullet_arm, q[k], env.collision_pairs) < margin + 1e-3
    assert _bullet_distance(bullet_arm, q[k - 1], env.collision_pairs) > margin - 1e-3


def test_the_verdict_agrees_with_bullet_over_seeded_configurations(bullet_arm):
    """Without margin, 'collides' must match Bullet's penetration test on every configuration whose distance is not
    within 2 mm of zero (the two libraries treat cylinders differently by less than that)."""
    env = SafetyEnvelope(GEN3, EnvelopeConfig(self_collision_margin_m=0.0))
    rng = np.random.default_rng(block("tests").start + 15)
    lo, hi = np.clip(GEN3.lower_limits_rad, -np.pi, np.pi), np.clip(GEN3.upper_limits_rad, -np.pi, np.pi)
    hits = checked = 0
    for n in range(300):
        q = rng.uniform(lo, hi)
        if n % 2:                                  # half of them near the folded arm, many touching
            q = np.clip(FOLDED + rng.uniform(-0.6, 0.6, 7), lo, hi)
        d = _bullet_distance(bullet_arm, q, env.collision_pairs)
        if abs(d) < 2e-3:
            continue
        mine = env.self_collision(q)
        assert (mine is not None) == (d < 0.0), f"configuration {n} {q.round(3).tolist()}: {mine} vs Bullet {d:.4f} m"
        checked += 1
        hits += mine is not None
    assert checked > 280 and hits >= 8


def test_switching_the_check_off_lets_the_folded_arm_through():
    SafetyEnvelope(GEN3, EnvelopeConfig(check_self_collision=False)).check_target(FOLDED)
    with pytest.raises(ValueError, match="self_collision_margin_m"):
        EnvelopeConfig(self_collision_margin_m=-0.01)
