"""The PyBullet arm driver: `ArmDriver` over the simulated world (`sim.world.DropWorld`).

The simulated rig's implementation of the device interface (`devices.arm`). Trajectories run by stepping physics at the world's fixed
step with the arm motors' targets (position and feed-forward velocity) interpolated from the trajectory's samples at
each step's end time; the motors keep the URDF's effort and velocity limits (`sim.arm.SimulatedArm`), so the arm is
never teleported. Every measured state goes to the execution monitor (`ArmDriver.execute`, `devices.monitor`) with
the motors' applied torques as the measured joint torques, so an unexpected contact stops the arm on the external
torque estimate, as on a real Gen3. The gripper closes by its finger motors with a force cap and holds by contact
and friction; `gripper_state` derives "object detected" from the finger positions, velocities and the finger motors'
applied forces (`devices.gripper`), as the 2F-85 does from its position and motor current. The wrist frame is
rendered at the moment it is asked for.

Contacts between the arm and the table or floor are counted at every step (`table_contact_steps`), for the report
and the tests only: nothing the driver or the recovery decides depends on them.
"""
from __future__ import annotations

import numpy as np

from devices.arm import (ArmDriver, ExecutionResult, GripperState, JointState, JointTrajectory, StateCallback,
                         WristFrame)
from devices.envelope import SafetyEnvelope
from devices.errors import DriverError
from devices.gripper import STALL_SPEED_M_S, gripper_state
from devices.monitor import MonitorConfig

FINGER_STALL_SPEED_M_S = STALL_SPEED_M_S
"""Finger joint speed (m/s) below which a finger counts as stopped."""
FINGER_STALL_STEPS = 25
"""Consecutive physics steps both fingers must be stopped for a gripper command to return."""


class PyBulletDriver(ArmDriver):
    """Drives the arm of a `DropWorld`.

    Args:
        world: the simulated world (its robot description is the driver's).
        envelope: the safety envelope; by default `SafetyEnvelope(world.robot)`.
        finger_force_n: default gripper force cap (N); None = `sim.arm.DEFAULT_FINGER_FORCE_N`.
        start_tolerance_rad: largest difference between a trajectory's first sample and the measured joints.
        gripper_timeout_s: longest a gripper command may take (s).
        monitor: the execution monitor's thresholds (default `MonitorConfig()`).

    Attributes:
        table_contact_steps: physics steps, since connect, with any contact between the arm and the table or floor
            (simulator truth for the report; never used to decide anything).
        steps: physics steps taken by this driver since connect.
    """

    def __init__(self, world, envelope: SafetyEnvelope | None = None, finger_force_n: float | None = None,
                 start_tolerance_rad: float = 0.02, gripper_timeout_s: float = 3.0,
                 monitor: MonitorConfig | None = None):
        super().__init__(world.robot, envelope or SafetyEnvelope(world.robot), monitor)
        if envelope is not None and envelope.robot is not world.robot and envelope.robot.name != world.robot.name:
            raise DriverError(f"envelope is for robot {envelope.robot.name!r}, the world's arm is "
                              f"{world.robot.name!r}")
        self.world = world
        self.arm = world.arm
        if finger_force_n is not None:
            self.arm.check_finger_force(finger_force_n)
        self.finger_force_n = float(finger_force_n) if finger_force_n is not None else self.arm.finger_force_n
        for name, value in (("start_tolerance_rad", start_tolerance_rad), ("gripper_timeout_s", gripper_timeout_s)):
            if not (np.isfinite(value) and value > 0):
                raise DriverError(f"{name}: {value!r} is not valid; expected a positive number")
        self.start_tolerance_rad = float(start_tolerance_rad)
        self.gripper_timeout_s = float(gripper_timeout_s)
        self.connected = False
        self.table_contact_steps = 0
        self.steps = 0
        self._grip_force_n = self.finger_force_n      # the last gripper command's force cap (N)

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
        """One physics step; counts an arm-table (or floor) contact after it, for the report, and returns whether
        there was one (report-only truth: no decision of the driver uses it)."""
        w = self.world
        w.step()
        self.steps += 1
        touching = self.arm.touches(w.table_id) or self.arm.touches(w.floor_id)
        if touching:
            self.table_contact_steps += 1
        return touching

    # --- arm ---------------------------------------------------------------------------------------------------
    def joint_state(self) -> JointState:
        """Measured joints, with the arm motors' torques of the last step as the measured joint torques."""
        self._require_connected()
        q, v, tau = self.arm.joint_state_lists()
        return JointState(self.world.time_s, q, v, tau)

    def _execute(self, trajectory: JointTrajectory, on_state: StateCallback) -> ExecutionResult:
        self._require_connected()
        start = self.joint_state()
        self.check_start(trajectory, start, self.start_tolerance_rad)
        # Motor targets at each step's end time, all computed before the first step; the loop then works on plain
        # floats.
        t_steps, q_steps, v_steps = trajectory.at_control_steps(self.time_step_s)
        t0 = self.world.time_s
        max_err = 0.0
        completed = True
        arm, world = self.arm, self.world
        for t_k, q_target, v_target, q_list in zip(t_steps.tolist(), q_steps, v_steps, q_steps.tolist()):
            arm.command_positions(q_target, v_target)
            self._step()
            q_m, v_m, tau_m = arm.joint_state_lists()
            # Largest |measured - target| joint angle: max(abs(...)) over floats is np.max(np.abs(...)) exactly.
            err = max([abs(m - c) for m, c in zip(q_m, q_list)])
            if err > max_err:
                max_err = err
            if on_state(JointState(world.time_s, q_m, v_m, tau_m), t_k) is not None:
                completed = False
                arm.command_positions(arm.joint_positions())
                break
        if completed:
            arm.command_positions(trajectory.positions_rad[-1])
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
        self._grip_force_n = float(force_n)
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
        """Pad gap, requested gap, grip force and "object detected", from the finger joints' positions and velocities
        and the finger motors' applied forces (`devices.gripper`): no contact query."""
        self._require_connected()
        closed = self.robot.finger_closed_m
        fingers = self.arm.finger_positions()
        width = float(np.sum(fingers - closed))
        requested = float(len(fingers) * (self.arm.finger_target_m - closed))
        speed = float(np.max(np.abs(self.arm.finger_velocities())))
        # A finger joint's coordinate grows as it opens, so the squeezing force is minus the motor's applied force.
        force = float(np.mean(-self.arm.finger_forces()))
        return gripper_state(width, requested, speed, force, self._grip_force_n)

    # --- camera ------------------------------------------------------------------------------------------------
    def wrist_frame(self) -> WristFrame:
        self._require_connected()
        cam, rgb = self.world.sensors.wrist_image()
        return WristFrame(self.world.time_s, rgb, cam)


__all__ = ["PyBulletDriver"]
