"""The simulated arm: the robot description's URDF in a PyBullet client, moved only by its joint motors.

Arm joints are position-controlled with the URDF's effort limits as the motor force caps and the URDF's velocity
limits as `maxVelocity` (PyBullet ignores a URDF velocity limit unless it is passed). The fingers are the description's
prismatic finger joints, position-controlled with a force cap of a few tens of newtons (`DEFAULT_FINGER_FORCE_N`)
and the URDF's finger velocity limit; a grasp is held by contact and friction alone (finger links' lateral friction
`PAD_LATERAL_FRICTION`, which Bullet multiplies with the object's), never by a constraint.

`reset_configuration` teleports the joints and exists for episode set-up only; during an episode the arm moves by
`command_positions` / `command_fingers` and `stepSimulation`.

The arm is commanded at every 1 kHz physics step, so the per-step calls go straight to `pybullet` with the client's
id (the BulletClient wrapper builds a new partial function per attribute access) and the arm's seven motors are set
by one `setJointMotorControlArray` call. That call has no velocity-cap argument: a Bullet joint motor keeps the cap
(its "rhs clamp") of the last command that set one, so `command_positions` sets the caps joint by joint, with the same
targets, gains and force caps, on its first call after the arm is loaded or teleported, and one batched call does
the rest.
"""
from __future__ import annotations

import numpy as np

from robots.description import AddedFrame, RobotDescription
from sim.bullet import client_id, pb

DEFAULT_FINGER_FORCE_N = 50.0
"""Finger motor force cap (N per finger): a few tens of newtons, inside the 2F-85's 20-235 N grip force range."""
FINGER_COUPLING_FORCE_N = 500.0
"""Force cap of the gear constraint that couples the two fingers (N): stiff next to the finger motors."""
PAD_LATERAL_FRICTION = 1.0
"""Lateral friction of the finger links (pads): about 1, common practice for grasping by contact in Bullet."""
ARM_LATERAL_FRICTION = 0.8
ARM_RESTITUTION = 0.5
"""The arm is a hard, nearly inelastic surface: the restitution of a contact is the object's times this."""
MOTOR_POSITION_GAIN = 0.1
MOTOR_VELOCITY_GAIN = 1.0
"""Position and velocity gains of the arm's position-controlled motors: PyBullet's defaults for `POSITION_CONTROL`,
which the arm has always used; passed explicitly so the per-joint and the batched command are the same command."""


def _matrix_from_quat(q) -> np.ndarray:
    return np.asarray(pb.getMatrixFromQuaternion(q), dtype=float).reshape(3, 3)


