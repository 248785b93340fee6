"""The paper's colour tracker: a red object's image position per frame.

Per frame: RGB -> HSV, keep red pixels (two hue bands, around hue 0 and around hue 180, with minimum saturation and
value), clean the mask with a morphological opening then closing, find the external contours, take the largest one, and
report the centre of that contour from its moments, (u, v) px in OpenCV's convention ((0, 0) = centre of the top-left
pixel, u right, v down). A frame gives NaN (missing, never guessed) when:

- no red contour reaches `min_area_px` (object out of view, hidden under another body, or too small to trust);
- the largest contour touches the image border and `reject_border_contact` is on (default): the object is only partly
  in view, so its contour centre would be pulled towards the image centre. The largest contour is then not replaced
  by a smaller one, which would be noise or another object.

What the centre is: the centroid of the object's visible silhouette. For a cube seen from above away from the optical
axis, the silhouette holds the top face and the side faces facing the camera, so its centroid lies slightly outwards of
the projection of the cube's 3-D centre (about 0.5 % of the distance from the principal point for a 3 cm cube 0.43 m
below the camera). `silhouette_centroid` gives the exact value a perfect segmentation would report.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.errors import TrackingError
from rig.config import bounded


@dataclass(frozen=True)
class Detection:
    """One frame's red blob.

    Attributes:
        centre_uv: (2,) contour centre (px).
        area_px: contour area (px^2).
        bbox: (u0, v0, width, height) bounding box of the contour (px, integer pixel indices).
        touches_border: the contour comes within `border_margin_px` of the image border.
    """

    centre_uv: np.ndarray
    area_px: float
    bbox: tuple[int, int, int, int]
    touches_border: bool


@dataclass(frozen=True)
class ColorTracker:
    """HSV colour tracker for a red object (configuration and method in one frozen dataclass).

    Attributes:
        hue_low_max: the low red band is hue 0..hue_low_max (OpenCV hue units, 0..179 for 0..358 degrees).
        hue_high_min: the high red band is hue hue_high_min..179.
        min_saturation, min_value: lower HSV bounds of red pixels (0..255).
        open_kernel_px: side of the elliptical opening kernel (removes specks; 0 or 1 = none).
        close_kernel_px: side of the elliptical closing kernel (fills holes; 0 or 1 = none).
        min_area_px: smallest contour area accepted as the object (px^2).
        reject_border_contact: mark the object missing when its contour touches the image border.
        border_margin_px: how close (px) to the border counts as touching.
    """

    hue_low_max: int = bounded(10, 0, 89)
    hue_high_min: int = bounded(170, 90, 179)
    min_saturation: int = bounded(100, 0, 255)
    min_value: int = bounded(50, 0, 255)
    open_kernel_px: int = bounded(3, 0, 15)
    close_kernel_px: int = bounded(3, 0, 15)
    min_area_px: float = bounded(4.0, 0.0, None)
    reject_border_contact: bool = True
    border_margin_px: int = bounded(0, 0, 50)

    def mask(self, frame: np.ndarray) -> np.ndarray:
        """(H, W) uint8 mask (255 = red) of one (H, W, 3) uint8 RGB frame, after the morphology."""
        import cv2

        img = _check_frame(frame)
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        lo_s, lo_v = self.min_saturation, self.min_value
        m = cv2.inRange(hsv, np.array([0, lo_s, lo_v], np.uint8), np.array([self.hue_low_max, 255, 255], np.uint8))
        m |= cv2.inRange(hsv, np.array([self.hue_high_min, lo_s, lo_v], np.uint8), np.array([179, 255, 255], np.uint8))
        if self.open_kernel_px > 1:
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.open_kernel_px, self.open_kernel_px))
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
        if self.close_kernel_px > 1:
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.close_kernel_px, self.close_kernel_px))
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
        return m

    def detect(self, frame: np.ndarray) -> Detection | None:
        """The largest red contour of one frame, or None when there is none of at least `min_area_px`.

        The border rule is not applied here; see `Detection.touches_border` and `locate`.
        """
        import cv2

        m = self.mask(frame)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            return None
        areas = [cv2.contourArea(c) for c in contours]
        best = int(np.argmax(areas))
        if areas[best] < self.min_area_px or areas[best] <= 0.0:
            return None
        contour = contours[best]
        mom = cv2.moments(contour)
        centre = np.array([mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]])
        u0, v0, w, h = (int(x) for x in cv2.boundingRect(contour))
        H, W = m.shape
        b = self.border_margin_px
        touches = u0 <= b or v0 <= b or u0 + w - 1 >= W - 1 - b or v0 + h - 1 >= H - 1 - b
        return Detection(centre, float(areas[best]), (u0, v0, w, h), bool(touches))

    def locate(self, frame: np.ndarray) -> np.ndarray:
        """(2,) object centre (u, v) px in one (H, W, 3) uint8 RGB frame; NaN when missing (see the module doc)."""
        det = self.detect(frame)
        if det is None or (self.reject_border_contact and det.touches_border):
            return np.full(2, np.nan)
        return det.centre_uv

    def track_frames(self, frames: np.ndarray) -> np.ndarray:
        """(T, 2) float track (u, v) px of (T, H, W, 3) uint8 RGB frames; NaN rows where the object is missing."""
        arr = np.asarray(frames)
        if arr.ndim != 4 or arr.shape[-1] != 3:
            raise TrackingError(f"frames: expected shape (T, H, W, 3) RGB, got {arr.shape}")
        out = np.full((arr.shape[0], 2), np.nan)
        for t in range(arr.shape[0]):
            out[t] = self.locate(arr[t])
        return out


def _check_frame(frame: np.ndarray) -> np.ndarray:
    img = np.asarray(frame)
    if img.ndim != 3 or img.shape[2] != 3:
        raise TrackingError(f"frame: expected shape (H, W, 3) RGB, got {img.shape}")
    if img.dtype != np.uint8:
        raise TrackingError(f"frame: expected dtype uint8 (0..255), got {img.dtype}")
    return np.ascontiguousarray(img)


def track_frames(frames: np.ndarray, tracker: ColorTracker | None = None) -> np.ndarray:
    """(T, 2) track of (T, H, W, 3) uint8 RGB frames with `tracker` (default settings when None); NaN = missing."""
    return (tracker or ColorTracker()).track_frames(frames)


def silhouette_centroid(camera, corners_world: np.ndarray) -> np.ndarray:
    """(2,) area centroid (px) of the convex hull of a convex body's projected corners (`camera`: PinholeCamera).

    This is what a perfect segmentation of the body's silhouette reports; compare it with `camera.project(centre)`
    to see the perspective offset of the visible side faces.

    Raises:
        TrackingError: fewer than 3 corners, or corners behind the camera.
    """
    import cv2

    pts = np.asarray(corners_world, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
        raise TrackingError(f"corners_world: expected (N >= 3, 3) world points, got shape {pts.shape}")
    uv = camera.project(pts)
    if not np.all(np.isfinite(uv)):
        raise TrackingError("corners_world: some corners lie behind the camera")
    hull = cv2.convexHull(uv.astype(np.float32).reshape(-1, 1, 2)).reshape(-1, 2).astype(float)
    x, y = hull[:, 0], hull[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        return uv.mean(axis=0)
    return np.array([((x + xn) * cross).sum() / (6.0 * area), ((y + yn) * cross).sum() / (6.0 * area)])
