"""B6, classical acoustic localisation (ours): impact bearings from GCC-PHAT plus track features, gradient boosting.

What it does with one drop (an `Observation` and the dataset's `Calibration`):

1. **Impacts** (audio only, cached per drop with `perception.data.feature_cache` under the name `b6_impacts`):
   `perception.audio.localisation.localise_impacts` finds the impact onsets and the GCC-PHAT delays of the 21
   microphone pairs in a few-ms window at each onset: a (24, 47) array per drop (`ImpactSet.to_array`).
2. **Features** (`design_matrix`, a few ms per drop): the plane-wave bearing of every impact from its delays and the
   calibration's microphone positions (`Calibration.mic_positions_m`); track features on the table plane
   (`Calibration.wrist_px_to_xy` of the observed points: the last and first real points, the velocity from the last
   2, 3 and 5 points, the last acceleration, the direction of travel, the same velocity in wrist px); audio timing
   and level features (number of impacts, their onset times relative to the first onset, the bounce duration, peak
   levels, direct-sound energy, direct-to-reverberant ratios); bearings of the first and the last three impacts and of
   the last "good" impacts (GCC strength and apparent speed plausible) relative to the azimuth of the last observed
   point, with their GCC quality; and the triangulation of the track line (from the last observed point along the
   direction of travel) with the last good impacts' bearing lines (along-track distance, range from the array, the
   perpendicular miss of the last point). Missing values are NaN (the regressor handles them).
3. **Regression**: scikit-learn `HistGradientBoostingRegressor`, one per axis, predicts the end point relative to the
   last observed table-plane point, in the world frame or (`target_frame="track"`) along / across the direction of
   travel. The end point is the last point plus that offset.
4. **Trajectory** (135, 2): the 65 observed points, then 70 points at 30 fps on a straight line from the last
   observed point to the predicted end, decelerating uniformly to rest over the audio's bounce duration (first to last
   onset), projected into wrist px with `Calibration.xy_to_wrist_px`.

Configurations (`fit(..., config=NAME)`): `default` (the hyper-parameters chosen by 5-fold cross-validation on S's
train split, see `DEFAULT_SEARCH_RESULT`), `search` (run that randomised cross-validated search on the given training
data first; slow: minutes), `tiny` (few trees, for tests).

Checkpoint state (`B6.state()`): `config` (dict), `feature_names` (list), `sklearn_version` (str) and `estimators`:
**a pickle (bytes) of the fitted scikit-learn objects** (a list of one `HistGradientBoostingRegressor` per output;
after `continue_boosting`, one `AdditiveRegressor` of such regressors per output).
`torch.load(weights_only=True)` reads the checkpoint file without unpickling anything; `B6.from_state` then unpickles
those bytes with the standard `pickle` module, which runs code from the file: load B6 checkpoints only from sources
you trust (as for any scikit-learn model file), and with a matching scikit-learn version (a mismatch is refused).
"""
from __future__ import annotations

import dataclasses
import pickle
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from perception.audio.localisation import (SPEED_OF_SOUND_MPS, ImpactSet, LocaliserConfig, azimuth_to,
                                           check_mic_positions, localise_impacts, near_field_range,
                                           plane_wave_bearings, wrap_angle)
from perception.audio.highpass import HighpassedClip
from perception.audio.timbre import N_BANDS as TIMBRE_BANDS
from perception.audio.timbre import N_COLUMNS as TIMBRE_COLUMNS
from perception.audio.timbre import impact_timbre
from perception.data.observation import Calibration, Observation, ObservationError
from perception.models.base import EndPointModel, Prediction, register
from perception.models.threads import thread_pools
from perception.vision.track_features import end_velocity, n_real_points
from perception.vision.trajectory import POST_LEN

IMPACT_FEATURES_NAME = "b6_impacts"
IMPACT_FEATURES_VERSION = 2          # 2: each impact row carries its timbre (`perception.audio.timbre`)
TARGET_FRAMES = ("world", "track")
CONFIGS = ("default", "search", "tiny")

# Chosen by `python -m perception.models.b6 search --data data/S --candidates 14` (5-fold CV on data/S's train split,
# 1124 drops, 260 s on the shared 2-core machine): the target frame first (world 3.077 cm vs track 3.158 cm with the
# previous defaults), then 14 parameter sets in the world frame; the best five lay within 0.07 cm of each other.
DEFAULT_SEARCH_RESULT: dict[str, Any] = {
    "target_frame": "world",
    "regressor": {"learning_rate": 0.05, "max_iter": 500, "max_leaf_nodes": 31, "min_samples_leaf": 20,
                  "l2_regularization": 0.1, "max_features": 0.5},
    "cv_tde_cm_mean": 3.010,
    "searched_on": "data/S train (1124 drops), 5-fold CV, seed 0",
}

