"""The world's cameras: the wrist camera (riding on the arm's camera frame) and the fixed ceiling camera.

Every image shows the world as it is at the moment of the call: the arm where its motors have put it, the object
where physics has put it. Rendering goes through `sim.rendering.CompositingRenderer`, whose cached backgrounds are
keyed by the arm's joint positions (`SimulatedArm.state_vector`), so the cache can never show an arm that has moved.
"""
from __future__ import annotations

import numpy as np

from rig.cameras import Intrinsics, PinholeCamera, look_down_pose
from robots.description import RobotDescription
from sim.arm import SimulatedArm
from sim.rendering import CompositingRenderer
from sim.scenario import Scenario
from sim.scene import Scene


class Sensors:
    """Wrist and ceiling cameras of one world.

    Args:
        scenario: gives the render resolutions and the ceiling camera's placement.
        robot: gives the wrist camera's frame and calibration.
        arm, scene: what the cameras look at.

    Attributes:
        wrist_intrinsics: the wrist camera's lens at the scenario's render resolution.
        ceiling_camera: the fixed ceiling camera.
        renderer: the compositing renderer (owns a second, object-only client).
    """

    def __init__(self, scenario: Scenario, robot: RobotDescription, arm: SimulatedArm, scene: Scene):
        self.robot, self.arm, self.scene = robot, arm, scene
        self.renderer = CompositingRenderer(scene.client, scene.geometry, scenario.object.color_rgba)
        cc = scenario.ceiling_camera
        self.ceiling_camera = PinholeCamera(
            Intrinsics.from_hfov(cc.width, cc.height, np.radians(cc.hfov_deg)),
            look_down_pose(cc.position_m, np.radians(cc.yaw_deg)))
        r = robot
        self.wrist_intrinsics = Intrinsics(r.camera_width, r.camera_height, r.camera_fx, r.camera_fy,
                                           r.camera_cx, r.camera_cy).scaled(scenario.wrist_camera.width,
                                                                            scenario.wrist_camera.height)

    def wrist_camera(self) -> PinholeCamera:
        """The wrist camera at the arm's current pose (the description's camera frame: z along the optical axis)."""
        return PinholeCamera(self.wrist_intrinsics, self.arm.link_pose(self.robot.camera_frame))

    def render(self, camera: PinholeCamera) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of the world now, object included, through `camera`."""
        st = self.scene.object_state()
        return self.renderer.render(camera, st.position_m, st.quaternion_xyzw, self.arm.state_vector())

    def wrist_image(self) -> tuple[PinholeCamera, np.ndarray]:
        """The wrist camera now and its image."""
        cam = self.wrist_camera()
        return cam, self.render(cam)

    def ceiling_image(self) -> np.ndarray:
        """The ceiling camera's image now."""
        return self.render(self.ceiling_camera)

    def close(self) -> None:
        self.renderer.close()


__all__ = ["Sensors"]
