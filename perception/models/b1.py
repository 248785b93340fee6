"""B1: the paper's linear extrapolation with the bounce duration measured from the audio (no training).

From the paper: the object leaves the wrist view at the last observed point P_f with the velocity v of the last two
observed points; it decelerates uniformly to rest over the bounce duration T, "the difference between the first peak
and last peak in audio wave data", so a = -v / T and the position t seconds after P_f is

    P(t) = P_f + v t + a t² / 2   (t <= T),   P(t) = P_f + v T / 2   (t > T, at rest).

The 70 post points are P(k / fps), k = 1..70 (30 fps, the cameras' rate); the 65 observed points are kept as they are.
T comes from `perception.audio.features.detect_bounce_peaks` on the observation's audio (the clip's own peaks:
never the drop file's truth fields), without the gripper's release click when it leads them (it is not a bounce;
`perception.audio.release_click`); with one peak or none, T = 0 and the prediction stays at P_f.

Configurations (`B1(...)` arguments; the registered default is the paper's):
- `space="px"` (paper): extrapolate in wrist pixels; `"table"`: extrapolate on the table plane (world xy via the
  calibration's wrist-px -> table mapping), then project back into wrist px.
- `velocity_points=2` (paper): v from the last two points; k > 2 fits v by least squares over the last k points.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from perception.audio.features import PeakPickerConfig
from perception.audio.release_click import impact_peaks
from perception.data.observation import Calibration, Observation, ObservationError
from perception.models.base import EndPointModel, Prediction, register
from perception.vision.track_features import end_velocity, n_real_points
from perception.vision.trajectory import POST_LEN

SPACES = ("px", "table")


@register
class B1(EndPointModel):
    """Linear extrapolation from the last observed point, decelerating to rest over the audio's bounce duration.

    Args:
        velocity_points: points the end velocity is fitted over (2 = the paper's last two points).
        space: 'px' (the paper: wrist pixels) or 'table' (world xy on the object's rest plane).
        fps: frame rate of the tracks (Hz): the velocity's time base and the post points' spacing.
        peak_picker: settings of the bounce peak picker (default: the dataset generator's).
        reject_release_click: leave a leading release click out of the bounce duration (a saved state without the
            key predates the rule: False).
    """

    name = "b1"
    uses_audio = True
    uses_track = True

    def __init__(self, velocity_points: int = 2, space: str = "px", fps: float = 30.0,
                 peak_picker: PeakPickerConfig | None = None, reject_release_click: bool = True):
        if not (isinstance(velocity_points, int) and velocity_points >= 2):
            raise ObservationError(f"velocity_points must be an integer >= 2, got {velocity_points!r}")
        if space not in SPACES:
            raise ObservationError(f"space {space!r} is not valid; choose one of {', '.join(SPACES)}")
        if not (np.isfinite(fps) and fps > 0):
            raise ObservationError(f"fps must be positive, got {fps!r}")
        self.velocity_points = velocity_points
        self.space = space
        self.fps = float(fps)
        self.peak_picker = peak_picker or PeakPickerConfig()
        self.reject_release_click = bool(reject_release_click)
        self.training: dict = {}

    def bounce_duration_s(self, observation: Observation) -> float:
        """First to last impact peak of the observation's audio (s); 0 with fewer than two peaks."""
        peaks = impact_peaks(observation.audio, observation.sample_rate, self.peak_picker, self.reject_release_click)
        d = peaks.duration_s
        return float(d) if np.isfinite(d) else 0.0

    def extrapolate(self, points: np.ndarray, n_real: int, duration_s: float) -> np.ndarray:
        """(70, 2) post points after a (65, 2) track (in its own units) with bounce duration `duration_s`."""
        p_f = points[-1]
        v = end_velocity(points, self.velocity_points, n_real) * self.fps       # units per second
        T = float(duration_s)
        t = np.arange(1, POST_LEN + 1) / self.fps
        if not T > 0:
            return np.repeat(p_f[None], POST_LEN, axis=0)
        tau = np.minimum(t, T)
        return p_f[None] + v[None] * tau[:, None] - v[None] * (tau * tau / (2.0 * T))[:, None]

    def _predict_batch(self, observations: list[Observation], calibration: Calibration) -> list[Prediction]:
        out = []
        for obs in observations:
            T = self.bounce_duration_s(obs)
            track = obs.observed_px
            n_real = n_real_points(track)
            if self.space == "px":
                post = self.extrapolate(track, n_real, T)
                end_xy = calibration.wrist_px_to_xy(post[-1:])[0]
            else:
                xy = calibration.wrist_px_to_xy(track)
                post_xy = self.extrapolate(xy, n_real, T)
                post = calibration.xy_to_wrist_px(post_xy)
                end_xy = post_xy[-1]
            out.append(Prediction(np.concatenate([track, post]), end_xy))
        return out

    def state(self) -> dict[str, Any]:
        return {"velocity_points": self.velocity_points, "space": self.space, "fps": self.fps,
                "peak_picker": self.peak_picker.to_dict(), "reject_release_click": self.reject_release_click}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> "B1":
        return cls(int(state.get("velocity_points", 2)), str(state.get("space", "px")), float(state.get("fps", 30.0)),
                   PeakPickerConfig(**state["peak_picker"]) if state.get("peak_picker") else None,
                   bool(state.get("reject_release_click", False)))

    def describe(self) -> str:
        return f"b1 (velocity over {self.velocity_points} points, {self.space})"
