"""The simulated drop world: one PyBullet client with the scene, the arm and the sensors, driven step by step.

Typical use::

    with DropWorld(scenario) as world:
        world.reset(seed)                    # arm at the release pose holding the object, disturbances drawn
        world.release()                      # t = 0: the fingers snap open
        while world.time_s < 3.0:
            world.step()                     # records contacts and the object's state

The world is three parts in one client: the scene (`sim.scene.Scene`: table, floor, boards, object), the simulated arm
(`sim.arm.SimulatedArm`: joints driven by their motors within the URDF's effort and velocity limits, fingers that
hold by contact and friction) and the sensors (`sim.sensors.Sensors`: wrist and ceiling cameras that render what is
there now). `reset(seed)` reproduces a seeded drop in the same client: the physics state saved right after the
world was built (contact caches included) is restored, then the release is set up from the seed. After the release
the arm moves only by its motors (`arm.command_positions`, as the recovery stack's driver does) and `step`.

`step` runs at the 1 kHz physics rate for the whole episode, so it keeps its own work small: a step stores the raw
numbers of the object's contacts (`_ContactRecorder`) and the contact rows are computed from them when `contacts` is
read, with the arithmetic they always had; a closed-loop episode, which reads the contacts once after the drop,
does not pay for rows of the recovery that nothing reads.
"""
from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

import numpy as np

from rig.cameras import PinholeCamera
from robots.description import RobotDescription, load_robot_description
from sim.arm import SimulatedArm
from sim.arm_pose import solve_look_down_pose
from sim.bullet import client_id, connect, pb
from sim.contacts import ContactLog
from sim.scenario import Scenario
from sim.scene import ObjectState, Scene
from sim.sensors import Sensors


PAD_CLEARANCE_M = 0.005   # opening fingers collide with the object again once it is this far from them (m)


