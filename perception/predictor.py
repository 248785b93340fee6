"""The predictor the recovery stack uses: where will the dropped object end?

    from perception.predictor import Predictor
    p = Predictor.load()                               # the shipped multimodal checkpoint
    p = Predictor.load("b6")                           # another shipped model, by name ('b1' needs no checkpoint)
    p = Predictor.load("ideal/multimodal")             # the model trained on the paper's ideal-sensor dataset
    p = Predictor.load("checkpoints/multimodal.pt")    # any checkpoint file
    pred = p.predict(audio, observed_px, calibration)
    pred.trajectory_px                                 # (135, 2) wrist px at the release pose
    pred.end_xy_m                                      # (2,) world xy on the table (m)

Inputs are checked at the boundary: audio (7, N) float full-scale at 48 kHz, finite; observed_px (65, 2) finite wrist
px; calibration a `perception.data.observation.Calibration`. Every well-formed drop gets an answer (silence, no impact,
clipping, a dead channel, a short track); a drop no model can answer raises `perception.errors.PredictionError`, whose
`reason` says why (`ObservationError`, one of them, names a malformed input). A missing, damaged or foreign checkpoint
raises `CheckpointError`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from perception.data.observation import SAMPLE_RATE_HZ, Calibration, Observation, ObservationError
from perception.learning.checkpoint import (CheckpointError, load_checkpoint, shipped_checkpoint, shipped_names,
                                           split_shipped_name)
from perception.models.base import EndPointModel, Prediction

DEFAULT_MODEL = "multimodal"


class Predictor:
    """A loaded end-location model behind a checked API.

    Attributes:
        model: the `EndPointModel`. name: its registry name. source: where it was loaded from.
    """

    def __init__(self, model: EndPointModel, source: str):
        self.model = model
        self.name = model.name
        self.source = source

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Predictor":
        """The shipped multimodal model (None), a shipped model by name ('b6'; 'ideal/b6' for the set trained under
        ideal sensors), or a checkpoint file.

        Raises:
            CheckpointError: no such file or shipped model, or a damaged / foreign checkpoint.
        """
        from perception.models import load_all

        if path is None:
            path = DEFAULT_MODEL
        text = str(path)
        models = load_all()
        _, model_name = split_shipped_name(text)
        if model_name in models and not Path(text).exists():
            if model_name == "b1":
                return cls(models["b1"](), "b1 (no checkpoint)")
            file = shipped_checkpoint(text)
            return cls(load_checkpoint(file), str(file))
        file = Path(path)
        if not file.is_file():
            raise CheckpointError(f"{file}: no such checkpoint file; give a .pt path or a shipped model name "
                                  f"({', '.join(shipped_names())}, b1)")
        return cls(load_checkpoint(file), str(file))

    def predict(self, audio, observed_px, calibration: Calibration, sample_rate: int = SAMPLE_RATE_HZ) -> Prediction:
        """The predicted complete trajectory (135, 2) wrist px and end location (2,) world m of one drop.

        Raises:
            PredictionError: the drop cannot be answered (`reason` says why).
        """
        if not isinstance(calibration, Calibration):
            raise ObservationError(f"calibration must be a perception.data.observation.Calibration, got "
                                   f"{type(calibration).__name__}")
        return self.model.predict(Observation(np.asarray(audio), np.asarray(observed_px), sample_rate), calibration)

    def __repr__(self) -> str:
        return f"Predictor({self.model.describe()}, from {self.source})"