FEATURE_NAMES: tuple[str, ...] = (
    "n_real", "last_x", "last_y", "first_x", "first_y", "disp_x", "disp_y", "last_u", "last_v", "v2_x", "v2_y",
    "speed2", "v3_x", "v3_y", "speed3", "v5_x", "v5_y", "speed5", "vpx_u", "vpx_v", "acc_along", "acc_across",
    "dir_x", "dir_y", "ref_azimuth", "ref_range", "n_impacts", "n_good", "bounce_s", "t_2", "t_3", "t_4", "t_last2",
    "t_last3", "last_interval_s", "level_first", "level_last", "level_max", "level_last3", "direct_first",
    "direct_last_rel", "drr_first", "drr_last", "drr_last3", "az_first", "q_first", "sr_first", "az_last1",
    "q_last1", "sr_last1", "az_last2", "q_last2", "sr_last2", "az_last3", "q_last3", "sr_last3", "az_good_last",
    "t_good_last", "level_good_last", "az_good_mean3", "tri_s_good_last", "tri_r_good_last", "tri_miss_good_last",
    "tri_dx_good_last", "tri_dy_good_last", "tri_s_good_mean3", "tri_r_good_mean3", "tri_miss_good_mean3",
    "tri_dx_good_mean3", "tri_dy_good_mean3", "nf_range_good_last", "nf_range_good_med3", "nf_dx_good_last",
    "nf_dy_good_last", "b1_along",
)
"""The design matrix's columns, in this order for every drop (a missing value is NaN, never a missing column)."""
TIMBRE_FEATURE_NAMES: tuple[str, ...] = (tuple(f"timbre_shape_{k}" for k in range(TIMBRE_BANDS))
                                         + tuple(f"timbre_decay_{k}" for k in range(TIMBRE_BANDS)))
"""With `B6Config.timbre`, after FEATURE_NAMES: the loudest impact's timbre (`perception.audio.timbre`)."""
DROP_ROW = ImpactSet.ROW + TIMBRE_COLUMNS
"""Columns of one impact's row in `impact_array`: the localiser's (`ImpactSet.to_array`), then its timbre."""


def feature_names(config: "B6Config") -> tuple[str, ...]:
    """The design matrix's columns under `config`: FEATURE_NAMES, then TIMBRE_FEATURE_NAMES with `config.timbre`."""
    return FEATURE_NAMES + (TIMBRE_FEATURE_NAMES if config.timbre else ())


TINY_REGRESSOR = {"learning_rate": 0.2, "max_iter": 20, "max_leaf_nodes": 7, "min_samples_leaf": 2,
                  "l2_regularization": 0.0, "max_features": 1.0}


class B6Error(ObservationError):
    """B6 was given an unknown configuration, a calibration without microphones, or a state it cannot rebuild."""


