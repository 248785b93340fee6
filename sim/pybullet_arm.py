"""The PyBullet arm driver: `ArmDriver` over the simulated world (`sim.world.DropWorld`).

The simulated rig's implementation of the device interface (`devices.arm`). Trajectories run by stepping physics at the world's fixed
step with the arm motors' targets (position and feed-forward velocity) interpolated from the trajectory's samples at
each step's end time; the motors keep the URDF's effort and velocity limits (`sim.arm.SimulatedArm`), so the arm is
never teleported. The gripper closes by its finger motors with a force cap and holds by contact and friction. The
wrist frame is rendered at the moment it is asked for. Every step is checked for contacts between the arm and the
table or floor, which tests assert to be zero.
"""
from __future__ import annotations

import numpy as np

from devices.arm import ArmDriver, ExecutionResult, GripperState, JointState, JointTrajectory, WristFrame
from devices.envelope import SafetyEnvelope
from devices.errors import DriverError

FINGER_STALL_SPEED_M_S = 2e-3
"""Finger joint speed (m/s) below which a finger counts as stopped."""
FINGER_STALL_STEPS = 25
"""Consecutive physics steps both fingers must be stopped for a gripper command to return."""
HOLDING_MIN_GAP_M = 2e-3
"""A pad gap (m) at or below this means the fingers closed on nothing."""


