"""What the robot knows when the object has left its view: the drop observation, built as the dataset builds it.

`observe_drop` turns the sensor streams of a drop (the wrist camera's frames at the release pose, the 7-channel audio
clip) into a `DropObservation` with exactly the code the dataset generator uses for training data
(`datagen.generate.process_seed`): the project's `ColorTracker` on every wrist frame, the observed track from
`perception.vision.trajectory.observed_trajectory` (the last 65 detections, front-padded), and the audio through the
stored int16 PCM (`perception.data.format.quantise_audio`, then / `AUDIO_SCALE`, as the dataset loader returns it).
A drop whose object is
still (or again) in the wrist image in the last frame was never lost (the dataset's `never_left_wrist_view`): it needs
no prediction, and its last detection is where to look.

Nothing here imports the simulator: a real robot builds the same observation from its own streams
(`observe_capture`: a rig's `devices.rig.DropCapture`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.data.format import AUDIO_SCALE
from perception.data.format import quantise_audio
from perception.data.observation import Calibration, check_audio
from perception.vision.tracking import ColorTracker
from perception.vision.trajectory import last_wrist_frame, observed_trajectory, valid_frames
from recovery.errors import RecoveryError


class ObservationUnavailable(RecoveryError):
    """The drop's sensor streams are malformed (wrong shapes), so no observation can be built."""


@dataclass(frozen=True, eq=False)
class DropObservation:
    """The robot's knowledge of one drop at the moment it starts to recover.

    Attributes:
        wrist_track_px: (T, 2) tracker output per wrist frame (px; NaN = not detected).
        frame_times_s: (T,) capture time of each frame, release at 0 (s).
        audio: (7, N) float32 full-scale samples (through the int16 PCM), or None when the robot has no microphones.
        sample_rate: Hz.
        observed_px: (65, 2) the model's observed track, or None when the wrist camera never saw the object.
        lost: the object is not in the last wrist frame: it left the view for good (a prediction is needed).
        last_seen_px: (2,) last detection (px), or None when never seen.
        last_seen_frame: index of that frame, or None.
        calibration: the setup's calibration (wrist camera at the release pose, microphones, rest height).
        release_xy_m: (2,) world xy of the grasp frame when the object was let go (m): where a prediction-free
            search starts.
    """

    wrist_track_px: np.ndarray
    frame_times_s: np.ndarray
    audio: np.ndarray | None
    sample_rate: int
    observed_px: np.ndarray | None
    lost: bool
    last_seen_px: np.ndarray | None
    last_seen_frame: int | None
    calibration: Calibration
    release_xy_m: np.ndarray

    @property
    def last_seen_xy_m(self) -> np.ndarray | None:
        """(2,) the last detection back-projected onto the object's rest plane through the release camera (m)."""
        if self.last_seen_px is None:
            return None
        return self.calibration.wrist_px_to_xy(self.last_seen_px[None])[0]


def pcm_round_trip(samples: np.ndarray) -> np.ndarray:
    """(7, N) float32 audio as the dataset stores and loads it: int16 PCM (clipped at full scale) / AUDIO_SCALE."""
    return quantise_audio(np.asarray(samples)).astype(np.float32) / np.float32(AUDIO_SCALE)


def observe_drop(wrist_frames: np.ndarray, frame_times_s: np.ndarray, audio_samples: np.ndarray | None,
                 sample_rate: int, calibration: Calibration, release_xy_m, tracker: ColorTracker | None = None
                 ) -> DropObservation:
    """Build the `DropObservation` of one drop from its sensor streams.

    Args:
        wrist_frames: (T, H, W, 3) uint8 RGB wrist frames at the release pose, release at frame 0.
        frame_times_s: (T,) their capture times (s).
        audio_samples: (7, N) float full-scale microphone samples, or None.
        sample_rate: audio sample rate (Hz).
        calibration: the setup's calibration (its wrist camera is the release camera).
        release_xy_m: (2,) grasp-frame xy at the release (m).
        tracker: the colour tracker (default settings, as the dataset generator's).

    Raises:
        ObservationUnavailable: malformed frames, times or audio.
    """
    frames = np.asarray(wrist_frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) < 1:
        raise ObservationUnavailable(f"wrist_frames: expected (T >= 1, H, W, 3) RGB frames, got shape {frames.shape}")
    times = np.asarray(frame_times_s, dtype=float)
    if times.shape != (len(frames),):
        raise ObservationUnavailable(f"frame_times_s: expected ({len(frames)},) times, got shape {times.shape}")
    xy = np.asarray(release_xy_m, dtype=float).reshape(-1)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ObservationUnavailable(f"release_xy_m: expected 2 finite numbers (m), got {release_xy_m!r}")
    track = (tracker or ColorTracker()).track_frames(frames)
    audio = None
    if audio_samples is not None:
        try:
            audio = check_audio(pcm_round_trip(audio_samples), sample_rate)
        except ValueError as exc:
            raise ObservationUnavailable(f"audio: {exc}") from None
    last = last_wrist_frame(track)
    observed = observed_trajectory(track) if last is not None else None
    lost = not bool(valid_frames(track)[-1])
    return DropObservation(
        wrist_track_px=track, frame_times_s=times, audio=audio, sample_rate=int(sample_rate), observed_px=observed,
        lost=lost, last_seen_px=None if last is None else track[last].copy(), last_seen_frame=last,
        calibration=calibration, release_xy_m=xy)


def observe_capture(capture, calibration: Calibration, release_xy_m, tracker: ColorTracker | None = None
                    ) -> DropObservation:
    """`observe_drop` of a rig's drop capture (`devices.rig.DropCapture`: wrist frames and audio, release at 0).

    Raises:
        ObservationUnavailable: as `observe_drop`.
    """
    audio = capture.audio
    return observe_drop(capture.wrist.images, capture.wrist.times_s, None if audio is None else audio.samples,
                        48000 if audio is None else audio.sample_rate, calibration, release_xy_m, tracker)


__all__ = ["DropObservation", "ObservationUnavailable", "observe_capture", "observe_drop", "pcm_round_trip"]
