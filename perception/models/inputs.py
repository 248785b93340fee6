"""Model inputs and targets of the learned models, built from Observations and the Calibration only (targets from
Truth).

Table-plane coordinates: wrist px are mapped onto the plane of the object's centre at rest with the calibrated wrist
camera (`Calibration.wrist_px_to_xy`), in units of `XY_SCALE_M`, relative either to the model's reference point (the
mean first observed point of its training set: where the arm releases) or to the last observed point.

- `track_features`: (B, 65, 4) = [(xy - ref) / s, (xy - xy_last) / s] per observed point.
- `gcc_input`: (T, D) GCC-PHAT frames of one clip (`perception.gcc_features`).
- `waveform_input`: (S, 7) the onset-aligned clip at 24 kHz for B2 (the paper's T x 7 image), float16.
- `post_targets_xy` / `complete_targets_xy`: the truth trajectory on the table plane; its last point replaced by the
  true end location, which is what the displacement error measures.
"""
from __future__ import annotations

import numpy as np

from perception.gcc_features import GccConfig, gcc_features, onset_sample
from perception.observation import Calibration, Observation

XY_SCALE_M = 0.1
OBS = 65
POST = 70
B2_DECIMATE = 2


def table_xy(px: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(..., 2) wrist px -> (..., 2) table-plane xy (m) at the object's rest height."""
    p = np.asarray(px, dtype=float)
    return calibration.wrist_px_to_xy(p.reshape(-1, 2)).reshape(p.shape)


def track_features(observed_px: np.ndarray, calibration: Calibration, ref_xy: np.ndarray) -> np.ndarray:
    """(B, 65, 4) float32 track features of (B, 65, 2) observed tracks (see the module docstring)."""
    xy = table_xy(observed_px, calibration)
    a = (xy - np.asarray(ref_xy)[None, None]) / XY_SCALE_M
    b = (xy - xy[:, -1:, :]) / XY_SCALE_M
    return np.concatenate([a, b], axis=-1).astype(np.float32)


def gcc_input(observation: Observation, config: GccConfig) -> np.ndarray:
    """(T, D) float16 GCC-PHAT frames of one observation (cached per drop during training)."""
    return gcc_features(observation.audio, config).astype(np.float16)


def waveform_input(observation: Observation, config: GccConfig) -> np.ndarray:
    """(S, 7) float16 onset-aligned `config.window_s` crop at 24 kHz, scaled to unit RMS over the crop."""
    from scipy import signal

    a = observation.audio
    start = onset_sample(a, config)
    seg = a[:, start:start + config.window_samples].astype(np.float64)
    if seg.shape[1] < config.window_samples:
        seg = np.pad(seg, ((0, 0), (0, config.window_samples - seg.shape[1])))
    seg = signal.resample_poly(seg, 1, B2_DECIMATE, axis=1)
    seg /= max(float(np.sqrt(np.mean(seg ** 2))), 1e-9)
    return seg.T.astype(np.float16)


def post_targets_xy(complete_px: np.ndarray, end_xy_m: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(B, 70, 2) table-plane xy (m) of the post points; the last one is the true end location."""
    xy = table_xy(np.asarray(complete_px)[:, OBS:], calibration)
    xy[:, -1] = end_xy_m
    return xy


def complete_targets_xy(complete_px: np.ndarray, end_xy_m: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(B, 135, 2) table-plane xy (m) of the complete trajectory; the last point is the true end location."""
    xy = table_xy(complete_px, calibration)
    xy[:, -1] = end_xy_m
    return xy
