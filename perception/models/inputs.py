"""Model inputs and targets of the learned models, built from Observations and the Calibration only (targets from
Truth).

Table-plane coordinates: wrist px are mapped onto the plane of the object's centre at rest with the calibrated wrist
camera (`Calibration.wrist_px_to_xy`), in units of `XY_SCALE_M`, relative either to the model's reference point (the
mean first observed point of its training set: where the arm releases) or to the last observed point.

- `track_features`: (B, 65, 7) = [(xy - ref) / s, (xy - xy_last) / s, direction and distance from the microphone
  array] per observed point.
- `gcc_input`: (T, D) GCC-PHAT frames of one clip (`perception.audio.gcc`); `srp_frames` adds their steered
  response power over 120 azimuths (3° apart) around the array, a fixed linear map built from the calibrated
  microphone positions: the bearing of each impact, read directly.
- `waveform_input`: (S, 7) the onset-aligned clip at 16 kHz for B2 (the paper's T x 7 image), float16.
- `post_targets_xy` / `complete_targets_xy`: the truth trajectory on the table plane; its last point replaced by the
  true end location, which is what the displacement error measures.
"""
from __future__ import annotations

import numpy as np

from perception.audio.gcc import GccConfig, gcc_features, onset_sample, srp_matrix
from perception.audio.highpass import HighpassedClip
from perception.data.observation import Calibration, Observation, ObservationError

XY_SCALE_M = 0.1
OBS = 65
POST = 70
B2_DECIMATE = 3


def table_xy(px: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(..., 2) wrist px -> (..., 2) table-plane xy (m) at the object's rest height."""
    p = np.asarray(px, dtype=float)
    return calibration.wrist_px_to_xy(p.reshape(-1, 2)).reshape(p.shape)


def track_features(observed_px: np.ndarray, calibration: Calibration, ref_xy: np.ndarray,
                   polar: bool = True) -> np.ndarray:
    """(B, 65, 4 or 7) float32 track features of (B, 65, 2) observed tracks (see the module docstring).

    With `polar`, 3 more per point: the direction (cos, sin) and the distance (in units of 0.5 m) of the point as
    seen from the microphone array's centre, the frame in which the audio's steered response reads its bearings.
    """
    xy = table_xy(observed_px, calibration)
    a = (xy - np.asarray(ref_xy)[None, None]) / XY_SCALE_M
    b = (xy - xy[:, -1:, :]) / XY_SCALE_M
    parts = [a, b]
    if polar:
        d = xy - array_centre_xy(calibration)[None, None]
        r = np.linalg.norm(d, axis=-1, keepdims=True)
        parts += [d / np.maximum(r, 1e-6), r / 0.5]
    return np.concatenate(parts, axis=-1).astype(np.float32)


def array_centre_xy(calibration: Calibration) -> np.ndarray:
    """(2,) world xy of the microphone array's centre (the mean microphone position)."""
    if calibration.mic_positions_m is None:
        raise ObservationError("this model needs the microphone positions (Calibration.mic_positions_m); the "
                               "calibration has none")
    return calibration.mic_positions_m[:, :2].mean(axis=0)


SRP_AZIMUTHS_RAD = np.radians(np.arange(0.0, 360.0, 3.0))


def srp_frames(gcc_frames: np.ndarray, calibration: Calibration, config: GccConfig) -> np.ndarray:
    """(B, T, A) steered response power over `SRP_AZIMUTHS_RAD` of (B, T, D) GCC frames (gcc_features layout)."""
    if calibration.mic_positions_m is None:
        array_centre_xy(calibration)
    key = (calibration.mic_positions_m.tobytes(), config)
    W = _SRP_CACHE.get(key)
    if W is None:
        W = srp_matrix(calibration.mic_positions_m, config, SRP_AZIMUTHS_RAD)
        _SRP_CACHE.clear()
        _SRP_CACHE[key] = W
    n = W.shape[0]
    g = np.asarray(gcc_frames[..., :n], dtype=np.float32)
    # Frames below the GCC gate are all zero and so is their steered response: only the others are multiplied.
    out = np.zeros(g.shape[:-1] + (W.shape[1],), dtype=np.float32)
    rows = np.any(g != 0, axis=-1)
    out[rows] = g[rows] @ W
    return out


_SRP_CACHE: dict = {}


def gcc_input(observation: Observation, config: GccConfig, clip: HighpassedClip | None = None) -> np.ndarray:
    """(T, D) float16 GCC-PHAT frames of one observation (cached per drop during training). `clip`: the audio's
    `HighpassedClip` when other features of the same drop share its filtered signals, or None."""
    return gcc_features(observation.audio, config, clip).astype(np.float16)


def waveform_input(observation: Observation, config: GccConfig, clip: HighpassedClip | None = None) -> np.ndarray:
    """(S, 7) float16 onset-aligned `config.window_s` crop at 16 kHz, scaled to unit RMS over the crop."""
    from scipy import signal

    a = observation.audio
    start = onset_sample(a, config, clip)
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
