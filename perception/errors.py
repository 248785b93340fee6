"""Typed errors of the perception stack. Messages name the bad value and what would be valid."""


class PerceptionError(Exception):
    """Base class of every error raised by perception code."""


class CalibrationError(PerceptionError):
    """The cameras could not be related: too few common ChArUco corners, or a degenerate homography."""


class TrackingError(PerceptionError, ValueError):
    """Frames given to a tracker have the wrong shape, dtype or value range."""


class TrajectoryError(PerceptionError, ValueError):
    """A pixel track has the wrong shape, or holds too few valid points to build the requested trajectory."""
