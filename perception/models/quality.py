"""Inputs that tell a model how far it can trust its sensors, computed from an Observation only.

    q = quality_vector(observation, calibration)        # (4,) float32, QUALITY_NAMES order

**Audio quality** (`audio_quality`): per channel, the clip is cut into 10 ms frames and each frame's RMS taken; the
channel's noise floor is its 10th-percentile frame RMS (the quiet part of a 3 s clip in which the impacts fill well
under a second), its peak its largest absolute sample. The clip SNR is the median over the live channels of
20 log10(peak / floor), clipped to [0, 120] dB: more background noise raises the floor and lowers the value. A channel
is dead when its RMS is below 1e-4 of the loudest channel's (a disconnected microphone, all zeros); a silent clip has
7 dead channels and SNR 0 dB, which is also what modality dropout feeds (`SILENT_AUDIO_QUALITY`).

**Track cut** (`track_quality`): a full observed track ends where the object leaves the wrist camera's view, i.e. at
the image border. A track whose last point is further inside, `CUT_BORDER_FRACTION` = 0.2 of the shorter image side
or more (48 px of the 320 x 240 frame), ended while the object was still visible: the tracker lost it. On 150
`cube_30cm_ideal` drops of the development block (seeds from 1105000) the last real point of a full track lay a median
27 px (99th percentile 47 px) from the nearest border, and 1 of the 150 full tracks is flagged; cut at half their
detections (the robustness evaluation's `track_cut_half`), 96.7 % are. Every observed
track is front-padded (a full track has 5-15 real points, fewer than the 65-point window), so "the window was not
filled" cannot tell a cut; the border distance can. The flag and the distance itself (in 100 px) are both inputs.

Vector (`QUALITY_NAMES`): clip SNR / 40 dB, dead channels / 7, the cut flag (0 or 1), the border distance / 100 px.
"""
from __future__ import annotations

import numpy as np

from perception.data.observation import Calibration, Observation

QUALITY_NAMES = ("clip_snr_db/40", "dead_channels/7", "track_cut", "border_distance_px/100")
N_QUALITY = len(QUALITY_NAMES)
FRAME_S = 0.01
FLOOR_PERCENTILE = 10.0
DEAD_RELATIVE_RMS = 1e-4
SNR_RANGE_DB = (0.0, 120.0)
CUT_BORDER_FRACTION = 0.2
SNR_SCALE_DB = 40.0
BORDER_SCALE_PX = 100.0


def audio_quality(audio: np.ndarray, sample_rate: int = 48000) -> np.ndarray:
    """(2,) float64 [clip SNR (dB), number of dead channels] of a (C, N) clip (see the module docstring)."""
    a = np.asarray(audio, dtype=np.float64)
    c, n = a.shape
    rms = np.sqrt(np.mean(a ** 2, axis=1))
    live = rms > DEAD_RELATIVE_RMS * max(float(rms.max()), 1e-30) if rms.max() > 0 else np.zeros(c, dtype=bool)
    dead = float(c - np.count_nonzero(live))
    if not live.any():
        return np.array([0.0, dead])
    step = max(1, round(FRAME_S * sample_rate))
    k = n // step
    if k < 2:
        frames = a[live][:, None, :]
    else:
        frames = a[live][:, :k * step].reshape(int(live.sum()), k, step)
    frame_rms = np.sqrt(np.mean(frames ** 2, axis=2))
    floor = np.percentile(frame_rms, FLOOR_PERCENTILE, axis=1)
    peak = np.max(np.abs(a[live]), axis=1)
    with np.errstate(divide="ignore"):
        snr = 20.0 * np.log10(np.maximum(peak, 1e-30) / np.maximum(floor, 1e-30))
    return np.array([float(np.clip(np.median(snr), *SNR_RANGE_DB)), dead])


def cut_border_px(calibration: Calibration) -> float:
    """The border distance (wrist px) from which a track's last point means the tracker lost the object."""
    k = calibration.wrist_camera.intrinsics
    return CUT_BORDER_FRACTION * min(float(k.width), float(k.height))


def border_distance_px(observed_px: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(B,) distance (px) of each (B, 65, 2) observed track's last point from the nearest wrist-image border
    (0 outside the image)."""
    k = calibration.wrist_camera.intrinsics
    last = np.asarray(observed_px, dtype=float)[:, -1]
    d = np.minimum.reduce([last[:, 0], float(k.width) - last[:, 0], last[:, 1], float(k.height) - last[:, 1]])
    return np.maximum(d, 0.0)


def track_quality(observed_px: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(B, 2) float64 [cut flag, border distance (px)] of (B, 65, 2) observed tracks."""
    d = border_distance_px(observed_px, calibration)
    return np.stack([(d >= cut_border_px(calibration)).astype(float), d], axis=1)


def quality_array(audio_q: np.ndarray, observed_px: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(B, 4) float32 network input from (B, 2) `audio_quality` rows and the (B, 65, 2) observed tracks."""
    aq = np.asarray(audio_q, dtype=np.float64).reshape(-1, 2)
    tq = track_quality(observed_px, calibration)
    return np.column_stack([aq[:, 0] / SNR_SCALE_DB, aq[:, 1] / 7.0, tq[:, 0],
                            tq[:, 1] / BORDER_SCALE_PX]).astype(np.float32)


def quality_vector(observation: Observation, calibration: Calibration) -> np.ndarray:
    """(4,) float32 quality input of one drop."""
    return quality_array(audio_quality(observation.audio, observation.sample_rate)[None],
                         observation.observed_px[None], calibration)[0]


SILENT_AUDIO_QUALITY = np.array([0.0, 7.0])
"""`audio_quality` of an all-zero 7-channel clip: the audio part of the quality input under modality dropout."""