@dataclass(frozen=True)
class B6Config:
    """B6's settings.

    Attributes:
        localiser: onset and GCC-PHAT settings (the cached impact features depend on them).
        speed_of_sound_mps: c for the plane-wave fits (m/s).
        fps: the tracks' frame rate (Hz).
        target_frame: 'world' (x, y offsets) or 'track' (offsets along / across the direction of travel).
        regressor: keyword arguments of `HistGradientBoostingRegressor`.
        good_strength: least mean GCC-PHAT peak height of an impact counted as well localised.
        good_speed_tolerance: largest |apparent speed / c - 1| of such an impact.
        timbre: add the loudest impact's timbre to the features (the table-top; `perception.audio.timbre`). A saved
            configuration without the key predates it: False.
    """

    localiser: LocaliserConfig = LocaliserConfig()
    speed_of_sound_mps: float = SPEED_OF_SOUND_MPS
    fps: float = 30.0
    target_frame: str = DEFAULT_SEARCH_RESULT["target_frame"]
    regressor: dict = field(default_factory=lambda: dict(DEFAULT_SEARCH_RESULT["regressor"]))
    good_strength: float = 0.45
    good_speed_tolerance: float = 0.15
    timbre: bool = True

    def __post_init__(self) -> None:
        if self.target_frame not in TARGET_FRAMES:
            raise B6Error(f"target_frame {self.target_frame!r} is not valid; choose one of {', '.join(TARGET_FRAMES)}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["localiser"] = self.localiser.to_dict()
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "B6Config":
        data = dict(data)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise B6Error(f"B6 config: unknown key {unknown[0]!r}; valid keys are {', '.join(sorted(names))}")
        if "localiser" in data:
            data["localiser"] = LocaliserConfig.from_dict(data["localiser"])
        data.setdefault("timbre", False)                  # saved before the timbre features existed
        return cls(**data)


# --- step 1: impacts (audio only, cached) ---------------------------------------------------------------------------
def impact_cache_config(localiser: LocaliserConfig) -> dict:
    """The feature-cache configuration of the impact arrays (changes whenever their content would)."""
    return {"version": IMPACT_FEATURES_VERSION, "localiser": localiser.to_dict()}


def impact_array(observation: Observation, localiser: LocaliserConfig, clip: HighpassedClip | None = None
                 ) -> np.ndarray:
    """(max_impacts, DROP_ROW) impact array of one observation's audio: per impact the localiser's row
    (`ImpactSet.to_array`, 47 columns) and its timbre (`perception.audio.timbre`, 24); NaN rows after the last impact.
    `clip`: the audio's `perception.audio.highpass.HighpassedClip` when other features of the drop share its filtered
    signals, or None."""
    impacts = localise_impacts(observation.audio, observation.sample_rate, localiser, clip)
    rows = impacts.to_array(localiser.max_impacts)
    timbre = np.full((localiser.max_impacts, TIMBRE_COLUMNS), np.nan)
    k = min(len(impacts), localiser.max_impacts)
    timbre[:k] = impact_timbre(observation.audio, observation.sample_rate, impacts.onsets.times_s[:k])
    return np.concatenate([rows, timbre], axis=1)


def dataset_impacts(ds, localiser: LocaliserConfig, progress: bool = True, cache_dir=None) -> np.ndarray:
    """(n, max_impacts, DROP_ROW) impact arrays of every drop of an `ObservationDataset`, through the feature cache."""
    from perception.data.feature_cache import cached_features

    return cached_features(ds, IMPACT_FEATURES_NAME, impact_cache_config(localiser),
                           lambda obs: impact_array(obs, localiser), progress=progress, cache_dir=cache_dir)


# --- step 2: features -----------------------------------------------------------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.hypot(*v))
    return v / n if n > 1e-9 else None


def track_direction(xy: np.ndarray, n_real: int, fps: float) -> np.ndarray:
    """(2,) unit direction of travel at the end of a (65, 2) table-plane track: the last-two velocity, else the
    overall displacement, else +x."""
    d = _unit(end_velocity(xy, 2, n_real))
    if d is None:
        d = _unit(xy[-1] - xy[-n_real])
    return d if d is not None else np.array([1.0, 0.0])


def _ray_line(c: np.ndarray, az: float, p: np.ndarray, d: np.ndarray) -> tuple[float, float, float]:
    """Intersection of the bearing ray c + r (cos az, sin az) with the line p + s d: (s, r, signed miss of p)."""
    u = np.array([np.cos(az), np.sin(az)])
    A = np.column_stack([d, -u])
    miss = float(u[0] * (p[1] - c[1]) - u[1] * (p[0] - c[0]))     # cross(u, p - c): signed distance of p from the ray
    if abs(np.linalg.det(A)) < 1e-6:
        return float("nan"), float("nan"), miss
    s, r = np.linalg.solve(A, c - p)
    return float(np.clip(s, -1.0, 1.0)), float(np.clip(r, -2.0, 2.0)), miss


def _circ_mean(az: np.ndarray, w: np.ndarray) -> float:
    if len(az) == 0 or not np.any(w > 0):
        return float("nan")
    return float(np.arctan2((w * np.sin(az)).sum(), (w * np.cos(az)).sum()))


def drop_features(impacts: np.ndarray, observed_px: np.ndarray, calibration: Calibration, config: B6Config
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """The features of one drop.

    Args:
        impacts: (max_impacts, DROP_ROW) impact array (`impact_array`); (max_impacts, 47) without timbre columns is
            accepted when `config.timbre` is off.
        observed_px: (65, 2) observed wrist track.
        calibration: the setup (cameras, microphones).
        config: B6 settings.

    Returns:
        (last_xy (2,) m, direction (2,) unit, bounce_duration_s (1,), features name -> value, in the order of
        `feature_names(config)` whatever the drop).
    """
    mics = check_mic_positions(calibration.mic_positions_m)
    centre = mics[:, :2].mean(axis=0)
    fps = config.fps
    n_real = n_real_points(observed_px)
    xy = calibration.wrist_px_to_xy(observed_px)
    last, first = xy[-1], xy[-n_real]
    d = track_direction(xy, n_real, fps)
    names = feature_names(config)
    impacts = np.asarray(impacts, dtype=float)
    if impacts.ndim != 2 or impacts.shape[1] not in (ImpactSet.ROW, DROP_ROW) or (
            config.timbre and impacts.shape[1] != DROP_ROW):
        raise B6Error(f"impact array must be (K, {DROP_ROW}) (or (K, {ImpactSet.ROW}) without timbre), "
                      f"got {impacts.shape}")
    f: dict[str, float] = dict.fromkeys(names, np.nan)     # fixes the order; NaN where a cue is missing
    f["n_real"] = n_real
    f["last_x"], f["last_y"] = last
    f["first_x"], f["first_y"] = first
    f["disp_x"], f["disp_y"] = last - first
    f["last_u"], f["last_v"] = observed_px[-1]
    for k in (2, 3, 5):
        v = end_velocity(xy, k, n_real) * fps
        f[f"v{k}_x"], f[f"v{k}_y"] = v
        f[f"speed{k}"] = float(np.hypot(*v))
    vpx = end_velocity(observed_px, 2, n_real) * fps
    f["vpx_u"], f["vpx_v"] = vpx
    if n_real >= 3:
        a = (xy[-1] - 2 * xy[-2] + xy[-3]) * fps * fps
        f["acc_along"] = float(a @ d)
        f["acc_across"] = float(a[1] * d[0] - a[0] * d[1])
    f["dir_x"], f["dir_y"] = d
    a_ref = float(azimuth_to(last, mics))
    f["ref_azimuth"] = a_ref
    f["ref_range"] = float(np.hypot(*(last - centre)))

    imp = ImpactSet.from_array(impacts[:, :ImpactSet.ROW])
    K = len(imp)
    f["n_impacts"] = K
    t = imp.onsets.times_s
    L = imp.onsets.levels_db
    if K:
        az, speed, _ = plane_wave_bearings(imp.delays_s, mics, imp.strengths)
        speed_ratio = speed / config.speed_of_sound_mps
        q = np.nanmean(imp.strengths, axis=1)
        good = (q >= config.good_strength) & (np.abs(speed_ratio - 1.0) <= config.good_speed_tolerance)
    else:
        az = speed_ratio = q = np.zeros(0)
        good = np.zeros(0, dtype=bool)
    f["n_good"] = int(good.sum())
    bounce = float(t[-1] - t[0]) if K else np.nan
    f["bounce_s"] = bounce
    for k in (1, 2, 3):                                 # onsets of the 2nd..4th impacts after the first
        f[f"t_{k + 1}"] = float(t[k] - t[0]) if K > k else np.nan
    for k in (2, 3):                                    # the 2nd and 3rd last onsets
        f[f"t_last{k}"] = float(t[-k] - t[0]) if K >= k else np.nan
    f["last_interval_s"] = float(t[-1] - t[-2]) if K >= 2 else np.nan
    f["level_first"] = float(L[0]) if K else np.nan
    f["level_last"] = float(L[-1]) if K else np.nan
    f["level_max"] = float(L.max()) if K else np.nan
    f["level_last3"] = float(L[-3:].mean()) if K else np.nan
    f["direct_first"] = float(imp.direct_db[0]) if K else np.nan
    f["direct_last_rel"] = float(imp.direct_db[-1] - imp.direct_db[0]) if K else np.nan
    f["drr_first"] = float(imp.drr_db[0]) if K else np.nan
    f["drr_last"] = float(imp.drr_db[-1]) if K else np.nan
    f["drr_last3"] = float(np.nanmean(imp.drr_db[-3:])) if K else np.nan
    for name, k in (("first", 0), ("last1", -1), ("last2", -2), ("last3", -3)):
        ok = K >= (k + 1 if k >= 0 else -k)
        f[f"az_{name}"] = float(wrap_angle(az[k] - a_ref)) if ok else np.nan
        f[f"q_{name}"] = float(q[k]) if ok else np.nan
        f[f"sr_{name}"] = float(speed_ratio[k]) if ok else np.nan
    gi = np.flatnonzero(good)
    if len(gi):
        g = gi[-1]
        f["az_good_last"] = float(wrap_angle(az[g] - a_ref))
        f["t_good_last"] = float(t[g] - t[0])
        f["level_good_last"] = float(L[g])
        sel = gi[-3:]
        mean_az = _circ_mean(az[sel], q[sel])
        f["az_good_mean3"] = float(wrap_angle(mean_az - a_ref))
        for tag, a in (("good_last", az[g]), ("good_mean3", mean_az)):
            s, r, miss = _ray_line(centre, a, last, d)
            f[f"tri_s_{tag}"], f[f"tri_r_{tag}"], f[f"tri_miss_{tag}"] = s, r, miss
            f[f"tri_dx_{tag}"], f[f"tri_dy_{tag}"] = s * d if np.isfinite(s) else (np.nan, np.nan)
    if len(gi):                                             # range from the wavefront curvature (weak cue)
        ranges = [near_field_range(imp.delays_s[k], imp.strengths[k], mics, az[k])[0] for k in gi[-3:]]
        f["nf_range_good_last"] = ranges[-1]
        f["nf_range_good_med3"] = float(np.median(ranges))
        p_nf = centre + ranges[-1] * np.array([np.cos(az[gi[-1]]), np.sin(az[gi[-1]])])
        f["nf_dx_good_last"], f["nf_dy_good_last"] = p_nf - last
    f["b1_along"] = f["speed2"] * bounce / 2.0 if np.isfinite(bounce) else np.nan   # B1's distance to rest
    if config.timbre and K:
        rows = impacts[np.isfinite(impacts[:, 0])]
        loudest = rows[int(np.argmax(np.nan_to_num(rows[:, 2], nan=-np.inf)))]
        for name, value in zip(TIMBRE_FEATURE_NAMES, loudest[ImpactSet.ROW:]):
            f[name] = float(value)
    if len(f) != len(names):
        raise B6Error(f"drop_features set {sorted(set(f) - set(names))}, which feature_names(config) lacks")
    return last, d, np.array([bounce]), f


def design_matrix(impacts: np.ndarray, observed_px: np.ndarray, calibration: Calibration, config: B6Config
                  ) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Features of n drops.

    Args:
        impacts: (n, max_impacts, DROP_ROW) impact arrays. observed_px: (n, 65, 2) tracks.

    Returns:
        (X (n, F) float64, feature names (F,), last_xy (n, 2) m, direction (n, 2), bounce_s (n,)).
    """
    n = len(observed_px)
    if len(impacts) != n:
        raise B6Error(f"{len(impacts)} impact arrays for {n} tracks")
    rows, lasts, dirs, bounces = [], [], [], []
    for i in range(n):
        last, d, b, f = drop_features(impacts[i], observed_px[i], calibration, config)
        rows.append(list(f.values()))
        lasts.append(last)
        dirs.append(d)
        bounces.append(b[0])
    names = feature_names(config)
    X = np.asarray(rows, dtype=float).reshape(n, len(names))
    return X, list(names), np.asarray(lasts).reshape(n, 2), np.asarray(dirs).reshape(n, 2), np.asarray(bounces)


def to_target(offset_xy: np.ndarray, direction: np.ndarray, frame: str) -> np.ndarray:
    """(n, 2) world offsets -> regression targets in `frame` ('world' or 'track': along, across)."""
    if frame == "world":
        return np.asarray(offset_xy, dtype=float)
    d = np.asarray(direction, dtype=float)
    o = np.asarray(offset_xy, dtype=float)
    return np.column_stack([(o * d).sum(1), d[:, 0] * o[:, 1] - d[:, 1] * o[:, 0]])


def from_target(target: np.ndarray, direction: np.ndarray, frame: str) -> np.ndarray:
    """Inverse of `to_target`."""
    if frame == "world":
        return np.asarray(target, dtype=float)
    d = np.asarray(direction, dtype=float)
    a, c = np.asarray(target, dtype=float).T
    return np.column_stack([a * d[:, 0] - c * d[:, 1], a * d[:, 1] + c * d[:, 0]])


def _regressor(params: dict, seed: int):
    from sklearn.ensemble import HistGradientBoostingRegressor

    return HistGradientBoostingRegressor(random_state=seed, early_stopping=False, **params)


def fit_regressors(X: np.ndarray, Y: np.ndarray, params: dict, seed: int = 0) -> list:
    """One fitted `HistGradientBoostingRegressor` per column of Y (n, 2), on one thread (OpenMP limited to 1: on a
    shared 2-core machine more threads make the fit several times slower)."""
    with thread_pools().limit(limits=1):
        return [_regressor(params, seed + k).fit(X, Y[:, k]) for k in range(Y.shape[1])]


def decelerating_line(last_xy: np.ndarray, end_xy: np.ndarray, duration_s: float, fps: float,
                      n: int = POST_LEN) -> np.ndarray:
    """(n, 2) points at k / fps (k = 1..n) on the segment last -> end, decelerating uniformly to rest at `duration_s`
    (reached at once when the duration is not positive)."""
    t = np.arange(1, n + 1) / fps
    T = float(duration_s) if np.isfinite(duration_s) and duration_s > 0 else 1.0 / fps
    s = np.minimum(t / T, 1.0)
    frac = 1.0 - (1.0 - s) ** 2
    return np.asarray(last_xy)[None] + frac[:, None] * (np.asarray(end_xy) - np.asarray(last_xy))[None]


@register
class B6(EndPointModel):
    """Classical acoustic localisation + gradient boosting (see the module docstring)."""

    name = "b6"
    uses_audio = True
    uses_track = True

    def __init__(self, config: B6Config, estimators: list, feature_names: list[str]):
        if len(estimators) != 2:
            raise B6Error(f"B6 needs one regressor per output (2), got {len(estimators)}")
        self.config = config
        self.estimators = estimators
        self.feature_names = list(feature_names)
        self.training: dict = {}

    def predict_targets(self, X: np.ndarray) -> np.ndarray:
        """(n, 2) regression outputs (the end point's offset in `config.target_frame`) for a design matrix, on one
        thread."""
        with thread_pools().limit(limits=1):
            return np.column_stack([e.predict(X) for e in self.estimators])

    def predict_features(self, X: np.ndarray, last_xy: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """(n, 2) predicted end xy (m) from a design matrix (one thread)."""
        return last_xy + from_target(self.predict_targets(X), direction, self.config.target_frame)

    def _predict_batch(self, observations: list[Observation], calibration: Calibration) -> list[Prediction]:
        if calibration.mic_positions_m is None:
            raise B6Error("B6 needs the calibration's microphone positions (mic_positions_m is None)")
        impacts = np.stack([impact_array(o, self.config.localiser) for o in observations])
        observed = np.stack([o.observed_px for o in observations])
        return self.predict_from_impacts(impacts, observed, calibration)

    def predict_from_impacts(self, impacts: np.ndarray, observed: np.ndarray, calibration: Calibration
                             ) -> list[Prediction]:
        """Predictions from precomputed (n, max_impacts, DROP_ROW) impact arrays and (n, 65, 2) tracks."""
        if self.feature_names != list(feature_names(self.config)):
            raise B6Error("this B6 was fitted on other features than this code computes (feature_names); refit B6 "
                          "(perception.train --model b6)")
        X, _, last, d, bounce = design_matrix(impacts, observed, calibration, self.config)
        end = self.predict_features(X, last, d)
        out = []
        for i in range(len(observed)):
            post_xy = decelerating_line(last[i], end[i], bounce[i], self.config.fps)
            post = calibration.xy_to_wrist_px(post_xy)
            out.append(Prediction(np.concatenate([observed[i], post]), end[i]))
        return out

    def state(self) -> dict[str, Any]:
        import sklearn

        return {"config": self.config.to_dict(), "feature_names": list(self.feature_names),
                "sklearn_version": sklearn.__version__,
                "estimators": pickle.dumps(self.estimators, protocol=pickle.HIGHEST_PROTOCOL)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> "B6":
        import sklearn

        if state.get("sklearn_version") != sklearn.__version__:
            raise B6Error(f"B6 state was fitted with scikit-learn {state.get('sklearn_version')!r}; this environment "
                          f"has {sklearn.__version__}: refit B6 (perception.train --model b6)")
        blob = state["estimators"]
        if not isinstance(blob, (bytes, bytearray)):
            raise B6Error(f"B6 state: estimators must be pickled bytes, got {type(blob).__name__}")
        estimators = pickle.loads(blob)
        return cls(B6Config.from_dict(state["config"]), estimators, list(state["feature_names"]))

    def describe(self) -> str:
        return f"b6 (GCC-PHAT bearings + track, gradient boosting, {self.config.target_frame} frame)"


# --- fitting --------------------------------------------------------------------------------------------------------
def dataset_design(ds, config: B6Config, progress: bool = True, cache_dir=None):
    """(X, names, last_xy, direction, bounce, end_xy) of an `ObservationDataset` (impacts through the cache)."""
    impacts = dataset_impacts(ds, config.localiser, progress=progress, cache_dir=cache_dir)
    X, names, last, d, bounce = design_matrix(impacts, ds.observed_px(), ds.calibration, config)
    return X, names, last, d, bounce, ds.end_xy_m()


SEARCH_SPACE: dict[str, list] = {
    "learning_rate": [0.02, 0.03, 0.05, 0.08, 0.12],
    "max_iter": [200, 300, 500, 800],
    "max_leaf_nodes": [7, 15, 31],
    "min_samples_leaf": [5, 10, 20, 40],
    "l2_regularization": [0.0, 0.1, 1.0, 5.0],
    "max_features": [0.3, 0.5, 0.8, 1.0],
}


def cv_error_cm(X: np.ndarray, last: np.ndarray, d: np.ndarray, end: np.ndarray, params: dict, frame: str,
                folds: int = 5, seed: int = 0) -> tuple[float, np.ndarray]:
    """Mean end error (cm) of K-fold cross-validation, and the per-drop out-of-fold errors (cm)."""
    from sklearn.model_selection import KFold

    Y = to_target(end - last, d, frame)
    err = np.zeros(len(X))
    for k, (tr, te) in enumerate(KFold(folds, shuffle=True, random_state=seed).split(X)):
        regs = fit_regressors(X[tr], Y[tr], params, seed)
        with thread_pools().limit(limits=1):
            out = np.column_stack([r.predict(X[te]) for r in regs])
        pred = last[te] + from_target(out, d[te], frame)
        err[te] = np.linalg.norm(pred - end[te], axis=1) * 100.0
    return float(err.mean()), err


def search(X, last, d, end, n_candidates: int = 16, folds: int = 5, seed: int = 0, log=print) -> dict:
    """Randomised hyper-parameter search by K-fold cross-validation (mean end error, cm).

    First the target frame: the current default parameters in both frames; then `n_candidates` parameter sets (the
    default first, the rest drawn from `SEARCH_SPACE` without repeats) in the better frame.

    Returns:
        {"best": {"params", "target_frame", "cv_tde_cm_mean"}, "results": [...], "folds", "n"}.
    """
    rng = np.random.default_rng(seed)
    results = []

    def run(params, frame, tag):
        t0 = time.perf_counter()
        cv, _ = cv_error_cm(X, last, d, end, params, frame, folds, seed)
        results.append({"params": dict(params), "target_frame": frame, "cv_tde_cm_mean": cv})
        log(f"  {tag} {frame:5s} {params} -> CV {cv:.3f} cm ({time.perf_counter() - t0:.1f} s)")
        return cv

    base = dict(DEFAULT_SEARCH_RESULT["regressor"])
    frame = min(TARGET_FRAMES, key=lambda fr: run(base, fr, "[frame]"))
    cands = [base]
    tries = 0
    while len(cands) < n_candidates and tries < 10000:
        tries += 1
        c = {k: v[int(rng.integers(len(v)))] for k, v in SEARCH_SPACE.items()}
        if c not in cands:
            cands.append(c)
    for i, params in enumerate(cands[1:], start=2):
        run(params, frame, f"[{i}/{len(cands)}]")
    best = min(results, key=lambda r: r["cv_tde_cm_mean"])
    return {"best": best, "results": results, "folds": folds, "n": int(len(X))}


def fit(train, val=None, config: str = "default", seed: int = 0, log: Callable[[str], None] = print,
        progress: bool = True, cache_dir=None) -> tuple[B6, dict]:
    """Fit B6 on an `ObservationDataset` (the train CLI calls this for `--model b6`).

    Args:
        train: the training drops (`ObservationDataset`).
        val: validation drops, only reported (their mean end error), or None.
        config: 'default' (the searched hyper-parameters), 'search' (search them on `train` by 5-fold CV first) or
            'tiny' (a few trees, for tests).
        seed: seeds the regressors (and the search).
        log: receives progress lines.
        progress: show progress bars while features are computed.
        cache_dir: feature-cache root (default `<dataset>/features`).

    Returns:
        (the fitted model, training info: config, hyper-parameters, sizes, train/val/CV errors (cm), timings).

    Raises:
        B6Error: an unknown config name, a dataset without microphone positions.
    """
    if config not in CONFIGS:
        raise B6Error(f"B6 config {config!r} is not valid; choose one of {', '.join(CONFIGS)}")
    if train.calibration.mic_positions_m is None:
        raise B6Error(f"{train.path}: the dataset's calibration has no microphone positions; B6 needs them")
    t0 = time.perf_counter()
    if config == "tiny":
        cfg = B6Config(regressor=dict(TINY_REGRESSOR), target_frame="track")
    else:
        cfg = B6Config(regressor=dict(DEFAULT_SEARCH_RESULT["regressor"]),
                       target_frame=DEFAULT_SEARCH_RESULT["target_frame"])
    log(f"b6: features of {len(train)} training drops")
    X, names, last, d, _, end = dataset_design(train, cfg, progress, cache_dir)
    t_feat = time.perf_counter() - t0
    info: dict[str, Any] = {"model": "b6", "config": config, "seed": seed, "n_train": len(train),
                            "n_features": len(names)}
    if config == "search":
        log(f"b6: hyper-parameter search, 5-fold CV on {len(train)} drops")
        res = search(X, last, d, end, seed=seed, log=log)
        best = res["best"]
        cfg = dataclasses.replace(cfg, regressor=dict(best["params"]), target_frame=best["target_frame"])
        info["search"] = {"best": best, "folds": res["folds"], "n": res["n"], "n_results": len(res["results"])}
        info["cv_tde_cm_mean"] = best["cv_tde_cm_mean"]
        log(f"b6: best {best['target_frame']} {best['params']}: CV {best['cv_tde_cm_mean']:.3f} cm")
    t1 = time.perf_counter()
    regs = fit_regressors(X, to_target(end - last, d, cfg.target_frame), cfg.regressor, seed)
    model = B6(cfg, regs, names)
    info["fit_s"] = time.perf_counter() - t1
    info["features_s"] = t_feat
    info["hyper_parameters"] = {"target_frame": cfg.target_frame, **cfg.regressor}
    pred = model.predict_features(X, last, d)
    info["train_tde_cm_mean"] = float(np.linalg.norm(pred - end, axis=1).mean() * 100)
    if val is not None and len(val):
        Xv, _, lv, dv, _, ev = dataset_design(val, cfg, progress, cache_dir)
        pv = model.predict_features(Xv, lv, dv)
        info["n_val"] = len(val)
        info["val_tde_cm_mean"] = float(np.linalg.norm(pv - ev, axis=1).mean() * 100)
        log(f"b6: train {info['train_tde_cm_mean']:.2f} cm, val {info['val_tde_cm_mean']:.2f} cm mean end error")
    model.training = info
    return model, info


# --- adapting to a new dataset ----------------------------------------------------------------------------------------
CONTINUE_BOOSTING: dict[str, Any] = {"learning_rate": 0.05, "max_iter": 50, "max_leaf_nodes": 7, "min_samples_leaf": 5,
                                     "l2_regularization": 0.1, "max_features": 0.5}
"""Default trees added by `continue_boosting` (fixed before any H or T result was seen): the base model's learning
rate, a tenth of its trees, and leaves small enough for a hundred drops."""


class AdditiveRegressor:
    """The sum of fitted regressors' predictions: a boosted model and the trees boosted on after it (pickled in a
    B6 checkpoint like any scikit-learn regressor)."""

    def __init__(self, parts: list):
        self.parts = list(parts)

    def predict(self, X: np.ndarray) -> np.ndarray:
        return np.sum([p.predict(X) for p in self.parts], axis=0)


def continue_boosting(model: B6, X: np.ndarray, last_xy: np.ndarray, direction: np.ndarray, end_xy: np.ndarray,
                      params: dict | None = None, seed: int = 0) -> B6:
    """B6 adapted to new drops the way boosting adapts: more trees fitted to the model's residuals on them.

    The fitted trees are kept as they are (no forgetting); the new ones (`params`, default `CONTINUE_BOOSTING`) see
    only the new drops. scikit-learn's `warm_start` cannot do this: refitting on other data re-bins the features
    under the old trees' bin thresholds.

    Args:
        X: (n, F) design matrix of the new drops (`design_matrix` with `model.config`); last_xy, direction, end_xy:
            (n, 2) their last observed table point, track direction and true end point (m).

    Returns:
        A new B6 whose regressors are `AdditiveRegressor`s (the old ones plus the new trees).
    """
    params = dict(CONTINUE_BOOSTING if params is None else params)
    target = to_target(end_xy - last_xy, direction, model.config.target_frame)
    extra = fit_regressors(X, target - model.predict_targets(X), params, seed)
    estimators = [AdditiveRegressor((e.parts if isinstance(e, AdditiveRegressor) else [e]) + [x])
                  for e, x in zip(model.estimators, extra)]
    out = B6(model.config, estimators, model.feature_names)
    out.training = dict(model.training, continued_boosting=dict(params, n_drops=int(len(X)), seed=seed))
    return out


def main(argv: list[str] | None = None) -> int:
    """`python -m perception.models.b6 search --data DIR [--candidates N] [--json FILE]`: the hyper-parameter search
    on a dataset's train split (5-fold CV), printing every result and the best."""
    import json
    import sys

    from perception.data.format import DatasetError
    from perception.data.observation import ObservationDataset
    from rig.cli import Parser, description_of, positive_int

    p = Parser(prog="python -m perception.models.b6", description=description_of(main.__doc__))
    p.add_argument("command", choices=["search"], help="search: the hyper-parameter search")
    p.add_argument("--data", required=True, help="dataset folder (its train split is searched; required)")
    p.add_argument("--candidates", type=positive_int, default=16, help="parameter sets tried")
    p.add_argument("--folds", type=positive_int, default=5, help="cross-validation folds")
    p.add_argument("--seed", type=int, default=0, help="seed of the folds and the draws")
    p.add_argument("--json", default=None, help="write the results here")
    args = p.parse_args(argv)
    try:
        train = ObservationDataset(args.data, "train")
        cfg = B6Config()
        X, _, last, d, _, end = dataset_design(train, cfg)
    except (DatasetError, B6Error) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    res = search(X, last, d, end, args.candidates, args.folds, args.seed)
    res["seconds"] = time.perf_counter() - t0
    res["dataset"] = str(args.data)
    print(f"best: {res['best']} ({res['seconds']:.0f} s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
