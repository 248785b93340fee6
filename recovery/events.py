"""The recovery episode's event log: each step as one JSON line and one readable line.

Every step of the state machine (drop -> predict -> plan -> move -> look -> re-centre -> grasp -> verify, and the
ask-for-help / park / done steps) emits an `Event`: the step's name, the driver clock and wall clock at that moment,
and a flat mapping of the step's facts (SI units; names carry the unit). `EventLog` keeps the events in memory,
writes each as one JSON line to an open text stream when given one, and prints each as one readable line through
`echo` (e.g. `print`) when given one.

    log = EventLog(jsonl=open("events.jsonl", "w"), echo=print, trial=3)
    log.emit("predict", sim_time_s=3.0, end_xy_m=[0.61, 0.04], predictor="multimodal")
    # [trial 3  t=  3.00 s] predict   end_xy_m=(0.610, 0.040) predictor=multimodal
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import IO, Any, Callable

import numpy as np

STEPS = ("drop", "predict", "plan", "move", "look", "recentre", "grasp", "verify", "ask_for_help", "park", "done")
"""Valid event names, in the order the state machine normally visits them."""


class EventError(ValueError):
    """An event name outside `STEPS`, or event data that cannot be written as JSON."""


def _jsonable(value: Any) -> Any:
    """`value` with numpy scalars and arrays turned into plain floats, ints, bools and lists."""
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if np.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if value is None or isinstance(value, (str, int, bool)):
        return value
    raise EventError(f"event data value {value!r} of type {type(value).__name__} is not JSON-serialisable; "
                     "use numbers, strings, bools, lists or numpy arrays")


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, list):
        return "(" + ", ".join(_short(v) for v in value) + ")"
    if value is None:
        return "-"
    return str(value)


@dataclass(frozen=True)
class Event:
    """One step of a recovery episode.

    Attributes:
        name: one of `STEPS`.
        sim_time_s: the driver clock when the event was emitted (s; simulated time for the PyBullet driver).
        wall_time_s: wall-clock seconds since the log was created.
        data: the step's facts (JSON-ready values).
        trial: the trial number the event belongs to, or None.
    """

    name: str
    sim_time_s: float
    wall_time_s: float
    data: dict = field(default_factory=dict)
    trial: int | None = None

    def to_dict(self) -> dict:
        return {"trial": self.trial, "event": self.name, "sim_time_s": self.sim_time_s,
                "wall_time_s": self.wall_time_s, **self.data}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))

    def readable(self) -> str:
        """One line: `[trial 3  t=  3.00 s] predict   end_xy_m=(0.610, 0.040) ...`."""
        head = f"[trial {self.trial}  t={self.sim_time_s:6.2f} s]" if self.trial is not None \
            else f"[t={self.sim_time_s:6.2f} s]"
        body = " ".join(f"{k}={_short(v)}" for k, v in self.data.items())
        return f"{head} {self.name:<12} {body}".rstrip()


class EventLog:
    """Collects the events of one episode; optionally writes JSON lines and prints readable lines.

    Args:
        jsonl: an open text stream that receives one JSON line per event (flushed per line), or None.
        echo: called with each event's readable line (e.g. `print`), or None for silence.
        trial: trial number stamped on every event.
    """

    def __init__(self, jsonl: IO[str] | None = None, echo: Callable[[str], Any] | None = None,
                 trial: int | None = None):
        self.jsonl = jsonl
        self.echo = echo
        self.trial = trial
        self.events: list[Event] = []
        self._t0 = time.perf_counter()

    def emit(self, name: str, sim_time_s: float, **data: Any) -> Event:
        """Record one event.

        Args:
            name: one of `STEPS`.
            sim_time_s: the driver clock now (s).
            **data: the step's facts (numbers, strings, bools, lists, numpy arrays).

        Raises:
            EventError: unknown name, or data that is not JSON-serialisable.
        """
        if name not in STEPS:
            raise EventError(f"event {name!r} is not a recovery step; valid steps are {', '.join(STEPS)}")
        event = Event(name, float(sim_time_s), time.perf_counter() - self._t0, _jsonable(data), self.trial)
        self.events.append(event)
        if self.jsonl is not None:
            self.jsonl.write(event.to_json() + "\n")
            self.jsonl.flush()
        if self.echo is not None:
            self.echo(event.readable())
        return event

    def names(self) -> list[str]:
        """The event names in order."""
        return [e.name for e in self.events]

    def count(self, name: str) -> int:
        return sum(1 for e in self.events if e.name == name)


__all__ = ["STEPS", "Event", "EventLog", "EventError"]
