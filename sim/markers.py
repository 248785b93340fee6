"""ChArUco calibration boards lying on the simulated table (their definition: `rig.charuco`).

Each board is a visual-only textured plate (no collision shape, so the cube never bounces on it) whose top lies
`top_z_m` above the table. The plate is a two-triangle mesh with explicit texture coordinates: a textured GEOM_BOX
renders as one uniform colour in PyBullet's tiny renderer.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.charuco import MarkerConfig, board_corners_xy, board_image, marker_ids

@dataclass(frozen=True)
class BoardPlacement:
    """One board as placed in the world.

    Attributes:
        index: board number 0..3 (order of `MarkerConfig.centres_xy_m`).
        body_id: PyBullet body id of the plate.
        marker_ids: (markers_per_board,) ArUco ids printed on this board.
        corner_ids: (corners_per_board,) world-unique ChArUco corner ids (`index * corners_per_board + local id`).
        corners_xy_m: (corners_per_board, 2) world xy of the inner corners, in local-id order (m).
        centre_xy_m: (2,) world xy of the board centre (m).
        top_z_m: height of the textured surface (m).
        texture_path: the PNG texture.
    """

    index: int
    body_id: int
    marker_ids: np.ndarray
    corner_ids: np.ndarray
    corners_xy_m: np.ndarray
    centre_xy_m: np.ndarray
    top_z_m: float
    texture_path: str

    @property
    def corners_world(self) -> np.ndarray:
        """(corners_per_board, 3) world points of the inner corners (m)."""
        return np.column_stack([self.corners_xy_m, np.full(len(self.corners_xy_m), self.top_z_m)])


def _cache_dir() -> Path:
    root = os.environ.get("DROPFIND_CACHE_DIR")
    base = Path(root) if root else Path(tempfile.gettempdir()) / "dropfind-cache"
    return base / "charuco"


def write_board_textures(config: MarkerConfig, cache_dir: str | os.PathLike | None = None) -> list[str]:
    """Write the four board textures as PNG files (cached by content) and return their paths.

    The cache folder is `cache_dir`, else $DROPFIND_CACHE_DIR/charuco, else <tmp>/dropfind-cache/charuco. Files are
    written to a temporary name and renamed, so concurrent writers never see half a file.
    """
    import cv2

    key = hashlib.sha1(repr((config.dictionary, config.squares_x, config.squares_y, config.square_m,
                             config.marker_fraction, config.margin_m, config.texture_px_per_m)).encode()).hexdigest()[:12]
    folder = Path(cache_dir) if cache_dir is not None else _cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(4):
        path = folder / f"charuco_{key}_board{k}.png"
        if not path.exists():
            fd, tmp = tempfile.mkstemp(suffix=".png", dir=folder)
            os.close(fd)
            if not cv2.imwrite(tmp, board_image(config, k)):
                os.unlink(tmp)
                raise OSError(f"could not write the ChArUco texture {tmp}")
            os.replace(tmp, path)
        paths.append(str(path))
    return paths


def _plate_visual(client, half_w: float, half_h: float) -> int:
    """A visual-only textured quad facing +z; texture (0, 0) = image bottom-left = plate's (-x, -y) corner."""
    from sim.bullet import pb

    vertices = [[-half_w, half_h, 0.0], [half_w, half_h, 0.0], [half_w, -half_h, 0.0], [-half_w, -half_h, 0.0]]
    uvs = [[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]
    indices = [0, 2, 1, 0, 3, 2]  # counter-clockwise seen from above
    return client.createVisualShape(pb.GEOM_MESH, vertices=vertices, indices=indices, uvs=uvs,
                                    normals=[[0.0, 0.0, 1.0]] * 4, rgbaColor=[1.0, 1.0, 1.0, 1.0],
                                    specularColor=[0.0, 0.0, 0.0])


def add_charuco_boards(client, config: MarkerConfig, cache_dir: str | os.PathLike | None = None) -> list[BoardPlacement]:
    """Add the four textured, collision-free ChArUco plates to the world on `client` (a BulletClient).

    Returns:
        One `BoardPlacement` per board (empty when `config.enabled` is False).

    Raises:
        ConfigError: the configuration breaks a cross-field rule.
        OSError: a texture could not be written.
    """
    if not config.enabled:
        return []
    config.validate()
    paths = write_board_textures(config, cache_dir)
    pw, ph = config.plate_size_m
    placements = []
    for k, path in enumerate(paths):
        visual = _plate_visual(client, pw / 2.0, ph / 2.0)
        cx, cy = config.centres_xy_m[k]
        body = client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=visual,
                                      basePosition=[cx, cy, config.top_z_m])
        texture = client.loadTexture(path)
        if texture < 0:
            raise OSError(f"PyBullet could not load the ChArUco texture {path}")
        client.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1.0, 1.0, 1.0, 1.0],
                                 specularColor=[0.0, 0.0, 0.0])
        n = config.corners_per_board
        placements.append(BoardPlacement(
            index=k, body_id=body, marker_ids=marker_ids(config, k),
            corner_ids=np.arange(k * n, (k + 1) * n, dtype=np.int32), corners_xy_m=board_corners_xy(config, k),
            centre_xy_m=np.array([cx, cy], dtype=float), top_z_m=config.top_z_m, texture_path=path))
    return placements