def drop_seeds(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent generators for the release disturbances and for the audio of drop `seed`."""
    ss = np.random.SeedSequence([int(seed), 0x0D20])
    release_ss, audio_ss = ss.spawn(2)
    return np.random.default_rng(release_ss), np.random.default_rng(audio_ss)


@dataclass(frozen=True)
class ReleaseDisturbance:
    """The release state drawn from the seed (world frame): initial velocities and the object's tilt/yaw offsets."""

    linear_velocity_mps: np.ndarray
    angular_velocity_rad_s: np.ndarray
    tilt_axis: np.ndarray
    tilt_rad: float
    yaw_rad: float


def sample_release_disturbance(config, rng: np.random.Generator) -> ReleaseDisturbance:
    """Draw gripper-friction disturbances from the scenario's `release` section (see ReleaseConfig)."""
    v_xy = rng.normal(0.0, config.lateral_speed_std_mps, size=2)
    psi = rng.uniform(0.0, 2.0 * np.pi)
    tumble = abs(rng.normal(config.spin_mean_rad_s, config.spin_std_rad_s))
    omega = np.array([tumble * np.cos(psi), tumble * np.sin(psi), rng.normal(0.0, config.spin_vertical_std_rad_s)])
    phi = rng.uniform(0.0, 2.0 * np.pi)
    tilt = rng.normal(0.0, np.radians(config.tilt_std_deg))
    yaw = rng.normal(0.0, np.radians(config.yaw_std_deg))
    return ReleaseDisturbance(np.array([v_xy[0], v_xy[1], 0.0]), omega, np.array([np.cos(phi), np.sin(phi), 0.0]),
                              float(tilt), float(yaw))


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """(4,) xyzw quaternion of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors: the arithmetic of `np.cross`, without its per-call overhead (~70 us)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class _ContactRecorder:
    """The object's contact rows of one drop, stored raw by `add` at each step and computed when `log` is called.

    A row's inputs are kept as float64 values in one flat buffer (about 50 per row: the object's centre and
    velocities before and after the step, the contact points' normal forces, positions and normals); `log` turns
    them into `ContactLog` rows in order, each exactly as an immediate computation would have made it.

    Args:
        time_step_s: the physics step (s): a row's impulse is its total normal force times the step.
    """

    def __init__(self, time_step_s: float):
        self.time_step_s = float(time_step_s)
        self._log = ContactLog(self.time_step_s)
        self._values = array("d")
        self._rows: list[tuple[float, str, bool, int, int]] = []   # time, surface, new contact, offset, points

    def add(self, time_s: float, surface: str, new_contact: bool, points: list, before: tuple, after: tuple) -> None:
        """Store one row: `points` PyBullet contact tuples of the object (body A) with `surface`; `before` and
        `after` the object's (position, linear velocity, angular velocity) 3-tuples around the step (m, m/s, rad/s)."""
        self._rows.append((time_s, surface, new_contact, len(self._values), len(points)))
        (b0, b1, b2), (a0, a1, a2) = before, after
        flat = [*b0, *b1, *b2, *a0, *a1, *a2]
        flat += [p[9] for p in points]
        for p in points:
            flat += p[6]
        for p in points:
            flat += p[7]
        self._values.fromlist(flat)

    def log(self) -> ContactLog:
        """The contact log, every stored row computed."""
        v, dt = self._values, self.time_step_s
        for time_s, surface, new_contact, o, n in self._rows:
            pos_before, lin_before, ang_before, pos_after, lin_after, ang_after = (
                np.array(v[o + 3 * k:o + 3 * k + 3]) for k in range(6))
            o += 18
            forces = np.array(v[o:o + n])
            pos = np.array(v[o + n:o + 4 * n]).reshape(n, 3)                       # on the surface (B)
            k = int(np.argmax(forces))
            normal = np.array(v[o + 4 * n + 3 * k:o + 4 * n + 3 * k + 3])        # from B towards the object
            p_c = (forces[:, None] * pos).sum(0) / forces.sum()
            r = p_c - pos_before
            v_pre = lin_before + _cross(ang_before, r)
            r_post = p_c - pos_after
            v_post = lin_after + _cross(ang_after, r_post)
            v_tan = v_post - np.dot(v_post, normal) * normal
            self._log.add(time_s, p_c, float(forces.sum() * dt), float(-np.dot(v_pre, normal)),
                          float(np.linalg.norm(v_tan)), surface, new_contact)
        self._rows.clear()
        del self._values[:]
        return self._log


class DropWorld:
    """One PyBullet world (one client) for drops and closed-loop episodes of one scenario.

    Args:
        scenario: the validated scenario.
        robot: a loaded RobotDescription; by default the scenario's `robot`.
        gui: open PyBullet's GUI instead of the headless DIRECT client.

    Attributes:
        scene, arm, sensors: the three parts (see the module docstring).
        client: the BulletClient. contacts: the object's contacts since the last reset (computed on reading).
        time_s, steps: simulated time since the release (s) and physics steps taken.
        seed: the seed of the last `reset` (None before). audio_rng: that seed's audio generator.
    """

    def __init__(self, scenario: Scenario, robot: RobotDescription | None = None, gui: bool = False):
        self.scenario = scenario
        self.robot = robot or load_robot_description(scenario.robot)
        self.client = connect(gui)
        self.sensors: Sensors | None = None
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        self.seed: int | None = None
        self.audio_rng: np.random.Generator | None = None
        self._reset_drop_state()

    def _reset_drop_state(self) -> None:
        """Forget the previous drop's contacts, clock and rest detection (and give the pads their collisions back
        if a drop ended while its fingers were still opening)."""
        if getattr(self, "_pads_passing", False):
            self._set_pad_collisions(True)
        self._contacts = _ContactRecorder(self.scenario.physics.time_step_s)
        self.steps = 0
        self.time_s = 0.0
        self.released = False
        self._pads_passing = False
        self._disturbance: ReleaseDisturbance | None = None
        self.release_q: np.ndarray | None = None
        self.release_camera: PinholeCamera | None = None
        self._touching: set[str] = set()
        self._rest_since_s: float | None = None
        self.rest_time_s: float | None = None
        self.hit_robot = False

    # --- construction -------------------------------------------------------------------------------------------
    def _build(self) -> None:
        c = self.client
        c.resetSimulation()
        self.scene = Scene(c, self.scenario)
        self.arm = SimulatedArm(c, self.robot)
        self.scene.add_boards_and_object()
        self.sensors = Sensors(self.scenario, self.robot, self.arm, self.scene)
        self._initial_state = c.saveState()
        self._cid = client_id(c)   # `step` runs at 1 kHz: straight to pybullet, past the BulletClient wrapper
        self._surfaces = {self.arm.body_id: "robot", self.scene.table_id: "table", self.scene.floor_id: "floor"}

    @property
    def contacts(self) -> ContactLog:
        """The object's contact rows since the last reset, one per step and touched surface (`sim.contacts`)."""
        return self._contacts.log()

    # Names the drop code, the dataset generator and the tests have always used.
    @property
    def renderer(self):
        return None if self.sensors is None else self.sensors.renderer

    @property
    def floor_id(self) -> int:
        return self.scene.floor_id

    @property
    def table_id(self) -> int:
        return self.scene.table_id

    @property
    def object_id(self) -> int:
        return self.scene.object_id

    @property
    def boards(self) -> list:
        return self.scene.boards

    @property
    def geometry(self):
        return self.scene.geometry

    @property
    def arm_id(self) -> int:
        return self.arm.body_id

    @property
    def link_index(self) -> dict[str, int]:
        return self.arm.link_index

    @property
    def joint_index(self) -> dict[str, int]:
        return self.arm.joint_index

    @property
    def arm_joints(self) -> list[int]:
        return self.arm.arm_joints

    @property
    def finger_joints(self) -> list[int]:
        return self.arm.finger_joints

    @property
    def ceiling_camera(self) -> PinholeCamera:
        return self.sensors.ceiling_camera

    @property
    def wrist_intrinsics(self):
        return self.sensors.wrist_intrinsics

    # --- arm ----------------------------------------------------------------------------------------------------
    def set_arm(self, q: np.ndarray, fingers_m: float) -> None:
        """Teleport the arm to joint angles `q` (7,) rad and both fingers to `fingers_m`, and hold them there.

        Episode set-up only (the release pose); during an episode the arm moves by its motors.
        """
        self.arm.reset_configuration(q, fingers_m)

    def hold_arm(self, q: np.ndarray, fingers_m: float) -> None:
        """Position-control the arm at `q` and the fingers at `fingers_m` with the URDF's effort and velocity
        limits (fingers: `sim.arm.DEFAULT_FINGER_FORCE_N`)."""
        self.arm.command_positions(q)
        self.arm.command_fingers(fingers_m)

    def link_pose(self, link: str) -> np.ndarray:
        """(4, 4) world pose of an arm link frame (URDF link frame or a frame added by the robot file)."""
        return self.arm.link_pose(link)

    def render(self, camera: PinholeCamera) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of the world now, object included, through `camera`."""
        return self.sensors.render(camera)

    def wrist_camera(self) -> PinholeCamera:
        """The wrist camera at the arm's current pose (camera frame: z along the optical axis)."""
        return self.sensors.wrist_camera()

    def motor_positions_m(self) -> np.ndarray:
        """(7, 3) world positions of the arm's joint axes (where motor noise comes from)."""
        return self.arm.motor_positions_m()

    # --- episode set-up and release -----------------------------------------------------------------------------
    def reset(self, seed: int) -> ReleaseDisturbance:
        """Start episode `seed` in this client: restore the state saved after the build, then `prepare_release`
        with the seed's release generator (`drop_seeds(seed)[0]`); `audio_rng` becomes the seed's audio generator.

        The same seed gives the same drop as a fresh world's (bitwise), whatever ran in this world before.
        """
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.arm.couple_fingers(False)   # the drop runs with free fingers, as in a fresh world
        self.client.restoreState(self._initial_state)
        rng_release, self.audio_rng = drop_seeds(int(seed))
        self.seed = int(seed)
        return self.prepare_release(rng_release)

    def prepare_release(self, rng: np.random.Generator) -> ReleaseDisturbance:
        """Put the arm at the release pose holding the object, and draw this drop's disturbances.

        The arm's grasp frame sits over `release.xy_m` with the camera looking down, at the height that puts the
        object's lowest point `release.height_m` above the table.
        """
        sc, geo = self.scenario, self.geometry
        self._reset_drop_state()
        dist = sample_release_disturbance(sc.release, rng)
        yaw = np.radians(sc.release.arm_yaw_deg)
        # The lowest point's depth under the centre does not depend on yaw: find the centre height first.
        depth = geo.lowest_point_below_centre_m(geo.held_rotation)
        centre = np.array([*sc.release.xy_m, sc.release.height_m + depth])
        q = solve_look_down_pose(self.robot, centre, yaw_rad=yaw, seed_q=self.robot.drop_seed_q)
        self.release_q = q
        self.arm.reset_configuration(q, self.robot.finger_closed_m + geo.grasp_width_m / 2.0)
        # Pinch frame: x along the finger axis (end_effector_link x), z up.
        R_grasp = self.link_pose(self.robot.grasp_frame)[:3, :3]
        x_axis = R_grasp[:, 0] - np.dot(R_grasp[:, 0], [0, 0, 1]) * np.array([0, 0, 1.0])
        x_axis /= np.linalg.norm(x_axis)
        R_world_pinch = np.column_stack([x_axis, _cross([0, 0, 1.0], x_axis), [0, 0, 1.0]])
        R_world_body = _axis_angle(dist.tilt_axis, dist.tilt_rad) @ _axis_angle([0, 0, 1], dist.yaw_rad) \
            @ R_world_pinch @ geo.held_rotation
        # Tilted bodies keep the same lowest-point height: lift the centre by the extra depth.
        centre_tilted = centre + np.array([0, 0, geo.lowest_point_below_centre_m(R_world_body) - depth])
        self.client.resetBasePositionAndOrientation(self.object_id, centre_tilted.tolist(),
                                                    _quat_from_matrix(R_world_body).tolist())
        self.client.resetBaseVelocity(self.object_id, [0, 0, 0], [0, 0, 0])
        self._disturbance = dist
        self.release_camera = self.wrist_camera()
        return dist

    def release(self, finger_speed_mps: float | None = None) -> None:
        """Open the fingers and give the object its release velocities. Sim time is 0 at this instant.

        By default (the `ideal` preset) the accidental drop is modelled as the fingers snapping open (their joints are
        set to open, the arm's are left where they are and keep their motor targets), as in the calibrated datasets;
        with `finger_speed_mps` (m/s per finger, `realistic`) their motors drive them open at that speed instead.
        The release disturbances were calibrated against the paper's drop statistics with the snap model: they
        already stand for what the pads do to the object as they let go. So while the fingers open at speed they do
        not collide with the object (a tumbling object would otherwise rub along the slowly receding pads a second
        time); collisions come back as soon as the object is `PAD_CLEARANCE_M` clear of every finger link (within
        a few tens of ms, as it falls out from between the pads). From here on nothing is teleported.
        """
        if self.released:
            raise RuntimeError("the object was already released")
        d = self._disturbance
        if d is None:
            raise RuntimeError("call prepare_release(rng) before release() (or it failed: see its error)")
        if finger_speed_mps is None:
            for j in self.arm.finger_joints:
                self.client.resetJointState(self.arm.body_id, j, float(self.robot.finger_open_m))
            self.arm.command_fingers(self.robot.finger_open_m)
        else:
            self._set_pad_collisions(False)
            self._pads_passing = True
            self.arm.command_fingers(self.robot.finger_open_m, max_velocity_m_s=finger_speed_mps)
        self.client.resetBaseVelocity(self.object_id, d.linear_velocity_mps.tolist(),
                                      d.angular_velocity_rad_s.tolist())
        self.released = True

    def _finger_links(self) -> list[int]:
        """The finger joints' child links and every link below them (PyBullet link index = joint index)."""
        links = set(self.arm.finger_joints)
        n = self.client.getNumJoints(self.arm.body_id)
        changed = True
        while changed:
            changed = False
            for j in range(n):
                if j not in links and self.client.getJointInfo(self.arm.body_id, j)[16] in links:
                    links.add(j)
                    changed = True
        return sorted(links)

    def _pads_clear(self) -> bool:
        """Whether the object lies at least PAD_CLEARANCE_M from every finger link."""
        return all(not self.client.getClosestPoints(self.arm.body_id, self.object_id, PAD_CLEARANCE_M, link, -1)
                   for link in self._pad_links)

    def _set_pad_collisions(self, enabled: bool) -> None:
        self._pad_links = self._finger_links()
        for link in self._pad_links:
            self.client.setCollisionFilterPair(self.arm.body_id, self.object_id, link, -1, int(enabled))

    # --- stepping -----------------------------------------------------------------------------------------------
    def object_state(self) -> ObjectState:
        """The object's pose and velocities now."""
        return self.scene.object_state()

    @property
    def at_rest(self) -> bool:
        """True once the object has stayed slower than the rest thresholds for `physics.rest_hold_s`."""
        return self.rest_time_s is not None

    def step(self) -> ObjectState:
        """Advance one fixed physics step; record the object's contacts. Returns the state after the step."""
        ph, cid, obj = self.scenario.physics, self._cid, self.scene.object_id
        before = (pb.getBasePositionAndOrientation(obj, physicsClientId=cid)[0],
                  *pb.getBaseVelocity(obj, physicsClientId=cid))
        pb.stepSimulation(physicsClientId=cid)
        if self._pads_passing and self._pads_clear():
            self._pads_passing = False
            self._set_pad_collisions(True)
        self.steps += 1
        self.time_s = self.steps * ph.time_step_s  # counted, not summed: no drift over long runs
        after = self.scene.object_state()
        by_surface: dict[str, list] = {}
        surfaces = self._surfaces
        for cp in pb.getContactPoints(bodyA=obj, physicsClientId=cid):
            surface = surfaces.get(cp[2])
            if surface is None or cp[9] <= 0.0:
                continue
            by_surface.setdefault(surface, []).append(cp)
        for surface, points in by_surface.items():
            self._contacts.add(self.time_s, surface, surface not in self._touching, points, before,
                               (after.position_m, after.linear_velocity_mps, after.angular_velocity_rad_s))
        if "robot" in by_surface:
            self.hit_robot = True
        self._touching = set(by_surface)
        if self.rest_time_s is None:   # once found, the rest time stays until the next reset
            lin_a, ang_a = after.linear_velocity_mps, after.angular_velocity_rad_s
            # sqrt(v . v) is how np.linalg.norm computes a vector's norm: the same value, without its overhead.
            slow = (math.sqrt(lin_a.dot(lin_a)) < ph.rest_speed_mps
                    and math.sqrt(ang_a.dot(ang_a)) < ph.rest_angular_speed_rad_s)
            if not slow:
                self._rest_since_s = None
            else:
                if self._rest_since_s is None:
                    self._rest_since_s = self.time_s
                if self.time_s - self._rest_since_s >= ph.rest_hold_s - 1e-12:
                    self.rest_time_s = self._rest_since_s
        return after

    def on_table(self, position_m: np.ndarray) -> bool:
        """Whether a point lies on the table: within its outline and above its underside."""
        return self.scene.on_table(position_m)

    # --- lifetime -----------------------------------------------------------------------------------------------
    def close(self) -> None:
        if self.sensors is not None:
            self.sensors.close()
            self.sensors = None
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self) -> "DropWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
