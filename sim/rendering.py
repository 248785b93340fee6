"""Frame rendering by depth compositing: a cached image of the static scene plus the moving object.

PyBullet's tiny renderer spends most of its time filling large triangles (the table, the floor): about 20 ms per
320x240 frame here, against 1.4 ms for the object alone. During a drop only the object moves, so the scene is
rendered once per camera pose and scene version, the object is rendered by the same renderer in a client of its own
(same camera matrices, same default lighting, no shadows), and each pixel takes whichever surface is nearer in the
depth buffer. The result equals a full render of the scene with the object in it.

The physics client holds the object without a visual shape (so scene renders are object-free); the overlay client
holds the object's visual shape only.
"""
from __future__ import annotations

import numpy as np

from sim.bullet import connect, pb
from sim.cameras import PinholeCamera
from sim.objects import ObjectGeometry


class CompositingRenderer:
    """Renders `scene_client` + one moving object through posed pinhole cameras.

    Args:
        scene_client: the physics world's client (its object has no visual shape).
        geometry, rgba: the object's shape and colour.
    """

    def __init__(self, scene_client, geometry: ObjectGeometry, rgba):
        self.scene_client = scene_client
        self.overlay_client = connect()
        verts = geometry.vertices_m.tolist()
        vis = self.overlay_client.createVisualShape(
            pb.GEOM_MESH, vertices=verts, indices=geometry.triangles.reshape(-1).tolist(), rgbaColor=list(rgba),
            specularColor=[0.1, 0.1, 0.1])
        self.overlay_body = self.overlay_client.createMultiBody(0.0, -1, vis, basePosition=[0, 0, -10])
        self.scene_version = 0
        self._backgrounds: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def scene_changed(self) -> None:
        """Call after anything but the object moved (the arm, the fingers): cached backgrounds are dropped."""
        self.scene_version += 1
        self._backgrounds.clear()

    def background(self, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) of the scene without the object, cached per camera pose and scene version."""
        key = (camera.T_world_cam.tobytes(), camera.intrinsics, self.scene_version)
        if key not in self._backgrounds:
            rgb, depth = camera.render_rgbd(self.scene_client)
            rgb.flags.writeable = False  # shared by every frame that does not show the object
            depth.flags.writeable = False
            self._backgrounds[key] = (rgb, depth)
        return self._backgrounds[key]

    def render(self, camera: PinholeCamera, object_position_m, object_quaternion_xyzw) -> np.ndarray:
        """(H, W, 3) uint8 RGB of the scene with the object at the given pose (read-only when the object is hidden:
        the cached background itself)."""
        bg_rgb, bg_depth = self.background(camera)
        self.overlay_client.resetBasePositionAndOrientation(self.overlay_body, list(map(float, object_position_m)),
                                                            list(map(float, object_quaternion_xyzw)))
        obj_rgb, obj_depth = camera.render_rgbd(self.overlay_client)
        in_front = obj_depth < bg_depth
        if not in_front.any():
            return bg_rgb
        out = bg_rgb.copy()
        out[in_front] = obj_rgb[in_front]
        return out

    def close(self) -> None:
        if self.overlay_client is not None:
            self.overlay_client.disconnect()
            self.overlay_client = None
