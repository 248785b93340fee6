"""Typed errors of the rig's shared definitions. Messages name the bad value and the valid choices."""


class RigError(Exception):
    """Base class of every error raised by rig code."""


class ConfigError(RigError, ValueError):
    """A configuration section (a scenario's, a board's, a microphone array's, a tracker's) has an unknown key, a
    wrong type or an out-of-range value; the message names the dotted key and what would be valid."""
