"""The static scene and the object of a drop world: physics settings, floor, table, calibration boards, the object.

The scene owns no client: it builds its bodies in the world's client and answers questions about them (the object's
state, which surface a body is, whether a point is on the table). The arm is `sim.arm.SimulatedArm`, the cameras
`sim.sensors.Sensors`; `sim.world.DropWorld` puts the three together.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.bullet import client_id, pb
from sim.markers import add_charuco_boards
from sim.objects import ObjectGeometry, create_body, object_geometry
from sim.scenario import Scenario


@dataclass(frozen=True)
class ObjectState:
    """The object's rigid-body state in the world frame.

    Attributes:
        position_m: (3,) centre of mass. quaternion_xyzw: (4,) orientation.
        linear_velocity_mps: (3,). angular_velocity_rad_s: (3,).
    """

    position_m: np.ndarray
    quaternion_xyzw: np.ndarray
    linear_velocity_mps: np.ndarray
    angular_velocity_rad_s: np.ndarray


class Scene:
    """Floor, table, boards and the object of one scenario, built in `client` (after `client.resetSimulation()`).

    Attributes:
        floor_id, table_id, object_id: PyBullet body ids.
        boards: the ChArUco board placements (empty when the scenario has no markers).
        geometry: the object's shape and mass properties.
    """

    def __init__(self, client, scenario: Scenario):
        self.client = client
        self.scenario = scenario
        c, sc = client, scenario
        c.setGravity(0, 0, -sc.physics.gravity_mps2)
        c.setPhysicsEngineParameter(fixedTimeStep=sc.physics.time_step_s, numSubSteps=0,
                                    numSolverIterations=sc.physics.solver_iterations, deterministicOverlappingPairs=1)
        tab = sc.table
        floor_col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[4.0, 4.0, 0.05])
        floor_vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=[4.0, 4.0, 0.05], rgbaColor=[0.35, 0.35, 0.38, 1])
        self.floor_id = c.createMultiBody(0, floor_col, floor_vis, basePosition=[0, 0, -tab.height_m - 0.05])
        half = [tab.size_m[0] / 2, tab.size_m[1] / 2, tab.thickness_m / 2]
        t_col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        t_vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=list(tab.color_rgba))
        self.table_id = c.createMultiBody(0, t_col, t_vis, basePosition=[*tab.center_xy_m, -tab.thickness_m / 2])
        for body in (self.table_id, self.floor_id):
            c.changeDynamics(body, -1, lateralFriction=tab.lateral_friction, restitution=tab.restitution,
                             rollingFriction=0.0, spinningFriction=0.0)
        self.boards = []   # added by `add_boards` once the arm is in (body ids keep their historic order)
        ob = sc.object
        self.geometry: ObjectGeometry = object_geometry(ob.shape, ob.size_m, ob.density_kg_m3)
        self.object_id: int | None = None
        self._cid = client_id(c)   # `object_state` is read twice per physics step

    def add_boards_and_object(self) -> None:
        """Add the calibration boards and the object (after the arm, so body ids are floor, table, arm, boards,
        object as they always were)."""
        sc, c = self.scenario, self.client
        self.boards = add_charuco_boards(c, sc.markers) if sc.markers.enabled else []
        ob = sc.object
        self.object_id = create_body(c, self.geometry, ob.lateral_friction, ob.restitution, ob.rolling_friction,
                                     ob.spinning_friction)

    def object_state(self) -> ObjectState:
        """The object's pose and velocities now."""
        pos, quat = pb.getBasePositionAndOrientation(self.object_id, physicsClientId=self._cid)
        lin, ang = pb.getBaseVelocity(self.object_id, physicsClientId=self._cid)
        return ObjectState(np.array(pos), np.array(quat), np.array(lin), np.array(ang))

    def place_object(self, position_m: np.ndarray, quaternion_xyzw: np.ndarray,
                     linear_velocity_mps=(0.0, 0.0, 0.0), angular_velocity_rad_s=(0.0, 0.0, 0.0)) -> None:
        """Put the object at a pose with given velocities (episode set-up only)."""
        self.client.resetBasePositionAndOrientation(self.object_id, list(map(float, position_m)),
                                                    list(map(float, quaternion_xyzw)))
        self.client.resetBaseVelocity(self.object_id, list(map(float, linear_velocity_mps)),
                                      list(map(float, angular_velocity_rad_s)))

    def on_table(self, position_m: np.ndarray) -> bool:
        """Whether a point lies on the table: within its outline and above its underside."""
        t = self.scenario.table
        return t.contains_xy(position_m[0], position_m[1]) and position_m[2] > -t.thickness_m


__all__ = ["ObjectState", "Scene"]
