"""The PyBullet drop world against physics and geometry: release pose, impulses, rendering, reproducibility."""
import dataclasses

import numpy as np
import pybullet as pb
import pytest

from sim.drop import simulate_drop
from sim.objects import cube_geometry, prism_geometry
from sim.rendering import render
from sim.scenario import load_scenario
from sim.world import drop_seeds
from sim.world import DropWorld


@pytest.fixture(scope="module")
def cube():
    return load_scenario("cube_30cm_ideal")


def _still_release(sc):
    """The scenario with every release disturbance switched off: a flat, spin-free drop."""
    rel = dataclasses.replace(sc.release, lateral_speed_std_mps=0.0, spin_mean_rad_s=0.0, spin_std_rad_s=0.0,
                              spin_vertical_std_rad_s=0.0, tilt_std_deg=0.0, yaw_std_deg=0.0)
    return sc.replace(release=rel)


@pytest.mark.parametrize("name", ["cube_30cm_ideal", "cube_35cm_ideal", "prism_30cm_ideal"])
def test_release_pose_holds_the_object_at_the_scenario_height_with_the_camera_looking_down(name):
    sc = load_scenario(name)
    with DropWorld(_still_release(sc)) as world:
        world.prepare_release(np.random.default_rng(0))
        verts = world.geometry.vertices_m
        st = world.object_state()
        R = np.asarray(pb.getMatrixFromQuaternion(st.quaternion_xyzw)).reshape(3, 3)
        lowest = (verts @ R.T + st.position_m)[:, 2].min()
        assert lowest == pytest.approx(sc.release.height_m, abs=1e-6)
        assert st.position_m[:2] == pytest.approx(sc.release.xy_m, abs=1e-4)
        cam = world.wrist_camera()
        assert cam.T_world_cam[:3, 2] == pytest.approx([0, 0, -1], abs=1e-3)   # optical axis straight down
        # The held object is in the gripper: grasp frame at the object's centre.
        grasp = world.link_pose(world.robot.grasp_frame)[:3, 3]
        assert np.linalg.norm(grasp - st.position_m) < 1e-3


@pytest.mark.parametrize("name", ["cube_30cm_ideal", "cube_35cm_ideal"])
def test_first_impact_impulse_matches_m_1_plus_e_v(name):
    cube = load_scenario(name)
    sc = _still_release(cube)
    rec = simulate_drop(sc, seed=0, cameras=(), audio=False)
    first = rec.first_impact
    v = np.sqrt(2 * sc.physics.gravity_mps2 * sc.release.height_m)     # free fall from the release height
    e = sc.object.restitution * sc.table.restitution                    # Bullet multiplies the pair's values
    expected = sc.object.mass_kg * (1 + e) * v
    assert first.surface == "table"
    assert first.approach_speed_mps == pytest.approx(v, rel=0.02)
    assert first.impulse_Ns == pytest.approx(expected, rel=0.10)
    # A tumbling corner landing transfers less than a flat one, never more.
    tumbling = simulate_drop(cube, seed=0, cameras=(), audio=False).first_impact
    assert 0.0 < tumbling.impulse_Ns <= expected * 1.1


def test_a_seeded_drop_is_bitwise_reproducible(cube):
    a = simulate_drop(cube, seed=3)
    b = simulate_drop(cube, seed=3)
    assert np.array_equal(a.position_m, b.position_m)
    assert np.array_equal(a.quaternion_xyzw, b.quaternion_xyzw)
    assert np.array_equal(a.wrist_frames, b.wrist_frames)
    assert np.array_equal(a.ceiling_frames, b.ceiling_frames)
    assert np.array_equal(a.audio.samples, b.audio.samples)
    assert a.audio.start_time_s == b.audio.start_time_s
    ca, cb = a.contacts.arrays(), b.contacts.arrays()
    for key in ca:
        assert np.array_equal(ca[key], cb[key]), key
    c = simulate_drop(cube, seed=4, cameras=(), audio=False)
    assert not np.array_equal(a.position_m[-1], c.position_m[-1])


