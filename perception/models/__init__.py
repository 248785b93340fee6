"""End-location models: the multimodal network and the baselines B1-B6, all behind `EndPointModel`.

`MODELS` (name -> class) is filled as the model modules are imported; `perception.models.load_all()` imports them.
"""
from __future__ import annotations

import importlib

from perception.models.base import MODELS, EndPointModel, Prediction, register

MODEL_MODULES = ("perception.models.b1", "perception.models.b6", "perception.models.networks")


def load_all() -> dict:
    """Import every model module (registering its classes) and return `MODELS`."""
    for mod in MODEL_MODULES:
        importlib.import_module(mod)
    return MODELS


__all__ = ["MODELS", "EndPointModel", "Prediction", "register", "load_all"]
