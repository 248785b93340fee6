"""What a model may see, kept apart from what only the simulator knows.

A prediction uses only an `Observation` (the 7-channel audio and the observed wrist track, exactly what a real robot
has when the object leaves its view) and a `Calibration` (the cameras at the release pose, the table-plane mapping,
the microphone positions, the dropped object's rest height). Everything that carries the answer (complete and post
tracks, the end point, true positions, impact and peak times in simulation time, the audio start time) is a `Truth`
and never reaches a model's input: models take `(Observation, Calibration)` only.

    ds = ObservationDataset("data/S", split="test")
    calib = ds.calibration
    obs = ds.observation(0)            # Observation: audio (7, N) float32, sample_rate, observed_px (65, 2)
    truth = ds.truth(0)                # Truth: end_xy_m (2,), complete_px (135, 2), ...

`ds.observed_px()` (n, 65, 2) and `ds.end_xy_m()` (n, 2) read only the small arrays of every drop (no audio), for
fast feature building.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from perception.data.format import DatasetError, open_dataset
from perception.errors import PredictionError
from perception.vision.calibration import TablePlaneMapping
from perception.vision.trajectory import OBSERVED_LEN
from rig.cameras import Intrinsics, PinholeCamera
from rig.mic_array import mic_positions_from_mapping

N_CHANNELS = 7
SAMPLE_RATE_HZ = 48000

# Fields of a drop file that are observations; every other field is truth (or bookkeeping).
OBSERVATION_FIELDS = ("audio", "sample_rate", "observed_px")
# Fields of a drop file that only the simulator knows (docs/dataset_format.md).
TRUTH_FIELDS = ("complete_px", "post_px", "end_xy_m", "end_position_m", "end_wrist_px", "ends_outside_wrist_view",
                "true_t_s", "true_position_m", "audio_start_time_s", "audio_peak_times_s", "bounce_duration_s",
                "true_bounce_duration_s", "first_impact_t_s", "last_impact_t_s", "first_impact_xy_m", "n_impacts",
                "travel_after_first_impact_m", "path_after_first_impact_m", "rest_time_s", "frame_times_s",
                "wrist_track_px", "ceiling_track_px", "last_wrist_frame", "n_observed", "n_post")


class ObservationError(PredictionError):
    """An observation or calibration has the wrong shape, type or non-finite values (a `PredictionError` with reason
    `invalid_observation`: no model can answer such an input)."""

    reason = "invalid_observation"


def check_audio(audio: Any, sample_rate: int = SAMPLE_RATE_HZ) -> np.ndarray:
    """(7, N) float32 audio in full-scale units, checked.

    Raises:
        ObservationError: not (7, N) with N > 0, not finite, or a sample rate other than 48 kHz.
    """
    a = np.asarray(audio)
    if a.ndim != 2 or a.shape[0] != N_CHANNELS or a.shape[1] < 1:
        raise ObservationError(f"audio must be ({N_CHANNELS}, samples), channels first; got shape {a.shape}")
    if a.dtype.kind not in "fiu":
        raise ObservationError(f"audio must be numeric (float full-scale units), got dtype {a.dtype}")
    a = a.astype(np.float32, copy=False)
    if not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise ObservationError(f"audio has {bad} NaN or infinite samples")
    if int(sample_rate) != SAMPLE_RATE_HZ:
        raise ObservationError(f"sample_rate {sample_rate} Hz is not supported; the models take {SAMPLE_RATE_HZ} Hz")
    return a


def check_observed(observed_px: Any) -> np.ndarray:
    """(65, 2) float64 observed wrist track (absolute wrist px), checked.

    Raises:
        ObservationError: another shape, or NaN / infinite points.
    """
    t = np.asarray(observed_px, dtype=float)
    if t.shape != (OBSERVED_LEN, 2):
        raise ObservationError(f"observed_px must be ({OBSERVED_LEN}, 2) wrist pixels, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ObservationError(f"observed_px has {int(np.count_nonzero(~np.isfinite(t).all(1)))} NaN or infinite "
                               "rows; the observed track is front-padded, never missing")
    return t


@dataclass(frozen=True)
class Observation:
    """What the robot has when the object leaves its view.

    Attributes:
        audio: (7, N) float32 full-scale samples of the microphones, channel order of the calibration.
        observed_px: (65, 2) the last 65 wrist-camera detections (absolute wrist px at the release pose), front-padded
            with the first.
        sample_rate: Hz (48000).
    """

    audio: np.ndarray
    observed_px: np.ndarray
    sample_rate: int = SAMPLE_RATE_HZ

    def __post_init__(self) -> None:
        object.__setattr__(self, "audio", check_audio(self.audio, self.sample_rate))
        object.__setattr__(self, "observed_px", check_observed(self.observed_px))


@dataclass(frozen=True)
class Truth:
    """Simulation ground truth of one drop: for targets and metrics only, never a model input.

    Attributes:
        seed: the drop's seed. end_xy_m: (2,) world xy of the object at rest (m). complete_px: (135, 2) the complete
        trajectory (wrist px). end_position_m: (3,). fields: every truth field of the drop file (see TRUTH_FIELDS).
    """

    seed: int
    end_xy_m: np.ndarray
    complete_px: np.ndarray
    end_position_m: np.ndarray
    fields: dict = field(default_factory=dict, repr=False)


@dataclass(frozen=True)
class Calibration:
    """What a robot knows about its own sensors for one setup (constant over the drops of a dataset).

    Attributes:
        wrist_camera: the wrist camera at the release pose, at the tracking resolution (the frame of `observed_px`).
        ceiling_camera: the ceiling camera, or None (real setups without one).
        mapping: the ceiling -> wrist table-plane homography, or None.
        mic_positions_m: (7, 3) world positions of the microphones in channel order, or None when unknown.
        object_rest_height_m: height of the tracked centre above the table when the object is at rest (m), e.g.
            0.015 for the 3 cm cube: the wrist-px -> table mapping uses that plane.
    """

    wrist_camera: PinholeCamera
    ceiling_camera: PinholeCamera | None = None
    mapping: TablePlaneMapping | None = None
    mic_positions_m: np.ndarray | None = None
    object_rest_height_m: float = 0.015

    def __post_init__(self) -> None:
        if not isinstance(self.wrist_camera, PinholeCamera):
            raise ObservationError(f"wrist_camera must be a rig.cameras.PinholeCamera, got {type(self.wrist_camera)}")
        T = np.asarray(self.wrist_camera.T_world_cam, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ObservationError("wrist_camera.T_world_cam must be a finite (4, 4) pose")
        if self.mic_positions_m is not None:
            m = np.asarray(self.mic_positions_m, dtype=float)
            if m.shape != (N_CHANNELS, 3) or not np.all(np.isfinite(m)):
                raise ObservationError(f"mic_positions_m must be finite ({N_CHANNELS}, 3) metres, got {m.shape}")
            object.__setattr__(self, "mic_positions_m", m)
        h = float(self.object_rest_height_m)
        if not (np.isfinite(h) and 0.0 <= h < 0.5):
            raise ObservationError(f"object_rest_height_m {self.object_rest_height_m!r} must be in [0, 0.5) m")

    # --- wrist px <-> table plane -----------------------------------------------------------------------------
    def wrist_px_to_xy(self, uv: np.ndarray, plane_z_m: float | None = None) -> np.ndarray:
        """(N, 2) wrist px -> (N, 2) world xy (m) on the plane z = plane_z_m (default: the object's rest height)."""
        z = self.object_rest_height_m if plane_z_m is None else plane_z_m
        return self.wrist_camera.ray_plane(np.atleast_2d(uv), z)[:, :2]

    def xy_to_wrist_px(self, xy: np.ndarray, plane_z_m: float | None = None) -> np.ndarray:
        """(N, 2) world xy (m) on the plane z = plane_z_m -> (N, 2) wrist px."""
        z = self.object_rest_height_m if plane_z_m is None else plane_z_m
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        return self.wrist_camera.project(np.column_stack([xy, np.full(len(xy), z)]))

    # --- storage ----------------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        def cam(c: PinholeCamera | None):
            if c is None:
                return None
            k = c.intrinsics
            return {"width": k.width, "height": k.height, "K": k.K.tolist(), "T_world_cam": c.T_world_cam.tolist()}

        return {"wrist_camera": cam(self.wrist_camera), "ceiling_camera": cam(self.ceiling_camera),
                "mapping": None if self.mapping is None else self.mapping.to_dict(),
                "mic_positions_m": None if self.mic_positions_m is None else self.mic_positions_m.tolist(),
                "object_rest_height_m": self.object_rest_height_m}

    @classmethod
    def from_dict(cls, data: dict) -> "Calibration":
        try:
            return cls(camera_from_dict(data["wrist_camera"]),
                       camera_from_dict(data["ceiling_camera"]) if data.get("ceiling_camera") else None,
                       TablePlaneMapping.from_dict(data["mapping"]) if data.get("mapping") else None,
                       None if data.get("mic_positions_m") is None else np.asarray(data["mic_positions_m"]),
                       float(data.get("object_rest_height_m", 0.015)))
        except (KeyError, TypeError) as exc:
            raise ObservationError(f"calibration: missing or malformed entry {exc}") from None

    @classmethod
    def from_manifest(cls, manifest: dict) -> "Calibration":
        """The calibration of a dataset folder's `dataset.json` (cameras, mapping, microphones, object size)."""
        cams = manifest.get("cameras", {})
        sc = manifest.get("scenario", {})
        mics = None
        explicit = manifest.get("calibration", {}).get("mic_positions_m")   # imported datasets: measured positions
        if explicit is not None:
            mics = np.asarray(explicit, dtype=float)
        elif "microphones" in sc:
            mics = mic_positions_from_mapping(sc["microphones"])
        rest = rest_height_of(sc.get("object", {}))
        mapping = manifest.get("calibration", {}).get("mapping")
        return cls(camera_from_dict(cams["wrist"]),
                   camera_from_dict(cams["ceiling"]) if "ceiling" in cams else None,
                   TablePlaneMapping.from_dict(mapping) if mapping else None, mics, rest)


def camera_from_dict(c: dict) -> PinholeCamera:
    """A `PinholeCamera` from `{"width", "height", "K", "T_world_cam"}` (as in dataset manifests)."""
    K = np.asarray(c["K"], dtype=float)
    intr = Intrinsics(int(c["width"]), int(c["height"]), K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    return PinholeCamera(intr, np.asarray(c["T_world_cam"], dtype=float))


def rest_height_of(obj: dict) -> float:
    """Centre height above the table of an object at rest (m), from a scenario's `object` section."""
    size = float(obj.get("size_m", 0.03))
    if obj.get("shape", "cube") == "prism":
        return size / 3.0      # a right-isosceles prism on its long face: centroid a third of the height up
    return size / 2.0


def view_height_of(scenario: dict) -> float:
    """The wrist camera's height above the table at the viewing pose (m), from a scenario given as a mapping (a
    dataset manifest's copy): its `recovery.view_height_m`, 0.30 m where the scenario leaves the default."""
    return float(scenario.get("recovery", {}).get("view_height_m", 0.30))


class ObservationDataset:
    """A dataset folder seen as (Observation, Truth) pairs with one Calibration.

    Args:
        path: a dataset folder (`python -m perception.dataset generate`).
        split: 'train', 'val', 'test' or None (all drops).
    """

    def __init__(self, path, split: str | None = None):
        self.drops = open_dataset(path)
        self.path = Path(path)
        self.split = split
        self.subset = self.drops.split(split) if split is not None else self.drops
        self.calibration = Calibration.from_manifest(self.drops.manifest)
        self._small: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.subset)

    @property
    def seeds(self) -> list[int]:
        return list(self.subset.seeds)

    def drop(self, index: int):
        return self.subset[index]

    def observation(self, index: int) -> Observation:
        d = self.subset[index]
        return Observation(d.audio, np.asarray(d.observed_px, dtype=float), int(d.sample_rate))

    def truth(self, index: int) -> Truth:
        return truth_of(self.subset[index])

    def _read_small(self) -> dict[str, np.ndarray]:
        if self._small is None:
            obs, end, comp = [], [], []
            for seed in self.subset.seeds:
                path = self.subset.drop_path(seed)
                try:
                    with np.load(path, allow_pickle=False) as f:
                        obs.append(np.asarray(f["observed_px"], dtype=float))
                        end.append(np.asarray(f["end_xy_m"], dtype=float))
                        comp.append(np.asarray(f["complete_px"], dtype=float))
                except Exception as exc:  # noqa: BLE001 - let the checked reader name the damage
                    self.subset.load(seed)
                    raise DatasetError(f"{path}: unreadable ({exc})") from None
            n = len(obs)
            self._small = {"observed_px": np.array(obs).reshape(n, OBSERVED_LEN, 2),
                           "end_xy_m": np.array(end).reshape(n, 2),
                           "complete_px": np.array(comp).reshape(n, -1, 2)}
        return self._small

    def observed_px(self) -> np.ndarray:
        """(n, 65, 2) observed tracks of every drop of the split (no audio read)."""
        return self._read_small()["observed_px"]

    def end_xy_m(self) -> np.ndarray:
        """(n, 2) true end locations (truth: targets and metrics only)."""
        return self._read_small()["end_xy_m"]

    def complete_px(self) -> np.ndarray:
        """(n, 135, 2) true complete trajectories (truth: targets and metrics only)."""
        return self._read_small()["complete_px"]


def truth_of(drop) -> Truth:
    """The `Truth` of a `perception.data.format.Drop`."""
    fields = {k: drop[k] for k in TRUTH_FIELDS if k in drop.keys()}
    return Truth(int(drop.seed), np.asarray(drop.end_xy_m, dtype=float), np.asarray(drop.complete_px, dtype=float),
                 np.asarray(drop.end_position_m, dtype=float), fields)


def observation_of(drop) -> Observation:
    """The `Observation` of a `perception.data.format.Drop`."""
    return Observation(drop.audio, np.asarray(drop.observed_px, dtype=float), int(drop.sample_rate))