def test_drop_records_frames_at_the_camera_rate_and_comes_to_rest(cube):
    rec = simulate_drop(cube, seed=1)
    n = int(round(cube.physics.duration_s * cube.wrist_camera.fps))
    assert rec.wrist_frames.shape == (n, cube.wrist_camera.height, cube.wrist_camera.width, 3)
    assert rec.ceiling_frames.shape == (n, cube.ceiling_camera.height, cube.ceiling_camera.width, 3)
    assert np.allclose(np.diff(rec.frame_times_s), 1 / cube.wrist_camera.fps, atol=cube.physics.time_step_s)
    assert rec.rest_time_s is not None and rec.rest_time_s < 3.0
    assert rec.position_m[-1, 2] == pytest.approx(cube.object.size_m / 2, abs=2e-3)   # resting on a face
    assert not rec.left_table
    assert rec.audio.samples.shape == (7, int(cube.audio.duration_s * cube.audio.sample_rate_hz))


def _eager_rows(world, before, after):
    """The contact rows of the step just taken, computed at once from PyBullet's contact points as `DropWorld.step`
    first did: (t, p_c (3,), impulse, approach speed, slip speed, surface) per touched surface."""
    surfaces = {world.arm_id: "robot", world.table_id: "table", world.floor_id: "floor"}
    by_surface = {}
    for cp in world.client.getContactPoints(bodyA=world.object_id):
        if surfaces.get(cp[2]) is not None and cp[9] > 0.0:
            by_surface.setdefault(surfaces[cp[2]], []).append(cp)
    rows = []
    for surface, points in by_surface.items():
        forces = np.array([p[9] for p in points])
        pos = np.array([p[6] for p in points])
        normal = np.array(points[int(np.argmax(forces))][7])
        p_c = (forces[:, None] * pos).sum(0) / forces.sum()
        v_pre = before.linear_velocity_mps + np.cross(before.angular_velocity_rad_s, p_c - before.position_m)
        v_post = after.linear_velocity_mps + np.cross(after.angular_velocity_rad_s, p_c - after.position_m)
        v_tan = v_post - np.dot(v_post, normal) * normal
        rows.append((world.time_s, p_c, float(forces.sum() * world.scenario.physics.time_step_s),
                     float(-np.dot(v_pre, normal)), float(np.linalg.norm(v_tan)), surface))
    return rows


def test_contact_rows_computed_on_reading_equal_rows_computed_at_each_step(cube):
    """The world stores each step's contact numbers and computes the rows when `contacts` is read: the rows are
    those an immediate computation gives, bit for bit, however often the log is read."""
    with DropWorld(cube) as world:
        world.reset(0)
        world.release()
        eager = []
        for n in range(1200):
            before = world.object_state()
            after = world.step()
            eager += _eager_rows(world, before, after)
            if n == 500:
                assert len(world.contacts) == len(eager)         # a read in the middle computes what is there
        log = world.contacts.arrays()
    assert len(eager) == len(log["t_s"]) > 100 and {"table"} <= set(log["surface"])
    for k, (t, p_c, impulse, approach, slip, surface) in enumerate(eager):
        assert log["t_s"][k] == t and np.array_equal(log["position_m"][k], p_c) and log["surface"][k] == surface
        assert log["normal_impulse_Ns"][k] == impulse and log["approach_speed_mps"][k] == approach
        assert log["slip_speed_mps"][k] == slip


def test_composited_frames_equal_a_full_render(cube):
    """The cached-background + object overlay equals rendering the whole scene with the object in it."""
    with DropWorld(cube) as world:
        world.prepare_release(drop_seeds(5)[0])    # seed 5 bounces away from the arm, into the ceiling's view
        world.release()
        cams = [world.release_camera, world.ceiling_camera]

        def red(img):
            return (img[..., 0] > 120) & (img[..., 1] < 60)

        # Step until the object is in both views (the gripper hides it from the ceiling camera at first).
        for _ in range(1500):
            world.step()
            composed = [world.render(c) for c in cams]
            if all(red(img).sum() > 5 for img in composed):
                break
        st = world.object_state()
        vis = world.client.createVisualShape(pb.GEOM_MESH, vertices=world.geometry.vertices_m.tolist(),
                                             indices=world.geometry.triangles.reshape(-1).tolist(),
                                             rgbaColor=list(cube.object.color_rgba), specularColor=[0.1, 0.1, 0.1])
        world.client.createMultiBody(0, -1, vis, basePosition=st.position_m.tolist(),
                                     baseOrientation=st.quaternion_xyzw.tolist())
        for cam, img in zip(cams, composed):
            full = render(cam, world.client)
            assert red(full).sum() > 5             # the object is in view
            differ = np.any(full != img, axis=2)
            assert differ.sum() <= 0.002 * differ.size


