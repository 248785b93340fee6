"""Model checkpoints: one file per trained model, loaded safely and checked.

A checkpoint is a `torch.save` file of a plain dict, read back with `torch.load(weights_only=True)` (tensors, numbers,
strings, bytes, lists and dicts only; no arbitrary code is unpickled on load):

    {"format": "dropfind-checkpoint", "format_version": 1, "model": "multimodal", "state": {...},
     "training": {...}, "created_utc": "..."}

`state` is the model's `EndPointModel.state()`: its configuration, feature settings, normalisation and weights.
`training` records how it was made (dataset, split sizes, epochs, seed, best validation epoch, command).
Loading a missing, truncated, foreign or unknown-model file raises `CheckpointError` naming the file and the problem.

Shipped checkpoints live in the `checkpoints` package folder (found from an editable install and a wheel alike):
`shipped_checkpoint("multimodal")`, the models trained under the bundled scenarios' `realistic` sensors (the default),
and `shipped_checkpoint("ideal/multimodal")`, the models trained on the paper's ideal-sensor datasets, in
`checkpoints/ideal/` (docs/results.md's ideal tables).
"""
from __future__ import annotations

import datetime
import io
from pathlib import Path
from typing import Any

import torch

from perception.errors import PerceptionError

FORMAT = "dropfind-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(PerceptionError):
    """A checkpoint file is missing, unreadable, foreign, of another version, or of an unknown model."""


CHECKPOINT_SETS = ("realistic", "ideal")
"""The shipped sets: `realistic` (the folder itself; trained under the bundled scenarios' realistic sensors) and
`ideal` (its `ideal/` folder; trained on the paper's ideal-sensor datasets)."""


def checkpoints_dir(sensors: str = "realistic") -> Path:
    """The folder of the shipped checkpoints trained under `sensors` (one of CHECKPOINT_SETS): `checkpoints/` next
    to the other packages, or its `ideal/` folder."""
    import checkpoints

    if sensors not in CHECKPOINT_SETS:
        raise CheckpointError(f"unknown checkpoint set {sensors!r}; valid: {', '.join(CHECKPOINT_SETS)}")
    root = Path(checkpoints.__file__).resolve().parent
    return root if sensors == "realistic" else root / sensors


def shipped_names() -> list[str]:
    """Every shipped checkpoint's name: 'multimodal', ... and 'ideal/multimodal', ..."""
    names = sorted(p.stem for p in checkpoints_dir().glob("*.pt"))
    return names + sorted(f"ideal/{p.stem}" for p in checkpoints_dir("ideal").glob("*.pt"))


def split_shipped_name(name: str) -> tuple[str, str]:
    """('realistic' or 'ideal', model name) of a shipped name such as 'b6' or 'ideal/b6'."""
    head, sep, tail = str(name).partition("/")
    return (head, tail) if sep and head in CHECKPOINT_SETS else ("realistic", str(name))


def shipped_checkpoint(name: str) -> Path:
    """Path of the shipped checkpoint of model `name`: 'multimodal' (trained under realistic sensors) or
    'ideal/multimodal' (trained on the ideal-sensor datasets)."""
    sensors, model = split_shipped_name(name)
    path = checkpoints_dir(sensors) / f"{model}.pt"
    if not path.is_file():
        have = ", ".join(shipped_names()) or "none"
        raise CheckpointError(f"no shipped checkpoint {name!r} in {checkpoints_dir(sensors)}; shipped: {have}")
    return path


def save_checkpoint(path, model, training: dict[str, Any] | None = None) -> Path:
    """Write `model` (an `EndPointModel`) to `path` atomically; returns the path."""
    from perception.data.format import atomic_write_bytes

    path = Path(path)
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "model": model.name, "state": model.state(),
               "training": dict(training or {}),
               "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    buf = io.BytesIO()
    torch.save(payload, buf)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, lambda f: f.write(buf.getvalue()))
    return path


def read_checkpoint(path) -> dict[str, Any]:
    """The checked payload dict of a checkpoint file.

    Raises:
        CheckpointError: missing file, not a torch file, truncated, foreign content, another version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable content is the same user error
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or not a torch file: "
                              f"{type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a dropfind checkpoint (a torch file of other content)")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {payload.get('format_version')!r}; this code reads "
                              f"version {FORMAT_VERSION}")
    for key in ("model", "state"):
        if key not in payload:
            raise CheckpointError(f"{path}: checkpoint lacks {key!r}")
    return payload


def load_checkpoint(path, expect_model: str | None = None):
    """The `EndPointModel` stored in a checkpoint file.

    Args:
        path: the file.
        expect_model: refuse a checkpoint of another model (e.g. 'multimodal' for fine-tuning).

    Raises:
        CheckpointError: see `read_checkpoint`; an unknown or unexpected model name; a state that does not fit the
            model's configuration.
    """
    from perception.models import load_all

    payload = read_checkpoint(path)
    name = payload["model"]
    models = load_all()
    if name not in models:
        raise CheckpointError(f"{path}: unknown model {name!r}; models are {', '.join(sorted(models))}")
    if expect_model is not None and name != expect_model:
        raise CheckpointError(f"{path}: a {name!r} checkpoint, expected {expect_model!r}")
    try:
        model = models[name].from_state(payload["state"])
    except (KeyError, ValueError, RuntimeError, TypeError) as exc:
        raise CheckpointError(f"{path}: the {name!r} state does not load ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200] if str(exc) else ''})") from None
    model.training = payload.get("training", {})
    return model
