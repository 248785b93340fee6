"""The simulated drop world: one PyBullet client with a table, the Gen3 arm, calibration boards and the object.

Typical use::

    with DropWorld(scenario) as world:
        world.prepare_release(rng)          # arm at the release pose, object held, disturbances drawn
        world.release()                      # t = 0
        while world.time_s < 3.0:
            world.step()                     # records contacts and the object's state

The world exposes the arm only through joint names and frame poses, the sensors through camera models, and the
physics through the `ContactLog`; the recovery stack talks to it through its own driver interface.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robots.description import RobotDescription, load_robot_description
from sim.arm_pose import solve_look_down_pose
from sim.bullet import connect, pb
from sim.cameras import Intrinsics, PinholeCamera, look_down_pose
from sim.contacts import ContactLog
from sim.markers import add_charuco_boards
from sim.objects import ObjectGeometry, create_body, object_geometry
from sim.rendering import CompositingRenderer
from sim.scenario import Scenario


@dataclass(frozen=True)
class ObjectState:
    """The object's rigid-body state in the world frame.

    Attributes:
        position_m: (3,) centre of mass. quaternion_xyzw: (4,) orientation.
        linear_velocity_mps: (3,). angular_velocity_rad_s: (3,).
    """

    position_m: np.ndarray
    quaternion_xyzw: np.ndarray
    linear_velocity_mps: np.ndarray
    angular_velocity_rad_s: np.ndarray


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


def _matrix_from_quat(q) -> np.ndarray:
    return np.asarray(pb.getMatrixFromQuaternion(q), dtype=float).reshape(3, 3)


class DropWorld:
    """One PyBullet world (one client) for drops of one scenario.

    Args:
        scenario: the validated scenario.
        robot: a loaded RobotDescription; by default the scenario's `robot`.
        gui: open PyBullet's GUI instead of the headless DIRECT client.
    """

    def __init__(self, scenario: Scenario, robot: RobotDescription | None = None, gui: bool = False):
        self.scenario = scenario
        self.robot = robot or load_robot_description(scenario.robot)
        self.client = connect(gui)
        self.renderer: CompositingRenderer | None = None
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        self._reset_drop_state()

    def _reset_drop_state(self) -> None:
        """Forget the previous drop's contacts, clock and rest detection."""
        self.contacts = ContactLog(self.scenario.physics.time_step_s)
        self.steps = 0
        self.time_s = 0.0
        self.released = False
        self._disturbance: ReleaseDisturbance | None = None
        self.release_q: np.ndarray | None = None
        self.release_camera: PinholeCamera | None = None
        self._touching: set[str] = set()
        self._rest_since_s: float | None = None
        self.rest_time_s: float | None = None
        self.hit_robot = False

    # --- construction -------------------------------------------------------------------------------------------
    def _build(self) -> None:
        c, sc = self.client, self.scenario
        c.resetSimulation()
        c.setGravity(0, 0, -sc.physics.gravity_mps2)
        c.setPhysicsEngineParameter(fixedTimeStep=sc.physics.time_step_s, numSubSteps=0,
                                    numSolverIterations=sc.physics.solver_iterations, deterministicOverlappingPairs=1)
        tab = sc.table
        floor_col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[4.0, 4.0, 0.05])
        floor_vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=[4.0, 4.0, 0.05], rgbaColor=[0.35, 0.35, 0.38, 1])
        self.floor_id = c.createMultiBody(0, floor_col, floor_vis, basePosition=[0, 0, -tab.height_m - 0.05])
        half = [tab.size_m[0] / 2, tab.size_m[1] / 2, tab.thickness_m / 2]
        t_col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        t_vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=list(tab.color_rgba))
        self.table_id = c.createMultiBody(0, t_col, t_vis, basePosition=[*tab.center_xy_m, -tab.thickness_m / 2])
        for body in (self.table_id, self.floor_id):
            c.changeDynamics(body, -1, lateralFriction=tab.lateral_friction, restitution=tab.restitution,
                             rollingFriction=0.0, spinningFriction=0.0)

        self.arm_id = c.loadURDF(str(self.robot.urdf_path), basePosition=[0, 0, 0], useFixedBase=True,
                                 flags=pb.URDF_USE_INERTIA_FROM_FILE)
        self.link_index = {}
        self.joint_index = {}
        for j in range(c.getNumJoints(self.arm_id)):
            info = c.getJointInfo(self.arm_id, j)
            self.joint_index[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
        self.link_index[c.getBodyInfo(self.arm_id)[0].decode()] = -1
        for link in range(-1, c.getNumJoints(self.arm_id)):
            # The arm is a hard, nearly inelastic surface: e of the pair = the object's e times this.
            c.changeDynamics(self.arm_id, link, restitution=0.5, lateralFriction=0.8)
        self.arm_joints = [self.joint_index[n] for n in self.robot.arm_joint_names]
        self.finger_joints = [self.joint_index[n] for n in self.robot.finger_joint_names]

        self.boards = add_charuco_boards(c, sc.markers) if sc.markers.enabled else []

        ob = sc.object
        self.geometry: ObjectGeometry = object_geometry(ob.shape, ob.size_m, ob.density_kg_m3)
        self.object_id = create_body(c, self.geometry, ob.lateral_friction, ob.restitution, ob.rolling_friction,
                                     ob.spinning_friction)
        self.renderer = CompositingRenderer(c, self.geometry, ob.color_rgba)
        cc = sc.ceiling_camera
        self.ceiling_camera = PinholeCamera(
            Intrinsics.from_hfov(cc.width, cc.height, np.radians(cc.hfov_deg)),
            look_down_pose(cc.position_m, np.radians(cc.yaw_deg)))
        r = self.robot
        self.wrist_intrinsics = Intrinsics(r.camera_width, r.camera_height, r.camera_fx, r.camera_fy,
                                           r.camera_cx, r.camera_cy).scaled(sc.wrist_camera.width,
                                                                            sc.wrist_camera.height)

    # --- arm ----------------------------------------------------------------------------------------------------
    def set_arm(self, q: np.ndarray, fingers_m: float) -> None:
        """Teleport the arm to joint angles `q` (7,) rad and both fingers to `fingers_m`, and hold them there."""
        c = self.client
        for j, qi in zip(self.arm_joints, q):
            c.resetJointState(self.arm_id, j, float(qi))
        for j in self.finger_joints:
            c.resetJointState(self.arm_id, j, float(fingers_m))
        self.hold_arm(q, fingers_m)
        self.renderer.scene_changed()

    def hold_arm(self, q: np.ndarray, fingers_m: float) -> None:
        """Position-control the arm at `q` and the fingers at `fingers_m`.

        The holding torques (100 N·m per joint, 50 N per finger) are well above the gravity load, so the arm stays
        put during a drop; commanded motion with the joints' own limits belongs to the recovery stack's driver.
        """
        c = self.client
        c.setJointMotorControlArray(self.arm_id, self.arm_joints, pb.POSITION_CONTROL, targetPositions=list(q),
                                    forces=[100.0] * len(q))
        c.setJointMotorControlArray(self.arm_id, self.finger_joints, pb.POSITION_CONTROL,
                                    targetPositions=[fingers_m] * len(self.finger_joints), forces=[50.0, 50.0])

    def link_pose(self, link: str) -> np.ndarray:
        """(4, 4) world pose of an arm link frame (URDF link frame)."""
        if link not in self.link_index:
            raise KeyError(f"unknown link {link!r}; links are {', '.join(sorted(self.link_index))}")
        idx = self.link_index[link]
        if idx == -1:
            pos, quat = self.client.getBasePositionAndOrientation(self.arm_id)
        else:
            st = self.client.getLinkState(self.arm_id, idx, computeForwardKinematics=True)
            pos, quat = st[4], st[5]
        T = np.eye(4)
        T[:3, :3] = _matrix_from_quat(quat)
        T[:3, 3] = pos
        return T

    def render(self, camera: PinholeCamera) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of the world, object included, through `camera`."""
        st = self.object_state()
        return self.renderer.render(camera, st.position_m, st.quaternion_xyzw)

    def wrist_camera(self) -> PinholeCamera:
        """The wrist camera at the arm's current pose (camera_color_frame: z along the optical axis)."""
        return PinholeCamera(self.wrist_intrinsics, self.link_pose(self.robot.camera_frame))

    def motor_positions_m(self) -> np.ndarray:
        """(7, 3) world positions of the arm's joint axes (where motor noise comes from)."""
        return np.array([self.client.getLinkState(self.arm_id, j, computeForwardKinematics=True)[4]
                         for j in self.arm_joints])

    # --- release ------------------------------------------------------------------------------------------------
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
        self.set_arm(q, self.robot.finger_closed_m + geo.grasp_width_m / 2.0)
        # Pinch frame: x along the finger axis (end_effector_link x), z up.
        R_grasp = self.link_pose(self.robot.grasp_frame)[:3, :3]
        x_axis = R_grasp[:, 0] - np.dot(R_grasp[:, 0], [0, 0, 1]) * np.array([0, 0, 1.0])
        x_axis /= np.linalg.norm(x_axis)
        R_world_pinch = np.column_stack([x_axis, np.cross([0, 0, 1.0], x_axis), [0, 0, 1.0]])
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

    def release(self) -> None:
        """Open the fingers at once and give the object its release velocities. Sim time is 0 at this instant."""
        if self.released:
            raise RuntimeError("the object was already released")
        d = self._disturbance
        if d is None:
            raise RuntimeError("call prepare_release(rng) before release() (or it failed: see its error)")
        self.set_arm(self.release_q, self.robot.finger_open_m)
        self.client.resetBaseVelocity(self.object_id, d.linear_velocity_mps.tolist(),
                                      d.angular_velocity_rad_s.tolist())
        self.released = True

    # --- stepping -----------------------------------------------------------------------------------------------
    def object_state(self) -> ObjectState:
        pos, quat = self.client.getBasePositionAndOrientation(self.object_id)
        lin, ang = self.client.getBaseVelocity(self.object_id)
        return ObjectState(np.array(pos), np.array(quat), np.array(lin), np.array(ang))

    @property
    def at_rest(self) -> bool:
        """True once the object has stayed slower than the rest thresholds for `physics.rest_hold_s`."""
        return self.rest_time_s is not None

    def _surface_of(self, body: int) -> str | None:
        if body == self.table_id:
            return "table"
        if body == self.floor_id:
            return "floor"
        if body == self.arm_id:
            return "robot"
        return None

    def step(self) -> ObjectState:
        """Advance one fixed physics step; record the object's contacts. Returns the state after the step."""
        c, ph = self.client, self.scenario.physics
        before = self.object_state()
        c.stepSimulation()
        self.steps += 1
        self.time_s = self.steps * ph.time_step_s  # counted, not summed: no drift over long runs
        after = self.object_state()
        by_surface: dict[str, list] = {}
        for cp in c.getContactPoints(bodyA=self.object_id):
            surface = self._surface_of(cp[2])
            if surface is None or cp[9] <= 0.0:
                continue
            by_surface.setdefault(surface, []).append(cp)
        touching = set(by_surface)
        for surface, points in by_surface.items():
            forces = np.array([p[9] for p in points])
            pos = np.array([p[6] for p in points])  # on the surface (B)
            normal = np.array(points[int(np.argmax(forces))][7])  # from B towards the object
            p_c = (forces[:, None] * pos).sum(0) / forces.sum()
            r = p_c - before.position_m
            v_pre = before.linear_velocity_mps + np.cross(before.angular_velocity_rad_s, r)
            r_post = p_c - after.position_m
            v_post = after.linear_velocity_mps + np.cross(after.angular_velocity_rad_s, r_post)
            v_tan = v_post - np.dot(v_post, normal) * normal
            self.contacts.add(self.time_s, p_c, float(forces.sum() * ph.time_step_s), float(-np.dot(v_pre, normal)),
                              float(np.linalg.norm(v_tan)), surface, surface not in self._touching)
            if surface == "robot":
                self.hit_robot = True
        self._touching = touching
        slow = (np.linalg.norm(after.linear_velocity_mps) < ph.rest_speed_mps
                and np.linalg.norm(after.angular_velocity_rad_s) < ph.rest_angular_speed_rad_s)
        if slow and self.rest_time_s is None:
            if self._rest_since_s is None:
                self._rest_since_s = self.time_s
            if self.time_s - self._rest_since_s >= ph.rest_hold_s - 1e-12:
                self.rest_time_s = self._rest_since_s
        elif not slow:
            self._rest_since_s = None
        return after

    def on_table(self, position_m: np.ndarray) -> bool:
        """Whether a point lies on the table: within its outline and above its underside."""
        t = self.scenario.table
        return t.contains_xy(position_m[0], position_m[1]) and position_m[2] > -t.thickness_m

    # --- lifetime -----------------------------------------------------------------------------------------------
    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self) -> "DropWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