class SimulatedArm:
    """The arm of a robot description, loaded into `client` with a fixed base at the world origin.

    Args:
        client: the world's BulletClient.
        robot: the robot description (URDF, joint names, added frames).
        finger_force_n: default finger force cap (N).

    Attributes:
        body_id: PyBullet body id. joint_index / link_index: PyBullet index by joint / link name (base link: -1).
        arm_joints, finger_joints: PyBullet joint indices in description order.
        effort_limits: (7,) URDF effort limits (N·m). velocity_limits: (7,) URDF velocity limits (rad/s).
        finger_effort_limit_n, finger_velocity_limit_m_s: the URDF's finger limits.
        finger_links: PyBullet link indices of each finger's subtree (finger body and pad), per finger.
    """

    def __init__(self, client, robot: RobotDescription, finger_force_n: float = DEFAULT_FINGER_FORCE_N):
        self.client = client
        self.robot = robot
        c = client
        self.body_id = c.loadURDF(str(robot.urdf_path), basePosition=[0, 0, 0], useFixedBase=True,
                                  flags=pb.URDF_USE_INERTIA_FROM_FILE)
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {}
        parents: dict[int, int] = {}
        infos = []
        for j in range(c.getNumJoints(self.body_id)):
            info = c.getJointInfo(self.body_id, j)
            infos.append(info)
            self.joint_index[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
            parents[j] = info[16]
        self.link_index[c.getBodyInfo(self.body_id)[0].decode()] = -1
        for name in robot.arm_joint_names + robot.finger_joint_names:
            if name not in self.joint_index:
                raise ValueError(f"joint {name!r} is not in {robot.urdf_path.name}; "
                                 f"its joints are {', '.join(self.joint_index)}")
        self.arm_joints = [self.joint_index[n] for n in robot.arm_joint_names]
        self.finger_joints = [self.joint_index[n] for n in robot.finger_joint_names]
        self.effort_limits = np.array([infos[j][10] for j in self.arm_joints])
        self.velocity_limits = np.array([infos[j][11] for j in self.arm_joints])
        if np.any(self.effort_limits <= 0) or np.any(self.velocity_limits <= 0):
            raise ValueError(f"{robot.urdf_path.name}: every arm joint needs positive effort and velocity limits, "
                             f"got {self.effort_limits.tolist()} N·m, {self.velocity_limits.tolist()} rad/s")
        self.finger_effort_limit_n = float(min(infos[j][10] for j in self.finger_joints))
        self.finger_velocity_limit_m_s = float(min(infos[j][11] for j in self.finger_joints))
        self.finger_lower_m = np.array([infos[j][8] for j in self.finger_joints])
        self.finger_upper_m = np.array([infos[j][9] for j in self.finger_joints])

        def subtree(root: int) -> list[int]:
            out = [root]
            for j, p in parents.items():
                if p in out and j not in out:
                    out.append(j)
            return out

        self.finger_links = [tuple(subtree(j)) for j in self.finger_joints]
        finger_set = {link for links in self.finger_links for link in links}
        for link in range(-1, c.getNumJoints(self.body_id)):
            friction = PAD_LATERAL_FRICTION if link in finger_set else ARM_LATERAL_FRICTION
            c.changeDynamics(self.body_id, link, restitution=ARM_RESTITUTION, lateralFriction=friction)
        self.finger_coupling: int | None = None
        self._added: dict[str, AddedFrame] = {f.name: f for f in robot.added_frames}
        for f in robot.added_frames:
            if f.parent not in self.link_index:
                raise ValueError(f"added frame {f.name!r}: parent link {f.parent!r} is not in {robot.urdf_path.name}; "
                                 f"its links are {', '.join(sorted(self.link_index))}")
        self.finger_force_n = float(finger_force_n)
        self.check_finger_force(self.finger_force_n)
        self._finger_target_m = float(robot.finger_open_m)
        self._q_target = np.zeros(7)
        self._cid = client_id(client)       # for the per-step calls (see the module docstring)
        self._forces = self.effort_limits.tolist()
        self._kp = [MOTOR_POSITION_GAIN] * len(self.arm_joints)
        self._kd = [MOTOR_VELOCITY_GAIN] * len(self.arm_joints)
        self._velocity_caps_set = False     # whether the motors hold their velocity caps (see command_positions)
        self._all_joints = self.arm_joints + self.finger_joints

    def couple_fingers(self, coupled: bool = True) -> None:
        """Make the two fingers move as one linkage (as the real grippers' do), or release them.

        A gear constraint keeps q_a = q_b, so a closing gripper centres the object between its pads instead of one
        finger pushing it across. It is a mechanism model, not a grasp: the object is held by contact and friction.
        The drop itself runs uncoupled (fingers snap open; the datasets were made so), and the driver couples the
        fingers when it takes over the arm.
        """
        c = self.client
        if coupled and self.finger_coupling is None and len(self.finger_joints) == 2:
            self.finger_coupling = c.createConstraint(self.body_id, self.finger_joints[0], self.body_id,
                                                      self.finger_joints[1], jointType=pb.JOINT_GEAR,
                                                      jointAxis=[1, 0, 0], parentFramePosition=[0, 0, 0],
                                                      childFramePosition=[0, 0, 0])
            c.changeConstraint(self.finger_coupling, gearRatio=-1.0, maxForce=FINGER_COUPLING_FORCE_N, erp=0.2)
        elif not coupled and self.finger_coupling is not None:
            c.removeConstraint(self.finger_coupling)
            self.finger_coupling = None

    # --- commands -----------------------------------------------------------------------------------------------
    def reset_configuration(self, q: np.ndarray, fingers_m: float) -> None:
        """Teleport the arm to `q` (7,) rad and both fingers to `fingers_m` (m), at rest, and hold there.

        For episode set-up only (e.g. the release pose): during an episode the arm moves by its motors.
        """
        q = np.asarray(q, dtype=float).reshape(7)
        c = self.client
        for j, qi in zip(self.arm_joints, q):
            c.resetJointState(self.body_id, j, float(qi))
        for j in self.finger_joints:
            c.resetJointState(self.body_id, j, float(fingers_m))
        self._velocity_caps_set = False     # set up again by the next command, whatever the teleport did to them
        self.command_positions(q)
        self.command_fingers(fingers_m)

    def command_positions(self, q: np.ndarray, velocities_rad_s: np.ndarray | None = None) -> None:
        """Set the arm motors' targets: positions `q` (7,) rad and, optionally, feed-forward velocities (7,) rad/s.

        Motor force caps are the URDF effort limits, speed caps the URDF velocity limits, gains
        `MOTOR_POSITION_GAIN` / `MOTOR_VELOCITY_GAIN`.
        """
        q = np.asarray(q, dtype=float).reshape(7)
        v = np.zeros(7) if velocities_rad_s is None else np.asarray(velocities_rad_s, dtype=float).reshape(7)
        if self._velocity_caps_set:
            pb.setJointMotorControlArray(self.body_id, self.arm_joints, pb.POSITION_CONTROL, targetPositions=q.tolist(),
                                         targetVelocities=v.tolist(), forces=self._forces, positionGains=self._kp,
                                         velocityGains=self._kd, physicsClientId=self._cid)
        else:
            self.command_positions_per_joint(q, v)
            self._velocity_caps_set = True
        self._q_target = q.copy()

    def command_positions_per_joint(self, q: np.ndarray, velocities_rad_s: np.ndarray) -> None:
        """`command_positions` as one `setJointMotorControl2` call per joint, velocity caps included: the command
        that sets the caps, and the reference the batched command is tested against."""
        for k, j in enumerate(self.arm_joints):
            pb.setJointMotorControl2(self.body_id, j, pb.POSITION_CONTROL, targetPosition=float(q[k]),
                                     targetVelocity=float(velocities_rad_s[k]), force=self._forces[k],
                                     positionGain=MOTOR_POSITION_GAIN, velocityGain=MOTOR_VELOCITY_GAIN,
                                     maxVelocity=float(self.velocity_limits[k]), physicsClientId=self._cid)
        self._q_target = np.array(q, dtype=float).reshape(7)

    def command_fingers(self, position_m: float, force_n: float | None = None,
                        max_velocity_m_s: float | None = None) -> None:
        """Drive both fingers towards `position_m` (m per finger) with at most `force_n` (N; None = the default) and
        at most `max_velocity_m_s` (m/s per finger; None = the URDF's velocity limit)."""
        force = self.finger_force_n if force_n is None else float(force_n)
        self.check_finger_force(force)
        lo, hi = float(self.finger_lower_m.max()), float(self.finger_upper_m.min())
        if not (np.isfinite(position_m) and lo - 1e-9 <= position_m <= hi + 1e-9):
            raise ValueError(f"finger position {position_m!r} m is outside the finger joints' range [{lo}, {hi}] m")
        c, body = self.client, self.body_id
        for j in self.finger_joints:
            c.setJointMotorControl2(body, j, pb.POSITION_CONTROL, targetPosition=float(position_m), force=force,
                                    maxVelocity=self.finger_velocity_limit_m_s if max_velocity_m_s is None
                                    else min(float(max_velocity_m_s), self.finger_velocity_limit_m_s))
        self._finger_target_m = float(position_m)

    def check_finger_force(self, force_n: float) -> None:
        """Raise ValueError unless 0 < force_n <= the URDF's finger effort limit."""
        if not (np.isfinite(force_n) and 0.0 < force_n <= self.finger_effort_limit_n):
            raise ValueError(f"finger force {force_n!r} N is out of range; valid forces lie in "
                             f"(0, {self.finger_effort_limit_n}] N (the URDF's finger effort limit)")

    @property
    def position_targets_rad(self) -> np.ndarray:
        """(7,) the arm motors' current position targets (rad)."""
        return self._q_target.copy()

    @property
    def finger_target_m(self) -> float:
        """The fingers' current position target (m per finger)."""
        return self._finger_target_m

    # --- state --------------------------------------------------------------------------------------------------
    def _joint_states(self, joints: list[int]):
        return pb.getJointStates(self.body_id, joints, physicsClientId=self._cid)

    def joint_positions_list(self) -> list[float]:
        """The measured arm joint angles as a list of 7 floats (rad): `joint_positions` for per-step loops."""
        return [s[0] for s in self._joint_states(self.arm_joints)]

    def joint_positions(self) -> np.ndarray:
        """(7,) measured arm joint angles (rad; continuous joints unwrapped, as PyBullet integrates them)."""
        return np.array([s[0] for s in self._joint_states(self.arm_joints)])

    def joint_velocities(self) -> np.ndarray:
        """(7,) measured arm joint velocities (rad/s)."""
        return np.array([s[1] for s in self._joint_states(self.arm_joints)])

    def joint_torques(self) -> np.ndarray:
        """(7,) torques the arm motors applied in the last step (N·m; PyBullet's applied joint motor torque)."""
        return np.array([s[3] for s in self._joint_states(self.arm_joints)])

    def joint_state_lists(self) -> tuple[list[float], list[float], list[float]]:
        """Measured arm joint angles (rad), velocities (rad/s) and applied motor torques (N·m) of the last step, as
        three lists of 7 floats from one `getJointStates` call (for per-step loops)."""
        states = self._joint_states(self.arm_joints)
        return [s[0] for s in states], [s[1] for s in states], [s[3] for s in states]

    def finger_forces(self) -> np.ndarray:
        """(F,) forces the finger motors applied in the last step (N per finger, along each finger joint's axis)."""
        return np.array([s[3] for s in self._joint_states(self.finger_joints)])

    def finger_positions(self) -> np.ndarray:
        """(F,) measured finger joint positions (m per finger)."""
        return np.array([s[0] for s in self._joint_states(self.finger_joints)])

    def finger_velocities(self) -> np.ndarray:
        """(F,) measured finger joint velocities (m/s)."""
        return np.array([s[1] for s in self._joint_states(self.finger_joints)])

    def state_vector(self) -> np.ndarray:
        """(7 + F,) every joint position, arm (rad) then fingers (m): with the fixed base it fixes every link pose,
        so it tells cached renders of the arm apart."""
        return np.array([s[0] for s in self._joint_states(self._all_joints)])

    def link_pose(self, link: str) -> np.ndarray:
        """(4, 4) world pose of a URDF link frame or of an added frame (its parent link's pose times its offset)."""
        added = self._added.get(link)
        if added is not None:
            return self.link_pose(added.parent) @ added.offset_matrix()
        if link not in self.link_index:
            names = sorted(self.link_index) + sorted(self._added)
            raise KeyError(f"unknown link {link!r}; links are {', '.join(names)}")
        idx = self.link_index[link]
        if idx == -1:
            pos, quat = self.client.getBasePositionAndOrientation(self.body_id)
        else:
            st = self.client.getLinkState(self.body_id, idx, computeForwardKinematics=True)
            pos, quat = st[4], st[5]
        T = np.eye(4)
        T[:3, :3] = _matrix_from_quat(quat)
        T[:3, 3] = pos
        return T

    def motor_positions_m(self) -> np.ndarray:
        """(7, 3) world positions of the arm's joint axes (where motor noise comes from)."""
        return np.array([self.client.getLinkState(self.body_id, j, computeForwardKinematics=True)[4]
                         for j in self.arm_joints])

    # --- contacts -----------------------------------------------------------------------------------------------
    def contact_points_with(self, body: int) -> list:
        """PyBullet contact points between the arm (any link) and `body` after the last step."""
        return list(pb.getContactPoints(bodyA=self.body_id, bodyB=body, physicsClientId=self._cid))

    def touches(self, body: int) -> bool:
        """Whether the arm (any link) and `body` have a contact point after the last step."""
        return bool(pb.getContactPoints(bodyA=self.body_id, bodyB=body, physicsClientId=self._cid))

    def finger_contact_bodies(self) -> list[set[int]]:
        """Per finger, the ids of the other bodies its links touch (normal force > 0) after the last step."""
        out = []
        for links in self.finger_links:
            bodies = set()
            for link in links:
                for cp in self.client.getContactPoints(bodyA=self.body_id, linkIndexA=link):
                    if cp[2] != self.body_id and cp[9] > 0.0:
                        bodies.add(cp[2])
            out.append(bodies)
        return out


__all__ = ["SimulatedArm", "DEFAULT_FINGER_FORCE_N", "PAD_LATERAL_FRICTION"]
