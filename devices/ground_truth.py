"""Ground truth of an episode: what only a simulator knows, for metrics and reports, never for the robot.

A rig may carry a `GroundTruth` (the simulated rig does, `sim.rig.SimGroundTruth`); a real rig does not, and every
outcome that needs it is reported as not verified (`demo.trial`: outcome "grasped_unverified", end error null).
"""
from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HeldTruth:
    """Whether the object is really held.

    Attributes:
        held: both fingers touch the object and its centre is at least `min_lift_m` above its rest height.
        height_m: the object's centre height above the table top (m).
        fingers_touching: how many fingers touch the object (0, 1 or 2).
    """

    held: bool
    height_m: float
    fingers_touching: int


@dataclass(frozen=True, eq=False)
class DropTruth:
    """The true motion of the last drop (release at t = 0).

    Attributes:
        t_s: (N,) times (s). position_m: (N, 3) object centre (m). quaternion_xyzw: (N, 4).
        rest_time_s: when the object came to rest (None: not within the capture).
        left_table, hit_robot: the object fell off the table / touched the arm.
        impacts: the contact events (`sim.contacts.Impact`-like: t_s, position_m), first first.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    quaternion_xyzw: np.ndarray
    rest_time_s: float | None
    left_table: bool
    hit_robot: bool
    impacts: tuple = ()

    @property
    def end_position_m(self) -> np.ndarray:
        return self.position_m[-1]


class GroundTruth(abc.ABC):
    """What the metrics may ask a simulator."""

    @abc.abstractmethod
    def object_position_m(self) -> np.ndarray:
        """(3,) the object's true centre now (m)."""

    @abc.abstractmethod
    def object_held(self, rest_height_m: float, min_lift_m: float) -> HeldTruth:
        """Whether the gripper really holds the object (see `HeldTruth`)."""

    @abc.abstractmethod
    def last_drop(self) -> DropTruth:
        """The true motion of the last drop."""

    @abc.abstractmethod
    def arm_table_contact_steps(self) -> int:
        """Physics steps since the driver connected with a contact between the arm and the table or floor."""


__all__ = ["HeldTruth", "DropTruth", "GroundTruth"]
