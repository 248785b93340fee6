"""The execution monitor: every measured state of a running trajectory checked, the same code for every driver.

`ArmDriver.execute` builds one `ExecutionMonitor` per trajectory and hands its `observe` to the driver's `_execute`,
which calls it with each measured state and the trajectory time of the sample it commanded then. A state is checked
for, in this order:

- the joint limits of the robot file, plus `position_tolerance_rad` (motors holding a target on a limit may read a
  little beyond it) -> `StopReason.JOINT_LIMIT`;
- deviation: |measured - commanded| of any joint above `max_deviation_rad` -> `StopReason.DEVIATION`;
- external torque: |measured - model| joint torque (`devices.torque`) of any joint above its threshold
  `external_torque_limits_nm` -> `StopReason.EXTERNAL_TORQUE` (skipped where the driver measures no torques);
- the envelope's geometry at the measured joints: the table clearance, base column and workspace box of its
  checked points, each loosened by `clearance_slack_m` (`SafetyEnvelope.geometry_problem`) -> `StopReason.TABLE`,
  `BASE`, `WORKSPACE`. The commanded samples passed these checks with no slack before the motion, and a joint
  change dq moves every checked point by at most `envelope.reach_bound_m * sum(|dq|)`; so a state measured at a
  commanded sample's time whose deviation from it satisfies `reach_bound_m * sum(|dq|) <= clearance_slack_m` passes
  them provably, and the forward kinematics runs only for the other states (it costs more than a 1 kHz step has
  to spare on this machine's Python). A trajectory the envelope has not passed gets the full check at every state.

The first failed check stops the motion; `finish` puts the reason, the message and the monitor's figures into the
`ExecutionResult`.

Default thresholds, from the PyBullet rig's free motion (`python bench/torque_residual.py --episodes 20`: 95 motions
of 20 seeded recovery episodes, seeds 1000000-1000019, the grasped cube's lifts included): the largest tracking error
was 0.00088 rad, so `max_deviation_rad` 0.05 rad leaves a factor above 50; the largest |external torque| per joint
was (0.94, 2.84, 1.12, 1.35, 0.37, 0.70, 0.04) N·m (joint 2's at the start of a lift, the cube still pressed between
pads and table), and each threshold is three times that, rounded up to 0.5 N·m and at least 1 N·m. A push into the
table reaches tens of N·m (the motors saturate at their 39 / 9 N·m caps) and stops within a step or two
(tests/test_monitor.py). A real arm's residual (sensor noise, friction the model lacks) is larger: measure it the
same way on the arm and pass its own `MonitorConfig`.
"""
from __future__ import annotations

import bisect
import dataclasses
from dataclasses import dataclass

import numpy as np

from devices.arm import ExecutionResult, JointState, JointTrajectory, StopReason
from devices.errors import DriverError
from devices.torque import estimator_for

DEFAULT_EXTERNAL_TORQUE_LIMITS_NM = (3.0, 9.0, 3.5, 4.5, 1.5, 2.5, 1.0)
"""The Gen3's default per-joint thresholds on the estimated external torque (N·m), see the module docstring."""
ROBOT_EXTERNAL_TORQUE_LIMITS_NM: dict[str, tuple[float, ...] | None] = {
    "gen3": DEFAULT_EXTERNAL_TORQUE_LIMITS_NM,
    "panda": None,
}
"""Default thresholds by robot name (`RobotDescription.name`), each measured as the module docstring says; None: no
useful threshold, the torque check is off. The Panda's free-motion residual with the commanded accelerations
reaches (25, 39, 23, 17, 1.3, 5.0, 0.5) N·m (`bench/torque_residual.py --scenario panda_cube_30cm --predictor
search-only --episodes 10`, 66 motions): its plans accelerate at up to 15-20 rad/s^2, which the simulated motors
follow with a lag, and three times that would exceed its 87 N·m motors. It needs an estimator that does not use
the commanded acceleration (a generalised-momentum observer) before it gets a torque stop."""
ROBOT_DEFAULT = "robot default"
"""`MonitorConfig.external_torque_limits_nm` value that picks the robot's entry of `ROBOT_EXTERNAL_TORQUE_LIMITS_NM`."""


