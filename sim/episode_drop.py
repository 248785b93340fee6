"""The drop that starts a closed-loop episode: the dataset's seeded drop, run in a world that is then driven on.

`run_episode_drop(world, seed)` resets the world to episode `seed` (`DropWorld.reset`: the state saved after the
build, the arm at the release pose holding the object) and runs the drop with `sim.drop`'s own loop, the one
`simulate_drop` and hence the dataset generator use: the release with the seed's disturbances, both cameras rendered
at the scenario's frame rate from the release pose, physics stepped until the object rests, and the 7-channel clip
synthesised from the contact log with the seed's audio generator. The same scenario and seed therefore give the same
frames, the same audio and the same end position as `simulate_drop(scenario, seed)` (a test checks it), and the model
sees in an episode what it saw in training.

The world is left as the drop left it (fingers open, arm holding the release pose, the object at rest), ready for a
driver to take over; `world.time_s` is the simulated time stepped so far.
"""
from __future__ import annotations

import time

from sim.drop import CAMERAS, DropRecord, run_drop_in
from sim.world import DropWorld


def run_episode_drop(world: DropWorld, seed: int, cameras: tuple[str, ...] = CAMERAS) -> DropRecord:
    """Reset `world` to episode `seed` and run its drop; returns the drop's record (frames, audio, true path).

    Args:
        world: the closed-loop world (reused across episodes).
        seed: the episode's seed (non-negative integer).
        cameras: the cameras to render during the drop, from `sim.drop.CAMERAS` (the wrist camera is the robot's
            observation; the ceiling camera is for videos and ground truth).

    Raises:
        ValueError: a negative or non-integer seed, or an unknown camera.
    """
    unknown = [c for c in cameras if c not in CAMERAS]
    if unknown:
        raise ValueError(f"unknown camera {unknown[0]!r}; valid cameras are {', '.join(CAMERAS)}")
    t_start = time.perf_counter()
    world.reset(seed)
    # `run_drop_in` draws the release from `drop_seeds(seed)` again and puts the arm and object at the release pose as
    # `reset` did (same values), then releases: this is simulate_drop's loop, in this world.
    return run_drop_in(world, world.scenario, int(seed), cameras, True, t_start)


__all__ = ["run_episode_drop"]
