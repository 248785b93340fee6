"""Frame rendering by depth compositing: a cached image of the static scene plus the moving object.

PyBullet's tiny renderer spends most of its time filling large triangles (the table, the floor): about 20 ms per
320x240 frame here, against 1.4 ms for the object alone. During a drop only the object moves, so the scene is
rendered once per camera pose and scene state, the object is rendered by the same renderer in a client of its own
(same camera matrices, same default lighting, no shadows), and each pixel takes whichever surface is nearer in the
depth buffer. The result equals a full render of the scene with the object in it.

The caller describes the state of what moves in the scene client with a vector (the world passes every joint
position of the arm, fingers included, see `sim.arm.SimulatedArm.state_vector`): a background is reused only for
the same camera pose and intrinsics and a state within `STATE_TOLERANCE` of the one it was rendered at (compared
with the rendered state, so drift cannot accumulate), so a view of an arm moved by its motors always shows the arm
where it is now (1e-5 rad at 1 m is 10 um, far below a pixel). The cache is a small LRU (`BACKGROUND_CACHE_SIZE`
entries): a camera moving with the arm renders a new background every frame without growing memory.

The physics client holds the object without a visual shape (so scene renders are object-free); the overlay client
holds the object's visual shape only.
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from rig.cameras import PinholeCamera
from sim.bullet import connect, pb
from sim.objects import ObjectGeometry

BACKGROUND_CACHE_SIZE = 8
"""Cached backgrounds kept (least recently used dropped first): the drop's wrist and ceiling views, which every
episode of a scenario renders at the same release pose, outlive the few new views of one recovery (about 0.5 MB each)."""
STATE_TOLERANCE = 1e-5
"""Largest change of any scene-state entry (rad or m) for which a cached background is reused."""


def render_rgbd(camera: PinholeCamera, client, near_m: float = 0.01, far_m: float = 10.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Render through `camera` with PyBullet's software renderer on `client` (a BulletClient).

    Returns:
        rgb: (H, W, 3) uint8. depth: (H, W) float32 OpenGL depth-buffer values in [0, 1] (1 = nothing drawn);
        comparable between renders with the same camera, near and far.
    """
    k = camera.intrinsics
    _, _, rgba, depth, _ = client.getCameraImage(
        k.width, k.height, viewMatrix=camera.view_matrix_gl(),
        projectionMatrix=camera.projection_matrix_gl(near_m, far_m), shadow=0, renderer=pb.ER_TINY_RENDERER,
        flags=pb.ER_NO_SEGMENTATION_MASK)
    img = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)
    return np.ascontiguousarray(img[:, :, :3]), np.asarray(depth, dtype=np.float32).reshape(k.height, k.width)


def render(camera: PinholeCamera, client, near_m: float = 0.01, far_m: float = 10.0) -> np.ndarray:
    """An RGB image (H, W, 3) uint8 of everything visible in `client` through `camera` (a full render)."""
    return render_rgbd(camera, client, near_m, far_m)[0]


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
        self.cache_size = BACKGROUND_CACHE_SIZE
        # entry id -> (camera key, scene state, rgb, depth), least recently used first
        self._backgrounds: OrderedDict[int, tuple[tuple, np.ndarray, np.ndarray, np.ndarray]] = OrderedDict()
        self._next_entry = 0
        self.background_renders = 0   # how many backgrounds were rendered (cache misses)

    def scene_changed(self) -> None:
        """Drop every cached background (for a change the scene state does not describe, e.g. a body added)."""
        self.scene_version += 1
        self._backgrounds.clear()

    def background(self, camera: PinholeCamera, scene_state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) of the scene without the object, cached per camera pose, intrinsics and scene state.

        Args:
            scene_state: (S,) positions of everything that moves in the scene client (rad, m): the arm's joints.
                A cached background rendered at a state within `STATE_TOLERANCE` (every entry) is reused.
        """
        cam_key = (camera.T_world_cam.tobytes(), camera.intrinsics, self.scene_version)
        state = np.zeros(0) if scene_state is None else np.asarray(scene_state, dtype=float).reshape(-1)
        for entry, (key, cached_state, rgb, depth) in self._backgrounds.items():
            if key == cam_key and cached_state.shape == state.shape and (
                    state.size == 0 or np.max(np.abs(cached_state - state)) <= STATE_TOLERANCE):
                self._backgrounds.move_to_end(entry)
                return rgb, depth
        rgb, depth = render_rgbd(camera, self.scene_client)
        rgb.flags.writeable = False  # shared by every frame that does not show the object
        depth.flags.writeable = False
        self.background_renders += 1
        self._backgrounds[self._next_entry] = (cam_key, state.copy(), rgb, depth)
        self._next_entry += 1
        while len(self._backgrounds) > self.cache_size:
            self._backgrounds.popitem(last=False)
        return rgb, depth

    @property
    def cached_backgrounds(self) -> int:
        """Number of backgrounds held now (at most `cache_size`)."""
        return len(self._backgrounds)

    def render(self, camera: PinholeCamera, object_position_m, object_quaternion_xyzw,
               scene_state: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) uint8 RGB of the scene (in the state `scene_state`, see `background`) with the object at the
        given pose (read-only when the object is hidden: the cached background itself)."""
        bg_rgb, bg_depth = self.background(camera, scene_state)
        self.overlay_client.resetBasePositionAndOrientation(self.overlay_body, list(map(float, object_position_m)),
                                                            list(map(float, object_quaternion_xyzw)))
        obj_rgb, obj_depth = render_rgbd(camera, self.overlay_client)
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
