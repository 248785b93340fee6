"""Scenarios: every parameter of a simulated drop, validated on load.

A scenario YAML has the sections below; any key left out takes its default. Unknown keys, wrong types and out-of-range
values raise `ScenarioError` naming the dotted key and the valid choices. Angles in scenario files are in degrees
(`_deg`), everything else in SI units named by the suffix.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from devices.driver_config import DriverConfig
from devices.rig_config import RigDevicesConfig
from rig.charuco import MarkerConfig
from rig.config import bounded, from_mapping, read_yaml_mapping, to_mapping
from rig.errors import ConfigError
from rig.mic_array import MicArrayConfig
from robots.description import available_descriptions
from sim.audio.config import AudioConfig
from sim.errors import ScenarioError
from sim.realism.config import SensorsConfig


@dataclass(frozen=True)
class ObjectConfig:
    """The dropped object. A prism is the cube cut in half along a vertical diagonal plane."""

    shape: Literal["cube", "prism"] = "cube"
    size_m: float = bounded(0.03, 0.01, 0.10)
    # Wood at 600-750 kg/m^3 (the paper gives no mass): 680 kg/m^3 makes the 3 cm cube 18.4 g.
    density_kg_m3: float = bounded(680.0, 100.0, 2000.0)
    color_rgba: tuple[float, ...] = bounded((0.8, 0.05, 0.05, 1.0), 0.0, 1.0, length=4)
    # Per-object contact values; the table carries mu = 1, e = 1, rolling 0 so these are the effective products.
    lateral_friction: float = bounded(0.3, 0.0, 2.0)
    restitution: float = bounded(0.53, 0.0, 0.95)
    rolling_friction: float = bounded(0.0005, 0.0, 0.1)
    spinning_friction: float = bounded(0.0005, 0.0, 0.1)

    @property
    def volume_m3(self) -> float:
        return self.size_m ** 3 * (0.5 if self.shape == "prism" else 1.0)

    @property
    def mass_kg(self) -> float:
        return self.density_kg_m3 * self.volume_m3


# Defaults of the object's contact values and of the release disturbances were calibrated together at the
# 1 ms step (docs/drop_statistics.md): over 200 seeded cube_30cm drops, median travel after the first impact
# 23.6 cm, 58 % end outside the wrist camera's initial view, none leave the table, all at rest within 1 s.
@dataclass(frozen=True)
class ReleaseConfig:
    """Where the arm releases the object, and the gripper-friction disturbances drawn per seed.

    Disturbances: lateral velocity (vx, vy) each ~ N(0, lateral_speed_std_mps); a tumbling spin about a uniformly
    random horizontal axis with magnitude |N(spin_mean_rad_s, spin_std_rad_s)| (pads that let go unevenly drag the
    object's sides, a torque about a horizontal axis) plus a spin about the vertical ~ N(0, spin_vertical_std_rad_s);
    tilt about a uniformly random horizontal axis by an angle ~ N(0, tilt_std_deg); object yaw in the gripper
    ~ N(0, yaw_std_deg).
    """

    height_m: float = bounded(0.30, 0.05, 0.60)  # the object's lowest point above the table at release
    xy_m: tuple[float, ...] = bounded((0.50, 0.0), -1.0, 1.0, length=2)  # object centre in the world frame
    arm_yaw_deg: float = bounded(0.0, -180.0, 180.0)  # camera-looking-down pose yaw about the vertical
    lateral_speed_std_mps: float = bounded(0.05, 0.0, 1.0)
    spin_mean_rad_s: float = bounded(3.2, 0.0, 50.0)
    spin_std_rad_s: float = bounded(0.8, 0.0, 20.0)
    spin_vertical_std_rad_s: float = bounded(1.0, 0.0, 20.0)
    tilt_std_deg: float = bounded(6.0, 0.0, 45.0)
    yaw_std_deg: float = bounded(5.0, 0.0, 180.0)


@dataclass(frozen=True)
class TableConfig:
    """The table: a box whose top is the world plane z = 0; the floor lies `height_m` below it."""

    size_m: tuple[float, ...] = bounded((1.4, 1.0), 0.8, 5.0, length=2)  # length x width, at least 1.2 x 0.8
    center_xy_m: tuple[float, ...] = bounded((0.45, 0.0), -2.0, 2.0, length=2)
    thickness_m: float = bounded(0.025, 0.005, 0.2)
    height_m: float = bounded(0.75, 0.3, 1.5)
    color_rgba: tuple[float, ...] = bounded((0.72, 0.62, 0.48, 1.0), 0.0, 1.0, length=4)
    # Bullet multiplies the two bodies' values: unity here lets the object's values act as the pair's values.
    lateral_friction: float = bounded(1.0, 0.0, 2.0)
    restitution: float = bounded(1.0, 0.0, 1.0)

    def contains_xy(self, x_m: float, y_m: float) -> bool:
        """Whether the world point (x, y) lies within the table's outline (edges included)."""
        return (abs(x_m - self.center_xy_m[0]) <= self.size_m[0] / 2
                and abs(y_m - self.center_xy_m[1]) <= self.size_m[1] / 2)

    def validate(self) -> None:
        if self.size_m[0] < 1.2:
            raise ScenarioError(f"size_m: length {self.size_m[0]} m is below the 1.2 m minimum")


@dataclass(frozen=True)
class PhysicsConfig:
    """Fixed-step simulation. Bounce travel depends on the step: calibrate disturbances against this value."""

    time_step_s: float = bounded(0.001, 1.0e-4, 1.0 / 60.0)
    duration_s: float = bounded(3.0, 0.5, 10.0)
    solver_iterations: int = bounded(50, 5, 500)
    gravity_mps2: float = bounded(9.81, 0.0, 20.0)
    # At rest: linear speed and angular speed below these for rest_hold_s; then the simulation may stop stepping.
    rest_speed_mps: float = bounded(0.005, 1e-5, 0.1)
    rest_angular_speed_rad_s: float = bounded(0.05, 1e-4, 1.0)
    rest_hold_s: float = bounded(0.1, 0.0, 1.0)


@dataclass(frozen=True)
class WristCameraConfig:
    """The Gen3 colour camera on camera_color_frame (intrinsics from robots/gen3.yaml, scaled to the render size)."""

    width: int = bounded(320, 32, 1920)
    height: int = bounded(240, 24, 1080)
    fps: float = bounded(30.0, 1.0, 120.0)

    def validate(self) -> None:
        if self.width * 3 != self.height * 4:
            raise ScenarioError(f"width, height: {self.width}x{self.height} is not 4:3; valid sizes are "
                                "160x120, 320x240, 640x480, 1280x960")


@dataclass(frozen=True)
class CeilingCameraConfig:
    """A top-down ceiling camera (a RealSense D435 in the paper) that sees the whole table."""

    width: int = bounded(320, 32, 1920)
    height: int = bounded(240, 24, 1080)
    fps: float = bounded(30.0, 1.0, 120.0)
    position_m: tuple[float, ...] = bounded((0.45, 0.0, 1.5), -5.0, 5.0, length=3)
    hfov_deg: float = bounded(56.0, 10.0, 120.0)
    yaw_deg: float = bounded(0.0, -180.0, 180.0)


@dataclass(frozen=True)
class RecoveryConfig:
    """How the robot looks for and picks up the dropped object (read by perception's metrics and by recovery/).

    None of these keys shapes a drop (the section is not part of a dataset's identity). Lengths in m, angles in rad
    unless the name says otherwise, image distances in px of the scenario's wrist-camera resolution.

    Attributes:
        view_height_m: height of the wrist camera above the table top when it looks straight down over the predicted
            end point (m). Task success (the object inside the wrist image at that pose) is measured there.
        search_height_m: camera height of the search looks when the object is not in view at the first look: first
            over the predicted spot, then over the ring (a wider view: about 0.44 x 0.33 m at 0.45 m; a spot whose
            higher view pose is out of reach is looked at from view_height_m).
        search_ring_radius_m: radius of the search ring around the predicted spot (m): with 0.45 m views the ring
            looks overlap the centre look and each other, and reach about 0.41 m from the predicted spot.
        search_ring_points: looks on that ring (evenly spaced, starting towards the base; spots off the table or
            without a view pose are skipped). The search makes at most 2 + search_ring_points looks.
        servo_tolerance_px: the object counts as centred when its detected centre lies within this distance of the
            image centre (px).
        servo_max_iterations: re-centring moves before giving up (ObjectNotFound when it was lost, else grasp from
            the last estimate).
        base_keepout_radius_m: no target closer than this to the base's vertical axis (m): the object would lie
            against the base (the Gen3's base column is 0.05 m in radius; the envelope also keeps the gripper clear
            of it, robot file `base_column`). Nearer than about 0.22 m the Gen3 grasps leaning towards its base.
        table_edge_margin_m: a target closer than this to the table's edge counts as off the table (the object
            may hang over the edge, and the open fingers, 85 mm apart on the Gen3, would reach past it).
        reach_margin_m: a target counts as within reach only when the view and grasp poses are also solvable
            this much further from the base (radially): the arm never works at full stretch, where it is singular.
        approach_height_m: the gripper comes down over the object from this height above the grasp pose.
        lift_height_m: how far the held object is lifted to verify the grasp.
        grasp_clearance_m: lowest point of the pads above the table top during the grasp (above the safety
            envelope's fingertip margin, 5 mm by default).
        grasp_force_n: finger force cap while grasping (N per finger).
        grasp_attempts: grasps tried before asking for help (the issue's "retry once" is 2).
        max_tilt_deg: how far a view or a grasp may lean from the vertical (deg). A spot the arm cannot look at
            straight down, or grasp top-down, is tried again leaning away from the base by tilt_step_deg, then
            towards it, then by 2 tilt_step_deg each way, ... up to this lean. Leaning away keeps the wrist nearer
            the shoulder, so the arm reaches farther (about 0.70 m top-down on the Gen3, 0.9 m at 45-60 deg);
            leaning towards the base keeps it farther out, so the arm reaches spots near its base (down to 0.10 m on
            the Gen3, against 0.22 m top-down). 0 = straight down only.
        tilt_step_deg: the step between the leans tried (deg).
    """

    view_height_m: float = bounded(0.30, 0.10, 1.0)
    search_height_m: float = bounded(0.45, 0.10, 1.0)
    search_ring_radius_m: float = bounded(0.25, 0.02, 0.6)
    search_ring_points: int = bounded(6, 0, 16)
    servo_tolerance_px: float = bounded(4.0, 0.5, 50.0)
    servo_max_iterations: int = bounded(4, 1, 20)
    base_keepout_radius_m: float = bounded(0.10, 0.0, 0.6)
    table_edge_margin_m: float = bounded(0.03, 0.0, 0.2)
    reach_margin_m: float = bounded(0.02, 0.0, 0.2)
    approach_height_m: float = bounded(0.10, 0.02, 0.40)
    lift_height_m: float = bounded(0.10, 0.02, 0.40)
    grasp_clearance_m: float = bounded(0.008, 0.001, 0.05)
    grasp_force_n: float = bounded(40.0, 5.0, 200.0)
    grasp_attempts: int = bounded(2, 1, 5)
    max_tilt_deg: float = bounded(60.0, 0.0, 75.0)
    tilt_step_deg: float = bounded(15.0, 1.0, 45.0)

    def tilts_rad(self) -> tuple[float, ...]:
        """The leans a view or grasp tries, least first (rad; > 0 away from the base, < 0 towards it): 0, +step,
        -step, +2 step, -2 step, ... up to +-max_tilt_deg."""
        n = int(math.floor(self.max_tilt_deg / self.tilt_step_deg + 1e-9))
        degs = [k * self.tilt_step_deg for k in range(1, n + 1)]
        if self.max_tilt_deg - (degs[-1] if degs else 0.0) > 1e-9:
            degs.append(self.max_tilt_deg)
        return (0.0,) + tuple(math.radians(sign * d) for d in degs for sign in (1.0, -1.0))


@dataclass(frozen=True)
class Scenario:
    """One drop scenario: object, release, table, physics, cameras, calibration boards, microphones, audio, the
    sensor-realism preset (`sensors`, `sim.realism.config`: `ideal` unless the file says otherwise), and the arm
    driver and real devices that run it (`driver`, `devices`)."""

    name: str = "unnamed"
    description: str = ""
    robot: str = "gen3"
    object: ObjectConfig = ObjectConfig()
    release: ReleaseConfig = ReleaseConfig()
    table: TableConfig = TableConfig()
    physics: PhysicsConfig = PhysicsConfig()
    wrist_camera: WristCameraConfig = WristCameraConfig()
    ceiling_camera: CeilingCameraConfig = CeilingCameraConfig()
    markers: MarkerConfig = MarkerConfig()
    microphones: MicArrayConfig = MicArrayConfig()
    audio: AudioConfig = AudioConfig()
    recovery: RecoveryConfig = RecoveryConfig()
    sensors: SensorsConfig = SensorsConfig()
    driver: DriverConfig = DriverConfig()  # which arm driver runs the rig (devices.driver_config); not a drop's shape
    devices: RigDevicesConfig = RigDevicesConfig()  # a real rig's cameras and microphones (devices.rig_config)

    def validate(self) -> None:
        self.devices.check_for_driver(self.driver.type)
        if self.robot not in available_descriptions() and not Path(self.robot).is_file():
            raise ScenarioError(f"robot: {self.robot!r} is not a robot description; choose one of "
                                f"{', '.join(available_descriptions())} or give a path to a robots/*.yaml file")
        if not self.table.contains_xy(*self.release.xy_m):
            tx, ty = self.table.center_xy_m
            hx, hy = self.table.size_m[0] / 2, self.table.size_m[1] / 2
            raise ScenarioError(f"release.xy_m: {self.release.xy_m} lies off the table "
                                f"(x in ({tx - hx:.3f}, {tx + hx:.3f}), y in ({ty - hy:.3f}, {ty + hy:.3f}))")
        frame_period_s = 1.0 / self.wrist_camera.fps
        if self.physics.time_step_s > frame_period_s / 2:
            raise ScenarioError(f"physics.time_step_s: {self.physics.time_step_s} s is more than half the camera frame "
                                f"period ({frame_period_s:.4f} s at {self.wrist_camera.fps} fps); frames would repeat")
        if self.ceiling_camera.fps != self.wrist_camera.fps:
            raise ScenarioError(f"ceiling_camera.fps: {self.ceiling_camera.fps} differs from wrist_camera.fps "
                                f"{self.wrist_camera.fps}; both cameras run at one frame rate (30 in the paper)")
        if not math.isclose(self.audio.duration_s, self.physics.duration_s, rel_tol=0, abs_tol=1e-9) and \
                self.audio.duration_s > self.physics.duration_s:
            raise ScenarioError(f"audio.duration_s: {self.audio.duration_s} s exceeds physics.duration_s "
                                f"{self.physics.duration_s} s")

        plate, room = self.audio.impact.table, self.audio.room
        if tuple(plate.centre_xy_m) != tuple(self.table.center_xy_m) or tuple(plate.size_m) != tuple(self.table.size_m):
            raise ScenarioError(f"audio.impact.table: centre {plate.centre_xy_m} / size {plate.size_m} differ from "
                                f"table.center_xy_m {self.table.center_xy_m} / table.size_m {self.table.size_m}; "
                                "the struck plate is the scene's table, give both the same values")
        if abs(room.world_origin_in_room_m[2] - self.table.height_m) > 1e-9:
            raise ScenarioError(f"audio.room.world_origin_in_room_m: height {room.world_origin_in_room_m[2]} m "
                                f"differs from table.height_m {self.table.height_m} m (the world origin is on the "
                                "table top)")
        if abs(plate.thickness_m - self.table.thickness_m) > 1e-9:
            raise ScenarioError(f"audio.impact.table.thickness_m: {plate.thickness_m} m differs from "
                                f"table.thickness_m {self.table.thickness_m} m")

    def replace(self, **sections) -> "Scenario":
        """A copy with whole sections replaced (e.g. `wrist_camera=WristCameraConfig(640, 480)`)."""
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict:
        """The scenario as plain data, as written into manifests and reports: without the driver's password
        (`devices.driver_config.PASSWORD_ENV` supplies it where the dict is loaded again)."""
        data = to_mapping(self)
        data["driver"].pop("password", None)
        return data


def scenarios_dir() -> Path:
    """The folder of the bundled scenario files (works from an editable install and from a wheel)."""
    import scenarios

    return Path(scenarios.__file__).resolve().parent


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given if it exists, else a bundled scenario by name (`cube_30cm` or `cube_30cm.yaml`)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    bundled = scenarios_dir() / (p.name if p.suffix == ".yaml" else p.name + ".yaml")
    if bundled.is_file():
        return bundled
    choices = ", ".join(sorted(q.stem for q in scenarios_dir().glob("*.yaml")))
    raise ScenarioError(f"scenario {str(name_or_path)!r} not found; give a YAML path or one of: {choices}")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario YAML file (or a bundled scenario by name)."""
    path = resolve_scenario_path(name_or_path)
    try:
        data = read_yaml_mapping(path, "scenario")
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    try:
        return from_mapping(Scenario, data)
    except ConfigError as exc:
        raise ScenarioError(f"{path.name}: {exc}") from None


def scenario_from_dict(data: dict) -> Scenario:
    """Validate a scenario given as a mapping (as stored in dataset metadata)."""
    try:
        return from_mapping(Scenario, data)
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
