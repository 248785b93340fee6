"""External joint torque from measured joint torques and the robot's rigid-body model: the contact signal a real arm
has.

    tau_external = tau_measured - RNEA(q, v, a)

with `pin.rnea` (recursive Newton-Euler inverse dynamics) over the URDF's inertias and gravity: `q`, `v` the measured
joint positions and velocities, `a` the accelerations the trajectory commands at that moment. In free motion the
residual is the model's error (friction, the motors' own dynamics, a light payload); a contact adds the torque of its
force at every joint between the base and the contact point. The Gen3 reports the joint torques of its torque sensors
in its cyclic feedback; the PyBullet driver reports its motors' applied torques.

`contact_wrench` turns a change of the external torque into the wrench of the force behind it at one frame: at
rest, tau_measured = g(q) - J(q)^T w, with w the wrench (force, moment) the surroundings apply at the frame, so the
external torque is -J^T w, solved for w in the least-squares sense (7 equations, 6 unknowns). Taken as the change
between two estimates at (nearly) one pose, the model's own error cancels.

The finger joints, which the arm's state does not carry, are held at `finger_m` in the model (the open position by
default: the 2F-85's fingers weigh about 0.14 kg, so where they are moves the residual by a few mN·m).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from devices.pin_config import PinConfiguration
from robots.description import RobotDescription
from robots.kinematics import arm_kinematics


class ExternalTorqueEstimator:
    """`external_nm(q, v, a, tau)`: (7,) estimated external torque per arm joint (N·m).

    Args:
        robot: the robot description (its URDF's inertias; gravity along world -z, 9.81 m/s^2).
        finger_m: finger joint position used in the model (m per finger; None = the open position).
    """

    def __init__(self, robot: RobotDescription, finger_m: float | None = None):
        kin = arm_kinematics(robot)
        # A model and data of its own: the envelope's kinematics share the cached model's data.
        self._model = kin.model.copy()
        self._model.gravity = pin.Motion(np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0]))
        self._data = self._model.createData()
        self._kin = kin
        self._finger_m = float(robot.finger_open_m if finger_m is None else finger_m)
        self._v = np.zeros(self._model.nv)
        self._a = np.zeros(self._model.nv)
        self._iv = kin.v_index
        self._to_pin = PinConfiguration(kin, self._finger_m)

    def model_torque_nm(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """(7,) joint torques (N·m) the rigid-body model needs for accelerations `a` (7,) rad/s^2 at positions `q`
        (7,) rad and velocities `v` (7,) rad/s, gravity included."""
        self._v[self._iv] = v
        self._a[self._iv] = a
        tau = pin.rnea(self._model, self._data, self._to_pin.convert(np.asarray(q, dtype=float)), self._v, self._a)
        return tau[self._iv]

    def external_nm(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, tau_measured: np.ndarray) -> np.ndarray:
        """(7,) measured minus model joint torque (N·m): the estimate of the external torque at each joint."""
        return np.asarray(tau_measured, dtype=float) - self.model_torque_nm(q, v, a)

    def contact_wrench(self, q: np.ndarray, d_tau_nm: np.ndarray, frame: str) -> np.ndarray:
        """(6,) wrench (force N, then moment N·m about the frame's origin, both in world axes) that the surroundings
        apply at `frame` and that explains the change `d_tau_nm` (7,) of the external-torque estimate (`external_nm`)
        at rest at `q` (7,) rad (see the module docstring). A push up on the frame gives a positive force z."""
        fid = self._kin.frame_id(frame)
        q_pin = self._to_pin.convert(np.asarray(q, dtype=float))
        J = pin.computeFrameJacobian(self._model, self._data, q_pin, fid,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, self._iv]
        wrench, *_ = np.linalg.lstsq(J.T, -np.asarray(d_tau_nm, dtype=float), rcond=None)
        return wrench


_ESTIMATORS: dict[int, tuple[RobotDescription, ExternalTorqueEstimator]] = {}


def estimator_for(robot: RobotDescription) -> ExternalTorqueEstimator:
    """One shared estimator per robot description (it holds the description, so its id is not reused)."""
    entry = _ESTIMATORS.get(id(robot))
    if entry is None or entry[0] is not robot:
        entry = _ESTIMATORS[id(robot)] = (robot, ExternalTorqueEstimator(robot))
    return entry[1]


__all__ = ["ExternalTorqueEstimator", "estimator_for"]
