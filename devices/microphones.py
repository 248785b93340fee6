"""The microphone-array interface: start, stop, and a timestamped 7-channel clip at 48 kHz.

A `MicArray` captures continuously from `start` to `stop`; `stop` returns the samples with the rig-clock time of the
first one (`AudioClip.start_time_s`), so the rig cuts the window around the release (`AudioClip.window`). A real
array keeps a ring buffer (`devices.sounddevice_mics`) so that audio from before the release trigger is in the clip.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from devices.errors import DeviceError

N_CHANNELS = 7
SAMPLE_RATE_HZ = 48000


class MicrophoneError(DeviceError):
    """The microphone array could not deliver what was asked (not started, lost samples, missing driver)."""


@dataclass(frozen=True, eq=False)
class AudioClip:
    """Samples of every channel from one instant on.

    Attributes:
        start_time_s: rig-clock time of the first sample (s); after `relative_to(t0)` seconds since t0.
        samples: (7, N) float32 full-scale samples, channels in the array's channel order.
        sample_rate: Hz.
    """

    start_time_s: float
    samples: np.ndarray
    sample_rate: int = SAMPLE_RATE_HZ

    def __post_init__(self) -> None:
        s = np.asarray(self.samples)
        if s.ndim != 2 or s.shape[0] != N_CHANNELS:
            raise MicrophoneError(f"audio: expected ({N_CHANNELS}, N) samples, channels first; got shape {s.shape}")
        if not np.isfinite(self.start_time_s):
            raise MicrophoneError(f"audio start time {self.start_time_s!r} is not finite")
        object.__setattr__(self, "samples", s.astype(np.float32, copy=False))
        object.__setattr__(self, "start_time_s", float(self.start_time_s))
        object.__setattr__(self, "sample_rate", int(self.sample_rate))

    @property
    def duration_s(self) -> float:
        return self.samples.shape[1] / self.sample_rate

    def relative_to(self, t0_s: float) -> "AudioClip":
        """The same samples with time counted from `t0_s` (e.g. the release)."""
        return AudioClip(self.start_time_s - float(t0_s), self.samples, self.sample_rate)

    def window(self, start_s: float, duration_s: float) -> "AudioClip":
        """The samples covering [start_s, start_s + duration_s) (to the nearest sample).

        Raises:
            MicrophoneError: the clip does not cover the whole window.
        """
        first = int(round((start_s - self.start_time_s) * self.sample_rate))
        n = int(round(duration_s * self.sample_rate))
        if first < 0 or first + n > self.samples.shape[1]:
            raise MicrophoneError(
                f"the clip covers [{self.start_time_s:.4f}, {self.start_time_s + self.duration_s:.4f}) s, the window "
                f"[{start_s:.4f}, {start_s + duration_s:.4f}) s is not inside it")
        return AudioClip(self.start_time_s + first / self.sample_rate, self.samples[:, first:first + n],
                         self.sample_rate)


class MicArray(abc.ABC):
    """The 7-microphone array.

    Attributes:
        positions_m: (7, 3) world positions of the channels (m; from the scenario's `microphones:` section), or None.
    """

    sample_rate: int = SAMPLE_RATE_HZ
    n_channels: int = N_CHANNELS
    positions_m: np.ndarray | None = None

    @abc.abstractmethod
    def start(self) -> None:
        """Start capturing."""

    @abc.abstractmethod
    def stop(self) -> AudioClip:
        """Stop capturing; returns the captured samples (for a ring buffer: its content).

        Raises:
            MicrophoneError: not started, or the stream failed.
        """

    def close(self) -> None:
        """Release the device. Safe to call twice."""


__all__ = ["N_CHANNELS", "SAMPLE_RATE_HZ", "MicrophoneError", "AudioClip", "MicArray"]
