"""The robot description every part reads: robots/<name>.yaml plus the URDF it names.

`load_robot_description("gen3")` reads robots/gen3.yaml (found next to this package, so it works from an editable
install and from a wheel); any path to a yaml file works too. The yaml is checked strictly: a missing file, an unknown
or missing key, or a list of the wrong length raises `RobotDescriptionError`, whose message names the key or file and
what would be valid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from rig.config import read_yaml_mapping
from rig.errors import ConfigError

ROBOTS_DIR = Path(__file__).resolve().parent
URDF_DIR = ROBOTS_DIR / "urdf"
N_ARM_JOINTS = 7


class RobotDescriptionError(ValueError):
    """robots/<name>.yaml, or the URDF it names, is missing or inconsistent."""


@dataclass(frozen=True)
class AddedFrame:
    """A frame the URDF lacks, defined in the robot file as a fixed offset from a URDF link.

    Attributes:
        name: the frame's name (used like a link name everywhere: kinematics, the simulated arm).
        parent: the URDF link it is attached to.
        xyz_m: (3,) offset of the frame's origin in the parent link frame (m).
        rpy_rad: (3,) roll, pitch, yaw of the frame relative to the parent link (rad; URDF convention,
            R = Rz(yaw) Ry(pitch) Rx(roll)).
    """

    name: str
    parent: str
    xyz_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]

    def offset_matrix(self) -> np.ndarray:
        """(4, 4) pose of the frame in its parent link frame."""
        r, p, y = self.rpy_rad
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        T = np.eye(4)
        T[:3, :3] = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                              [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                              [-sp, cp * sr, cp * cr]])
        T[:3, 3] = self.xyz_m
        return T


@dataclass(frozen=True, eq=False)
class RobotDescription:
    """Robot facts (SI units; arrays are (7,) in `arm_joint_names` order, read-only).

    Position limits already include the safety margin; continuous joints have -inf / +inf limits and `continuous` True.
    `base_column_radius_m` / `base_column_height_m`: the robot's own base and shoulder as a vertical cylinder about the
    base axis, from the table top up (m), which the gripper and forearm must keep clear of; None when the robot file
    does not give one (the envelope then has no base-column check).
    """

    name: str
    urdf_path: Path
    arm_joint_names: tuple[str, ...]
    finger_joint_names: tuple[str, ...]
    lower_limits_rad: np.ndarray
    upper_limits_rad: np.ndarray
    continuous: np.ndarray
    limit_margin_rad: float
    velocity_limits_rad_s: np.ndarray
    acceleration_limits_rad_s2: np.ndarray
    jerk_limits_rad_s3: np.ndarray
    cartesian_speed_limit_m_s: float
    cartesian_angular_speed_limit_rad_s: float
    home_q: np.ndarray
    drop_seed_q: np.ndarray
    base_frame: str
    end_effector_frame: str
    tool_frame: str
    camera_frame: str
    grasp_frame: str
    gripper_stroke_m: float
    pad_size_m: tuple[float, float, float]
    finger_open_m: float
    finger_closed_m: float
    camera_width: int
    camera_height: int
    camera_fx: float
    camera_fy: float
    camera_cx: float
    camera_cy: float
    camera_fps: float
    added_frames: tuple[AddedFrame, ...] = ()
    base_column_radius_m: float | None = None
    base_column_height_m: float | None = None

    def within_limits(self, q: np.ndarray, tol_rad: float = 0.0) -> bool:
        """True when the (7,) configuration lies inside the (margin-reduced) position limits, up to `tol_rad`."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower_limits_rad - tol_rad) and np.all(q <= self.upper_limits_rad + tol_rad))


