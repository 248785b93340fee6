"""What every recovery step shares: the driver, the kinematics and motion, the tracker, the configuration, the log.

A `RecoveryContext` is built once per episode by the state machine (`recovery.episode`). Steps read the world only
through `driver` (joint state, wrist images, gripper) and move it only through `mover` (planned, envelope-checked
trajectories executed by the driver).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.arm import ArmDriver, WristFrame
from perception.vision.tracking import ColorTracker, Detection
from recovery.events import EventLog


@dataclass(frozen=True, eq=False)
class Sighting:
    """The object seen in one wrist image.

    Attributes:
        frame: the wrist image and the camera it was taken with.
        detection: the tracker's largest red blob (centre px, area, bounding box, border contact).
        xy_m: (2,) the blob centre back-projected onto the object's rest plane (world xy, m).
        offset_px: distance of the blob centre from the principal point (px).
    """

    frame: WristFrame
    detection: Detection
    xy_m: np.ndarray
    offset_px: float

    @property
    def uv(self) -> np.ndarray:
        return self.detection.centre_uv


@dataclass(eq=False)
class RecoveryContext:
    """Shared state of one recovery episode.

    Attributes:
        driver: the arm driver (the only way to the arm).
        kinematics: IK of view and grasp poses (`recovery.moves.Kinematics`).
        mover: plans and executes joint motions (`recovery.moves.Mover`).
        tracker: the colour tracker.
        table: the scenario's table section (the table outline the robot is configured with).
        config: the scenario's recovery section.
        rest_height_m: the object's centre height at rest (m).
        log: the event log.
        looks: wrist images analysed so far.
    """

    driver: ArmDriver
    kinematics: object
    mover: object
    tracker: ColorTracker
    table: object
    config: object
    rest_height_m: float
    log: EventLog
    looks: int = 0

    @property
    def now_s(self) -> float:
        """The driver clock (s)."""
        return float(self.driver.joint_state().time_s)

    def look(self, purpose: str) -> Sighting | None:
        """Take one wrist image, detect the object, log a `look` event; the sighting or None.

        A blob touching the image border counts as a sighting (the object is in the image, partly); its centre is
        biased towards the image centre, which the re-centring corrects on the next look.
        """
        frame = self.driver.wrist_frame()
        self.looks += 1
        det = self.tracker.detect(frame.image_rgb)
        cam = frame.camera
        pos = cam.T_world_cam[:3, 3]
        if det is None:
            self.log.emit("look", frame.time_s, purpose=purpose, seen=False, camera_xyz_m=pos)
            return None
        k = cam.intrinsics
        offset = float(np.hypot(det.centre_uv[0] - k.cx, det.centre_uv[1] - k.cy))
        xy = cam.ray_plane(det.centre_uv[None], self.rest_height_m)[0, :2]
        self.log.emit("look", frame.time_s, purpose=purpose, seen=True, uv_px=det.centre_uv, offset_px=offset,
                      area_px=det.area_px, at_border=det.touches_border, object_xy_m=xy, camera_xyz_m=pos)
        return Sighting(frame, det, xy, offset)


__all__ = ["Sighting", "RecoveryContext"]
