"""Contact events between the dropped object and its surroundings, as the audio synthesis and the tests read them.

The world records one `ContactSample` row per physics step in which the object touches something. Rows are kept as
arrays in a `ContactLog`; `ContactLog.impacts()` groups them into impacts (contact made while approaching faster than a
threshold) and `ContactLog.sliding()` returns the rows where the object slides or rolls on a surface.
Times are in seconds of sim time with the release at t = 0; positions in the world frame (m).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SURFACES = ("table", "floor", "robot")


@dataclass(frozen=True)
class Impact:
    """One impact: the contact made in one physics step while the object approached the surface.

    Attributes:
        t_s: sim time of the step in which contact was made (s, release at 0).
        position_m: (3,) contact point, normal-force weighted mean of the step's contact points (world, m).
        impulse_Ns: normal impulse transferred in that step (N·s).
        approach_speed_mps: normal speed of the contact point towards the surface just before contact (m/s).
        surface: one of SURFACES.
    """

    t_s: float
    position_m: np.ndarray
    impulse_Ns: float
    approach_speed_mps: float
    surface: str


@dataclass
class ContactLog:
    """Per-step contact rows of one drop (S rows). Append with `add`; `arrays()` gives them as numpy arrays."""

    time_step_s: float
    t_s: list = field(default_factory=list)
    position_m: list = field(default_factory=list)
    normal_impulse_Ns: list = field(default_factory=list)
    approach_speed_mps: list = field(default_factory=list)
    slip_speed_mps: list = field(default_factory=list)
    surface: list = field(default_factory=list)
    new_contact: list = field(default_factory=list)

    def add(self, t_s: float, position_m, normal_impulse_Ns: float, approach_speed_mps: float,
            slip_speed_mps: float, surface: str, new_contact: bool) -> None:
        """Append one step's contact with one surface.

        Args:
            approach_speed_mps: speed of the contact point along the surface normal towards it, taken from the
                object's velocity before the step (m/s, positive when approaching).
            slip_speed_mps: tangential speed of the object's material point at the contact (m/s).
            new_contact: True when the object did not touch this surface in the previous step.
        """
        if surface not in SURFACES:
            raise ValueError(f"surface {surface!r} is not one of {', '.join(SURFACES)}")
        self.t_s.append(float(t_s))
        self.position_m.append(np.asarray(position_m, dtype=float))
        self.normal_impulse_Ns.append(float(normal_impulse_Ns))
        self.approach_speed_mps.append(float(approach_speed_mps))
        self.slip_speed_mps.append(float(slip_speed_mps))
        self.surface.append(surface)
        self.new_contact.append(bool(new_contact))

    def __len__(self) -> int:
        return len(self.t_s)

    def arrays(self) -> dict[str, np.ndarray]:
        """The rows as arrays: t_s (S,), position_m (S, 3), normal_impulse_Ns (S,), approach_speed_mps (S,),
        slip_speed_mps (S,), surface (S,) str, new_contact (S,) bool."""
        return {
            "t_s": np.asarray(self.t_s, dtype=float),
            "position_m": np.asarray(self.position_m, dtype=float).reshape(-1, 3),
            "normal_impulse_Ns": np.asarray(self.normal_impulse_Ns, dtype=float),
            "approach_speed_mps": np.asarray(self.approach_speed_mps, dtype=float),
            "slip_speed_mps": np.asarray(self.slip_speed_mps, dtype=float),
            "surface": np.asarray(self.surface, dtype=object),
            "new_contact": np.asarray(self.new_contact, dtype=bool),
        }

    def impacts(self, min_approach_speed_mps: float = 0.05) -> list[Impact]:
        """Collisions faster than `min_approach_speed_mps`, in time order.

        Bullet resolves a collision over a few steps (the object keeps approaching while the solver removes the
        penetration), so consecutive steps on the same surface that all approach faster than the threshold form one
        impact: their impulses add up, the position is their impulse-weighted mean, and the approach speed and time
        are those of the first step.
        """
        out: list[Impact] = []
        open_impact: dict[str, tuple[int, int]] = {}  # surface -> (index in out, last row merged into it)
        for i in range(len(self)):
            if self.approach_speed_mps[i] < min_approach_speed_mps or self.normal_impulse_Ns[i] <= 0.0:
                continue
            surface = self.surface[i]
            k, j = open_impact.get(surface, (None, None))
            if k is not None and abs(self.t_s[i] - self.t_s[j] - self.time_step_s) < 1e-9:
                prev = out[k]
                total = prev.impulse_Ns + self.normal_impulse_Ns[i]
                pos = (prev.position_m * prev.impulse_Ns + self.position_m[i] * self.normal_impulse_Ns[i]) / total
                out[k] = Impact(prev.t_s, pos, total, prev.approach_speed_mps, surface)
            else:
                k = len(out)
                out.append(Impact(self.t_s[i], self.position_m[i], self.normal_impulse_Ns[i],
                                  self.approach_speed_mps[i], surface))
            open_impact[surface] = (k, i)
        return out

    def sliding(self, min_slip_speed_mps: float = 0.01) -> np.ndarray:
        """Indices of rows where the object slides or rolls on a surface faster than `min_slip_speed_mps`."""
        slip = np.asarray(self.slip_speed_mps, dtype=float)
        return np.flatnonzero(slip >= min_slip_speed_mps)
