"""The interface every end-location model implements, its prediction type and the model registry.

A model maps what a robot has when the object leaves its view (`perception.data.observation.Observation`) and the
setup's
`Calibration` to a `Prediction`: the 135-point complete trajectory in wrist px and the end location on the table in
world metres. Models never see a `Truth`.

Every model answers every drop of valid shape (silence, no impact, clipped audio, a dead channel, a track of one real
point): `predict_batch` returns one `Prediction` per drop, or raises `perception.errors.PredictionError` whose
`reason` says why (a malformed input, audio shorter than `MIN_AUDIO_SAMPLES`, a non-finite answer). The checks
live in the concrete `predict_batch`, so no model can skip them; models implement `_predict_batch`.

Registry: `MODELS` maps a model name ('b1' ... 'b6', 'multimodal') to its class; `register` adds one. Checkpoints
(`perception.learning.checkpoint`) store a model's name and `state()`, and `MODELS[name].from_state(state)` rebuilds it.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from perception.data.observation import Calibration, Observation, ObservationError
from perception.errors import PredictionError
from perception.models.threads import single_threaded
from perception.vision.trajectory import OBSERVED_LEN

COMPLETE_LEN = 135
MIN_AUDIO_SAMPLES = 64
"""Shortest clip (samples, 1.3 ms at 48 kHz) a model that uses audio accepts: the onset detector's and the high-pass
filter's least input. A capture window is 3 s."""


@dataclass(frozen=True)
class Prediction:
    """A model's answer for one drop.

    Attributes:
        trajectory_px: (135, 2) predicted complete trajectory, absolute wrist px at the release pose (the first 65
            rows are the observed part as the model reproduces it).
        end_xy_m: (2,) predicted end location, world xy on the table (m).
    """

    trajectory_px: np.ndarray
    end_xy_m: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.trajectory_px, dtype=float)
        e = np.asarray(self.end_xy_m, dtype=float).reshape(-1)
        if t.shape != (COMPLETE_LEN, 2):
            raise ObservationError(f"trajectory_px must be ({COMPLETE_LEN}, 2), got {t.shape}")
        if e.shape != (2,):
            raise ObservationError(f"end_xy_m must be (2,), got {e.shape}")
        object.__setattr__(self, "trajectory_px", t)
        object.__setattr__(self, "end_xy_m", e)


class EndPointModel(abc.ABC):
    """Base class of the multimodal model and the baselines.

    Subclasses set `name` (the registry key) and implement `_predict_batch`, `state` and `from_state`.
    """

    name: str = ""
    uses_audio: bool = True
    uses_track: bool = True

    def predict_batch(self, observations: Sequence[Observation], calibration: Calibration) -> list[Prediction]:
        """Predictions for several drops of one setup, in order; each drop's answer does not depend on the others.

        Raises:
            PredictionError: a drop the model cannot answer (`reason`: `invalid_observation`, `audio_too_short`,
                `non_finite_output`); the message names the drop's index in the batch.
        """
        observations = list(observations)
        for i, obs in enumerate(observations):
            if not isinstance(obs, Observation):
                raise ObservationError(f"drop {i}: expected a perception.data.observation.Observation, got "
                                       f"{type(obs).__name__}")
            if self.uses_audio and obs.audio.shape[1] < MIN_AUDIO_SAMPLES:
                raise PredictionError(f"drop {i}: {obs.audio.shape[1]} audio samples; {self.name} needs at least "
                                      f"{MIN_AUDIO_SAMPLES}", "audio_too_short")
        if not isinstance(calibration, Calibration):
            raise ObservationError(f"expected a perception.data.observation.Calibration, got "
                                   f"{type(calibration).__name__}")
        if not observations:
            return []
        predictions = self._predict_batch(observations, calibration)
        for i, p in enumerate(predictions):
            if not (np.all(np.isfinite(p.trajectory_px)) and np.all(np.isfinite(p.end_xy_m))):
                raise PredictionError(f"drop {i}: {self.name} gave a non-finite prediction", "non_finite_output")
        return predictions

    @abc.abstractmethod
    def _predict_batch(self, observations: list[Observation], calibration: Calibration) -> list[Prediction]:
        """Predictions for a non-empty list of checked Observations of one setup, in order."""

    def predict(self, observation: Observation, calibration: Calibration) -> Prediction:
        """The prediction for one drop (the robot's case), computed on one thread (`perception.models.threads`: a single
        drop's work is too small to gain from more; on two cores two threads make it slower)."""
        with single_threaded():
            return self.predict_batch([observation], calibration)[0]

    @abc.abstractmethod
    def state(self) -> dict[str, Any]:
        """Everything needed to rebuild the model (configuration, feature settings, normalisation, weights)."""

    @classmethod
    @abc.abstractmethod
    def from_state(cls, state: dict[str, Any]) -> "EndPointModel":
        """Rebuild a model from `state()`."""

    def describe(self) -> str:
        return self.name


MODELS: dict[str, type[EndPointModel]] = {}


def register(cls: type[EndPointModel]) -> type[EndPointModel]:
    """Class decorator: add a model class to `MODELS` under its `name`."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    MODELS[cls.name] = cls
    return cls


def end_from_trajectory(trajectory_px: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(..., 2) world xy (m) of the last point of (..., 135, 2) trajectories, on the object's rest plane."""
    t = np.asarray(trajectory_px, dtype=float)
    last = t[..., -1, :].reshape(-1, 2)
    return calibration.wrist_px_to_xy(last).reshape(t.shape[:-2] + (2,))


def check_observed_batch(observed_px: np.ndarray) -> np.ndarray:
    a = np.asarray(observed_px, dtype=float)
    if a.ndim != 3 or a.shape[1:] != (OBSERVED_LEN, 2):
        raise ObservationError(f"observed tracks must be (B, {OBSERVED_LEN}, 2), got {a.shape}")
    return a
