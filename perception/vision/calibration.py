"""Table-plane mapping between the ceiling and the wrist camera from ChArUco boards seen by both.

As in the paper, four ChArUco boards lie on the table, visible to both cameras at the start of a drop. Their inner
corners are detected in one image of each camera, matched by their world-unique ids (`sim.markers`), and
`cv2.findHomography` gives the plane-to-plane homography `H_wrist_from_ceiling` that carries the ceiling camera's track
into the wrist camera's image frame. The mapping is exact only for points on the table plane; the cube's centre lies
1.5 cm above it, which shifts mapped points by roughly (1.5 cm / camera height) of their distance from each image centre.

Calibration stills may be rendered at a higher resolution than the tracking video (see `sim.markers`); `rescaled`
converts the homography to any other resolution of the same two cameras (pixel-centre convention, (0, 0) = centre of the
top-left pixel, as `rig.cameras.Intrinsics.scaled`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from perception.errors import CalibrationError
from rig.charuco import MarkerConfig, make_boards

MIN_CORNERS = 4


@dataclass(frozen=True)
class CornerDetections:
    """ChArUco inner corners found in one image.

    Attributes:
        ids: (N,) world-unique corner ids (`board_index * corners_per_board + local id`), ascending.
        uv: (N, 2) sub-pixel corner positions (px, OpenCV convention).
        n_markers: ArUco markers of the boards' dictionary detected in the image.
        boards: indices of the boards that contributed at least one corner.
        image_size: (width, height) of the image (px).
    """

    ids: np.ndarray
    uv: np.ndarray
    n_markers: int
    boards: tuple[int, ...]
    image_size: tuple[int, int]

    def __len__(self) -> int:
        return int(len(self.ids))


def _gray(image: np.ndarray, what: str) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise CalibrationError(f"{what}: expected a uint8 image, got dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    if img.ndim == 2:
        return np.ascontiguousarray(img)
    raise CalibrationError(f"{what}: expected an (H, W, 3) RGB or (H, W) grey image, got shape {img.shape}")


def detect_charuco_corners(image: np.ndarray, config: MarkerConfig, what: str = "image") -> CornerDetections:
    """Find the inner corners of the four boards of `config` in `image` ((H, W, 3) RGB or (H, W) grey, uint8).

    ArUco markers are detected once; each board's `cv2.aruco.CharucoDetector` then interpolates and refines its own
    corners from the markers that carry its ids.
    """
    import cv2

    gray = _gray(image, what)
    boards = make_boards(config)
    marker_detector = cv2.aruco.ArucoDetector(boards[0].getDictionary(), cv2.aruco.DetectorParameters())
    marker_corners, marker_ids, _ = marker_detector.detectMarkers(gray)
    n_markers = 0 if marker_ids is None else int(len(marker_ids))
    ids, uvs, seen = [], [], []
    n_local = config.corners_per_board
    if n_markers:
        for k, board in enumerate(boards):
            detector = cv2.aruco.CharucoDetector(board)
            corners, corner_ids, _, _ = detector.detectBoard(gray, markerCorners=marker_corners, markerIds=marker_ids)
            if corner_ids is None or len(corner_ids) == 0:
                continue
            ids.append(k * n_local + np.asarray(corner_ids, dtype=np.int64).ravel())
            uvs.append(np.asarray(corners, dtype=float).reshape(-1, 2))
            seen.append(k)
    if ids:
        all_ids = np.concatenate(ids)
        all_uv = np.concatenate(uvs)
        order = np.argsort(all_ids, kind="stable")
        all_ids, all_uv = all_ids[order], all_uv[order]
    else:
        all_ids, all_uv = np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    return CornerDetections(all_ids, all_uv, n_markers, tuple(seen), (int(gray.shape[1]), int(gray.shape[0])))


def pixel_rescale_matrix(from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """(3, 3) map of homogeneous pixels of one resolution to another of the same camera (pixel-centre convention)."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def apply_homography(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Map (N, 2) pixels through the (3, 3) homography `H`; NaN rows stay NaN."""
    pts = np.atleast_2d(np.asarray(uv, dtype=float))
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise CalibrationError(f"expected (N, 2) pixel coordinates, got shape {np.shape(uv)}")
    h = pts @ H[:, :2].T + H[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / h[:, 2:3]


@dataclass(frozen=True)
class TablePlaneMapping:
    """Homography between the ceiling and the wrist camera's pixels for points on the table plane.

    Attributes:
        H_wrist_from_ceiling: (3, 3) homography, ceiling px -> wrist px, normalised to H[2, 2] = 1.
        n_corners: corners used in the final fit (RANSAC inliers).
        rms_px: RMS distance (wrist px) between the mapped ceiling corners and the detected wrist corners.
        max_error_px: the largest such distance (wrist px).
        wrist_size, ceiling_size: (width, height) of the pixel frames the homography is expressed in.
        corner_ids: (n_corners,) ids of the corners used.
    """

    H_wrist_from_ceiling: np.ndarray
    n_corners: int
    rms_px: float
    max_error_px: float
    wrist_size: tuple[int, int]
    ceiling_size: tuple[int, int]
    corner_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def H_ceiling_from_wrist(self) -> np.ndarray:
        """(3, 3) inverse homography, wrist px -> ceiling px."""
        H = np.linalg.inv(self.H_wrist_from_ceiling)
        return H / H[2, 2]

    def ceiling_to_wrist(self, uv: np.ndarray) -> np.ndarray:
        """Map (N, 2) ceiling-camera pixels to (N, 2) wrist-camera pixels (NaN rows stay NaN)."""
        return apply_homography(self.H_wrist_from_ceiling, uv)

    def wrist_to_ceiling(self, uv: np.ndarray) -> np.ndarray:
        """Map (N, 2) wrist-camera pixels to (N, 2) ceiling-camera pixels (NaN rows stay NaN)."""
        return apply_homography(self.H_ceiling_from_wrist, uv)

    def rescaled(self, wrist_size: tuple[int, int], ceiling_size: tuple[int, int]) -> "TablePlaneMapping":
        """The same mapping for other resolutions of the two cameras (errors rescaled by the wrist's x scale)."""
        S_w = pixel_rescale_matrix(self.wrist_size, wrist_size)
        S_c = pixel_rescale_matrix(self.ceiling_size, ceiling_size)
        H = S_w @ self.H_wrist_from_ceiling @ np.linalg.inv(S_c)
        s = wrist_size[0] / self.wrist_size[0]
        return TablePlaneMapping(H / H[2, 2], self.n_corners, self.rms_px * s, self.max_error_px * s,
                                 (int(wrist_size[0]), int(wrist_size[1])),
                                 (int(ceiling_size[0]), int(ceiling_size[1])), self.corner_ids)

    def to_dict(self) -> dict:
        """Plain (JSON/YAML-ready) form."""
        return {"H_wrist_from_ceiling": self.H_wrist_from_ceiling.tolist(), "n_corners": self.n_corners,
                "rms_px": self.rms_px, "max_error_px": self.max_error_px, "wrist_size": list(self.wrist_size),
                "ceiling_size": list(self.ceiling_size), "corner_ids": [int(i) for i in self.corner_ids]}

    @classmethod
    def from_dict(cls, data: dict) -> "TablePlaneMapping":
        """Inverse of `to_dict`.

        Raises:
            CalibrationError: a key is missing or the homography is not (3, 3).
        """
        try:
            H = np.asarray(data["H_wrist_from_ceiling"], dtype=float)
            mapping = cls(H, int(data["n_corners"]), float(data["rms_px"]), float(data["max_error_px"]),
                          tuple(int(v) for v in data["wrist_size"]), tuple(int(v) for v in data["ceiling_size"]),
                          np.asarray(data.get("corner_ids", []), dtype=np.int64))
        except KeyError as exc:
            raise CalibrationError(f"table-plane mapping: missing key {exc.args[0]!r}") from None
        if H.shape != (3, 3):
            raise CalibrationError(f"table-plane mapping: H_wrist_from_ceiling must be (3, 3), got {H.shape}")
        return mapping


def calibrate_from_detections(wrist: CornerDetections, ceiling: CornerDetections, *,
                              method: Literal["ransac", "least_squares"] = "ransac",
                              ransac_threshold_px: float = 2.0) -> TablePlaneMapping:
    """Fit `H_wrist_from_ceiling` to the corners both detections share.

    Args:
        wrist, ceiling: corners found in one image of each camera.
        method: 'ransac' (robust to a mis-detected corner; the inliers are then refitted by least squares) or
            'least_squares' (all common corners).
        ransac_threshold_px: RANSAC inlier distance in wrist px.

    Raises:
        CalibrationError: fewer than 4 common corners, or no homography could be fitted.
    """
    import cv2

    if method not in ("ransac", "least_squares"):
        raise CalibrationError(f"method {method!r} is not valid; choose 'ransac' or 'least_squares'")
    common, iw, ic = np.intersect1d(wrist.ids, ceiling.ids, return_indices=True)
    if len(common) < MIN_CORNERS:
        raise CalibrationError(
            f"found {len(common)} ChArUco corners common to both cameras, need at least {MIN_CORNERS}: "
            f"{len(wrist)} corners ({wrist.n_markers} markers, boards {list(wrist.boards)}) in the wrist camera's "
            f"{wrist.image_size[0]}x{wrist.image_size[1]} image, {len(ceiling)} corners ({ceiling.n_markers} markers, "
            f"boards {list(ceiling.boards)}) in the ceiling camera's {ceiling.image_size[0]}x{ceiling.image_size[1]} "
            f"image; check that the boards lie in both views and that the stills resolve the markers")
    src = ceiling.uv[ic].astype(np.float64)
    dst = wrist.uv[iw].astype(np.float64)
    ids = common
    if method == "ransac" and len(common) > MIN_CORNERS:
        H, inliers = cv2.findHomography(src, dst, cv2.RANSAC, ransacReprojThreshold=float(ransac_threshold_px))
        if H is not None and inliers is not None and int(inliers.sum()) >= MIN_CORNERS:
            keep = inliers.ravel().astype(bool)
            src, dst, ids = src[keep], dst[keep], ids[keep]
    H, _ = cv2.findHomography(src, dst, 0)
    if H is None or not np.all(np.isfinite(H)) or abs(H[2, 2]) < 1e-12:
        raise CalibrationError(f"no homography could be fitted to {len(src)} common corners "
                               f"(degenerate layout, e.g. all corners on one line)")
    H = H / H[2, 2]
    err = np.linalg.norm(apply_homography(H, src) - dst, axis=1)
    return TablePlaneMapping(H, int(len(src)), float(np.sqrt(np.mean(err ** 2))), float(err.max()),
                             wrist.image_size, ceiling.image_size, ids.astype(np.int64))


def calibrate_table_plane(wrist_image: np.ndarray, ceiling_image: np.ndarray, config: MarkerConfig, *,
                          method: Literal["ransac", "least_squares"] = "ransac",
                          ransac_threshold_px: float = 2.0) -> TablePlaneMapping:
    """Detect the boards in one image of each camera and fit the ceiling -> wrist table-plane homography.

    Args:
        wrist_image, ceiling_image: (H, W, 3) RGB or (H, W) grey uint8 stills, any resolution each.
        config: the boards' layout (`sim.markers.MarkerConfig`).

    Returns:
        The mapping in the two stills' pixel frames; call `.rescaled(...)` for the tracking resolution.

    Raises:
        CalibrationError: fewer than 4 common corners (the message says how many each camera found), or a bad image.
    """
    wrist = detect_charuco_corners(wrist_image, config, "wrist image")
    ceiling = detect_charuco_corners(ceiling_image, config, "ceiling image")
    return calibrate_from_detections(wrist, ceiling, method=method, ransac_threshold_px=ransac_threshold_px)
