"""Fast conversion of one arm joint vector to a Pinocchio configuration, for checks that run at every control step.

`robots.kinematics.ArmKinematics.to_pin` validates and loops in Python; the execution monitor converts every measured
state (1 kHz), so it uses this precomputed, vectorised form of the same conversion (tests/test_monitor.py checks the
two agree).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin


class PinConfiguration:
    """`convert(q)`: (nq,) Pinocchio configuration of the (7,) arm angles `q` (rad), fingers at `finger_m` (m).

    Continuous joints become (cos, sin); the returned array is reused by the next call (copy it to keep it).
    """

    def __init__(self, kin, finger_m: float):
        self._q_pin = pin.neutral(kin.model).copy()
        self._q_pin[kin.finger_q_index] = finger_m
        cont = np.asarray(kin.continuous, dtype=bool)
        self._cont = np.flatnonzero(cont)
        self._lim = np.flatnonzero(~cont)
        self._iq_cos = kin.q_index[cont]
        self._iq_sin = kin.q_index[cont] + 1
        self._iq_lim = kin.q_index[~cont]

    def convert(self, q: np.ndarray) -> np.ndarray:
        out = self._q_pin
        qc = q[self._cont]
        out[self._iq_cos] = np.cos(qc)
        out[self._iq_sin] = np.sin(qc)
        out[self._iq_lim] = q[self._lim]
        return out


__all__ = ["PinConfiguration"]