def test_prism_mass_properties_against_monte_carlo():
    g = prism_geometry(0.03, 680.0)
    assert g.mass_kg == pytest.approx(680.0 * 0.03 ** 3 / 2)
    rng = np.random.default_rng(0)
    from scipy.spatial import Delaunay

    pts = rng.uniform(-0.03, 0.03, size=(600_000, 3))
    inside = pts[Delaunay(g.vertices_m).find_simplex(pts) >= 0]
    assert np.abs(inside.mean(axis=0)).max() < 2e-4       # body origin at the centre of mass
    mc = g.mass_kg * np.array([np.mean(inside[:, 1] ** 2 + inside[:, 2] ** 2),
                               np.mean(inside[:, 0] ** 2 + inside[:, 2] ** 2),
                               np.mean(inside[:, 0] ** 2 + inside[:, 1] ** 2)])
    assert g.inertia_diag_kg_m2 == pytest.approx(mc, rel=0.02)
    # Principal axes: the product of inertia vanishes (to Monte Carlo noise) next to the moments.
    assert abs(np.mean(inside[:, 0] * inside[:, 1])) < 0.01 * np.mean(inside[:, 0] ** 2 + inside[:, 1] ** 2)
    c = cube_geometry(0.03, 680.0)
    assert c.inertia_diag_kg_m2 == pytest.approx(np.full(3, c.mass_kg * 0.03 ** 2 / 6))


def test_prism_is_held_with_a_flat_face_down_and_its_end_faces_against_the_pads():
    g = prism_geometry(0.03, 680.0)
    v = g.vertices_m @ g.held_rotation.T
    z = v[:, 2]
    assert np.sum(np.isclose(z, z.min(), atol=1e-9)) == 4          # a rectangular face rests flat
    x = v[:, 0]
    assert x.max() - x.min() == pytest.approx(g.grasp_width_m)     # pinched across the end faces
    assert np.sum(np.isclose(x, x.max(), atol=1e-9)) == 3


def test_a_drop_does_not_depend_on_the_number_of_blas_threads(tmp_path):
    """Seeds must reproduce across machines: BLAS reductions that split by thread count would change the audio."""
    import os
    import subprocess
    import sys

    script = ("import hashlib; from sim.drop import simulate_drop; from sim.scenario import load_scenario; "
              "r = simulate_drop(load_scenario('cube_30cm_ideal'), 3, cameras=()); "
              "print('HASH', hashlib.sha256(r.audio.samples.tobytes() + r.position_m.tobytes()).hexdigest())")
    hashes = []
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads,
               "MKL_NUM_THREADS": threads}
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr
        hashes.append([ln for ln in out.stdout.splitlines() if ln.startswith("HASH")][0])
    assert hashes[0] == hashes[1]


def test_an_object_dropped_at_the_table_edge_falls_to_the_floor_and_is_flagged():
    from sim.scenario import scenario_from_dict

    d = load_scenario("cube_30cm_ideal").to_dict()
    # Move the table so that its +y edge runs 1 mm beside the drop point.
    d["table"]["center_xy_m"] = [0.45, -0.499]
    d["audio"]["impact"]["table"]["centre_xy_m"] = [0.45, -0.499]
    rec = simulate_drop(scenario_from_dict(d), seed=0, cameras=(), audio=False)
    assert rec.left_table
    assert rec.end_position_m[2] == pytest.approx(-0.75 + 0.015, abs=3e-3)   # resting on the floor
    assert "floor" in {i.surface for i in rec.contacts.impacts()}
    kept = simulate_drop(load_scenario("cube_30cm_ideal"), seed=0, cameras=(), audio=False)
    assert not kept.left_table


def test_release_needs_a_successful_prepare_release():
    from sim.errors import ReleasePoseError

    far = load_scenario("cube_30cm_ideal")
    far = far.replace(release=dataclasses.replace(far.release, xy_m=(1.1, 0.0)))   # on the table, out of reach
    with DropWorld(far) as world:
        with pytest.raises(RuntimeError, match="prepare_release"):
            world.release()
        with pytest.raises(ReleasePoseError, match="out of reach"):
            world.prepare_release(np.random.default_rng(0))
        with pytest.raises(RuntimeError, match="prepare_release"):
            world.release()


