"""The arm drivers by name: the composition root's registry (the interface, `devices.arm`, knows no driver).

    driver = make_driver("pybullet", world)                         # by name, with the driver's own arguments
    driver = driver_for_scenario(scenario, world=world)             # as the scenario's `driver:` section says

The scenario's section (`devices.driver_config.DriverConfig`: `type` plus that driver's settings) is validated when
the scenario loads; this registry turns it into a driver. A driver module is imported only when its driver is built,
so a rig without PyBullet (or without a vendor SDK) still imports everything else; the Kortex driver raises
`DriverUnavailable` with one line saying how to get `kortex_api` when it is absent.
"""
from __future__ import annotations

from typing import Callable

from devices.arm import ArmDriver
from devices.errors import DriverError


def _pybullet_driver(world, *args, **kwargs) -> ArmDriver:
    """`sim.pybullet_arm.PyBulletDriver(world, ...)`."""
    from sim.pybullet_arm import PyBulletDriver

    return PyBulletDriver(world, *args, **kwargs)


def _kortex_driver(robot, options=None, **kwargs) -> ArmDriver:
    """`devices.kortex.driver.KortexDriver(robot, options, ...)` (imports kortex_api now)."""
    from devices.kortex.driver import KortexDriver

    return KortexDriver(robot, options, **kwargs)


DRIVERS: dict[str, Callable[..., ArmDriver]] = {"pybullet": _pybullet_driver, "kortex": _kortex_driver}
"""Driver constructors by name (the scenario's `driver.type`; their settings are `devices.driver_config`)."""


def make_driver(name: str, *args, **kwargs) -> ArmDriver:
    """Build the driver registered under `name` (see `DRIVERS`) with the given arguments.

    Raises:
        DriverError: `name` is not registered (the message lists the registered names).
        DriverUnavailable: the driver's SDK is missing.
    """
    try:
        factory = DRIVERS[name]
    except KeyError:
        raise DriverError(f"driver {name!r} is not registered; valid drivers are "
                          f"{', '.join(DRIVERS)}") from None
    return factory(*args, **kwargs)


def driver_for_scenario(scenario, world=None, **kwargs) -> ArmDriver:
    """The driver the scenario's `driver` section asks for.

    Args:
        scenario: a validated `sim.scenario.Scenario` (any object with `.driver` and `.robot`).
        world: the simulated world, for the pybullet driver (ignored by the others).
        kwargs: passed to the driver's constructor (e.g. `frame_source=` for kortex).

    Raises:
        DriverError: the pybullet driver without a world; DriverUnavailable: the driver's SDK is missing.
    """
    config = scenario.driver
    if config.type == "pybullet":
        if world is None:
            raise DriverError("the pybullet driver drives a simulated world; none was given")
        return make_driver("pybullet", world, **kwargs)
    from robots.description import load_robot_description

    robot = world.robot if world is not None else load_robot_description(scenario.robot)
    return make_driver(config.type, robot, config.options(), **kwargs)


__all__ = ["DRIVERS", "make_driver", "driver_for_scenario"]
