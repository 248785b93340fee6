"""Where to look first: the end-location predictors the recovery stack can use, by name.

- `search-only`: no prediction; the search starts at the release point (the grasp frame's xy when the object was let
  go). Measures what the prediction is worth.
- anything else: the project's trained predictor, `perception.predictor.Predictor.load(name)`; `None` or
  `"multimodal"` is the shipped multimodal checkpoint, a path names a checkpoint file, another word a model name.
  It takes the 7-channel audio, the observed wrist track (65, 2) and the calibration, exactly what the robot has.

Every predictor answers `predict(observation) -> PredictedEnd`. A drop with no observed track (the wrist camera
never saw the object) falls back to the release point whatever the predictor; a drop the model declines
(`perception.errors.PredictionError`: too short a clip, a non-finite answer, a malformed input) falls back to the last
observed point. The answer says so (`source`) and why (`fallback_reason`).
"""
from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from recovery.drop_observation import DropObservation
from recovery.errors import RecoveryError

SEARCH_ONLY = "search-only"
DEFAULT_MODEL = "multimodal"


class PredictorUnavailable(RecoveryError):
    """The requested predictor cannot be loaded (the predictor module is missing, or its checkpoint is)."""


@dataclass(frozen=True, eq=False)
class PredictedEnd:
    """A predictor's answer for one drop.

    Attributes:
        end_xy_m: (2,) where the object is expected to rest, world xy (m).
        trajectory_px: (135, 2) predicted complete trajectory in wrist px at the release pose, or None.
        source: what produced `end_xy_m`: the predictor's name, or the fallback "release_point" or
            "last_observed_point".
        seconds: wall time of the prediction (s).
        fallback_reason: why the model's answer was not used (the `PredictionError` reason and message), or None.
    """

    end_xy_m: np.ndarray
    trajectory_px: np.ndarray | None
    source: str
    seconds: float
    fallback_reason: str | None = None


class EndPredictor(abc.ABC):
    """Maps a `DropObservation` to a `PredictedEnd`."""

    name: str = ""

    @abc.abstractmethod
    def predict(self, observation: DropObservation) -> PredictedEnd:
        """The predicted end location of one drop."""


class SearchOnlyPredictor(EndPredictor):
    """No prediction: the release point (the grasp frame's xy when the object was let go)."""

    name = SEARCH_ONLY

    def predict(self, observation: DropObservation) -> PredictedEnd:
        return PredictedEnd(np.array(observation.release_xy_m, dtype=float), None, "release_point", 0.0)


class ModelPredictor(EndPredictor):
    """The trained predictor of `perception.predictor` (audio + observed track + calibration).

    Args:
        model: a loaded `perception.predictor.Predictor` (anything with `name` and
            `predict(audio, observed_px, calibration)` returning `trajectory_px` (135, 2) and `end_xy_m` (2,)).
        name: what reports, plots and logs call it (default: the model's own name); `load_predictor` passes the
            shipped name it was asked for, so that 'ideal/multimodal' is not reported as the default 'multimodal'.
    """

    def __init__(self, model, name: str | None = None):
        self.model = model
        self.name = str(name) if name is not None else str(getattr(model, "name", DEFAULT_MODEL))

    def predict(self, observation: DropObservation) -> PredictedEnd:
        if observation.observed_px is None or observation.audio is None:
            return PredictedEnd(np.array(observation.release_xy_m, dtype=float), None, "release_point", 0.0)
        from perception.errors import PredictionError

        t0 = time.perf_counter()
        try:
            pred = self.model.predict(observation.audio, observation.observed_px, observation.calibration)
        except PredictionError as exc:
            last = observation.calibration.wrist_px_to_xy(observation.observed_px[-1:])[0]
            return PredictedEnd(np.asarray(last, dtype=float), None, "last_observed_point",
                                time.perf_counter() - t0, f"{exc.reason}: {exc}")
        end = np.asarray(pred.end_xy_m, dtype=float).reshape(-1)
        traj = np.asarray(pred.trajectory_px, dtype=float)
        if end.shape != (2,) or not np.all(np.isfinite(end)):
            raise RecoveryError(f"predictor {self.name!r} returned end_xy_m {end!r}; expected 2 finite numbers (m)")
        return PredictedEnd(end, traj, self.name, time.perf_counter() - t0)


def _load_model(name: str | None) -> EndPredictor:
    try:
        from perception.predictor import Predictor
    except ImportError as exc:
        raise PredictorUnavailable(f"predictor {name or DEFAULT_MODEL!r}: perception.predictor is not available "
                                   f"({exc}); use --predictor {SEARCH_ONLY}") from None
    path = None if name in (None, DEFAULT_MODEL) else name
    from perception.errors import PerceptionError

    try:
        return ModelPredictor(Predictor.load(path), name=_reported_name(name))
    except (PerceptionError, OSError, ValueError, KeyError, RuntimeError) as exc:
        raise PredictorUnavailable(f"predictor {name or DEFAULT_MODEL!r} could not be loaded: {exc}") from None


def _reported_name(name: str | None) -> str | None:
    """The shipped name a model was loaded by ('multimodal', 'ideal/b6'), or None for a checkpoint path (the model's
    own name is used then)."""
    from perception.learning.checkpoint import shipped_names

    key = DEFAULT_MODEL if name is None else str(name)
    return key if key in shipped_names() else None


PREDICTORS: dict[str, Callable[[], EndPredictor]] = {SEARCH_ONLY: SearchOnlyPredictor}
"""Predictors that need no checkpoint, by name; any other name goes to `perception.predictor`."""


def default_model_for(sensors_preset: str) -> str:
    """The shipped multimodal model for a scenario's sensor preset: 'ideal/multimodal' (trained on the paper's
    ideal-sensor dataset) under `ideal`, DEFAULT_MODEL (trained under realistic sensors) otherwise."""
    return f"ideal/{DEFAULT_MODEL}" if sensors_preset == "ideal" else DEFAULT_MODEL


def load_predictor(name: str | None = None) -> EndPredictor:
    """The predictor called `name` (None: the shipped multimodal model).

    Raises:
        PredictorUnavailable: the model cannot be loaded (missing module or checkpoint); the message says what to use.
    """
    if name in PREDICTORS:
        return PREDICTORS[name]()
    return _load_model(name)


__all__ = ["SEARCH_ONLY", "DEFAULT_MODEL", "default_model_for", "PredictedEnd", "EndPredictor", "SearchOnlyPredictor",
           "ModelPredictor", "PredictorUnavailable", "PREDICTORS", "load_predictor"]
