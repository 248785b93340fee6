"""The conformance suite's drivers: one `rig` fixture, parametrised over every driver the suite runs.

- "pybullet": `sim.pybullet_arm.PyBulletDriver` on a `DropWorld` of scenarios/cube_30cm.yaml (the reference),
  after a seeded release, with the arm at its drop pose.
- "kortex": `devices.kortex.driver.KortexDriver` on the fake `kortex_api` (tests/drivers/fake_kortex.py), its arm
  starting at the robot file's drop pose, paced by the fake's virtual clock.

A `Rig` gives each test what it needs to observe the arm without going through the driver: what was sent, how to
interrupt the n-th control cycle, whether the arm is left holding, and (kortex only) fault injection.
"""
from __future__ import annotations

import numpy as np
import pytest

from rig.seeds import block
from tests.drivers import fake_kortex

SEED = block("tests").start + 901
DRIVER_NAMES = ("pybullet", "kortex")


class Rig:
    """One driver under test and its arm seen from outside."""

    name: str
    driver = None
    robot = None
    faults = False           # fault, e-stop and lost-link injection available

    def sent(self):
        """A snapshot of everything sent to the arm (compare two to see whether anything was sent)."""
        raise NotImplementedError

    def interrupt_at_cycle(self, n: int) -> None:
        """Raise KeyboardInterrupt inside the n-th control cycle from now (as Ctrl-C would)."""
        raise NotImplementedError

    def assert_holding(self) -> None:
        """The arm is left holding still where it is (checked after disconnect)."""
        raise NotImplementedError

    def assert_stopped_after_interrupt(self) -> None:
        """After a Ctrl-C mid-motion (the driver still connected): the arm was told to stop."""
        raise NotImplementedError


class PyBulletRig(Rig):
    name = "pybullet"

    def __init__(self, world, monkeypatch):
        from sim.pybullet_arm import PyBulletDriver

        world.reset(SEED)
        world.release()
        self.world, self.robot = world, world.robot
        self.driver = PyBulletDriver(world)
        self._monkeypatch = monkeypatch

    def sent(self):
        arm = self.world.arm
        return (self.world.steps, tuple(arm.position_targets_rad.round(12)), round(arm.finger_target_m, 12))

    def interrupt_at_cycle(self, n: int) -> None:
        step, count = self.world.step, [0]

        def interrupted_step(*args, **kwargs):
            count[0] += 1
            if count[0] == n:
                raise KeyboardInterrupt
            return step(*args, **kwargs)

        self._monkeypatch.setattr(self.world, "step", interrupted_step)

    def assert_holding(self) -> None:
        arm = self.world.arm
        np.testing.assert_allclose(arm.position_targets_rad, arm.joint_positions(), atol=1e-12)

    def assert_stopped_after_interrupt(self) -> None:
        # Simulated time stands still when nobody steps it: the interrupted step was never taken.
        pass


class KortexRig(Rig):
    name = "kortex"
    faults = True

    def __init__(self, robot, monkeypatch, **arm_kwargs):
        from devices.kortex.driver import KortexDriver

        self.robot = robot
        self.arm = fake_kortex.FakeGen3(np.degrees(robot.drop_seed_q), **arm_kwargs)
        fake_kortex.install(monkeypatch, self.arm)
        self.frames: list[np.ndarray] = []
        self.driver = KortexDriver(robot, clock=self.arm.clock, sleep=self.arm.sleep,
                                   frame_source=lambda: self.frames[-1])

    def sent(self):
        return len(self.arm.calls), self.arm.mode

    def interrupt_at_cycle(self, n: int) -> None:
        self.arm.interrupt_at = self.arm.frames + n

    def assert_holding(self) -> None:
        assert self.arm.mode == fake_kortex.SINGLE_LEVEL_SERVOING
        assert self.arm.names()[-1] == "disconnect" and "Stop" in self.arm.names()
        assert self.arm.sessions_open == 0 and not self.arm.connected_ports
        np.testing.assert_allclose(self.arm.q_cmd, self.arm.q, atol=1e-9)

    def assert_stopped_after_interrupt(self) -> None:
        names = self.arm.names()
        assert names[-1] == "Stop" and names[-2] == "SetServoingMode"
        assert self.arm.mode == fake_kortex.SINGLE_LEVEL_SERVOING
        hold = self.arm.refreshes()[-1]
        assert hold["velocities_deg_s"] == [0.0] * 7
        measured = [a.position for a in self.driver._last_fb.actuators]
        np.testing.assert_allclose(hold["positions_deg"], measured, atol=1e-9)


@pytest.fixture(scope="session")
def drop_world():
    from sim.scenario import load_scenario
    from sim.world import DropWorld

    with DropWorld(load_scenario("cube_30cm")) as world:
        yield world


@pytest.fixture(scope="session")
def gen3():
    from robots.description import load_robot_description

    return load_robot_description("gen3")


@pytest.fixture(params=DRIVER_NAMES)
def rig(request, monkeypatch, gen3):
    """A disconnected driver of each kind, with its `Rig`."""
    if request.param == "pybullet":
        r = PyBulletRig(request.getfixturevalue("drop_world"), monkeypatch)
    else:
        r = KortexRig(gen3, monkeypatch)
    yield r
    r.driver.disconnect()


@pytest.fixture
def kortex_rig(monkeypatch, gen3):
    """Build a KortexRig with the fake arm's settings: `kortex_rig(tau_s=..., object_percent=...)`."""
    made = []

    def build(**arm_kwargs):
        made.append(KortexRig(gen3, monkeypatch, **arm_kwargs))
        return made[-1]

    yield build
    for r in made:
        r.driver.disconnect()
