"""The arm drivers by name: the composition root's registry (the interface, `devices.arm`, knows no driver).

    driver = make_driver("pybullet", world, ...)

A driver module is imported only when its driver is built, so a rig without PyBullet (or without a vendor SDK) still
imports everything else.
"""
from __future__ import annotations

from typing import Callable

from devices.arm import ArmDriver
from devices.errors import DriverError


def _pybullet_driver(*args, **kwargs) -> ArmDriver:
    from sim.pybullet_arm import PyBulletDriver

    return PyBulletDriver(*args, **kwargs)


DRIVERS: dict[str, Callable[..., ArmDriver]] = {"pybullet": _pybullet_driver}
"""Driver constructors by name; a real Kinova driver is added here and picked by configuration."""


def make_driver(name: str, *args, **kwargs) -> ArmDriver:
    """Build the driver registered under `name` (see `DRIVERS`) with the given arguments.

    Raises:
        DriverError: `name` is not registered (the message lists the registered names).
    """
    try:
        factory = DRIVERS[name]
    except KeyError:
        raise DriverError(f"driver {name!r} is not registered; valid drivers are "
                          f"{', '.join(sorted(DRIVERS))}") from None
    return factory(*args, **kwargs)


__all__ = ["DRIVERS", "make_driver"]
