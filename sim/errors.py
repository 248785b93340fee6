"""Typed errors of the simulated world. Messages name the bad value and the valid choices."""


class SimError(Exception):
    """Base class of every error raised by the simulated world."""


class ScenarioError(SimError, ValueError):
    """A scenario (or robot description) file has an unknown key, a wrong type or an out-of-range value."""



class ReleasePoseError(SimError):
    """No arm configuration holds the object at the requested release point with the camera looking down."""
