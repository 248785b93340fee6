"""ChArUco calibration boards on the table: their definition (dictionary, squares, ids, corner positions, images).

The paper maps the ceiling camera's track into the wrist camera's image with four ChArUco markers that both cameras
see at the start of a drop. This module defines the boards; the simulator lays them on its table as textured plates
(`sim.markers`), a real rig prints them (`board_image`), and calibration detects them (`perception` calibration).
Every board carries its own ArUco ids, so the four are told apart and each ChArUco inner corner has a world-unique id:
`board_index * corners_per_board + local_corner_id`.

Board frame (OpenCV's): origin at the board's top-left outer corner, x to the right, y down the board image. On the
table the board image's right is world +x and its down is world -y, so a camera looking straight down with yaw 0
(`rig.cameras.look_down_pose`) sees it un-mirrored and upright, like the generated image.

Resolution, decided: the default boards (3 cm squares, 2.4 cm markers of 4x4 bits plus a border bit each side) give
about 5.8 px per bit in the wrist camera's native 640x480 frame at 0.45 m, 2.9 px in its 320x240 video, and 1.6 px in a
640x480 ceiling frame covering 1.6 m of table. Rendered frames are sharp and noise-free, so all of them decode (24 of 24
corners in the wrist frames, 23 of 24 in that ceiling frame), but the corners are better localised at higher
resolution: calibration uses one still per camera rendered with `Intrinsics.scaled`, the wrist at 640x480 and the
ceiling at 1280x960 (about 800 px per metre of table or more), and the homography is rescaled to the tracking resolution
(`perception.vision.calibration.TablePlaneMapping.rescaled`), as a real rig calibrates from a high-resolution snapshot.
`calibration_still_intrinsics` gives the smallest whole-factor still resolution for a px-per-bit target (3 by default:
the wrist frames as they are, 1280x960 for a 640x480 or 320x240 ceiling camera covering 1.6 m).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from rig.config import bounded
from rig.errors import ConfigError

DictionaryName = Literal["DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_50", "DICT_5X5_100", "DICT_6X6_50", "DICT_6X6_100"]

_DICTIONARY_SIZES = {"DICT_4X4_50": 50, "DICT_4X4_100": 100, "DICT_5X5_50": 50, "DICT_5X5_100": 100,
                     "DICT_6X6_50": 50, "DICT_6X6_100": 100}
_MARKER_BITS = {"DICT_4X4_50": 4, "DICT_4X4_100": 4, "DICT_5X5_50": 5, "DICT_5X5_100": 5,
                "DICT_6X6_50": 6, "DICT_6X6_100": 6}

# Default board centres: near the four corners of the wrist camera's view at the release pose (camera 0.453 m above
# (0.5, 0.056), fx 653.7 at 640x480: table x 0.278..0.722 m, y -0.11..0.22 m), each 0.13 x 0.10 m plate at least 1 cm
# inside the view edges, and its inner edge 7 cm in x from the drop point (0.5, 0.0).
_DEFAULT_CENTRES = ((0.365, -0.042), (0.635, -0.042), (0.365, 0.154), (0.635, 0.154))


@dataclass(frozen=True)
class MarkerConfig:
    """Four ChArUco boards on the table.

    Attributes:
        enabled: add the boards to the world at all.
        dictionary: the ArUco dictionary (OpenCV name); it must hold 4 x markers_per_board ids.
        squares_x, squares_y: chessboard squares along the board's x (world +x) and y (world -y).
        square_m: chessboard square side (m).
        marker_fraction: ArUco marker side as a fraction of the square side.
        margin_m: white border of the plate around the chessboard (m).
        centres_xy_m: world (x, y) of the four board centres (m).
        top_z_m: height of the plates' textured top above the table (m).
        texture_px_per_m: texture sampling of the board images (texels per metre).
    """

    enabled: bool = True
    dictionary: DictionaryName = "DICT_4X4_50"
    squares_x: int = bounded(4, 3, 12)
    squares_y: int = bounded(3, 3, 12)
    square_m: float = bounded(0.03, 0.005, 0.2)
    marker_fraction: float = bounded(0.8, 0.3, 0.9)
    margin_m: float = bounded(0.005, 0.0, 0.05)
    centres_xy_m: tuple[tuple[float, float], ...] = bounded(_DEFAULT_CENTRES, -5.0, 5.0, length=4)
    top_z_m: float = bounded(0.0005, 0.0001, 0.005)
    texture_px_per_m: float = bounded(4000.0, 500.0, 20000.0)

    def validate(self) -> None:
        """Check the cross-field rules (called by `sim.config.from_mapping`).

        Raises:
            ConfigError: too few ids in the dictionary, not four centres, or overlapping plates.
        """
        if len(self.centres_xy_m) != 4:
            raise ConfigError(f"centres_xy_m: expected 4 board centres, got {len(self.centres_xy_m)}")
        need = 4 * self.markers_per_board
        have = _DICTIONARY_SIZES[self.dictionary]
        if need > have:
            raise ConfigError(f"dictionary: {self.dictionary!r} holds {have} markers, but 4 boards of "
                              f"{self.squares_x}x{self.squares_y} squares need {need}; choose a larger dictionary "
                              f"({', '.join(k for k, v in _DICTIONARY_SIZES.items() if v >= need)}) or smaller boards")
        w, h = self.plate_size_m
        c = np.asarray(self.centres_xy_m, dtype=float)
        for i in range(4):
            for j in range(i + 1, 4):
                if abs(c[i, 0] - c[j, 0]) < w and abs(c[i, 1] - c[j, 1]) < h:
                    raise ConfigError(f"centres_xy_m: boards {i} at {tuple(map(float, c[i]))} and {j} at "
                                      f"{tuple(map(float, c[j]))} overlap; plates are {w:.3f} x {h:.3f} m")

    @property
    def markers_per_board(self) -> int:
        """ArUco markers on one board (one on every white square)."""
        return (self.squares_x * self.squares_y) // 2

    @property
    def corners_per_board(self) -> int:
        """ChArUco inner chessboard corners on one board."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def marker_m(self) -> float:
        """ArUco marker side (m)."""
        return self.square_m * self.marker_fraction

    @property
    def board_size_m(self) -> tuple[float, float]:
        """(width along world x, height along world y) of the chessboard (m)."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def plate_size_m(self) -> tuple[float, float]:
        """(width, height) of a plate: the chessboard plus its white margin (m)."""
        bw, bh = self.board_size_m
        return bw + 2.0 * self.margin_m, bh + 2.0 * self.margin_m

    def min_px_per_m_for_detection(self, px_per_bit: float = 3.0) -> float:
        """Table sampling (px per m at the table) a camera image needs for about `px_per_bit` px per ArUco bit."""
        bits = _MARKER_BITS[self.dictionary] + 2  # one black border bit on each side
        return px_per_bit * bits / self.marker_m


def calibration_still_intrinsics(intrinsics, distance_m: float, config: MarkerConfig, px_per_bit: float = 3.0):
    """The `rig.cameras.Intrinsics` of a calibration still: `intrinsics` scaled up by the smallest whole factor that
    gives `px_per_bit` px per ArUco bit on a table `distance_m` in front of the camera (factor 1 when already enough).

    Raises:
        ConfigError: `distance_m` or `px_per_bit` is not positive.
    """
    if not distance_m > 0.0 or not px_per_bit > 0.0:
        raise ConfigError(f"distance_m ({distance_m!r}) and px_per_bit ({px_per_bit!r}) must be positive")
    have = min(intrinsics.fx, intrinsics.fy) / distance_m
    factor = max(1, int(np.ceil(config.min_px_per_m_for_detection(px_per_bit) / have - 1e-9)))
    return intrinsics.scaled(intrinsics.width * factor, intrinsics.height * factor)


def _aruco_dictionary(name: str):
    import cv2

    if name not in _DICTIONARY_SIZES:
        raise ConfigError(f"markers.dictionary: {name!r} is not valid; choose one of "
                          f"{', '.join(repr(k) for k in _DICTIONARY_SIZES)}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def marker_ids(config: MarkerConfig, index: int) -> np.ndarray:
    """(markers_per_board,) ArUco ids of board `index` (0..3): consecutive blocks, so every board is distinct."""
    if not 0 <= index < 4:
        raise ConfigError(f"board index {index} is out of range; valid indices are 0..3")
    n = config.markers_per_board
    return np.arange(index * n, (index + 1) * n, dtype=np.int32)


def make_boards(config: MarkerConfig) -> list:
    """The four `cv2.aruco.CharucoBoard` objects (board frame units: m), in index order."""
    import cv2

    dictionary = _aruco_dictionary(config.dictionary)
    return [cv2.aruco.CharucoBoard((config.squares_x, config.squares_y), config.square_m, config.marker_m,
                                   dictionary, marker_ids(config, k)) for k in range(4)]


def board_corners_xy(config: MarkerConfig, index: int) -> np.ndarray:
    """(corners_per_board, 2) world xy (m) of board `index`'s inner corners, in OpenCV's local-id order."""
    board = make_boards(config)[index]
    local = np.asarray(board.getChessboardCorners(), dtype=float)[:, :2]
    bw, bh = config.board_size_m
    cx, cy = config.centres_xy_m[index]
    return np.column_stack([cx + local[:, 0] - bw / 2.0, cy - (local[:, 1] - bh / 2.0)])


def board_image(config: MarkerConfig, index: int) -> np.ndarray:
    """(H, W) uint8 texture of board `index` including its white margin, `texture_px_per_m` texels per metre."""
    board = make_boards(config)[index]
    pw, ph = config.plate_size_m
    width = int(round(pw * config.texture_px_per_m))
    height = int(round(ph * config.texture_px_per_m))
    margin = int(round(config.margin_m * config.texture_px_per_m))
    img = board.generateImage((width, height), marginSize=margin, borderBits=1)
    return np.ascontiguousarray(img)