def _section(data: Any, keys: tuple[str, ...], where: str, optional: tuple[str, ...] = ()) -> dict[str, Any]:
    """Check that `data` is a mapping with exactly `keys`, plus any of `optional`."""
    valid = keys + optional
    if not isinstance(data, Mapping):
        raise RobotDescriptionError(f"{where}: expected a mapping with keys {', '.join(valid)}, got {data!r}")
    unknown = sorted(set(data) - set(valid), key=str)
    missing = [k for k in keys if k not in data]
    if unknown:
        raise RobotDescriptionError(f"{where}: unknown key(s) {', '.join(map(str, unknown))}; "
                                    f"valid keys are {', '.join(valid)}")
    if missing:
        raise RobotDescriptionError(f"{where}: missing key(s) {', '.join(missing)}; "
                                    f"required keys are {', '.join(keys)}")
    return dict(data)


def _numbers(value: Any, key: str, length: int = N_ARM_JOINTS, allow_null: bool = False) -> np.ndarray:
    """A list of `length` finite numbers (None -> NaN where `allow_null`) as a read-only float array."""
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise RobotDescriptionError(f"{key}: expected a list of {length} numbers, got {value!r}")
    out = []
    for v in value:
        if v is None and allow_null:
            out.append(math.nan)
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out.append(float(v))
        else:
            kind = "numbers or null" if allow_null else "finite numbers"
            raise RobotDescriptionError(f"{key}: {v!r} is not valid; expected {kind}")
    arr = np.array(out)
    arr.flags.writeable = False
    return arr


def _number(value: Any, key: str, positive: bool = False) -> float:
    """One finite number (strictly positive where `positive`)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (positive and value <= 0):
        raise RobotDescriptionError(f"{key}: {value!r} is not valid; expected a {'positive' if positive else 'finite'} "
                                    "number")
    return float(value)


def _names(value: Any, key: str, length: int) -> tuple[str, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != length or not all(isinstance(v, str) for v in value):
        raise RobotDescriptionError(f"{key}: expected a list of {length} names, got {value!r}")
    return tuple(value)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr)
    arr.flags.writeable = False
    return arr


def available_descriptions() -> list[str]:
    """Names accepted by `load_robot_description` (the yaml files in robots/)."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.yaml"))


