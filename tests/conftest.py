"""Shared fixtures: one tiny generated dataset per test session (cube_30cm, 10 accepted drops, split 8/1/1).

Tests must not write into it (copy it first: `shutil.copytree(tiny_dataset, tmp_path / "ds")`), except for caches
under its `features/` folder, which any test may fill.
"""
from __future__ import annotations

from pathlib import Path

import pytest

TINY_COUNT = 10
TINY_SEED = 70000


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """Path of a complete 10-drop cube_30cm_ideal dataset (the paper's sensors, as the shipped models saw) (seeds from 70000), generated once per session."""
    from datagen.generate import generate

    out = tmp_path_factory.mktemp("tiny") / "tiny"
    res = generate("cube_30cm_ideal", TINY_COUNT, TINY_SEED, out, workers=1, progress=False, log=lambda msg: None)
    assert res.complete and res.accepted == TINY_COUNT
    return out
