"""perception.models.threads: a one-drop prediction runs with every numeric thread pool at one thread, and the process's
settings are restored afterwards (also after an error)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info

from perception.data.observation import Calibration, Observation
from perception.models.base import EndPointModel, Prediction
from perception.models.threads import single_threaded


def _pool_threads() -> list[int]:
    return [pool["num_threads"] for pool in threadpool_info()]


class _Recorder(EndPointModel):
    """Records the thread settings its `_predict_batch` runs under."""

    name = "recorder"

    def __init__(self, fail: bool = False):
        self.fail = fail
        self.seen: list = []

    def _predict_batch(self, observations, calibration):
        self.seen.append((torch.get_num_threads(), _pool_threads()))
        if self.fail:
            raise RuntimeError("model failed")
        return [Prediction(np.zeros((135, 2)), np.zeros(2)) for _ in observations]

    def state(self):
        return {}

    @classmethod
    def from_state(cls, state):
        return cls()


@pytest.fixture
def two_threads():
    """Torch and the pools at two threads (the default on a 2-core machine), restored after the test."""
    before_torch = torch.get_num_threads()
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=2):
        torch.set_num_threads(2)
        yield
    torch.set_num_threads(before_torch)


def test_a_one_drop_prediction_runs_on_one_thread_and_restores_the_settings(two_threads):
    obs = Observation(np.zeros((7, 4800), dtype=np.float32), np.zeros((65, 2)), 48000)
    cal = Calibration.__new__(Calibration)             # predict only checks its type; the recorder never reads it
    before = (torch.get_num_threads(), _pool_threads())
    assert before[0] == 2 and any(n == 2 for n in before[1])
    model = _Recorder()
    model.predict(obs, cal)
    threads, pools = model.seen[0]
    assert threads == 1 and pools and all(n == 1 for n in pools)
    assert (torch.get_num_threads(), _pool_threads()) == before
    failing = _Recorder(fail=True)
    with pytest.raises(RuntimeError, match="model failed"):
        failing.predict(obs, cal)
    assert failing.seen[0][0] == 1
    assert (torch.get_num_threads(), _pool_threads()) == before


def test_single_threaded_nests(two_threads):
    with single_threaded():
        with single_threaded():
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 1 and all(n == 1 for n in _pool_threads())
    assert torch.get_num_threads() == 2
