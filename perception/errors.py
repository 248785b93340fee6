"""Typed errors of the perception stack. Messages name the bad value and what would be valid."""


class PerceptionError(Exception):
    """Base class of every error raised by perception code."""


class CalibrationError(PerceptionError):
    """The cameras could not be related: too few common ChArUco corners, or a degenerate homography."""


class TrackingError(PerceptionError, ValueError):
    """Frames given to a tracker have the wrong shape, dtype or value range."""


class TrajectoryError(PerceptionError, ValueError):
    """A pixel track has the wrong shape, or holds too few valid points to build the requested trajectory."""


PREDICTION_FAILURES: dict[str, str] = {
    "invalid_observation": "the audio, the observed track or the calibration has the wrong shape, type or values",
    "audio_too_short": "the audio clip is shorter than the models' analysis window",
    "non_finite_output": "the model's answer was not finite",
}
"""Why a model may decline a drop (`PredictionError.reason`), each with what it means."""


class PredictionError(PerceptionError, ValueError):
    """A model cannot answer this drop. `reason` is a key of `PREDICTION_FAILURES`, for the caller to log and act on
    (the recovery searches from the last observed point instead); the message says what was wrong."""

    reason: str = "invalid_observation"

    def __init__(self, message: str, reason: str | None = None):
        super().__init__(message)
        if reason is not None:
            if reason not in PREDICTION_FAILURES:
                raise ValueError(f"unknown prediction failure {reason!r}; valid: {', '.join(PREDICTION_FAILURES)}")
            self.reason = reason