class PyBulletDriver(ArmDriver):
    """Drives the arm of a `DropWorld`.

    Args:
        world: the simulated world (its robot description is the driver's).
        envelope: the safety envelope; by default `SafetyEnvelope(world.robot)`.
        finger_force_n: default gripper force cap (N); None = `sim.arm.DEFAULT_FINGER_FORCE_N`.
        start_tolerance_rad: largest difference between a trajectory's first sample and the measured joints.
        abort_tracking_error_rad: a tracking error above this stops the execution (the arm is blocked).
        stop_on_table_contact: stop the execution (holding where the arm is) at the first arm-table contact.
        gripper_timeout_s: longest a gripper command may take (s).

    Attributes:
        table_contact_steps: physics steps, since connect, with any contact between the arm and the table or floor.
        steps: physics steps taken by this driver since connect.
    """

    def __init__(self, world, envelope: SafetyEnvelope | None = None, finger_force_n: float | None = None,
                 start_tolerance_rad: float = 0.02, abort_tracking_error_rad: float = 0.1,
                 stop_on_table_contact: bool = True, gripper_timeout_s: float = 3.0):
        super().__init__(world.robot, envelope or SafetyEnvelope(world.robot))
        if envelope is not None and envelope.robot is not world.robot and envelope.robot.name != world.robot.name:
            raise DriverError(f"envelope is for robot {envelope.robot.name!r}, the world's arm is "
                              f"{world.robot.name!r}")
        self.world = world
        self.arm = world.arm
        if finger_force_n is not None:
            self.arm.check_finger_force(finger_force_n)
        self.finger_force_n = float(finger_force_n) if finger_force_n is not None else self.arm.finger_force_n
        for name, value in (("start_tolerance_rad", start_tolerance_rad),
                            ("abort_tracking_error_rad", abort_tracking_error_rad),
                            ("gripper_timeout_s", gripper_timeout_s)):
            if not (np.isfinite(value) and value > 0):
                raise DriverError(f"{name}: {value!r} is not valid; expected a positive number")
        self.start_tolerance_rad = float(start_tolerance_rad)
        self.abort_tracking_error_rad = float(abort_tracking_error_rad)
        self.stop_on_table_contact = bool(stop_on_table_contact)
        self.gripper_timeout_s = float(gripper_timeout_s)
        self.connected = False
        self.table_contact_steps = 0
        self.steps = 0

    # --- lifecycle ---------------------------------------------------------------------------------------------
    def connect(self) -> None:
        """Take over the arm: hold the measured joints and the fingers where they are targeted."""
        if self.world.client is None:
            raise DriverError("the world is closed; build a new DropWorld")
        self.arm.command_positions(self.arm.joint_positions())
        self.arm.couple_fingers(True)
        self.connected = True
        self.table_contact_steps = 0
        self.steps = 0

    def disconnect(self) -> None:
        """Leave the arm holding its measured position. Safe to call twice or on a closed world."""
        if self.connected and self.world.client is not None:
            self.arm.command_positions(self.arm.joint_positions())
        self.connected = False

    def _require_connected(self) -> None:
        if not self.connected:
            raise DriverError("the driver is not connected; call connect() or use it as a context manager")
        if self.world.client is None:
            raise DriverError("the world was closed while the driver was connected")

    # --- stepping ----------------------------------------------------------------------------------------------
    @property
    def time_step_s(self) -> float:
        """The physics (control) step (s)."""
        return self.world.scenario.physics.time_step_s

    def _step(self) -> bool:
        """One physics step; True when the arm touches the table or floor after it."""
        w = self.world
        w.step()
        self.steps += 1
        touching = self.arm.touches(w.table_id) or self.arm.touches(w.floor_id)
        if touching:
            self.table_contact_steps += 1
        return touching

    # --- arm ---------------------------------------------------------------------------------------------------
    def joint_state(self) -> JointState:
        self._require_connected()
        return JointState(self.world.time_s, self.arm.joint_positions(), self.arm.joint_velocities())

    def _execute(self, trajectory: JointTrajectory) -> ExecutionResult:
        self._require_connected()
        start = self.joint_state()
        gap = np.abs(trajectory.positions_rad[0] - start.positions_rad)
        if gap.max() > self.start_tolerance_rad:
            j = int(np.argmax(gap))
            raise DriverError(f"trajectory starts {gap[j]:.4f} rad away from the measured joint "
                              f"{self.robot.arm_joint_names[j]} ({trajectory.positions_rad[0, j]:.4f} vs "
                              f"{start.positions_rad[j]:.4f} rad); it must start within {self.start_tolerance_rad} "
                              "rad of the current state")
        dt = self.time_step_s
        t, q, v = trajectory.times_s, trajectory.positions_rad, trajectory.velocities_rad_s
        n_steps = int(np.ceil(trajectory.duration_s / dt - 1e-9))
        # Motor targets at each step's end time, linearly interpolated between the trajectory's samples, all
        # computed before the first step; the loop then works on plain floats.
        t_steps = np.minimum(np.arange(1, n_steps + 1) * dt, trajectory.duration_s)
        q_steps = np.column_stack([np.interp(t_steps, t, q[:, j]) for j in range(7)])
        v_steps = np.column_stack([np.interp(t_steps, t, v[:, j]) for j in range(7)])
        t0 = self.world.time_s
        max_err = 0.0
        completed = True
        arm = self.arm
        for q_target, v_target, q_list in zip(q_steps, v_steps, q_steps.tolist()):
            arm.command_positions(q_target, v_target)
            touching = self._step()
            # Largest |measured - target| joint angle: max(abs(...)) over floats is np.max(np.abs(...)) exactly.
            err = max([abs(m - c) for m, c in zip(arm.joint_positions_list(), q_list)])
            if err > max_err:
                max_err = err
            if (touching and self.stop_on_table_contact) or err > self.abort_tracking_error_rad:
                completed = False
                arm.command_positions(arm.joint_positions())
                break
        if completed:
            arm.command_positions(q[-1])
        end = self.joint_state()
        return ExecutionResult(completed, end, max_err, end.time_s - t0)

    def wait(self, duration_s: float) -> None:
        """Step physics for `duration_s` (s) with the motors holding their targets."""
        self._require_connected()
        if not (np.isfinite(duration_s) and duration_s >= 0):
            raise DriverError(f"wait: duration {duration_s!r} s is not valid; expected a non-negative number")
        for _ in range(int(round(duration_s / self.time_step_s))):
            self._step()

    # --- gripper -----------------------------------------------------------------------------------------------
    def _move_fingers(self, position_m: float, force_n: float) -> GripperState:
        self._require_connected()
        try:
            self.arm.command_fingers(position_m, force_n)
        except ValueError as exc:
            raise DriverError(str(exc)) from None
        still = 0
        for _ in range(int(round(self.gripper_timeout_s / self.time_step_s))):
            self._step()
            if np.all(np.abs(self.arm.finger_velocities()) < FINGER_STALL_SPEED_M_S):
                still += 1
                if still >= FINGER_STALL_STEPS:
                    break
            else:
                still = 0
        return self.gripper_state()

    def open_gripper(self) -> GripperState:
        return self._move_fingers(self.robot.finger_open_m, self.finger_force_n)

    def close_gripper(self, force_n: float | None = None) -> GripperState:
        force = self.finger_force_n if force_n is None else float(force_n)
        if not (np.isfinite(force) and 0.0 < force <= self.arm.finger_effort_limit_n):
            raise DriverError(f"close_gripper: force {force_n!r} N is out of range; valid forces lie in "
                              f"(0, {self.arm.finger_effort_limit_n}] N")
        return self._move_fingers(self.robot.finger_closed_m, force)

    def gripper_state(self) -> GripperState:
        """Pad gap and "object detected": both fingers stopped short of closed, each touching the same body."""
        self._require_connected()
        fingers = self.arm.finger_positions()
        gap = float(np.sum(fingers - self.robot.finger_closed_m))
        stopped = bool(np.all(np.abs(self.arm.finger_velocities()) < FINGER_STALL_SPEED_M_S))
        closing = self.arm.finger_target_m < float(np.min(fingers)) - 1e-4
        touched = self.arm.finger_contact_bodies()
        common = set.intersection(*touched) - {self.world.table_id, self.world.floor_id} if touched else set()
        holding = stopped and closing and gap > HOLDING_MIN_GAP_M and bool(common)
        return GripperState(gap, holding)

    # --- camera ------------------------------------------------------------------------------------------------
    def wrist_frame(self) -> WristFrame:
        self._require_connected()
        cam, rgb = self.world.sensors.wrist_image()
        return WristFrame(self.world.time_s, rgb, cam)


__all__ = ["PyBulletDriver"]