def _resolve(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")) or "/" in text or "\\" in text:
        path = Path(text).expanduser()
    else:
        path = ROBOTS_DIR / f"{text}.yaml"
    if not path.is_file():
        raise RobotDescriptionError(f"robot description {text!r}: no such file {path}; "
                                    f"valid names are {', '.join(available_descriptions())} or a path to a yaml file")
    return path


EXAMPLE_ROBOT_DATA_PREFIX = "example-robot-data:"
"""A `urdf:` value starting with this names a file in the installed example-robot-data package's share folder."""


def example_robot_data_dir() -> Path:
    """The installed example-robot-data share folder (holds robots/<name>_description/...).

    Raises:
        RobotDescriptionError: the example-robot-data package is not installed.
    """
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise RobotDescriptionError("urdf: the example-robot-data package is not installed "
                                    "(pip install example-robot-data)") from None
    return Path(dist.locate_file("cmeel.prefix/share/example-robot-data")).resolve()


def _resolve_urdf(value: Any) -> Path:
    if not isinstance(value, str) or not value:
        raise RobotDescriptionError(f"urdf: {value!r} is not valid; expected a file name in {URDF_DIR} or "
                                    f"'{EXAMPLE_ROBOT_DATA_PREFIX}<path in its share folder>'")
    if value.startswith(EXAMPLE_ROBOT_DATA_PREFIX):
        root = example_robot_data_dir()
        path = (root / value[len(EXAMPLE_ROBOT_DATA_PREFIX):]).resolve()
        if not path.is_file():
            found = ", ".join(sorted(p.name for p in (root / "robots").glob("*_description")))
            raise RobotDescriptionError(f"urdf: no such file {path}; example-robot-data's robots are {found}")
        return path
    path = (URDF_DIR / value).resolve()
    if not path.is_file():
        found = ", ".join(sorted(p.name for p in URDF_DIR.glob("*.urdf")))
        raise RobotDescriptionError(f"urdf: no such file {path}; files in {URDF_DIR} are {found}")
    return path


def _added_frames(value: Any) -> tuple[AddedFrame, ...]:
    if not isinstance(value, Mapping):
        raise RobotDescriptionError(f"added_frames: expected a mapping of frame name -> {{parent, xyz_m, rpy_rad}}, "
                                    f"got {value!r}")
    frames = []
    for name, spec in value.items():
        where = f"added_frames.{name}"
        if not isinstance(name, str) or not name:
            raise RobotDescriptionError(f"added_frames: frame name {name!r} is not valid; expected a non-empty name")
        spec = _section(spec, ("parent", "xyz_m", "rpy_rad"), where)
        if not isinstance(spec["parent"], str):
            raise RobotDescriptionError(f"{where}.parent: {spec['parent']!r} is not valid; expected a URDF link name")
        frames.append(AddedFrame(name, spec["parent"],
                                 tuple(float(v) for v in _numbers(spec["xyz_m"], f"{where}.xyz_m", length=3)),
                                 tuple(float(v) for v in _numbers(spec["rpy_rad"], f"{where}.rpy_rad", length=3))))
    return tuple(frames)


_TOP_KEYS = ("urdf", "arm_joints", "finger_joints", "joint_limits_rad", "limit_margin_rad", "velocity_limits_rad_s",
             "acceleration_limits_rad_s2", "jerk_limits_rad_s3", "cartesian_limits", "home_q_rad", "drop_seed_q_rad",
             "frames", "gripper", "camera")
_OPTIONAL_TOP_KEYS = ("added_frames", "base_column")


def load_robot_description(name_or_path: str | Path = "gen3") -> RobotDescription:
    """Load and check a robot description.

    Args:
        name_or_path: a name from `available_descriptions()` (e.g. "gen3") or a path to a yaml file.

    Raises:
        RobotDescriptionError: missing file, unknown or missing key, bad value, or a pose outside the limits.
    """
    path = _resolve(name_or_path)
    try:
        data = read_yaml_mapping(path, "robot description")
    except ConfigError as exc:
        raise RobotDescriptionError(str(exc)) from None
    top = _section(data, _TOP_KEYS, str(path), optional=_OPTIONAL_TOP_KEYS)

    urdf_path = _resolve_urdf(top["urdf"])
    added = _added_frames(top.get("added_frames", {}))
    column_radius = column_height = None
    if "base_column" in top:
        column = _section(top["base_column"], ("radius_m", "height_m"), "base_column")
        column_radius = _number(column["radius_m"], "base_column.radius_m", positive=True)
        column_height = _number(column["height_m"], "base_column.height_m", positive=True)

    limits = _section(top["joint_limits_rad"], ("lower", "upper"), "joint_limits_rad")
    lower = _numbers(limits["lower"], "joint_limits_rad.lower", allow_null=True)
    upper = _numbers(limits["upper"], "joint_limits_rad.upper", allow_null=True)
    continuous = np.isnan(lower)
    if not np.array_equal(continuous, np.isnan(upper)):
        raise RobotDescriptionError("joint_limits_rad: lower and upper must both be null (continuous) or both numbers")
    margin = _number(top["limit_margin_rad"], "limit_margin_rad")
    if not 0.0 <= margin < 0.5:
        raise RobotDescriptionError(f"limit_margin_rad: {margin!r} is out of range; valid values lie in [0, 0.5)")
    lower = np.where(continuous, -np.inf, lower + margin)
    upper = np.where(continuous, np.inf, upper - margin)
    if np.any(lower >= upper):
        raise RobotDescriptionError(f"joint_limits_rad: lower must stay below upper after the margin, "
                                    f"got {lower}, {upper}")

    cart = _section(top["cartesian_limits"], ("linear_m_s", "angular_rad_s"), "cartesian_limits")
    frames = _section(top["frames"], ("base", "end_effector", "tool", "camera", "grasp"), "frames")
    grip = _section(top["gripper"], ("stroke_m", "pad_size_m", "finger_open_m", "finger_closed_m"), "gripper")
    cam = _section(top["camera"], ("width", "height", "fx", "fy", "cx", "cy", "fps"), "camera")
    for key, value in frames.items():
        if not isinstance(value, str):
            raise RobotDescriptionError(f"frames.{key}: {value!r} is not valid; expected a URDF link name")
    for key in ("width", "height"):
        if not isinstance(cam[key], int) or cam[key] <= 0:
            raise RobotDescriptionError(f"camera.{key}: {cam[key]!r} is not valid; expected a positive integer")

    desc = RobotDescription(
        name=path.stem,
        urdf_path=urdf_path,
        arm_joint_names=_names(top["arm_joints"], "arm_joints", N_ARM_JOINTS),
        finger_joint_names=_names(top["finger_joints"], "finger_joints", 2),
        lower_limits_rad=_frozen(lower),
        upper_limits_rad=_frozen(upper),
        continuous=_frozen(continuous),
        limit_margin_rad=margin,
        velocity_limits_rad_s=_numbers(top["velocity_limits_rad_s"], "velocity_limits_rad_s"),
        acceleration_limits_rad_s2=_numbers(top["acceleration_limits_rad_s2"], "acceleration_limits_rad_s2"),
        jerk_limits_rad_s3=_numbers(top["jerk_limits_rad_s3"], "jerk_limits_rad_s3"),
        cartesian_speed_limit_m_s=_number(cart["linear_m_s"], "cartesian_limits.linear_m_s", positive=True),
        cartesian_angular_speed_limit_rad_s=_number(cart["angular_rad_s"], "cartesian_limits.angular_rad_s",
                                                    positive=True),
        home_q=_numbers(top["home_q_rad"], "home_q_rad"),
        drop_seed_q=_numbers(top["drop_seed_q_rad"], "drop_seed_q_rad"),
        base_frame=frames["base"],
        end_effector_frame=frames["end_effector"],
        tool_frame=frames["tool"],
        camera_frame=frames["camera"],
        grasp_frame=frames["grasp"],
        gripper_stroke_m=_number(grip["stroke_m"], "gripper.stroke_m", positive=True),
        pad_size_m=tuple(float(v) for v in _numbers(grip["pad_size_m"], "gripper.pad_size_m", length=3)),
        finger_open_m=_number(grip["finger_open_m"], "gripper.finger_open_m"),
        finger_closed_m=_number(grip["finger_closed_m"], "gripper.finger_closed_m"),
        camera_width=cam["width"],
        camera_height=cam["height"],
        camera_fx=_number(cam["fx"], "camera.fx", positive=True),
        camera_fy=_number(cam["fy"], "camera.fy", positive=True),
        camera_cx=_number(cam["cx"], "camera.cx"),
        camera_cy=_number(cam["cy"], "camera.cy"),
        camera_fps=_number(cam["fps"], "camera.fps", positive=True),
        added_frames=added,
        base_column_radius_m=column_radius,
        base_column_height_m=column_height,
    )
    for key in ("velocity_limits_rad_s", "acceleration_limits_rad_s2", "jerk_limits_rad_s3"):
        if np.any(getattr(desc, key) <= 0):
            raise RobotDescriptionError(f"{key}: every limit must be positive, got {list(getattr(desc, key))}")
    for key, q in (("home_q_rad", desc.home_q), ("drop_seed_q_rad", desc.drop_seed_q)):
        if not desc.within_limits(q):
            raise RobotDescriptionError(f"{key}: {list(q)} lies outside the joint limits with margin "
                                        f"[{list(desc.lower_limits_rad)}, {list(desc.upper_limits_rad)}]")
    return desc