def test_reset_reproduces_a_fresh_worlds_drop_in_the_same_client(cube):
    """reset(seed) restores the saved physics state: the drop equals a fresh world's bitwise, even after the arm
    has moved by its motors and another seed ran."""
    reference = simulate_drop(cube, seed=4, cameras=(), audio=False)

    def drop(world, seed):
        world.reset(seed)
        world.release()
        pos = [world.object_state().position_m]
        for _ in range(len(reference.t_s) - 1):
            if not world.at_rest:                 # as sim.drop does: no steps once the object is at rest
                world.step()
            pos.append(world.object_state().position_m)
        return np.array(pos)

    with DropWorld(cube) as world:
        client = world.client
        assert np.array_equal(drop(world, 4), reference.position_m)
        world.arm.command_positions(world.robot.home_q)
        for _ in range(500):
            world.step()
        drop(world, 7)
        assert np.array_equal(drop(world, 4), reference.position_m)
        assert world.client is client and world.seed == 4
    with pytest.raises(ValueError, match="non-negative integer"):
        DropWorld(cube).reset(-1)


def _moving_arm_world(cube):
    world = DropWorld(cube)
    world.reset(5)
    world.release()
    for _ in range(600):               # the cube lands and bounces away from the gripper
        world.step()
    target = world.arm.joint_positions() + np.array([0.5, -0.25, 0.0, 0.4, 0.0, -0.4, 0.6])
    world.arm.command_positions(target)   # the motors move the arm (capped by the URDF's velocity limits)
    return world


def _full_render(world, cam):
    """The whole scene rendered directly, with the object's visual shape added to the physics client for it."""
    st = world.object_state()
    vis = world.client.createVisualShape(pb.GEOM_MESH, vertices=world.geometry.vertices_m.tolist(),
                                         indices=world.geometry.triangles.reshape(-1).tolist(),
                                         rgbaColor=list(world.scenario.object.color_rgba),
                                         specularColor=[0.1, 0.1, 0.1])
    body = world.client.createMultiBody(0, -1, vis, basePosition=st.position_m.tolist(),
                                        baseOrientation=st.quaternion_xyzw.tolist())
    try:
        return render(cam, world.client)
    finally:
        world.client.removeBody(body)


def test_composited_frames_equal_a_full_render_while_the_arm_moves(cube):
    """With the arm driven by its motors, every composited frame (cached background + object) matches a full
    render of what is there now; a background cached at an earlier arm pose is never reused."""
    world = _moving_arm_world(cube)
    try:
        first = None
        for k in range(6):
            for _ in range(60):
                world.step()
            assert np.max(np.abs(world.arm.joint_velocities())) > 0.05      # the arm is moving
            for cam in (world.ceiling_camera, world.wrist_camera()):
                composed = world.render(cam)
                again = world.render(cam)                                   # a cache hit at the same state
                assert np.array_equal(composed, again)
                full = _full_render(world, cam)
                differ = np.any(full != composed, axis=2)
                assert differ.mean() < 0.005, (k, differ.mean())
            if first is None:
                first = world.render(world.ceiling_camera)
        # The fixed ceiling camera saw the arm move: a stale cache would have kept the first image.
        assert np.any(first != world.render(world.ceiling_camera), axis=2).mean() > 0.002
        assert world.renderer.cached_backgrounds <= world.renderer.cache_size
    finally:
        world.close()


def test_background_cache_is_bounded_and_reused_when_nothing_moves(cube):
    with DropWorld(cube) as world:
        world.reset(0)
        renderer = world.renderer
        cam = world.ceiling_camera
        world.render(cam)
        n = renderer.background_renders
        world.render(cam)
        assert renderer.background_renders == n                 # same arm state: cached
        q = world.arm.joint_positions()
        for k in range(10):
            world.arm.reset_configuration(q + 0.01 * (k + 1), world.robot.finger_open_m)
            world.render(cam)
        assert renderer.background_renders == n + 10           # every new arm state re-rendered
        assert renderer.cached_backgrounds == renderer.cache_size
