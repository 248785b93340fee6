"""Typed errors of the simulated world. Messages name the bad value and the valid choices."""
from rig.errors import ConfigError


class SimError(Exception):
    """Base class of every error raised by the simulated world."""


class ScenarioError(SimError, ConfigError):
    """A scenario (or robot description) file has an unknown key, a wrong type or an out-of-range value (a section
    defined in `rig`, such as the microphones or the boards, raises its `ConfigError`; the scenario loaders report
    it as this)."""



class ReleasePoseError(SimError):
    """No arm configuration holds the object at the requested release point with the camera looking down."""