@dataclass(frozen=True)
class MonitorConfig:
    """Thresholds of the execution monitor.

    Attributes:
        max_deviation_rad: largest |measured - commanded| joint angle before a stop (rad).
        external_torque_limits_nm: (7,) largest |estimated external torque| per joint before a stop (N·m);
            `ROBOT_DEFAULT` (the default) takes the robot's entry of `ROBOT_EXTERNAL_TORQUE_LIMITS_NM`; None
            switches the torque check off.
        position_tolerance_rad: how far beyond the robot file's limits a measured joint may read (rad).
        clearance_slack_m: how far past the envelope's table clearance, base column and workspace box a measured
            point may come (m): the plan keeps the full clearances, a measured state may sit a tracking error off.
    """

    max_deviation_rad: float = 0.05
    external_torque_limits_nm: tuple[float, ...] | str | None = ROBOT_DEFAULT
    position_tolerance_rad: float = 0.01
    clearance_slack_m: float = 0.003

    def __post_init__(self):
        for name in ("max_deviation_rad", "position_tolerance_rad", "clearance_slack_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: {value!r} is not valid; expected a finite number >= 0")
        if self.max_deviation_rad <= 0.0:
            raise ValueError(f"max_deviation_rad: {self.max_deviation_rad!r} is not valid; expected a number > 0")
        lim = self.external_torque_limits_nm
        if isinstance(lim, str) and lim != ROBOT_DEFAULT:
            raise ValueError(f"external_torque_limits_nm: {lim!r} is not valid; expected 7 positive numbers (N·m), "
                             f"{ROBOT_DEFAULT!r}, or None")
        if lim is not None and not isinstance(lim, str):
            arr = np.asarray(lim, dtype=float)
            if arr.shape != (7,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
                raise ValueError(f"external_torque_limits_nm: {lim!r} is not valid; expected 7 positive numbers "
                                 "(N·m), or None to switch the torque check off")
            object.__setattr__(self, "external_torque_limits_nm", tuple(float(x) for x in arr))

    def torque_limits_for(self, robot) -> tuple[float, ...] | None:
        """The (7,) thresholds (N·m) for `robot`, or None (check off).

        Raises:
            DriverError: `ROBOT_DEFAULT` for a robot with no measured defaults (the message lists those robots).
        """
        lim = self.external_torque_limits_nm
        if not isinstance(lim, str):
            return lim
        if robot.name not in ROBOT_EXTERNAL_TORQUE_LIMITS_NM:
            raise DriverError(f"no default external-torque thresholds for robot {robot.name!r}; robots with "
                              f"defaults are {', '.join(ROBOT_EXTERNAL_TORQUE_LIMITS_NM)}: measure its free-motion "
                              "residual (bench/torque_residual.py) and pass MonitorConfig(external_torque_limits_nm="
                              "...), or None to switch the check off")
        return ROBOT_EXTERNAL_TORQUE_LIMITS_NM[robot.name]


class ExecutionMonitor:
    """Checks the measured states of one trajectory's execution (see the module docstring).

    Args:
        envelope: the driver's `SafetyEnvelope` (limits, checked points, workspace, base column).
        trajectory: the trajectory being executed (commanded positions and accelerations).
        config: the thresholds.

    Attributes:
        states: states observed. geometry_checks: of those, states whose geometry was computed (the others lay
            provably within the slack of a checked sample). max_deviation_rad: largest |measured - commanded| (rad).
        peak_external_nm: (7,) largest |external torque| per joint so far (N·m), or None (no torques measured).
        stop_reason, stop_message: the first failed check, or None / "".
    """

    def __init__(self, envelope, trajectory: JointTrajectory, config: MonitorConfig | None = None):
        self.envelope = envelope
        self.config = config or MonitorConfig()
        robot = envelope.robot
        self._names = robot.arm_joint_names
        tol = self.config.position_tolerance_rad
        self._lo, self._hi = robot.lower_limits_rad - tol, robot.upper_limits_rad + tol
        self._lol, self._hil = self._lo.tolist(), self._hi.tolist()
        self._tl = trajectory.times_s.tolist()
        self._ql = trajectory.positions_rad.tolist()
        self._al = trajectory.accelerations_rad_s2.tolist()
        lim = self.config.torque_limits_for(robot)
        self._tau_liml = None if lim is None else list(lim)
        self._estimator = estimator_for(robot) if lim is not None else None
        self._peak = [-1.0] * 7 if lim is not None else None
        # The geometry of a state near a checked sample is skipped only where the samples were checked.
        self._skip_l1 = self.config.clearance_slack_m / envelope.reach_bound_m if trajectory.passed(envelope) else -1.0
        self.geometry_checks = 0
        self.states = 0
        self.max_deviation_rad = 0.0
        self.stop_reason: StopReason | None = None
        self.stop_message = ""

    def _commanded(self, t_s: float) -> tuple[list[float], list[float], bool]:
        """Commanded positions and accelerations (7 floats each) at trajectory time `t_s`, linear between samples,
        and whether `t_s` is a sample's time (within 1 ns)."""
        t = self._tl
        if t_s <= t[0]:
            return self._ql[0], self._al[0], t_s > t[0] - 1e-9
        if t_s >= t[-1]:
            return self._ql[-1], self._al[-1], t_s < t[-1] + 1e-9
        k = bisect.bisect_right(t, t_s) - 1
        dt = t_s - t[k]
        if dt < 1e-9:
            return self._ql[k], self._al[k], True
        if t[k + 1] - t_s < 1e-9:
            return self._ql[k + 1], self._al[k + 1], True
        w = dt / (t[k + 1] - t[k])
        q0, q1, a0, a1 = self._ql[k], self._ql[k + 1], self._al[k], self._al[k + 1]
        return ([x + w * (y - x) for x, y in zip(q0, q1)], [x + w * (y - x) for x, y in zip(a0, a1)], False)

    def observe(self, state: JointState, t_s: float) -> StopReason | None:
        """Check one measured state against the sample commanded at trajectory time `t_s` (s).

        Returns None to go on, or the `StopReason` of the first failed check (the driver must stop); after a stop,
        every further call returns the same reason. (Plain floats throughout: it runs at every control step.)
        """
        if self.stop_reason is not None:
            return self.stop_reason
        self.states += 1
        t_s = float(t_s)
        q = state.positions_rad
        ql = q.tolist()
        for j, (x, lo, hi) in enumerate(zip(ql, self._lol, self._hil)):
            if not lo <= x <= hi:
                return self._stop(StopReason.JOINT_LIMIT,
                                  f"measured joint {self._names[j]} at {x:.4f} rad (t = {t_s:.3f} s) is outside its "
                                  f"limits [{lo:.4f}, {hi:.4f}] rad (robot file plus tolerance)")
        q_cmd, a_cmd, on_sample = self._commanded(t_s)
        dev = [abs(x - c) for x, c in zip(ql, q_cmd)]
        worst = max(dev)
        if worst > self.max_deviation_rad:
            self.max_deviation_rad = worst
        if worst > self.config.max_deviation_rad:
            j = dev.index(worst)
            return self._stop(StopReason.DEVIATION,
                              f"measured joint {self._names[j]} is {worst:.4f} rad from the commanded "
                              f"{q_cmd[j]:.4f} rad at t = {t_s:.3f} s; the threshold is "
                              f"{self.config.max_deviation_rad} rad")
        if self._estimator is not None and state.torques_nm is not None:
            ext = [abs(x) for x in
                   self._estimator.external_nm(q, state.velocities_rad_s, a_cmd, state.torques_nm).tolist()]
            self._peak = [max(p, e) for p, e in zip(self._peak, ext)]
            for j, (e, lim) in enumerate(zip(ext, self._tau_liml)):
                if e > lim:
                    return self._stop(StopReason.EXTERNAL_TORQUE,
                                      f"estimated external torque at {self._names[j]} is {e:.3f} N·m at "
                                      f"t = {t_s:.3f} s (measured {state.torques_nm[j]:.3f} N·m); the threshold is "
                                      f"{lim} N·m: an unexpected contact")
        if on_sample and sum(dev) <= self._skip_l1:
            return None                     # within the slack of a checked sample (see the module docstring)
        self.geometry_checks += 1
        problem = self.envelope.geometry_problem(q, self.config.clearance_slack_m)
        if problem is not None:
            kind, message = problem
            return self._stop(StopReason(kind), f"measured state at t = {t_s:.3f} s: {message}")
        return None

    @property
    def peak_external_nm(self) -> np.ndarray | None:
        """(7,) largest |estimated external torque| per joint so far (N·m), or None (no torque measured yet)."""
        if self._peak is None or not any(x >= 0.0 for x in self._peak):
            return None
        return np.array(self._peak)

    def _stop(self, reason: StopReason, message: str) -> StopReason:
        self.stop_reason, self.stop_message = reason, message
        return reason

    def finish(self, result: ExecutionResult) -> ExecutionResult:
        """The driver's `result` with the monitor's stop reason, message and figures filled in.

        Raises:
            DriverError: the driver ran a trajectory of non-zero duration without reporting a measured state, or
                went on to complete it after the monitor asked it to stop.
        """
        if not isinstance(result, ExecutionResult):
            raise DriverError(f"_execute returned {type(result).__name__}, expected an ExecutionResult")
        if self.states == 0 and self._tl[-1] > 0.0:
            raise DriverError("the driver executed the trajectory without reporting any measured state to the "
                              "execution monitor (its _execute must call on_state with every measured state)")
        if self.stop_reason is not None:
            if result.completed:
                raise DriverError(f"the driver completed the trajectory after the monitor stopped it "
                                  f"({self.stop_reason.value}: {self.stop_message})")
            reason, message = self.stop_reason, self.stop_message
        elif not result.completed:
            reason = result.stop_reason if result.stop_reason is not StopReason.COMPLETED else StopReason.FAULT
            message = result.stop_message or "the driver stopped the motion early"
        else:
            reason, message = StopReason.COMPLETED, ""
        return dataclasses.replace(result, stop_reason=reason, stop_message=message,
                                   peak_external_torque_nm=self.peak_external_nm, states_checked=self.states)


__all__ = ["DEFAULT_EXTERNAL_TORQUE_LIMITS_NM", "ROBOT_EXTERNAL_TORQUE_LIMITS_NM", "ROBOT_DEFAULT", "MonitorConfig",
           "ExecutionMonitor"]
