"""The Azure Kinect DK's 7 microphones as a USB audio device, read with `sounddevice` into a ring buffer.

The Kinect's array enumerates as a 7-channel, 48 kHz USB audio input (the Azure Kinect DK hardware specification).
An input stream runs from `start` on; its callback copies every block into a ring buffer of `buffer_s` seconds, and
each block is stamped with the host monotonic clock at its first sample (PortAudio's `inputBufferAdcTime` when the
host API gives it, else the callback's arrival time minus the block's duration). `stop` returns the buffer's
content, so the clip holds the `buffer_s` seconds before the stop: the release (and the pre-trigger lead before it)
is inside it as long as the capture window fits in the buffer.

`sounddevice` is optional (pip install sounddevice; it needs the PortAudio library): it is imported when an array
is opened, and its absence is a `MicrophoneError` with the install line (a CLI turns it into exit 2).

Not verified here (no Kinect): the device name as the OS lists it, the channel order it delivers (set it in the
scenario's `microphones.channel_order`), and the host API's timestamp quality.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

import numpy as np

from devices.microphones import N_CHANNELS, SAMPLE_RATE_HZ, AudioClip, MicArray, MicrophoneError

INSTALL_HINT = "pip install sounddevice (and the PortAudio library: apt install libportaudio2)"


def require_sounddevice():
    """The `sounddevice` module.

    Raises:
        MicrophoneError: it is not installed (the message says how to install it).
    """
    try:
        import sounddevice
    except (ImportError, OSError) as exc:       # OSError: the module is there, the PortAudio library is not
        raise MicrophoneError(f"the microphone array needs the sounddevice package, which is not usable here "
                              f"({exc}); install it with {INSTALL_HINT}") from None
    return sounddevice


class RingBuffer:
    """The newest `capacity` frames of 7-channel audio, with the time of the newest sample.

    Written from the audio callback (`write`), read from the rig (`read`); a lock keeps them apart.
    """

    def __init__(self, capacity: int, n_channels: int = N_CHANNELS, sample_rate: int = SAMPLE_RATE_HZ):
        if capacity < 1:
            raise MicrophoneError(f"ring buffer capacity {capacity} must be at least 1 sample")
        self.capacity, self.n_channels, self.sample_rate = int(capacity), int(n_channels), int(sample_rate)
        self._data = np.zeros((self.capacity, self.n_channels), np.float32)
        self._written = 0                  # samples written since the start
        self._end_time_s: float | None = None   # time of the sample after the newest
        self._lock = threading.Lock()

    def write(self, block: np.ndarray, start_time_s: float) -> None:
        """Append a (n, 7) block whose first sample was taken at `start_time_s` (s)."""
        block = np.asarray(block, dtype=np.float32)
        if block.ndim != 2 or block.shape[1] != self.n_channels:
            raise MicrophoneError(f"audio block: expected (n, {self.n_channels}), got {block.shape}")
        n = len(block)
        if n > self.capacity:
            block, start_time_s, n = block[-self.capacity:], start_time_s + (n - self.capacity) / self.sample_rate, \
                self.capacity
        with self._lock:
            i = self._written % self.capacity
            first = min(n, self.capacity - i)
            self._data[i:i + first] = block[:first]
            self._data[:n - first] = block[first:]
            self._written += n
            self._end_time_s = start_time_s + n / self.sample_rate

    def read(self) -> AudioClip:
        """The buffer's content, oldest first: (7, min(written, capacity)) samples and the first one's time.

        Raises:
            MicrophoneError: nothing written yet.
        """
        with self._lock:
            if self._written == 0:
                raise MicrophoneError("no audio arrived (is the array the selected input device?)")
            n = min(self._written, self.capacity)
            i = self._written % self.capacity
            data = np.concatenate([self._data[i:], self._data[:i]]) if n == self.capacity else self._data[:n].copy()
            start = self._end_time_s - n / self.sample_rate
        return AudioClip(start, data.T.copy(), self.sample_rate)


class SoundDeviceMicArray(MicArray):
    """The microphone array through `sounddevice.InputStream` (see the module docstring).

    Args:
        device: the input device (name substring or index, as `sounddevice` takes it), e.g. "Azure Kinect".
        positions_m: (7, 3) world positions of the channels (m), or None.
        buffer_s: ring-buffer length (s): the capture window plus its lead must fit.
        blocksize: frames per callback (0: the host's choice).
        clock: the host clock (s) the rig's other devices stamp on.
        stream_factory: builds the stream (default `sounddevice.InputStream`); tests pass a fake.
    """

    def __init__(self, device=None, positions_m=None, buffer_s: float = 10.0, blocksize: int = 480,
                 clock: Callable[[], float] = time.monotonic, stream_factory: Callable | None = None):
        self.device, self.positions_m = device, None if positions_m is None else np.asarray(positions_m, float)
        self.ring = RingBuffer(int(round(buffer_s * SAMPLE_RATE_HZ)))
        self.blocksize, self.clock, self.stream_factory = int(blocksize), clock, stream_factory
        self._stream = None
        self.status_flags: list[str] = []

    def _callback(self, indata, frames, time_info, status) -> None:
        if status:
            self.status_flags.append(str(status))      # overflows: reported by stop()
        adc = getattr(time_info, "inputBufferAdcTime", 0.0) if time_info is not None else 0.0
        t0 = adc if adc else self.clock() - frames / SAMPLE_RATE_HZ
        self.ring.write(indata, t0)

    def start(self) -> None:
        if self._stream is not None:
            return
        factory = self.stream_factory
        if factory is None:
            factory = require_sounddevice().InputStream
        self.status_flags = []
        try:
            self._stream = factory(device=self.device, channels=N_CHANNELS, samplerate=SAMPLE_RATE_HZ,
                                   dtype="float32", blocksize=self.blocksize, callback=self._callback)
            self._stream.start()
        except MicrophoneError:
            raise
        except Exception as exc:  # noqa: BLE001 - PortAudio's errors are of its own types
            self._stream = None
            raise MicrophoneError(f"cannot open the 7-channel 48 kHz input {self.device!r}: {exc}") from None

    def stop(self) -> AudioClip:
        if self._stream is None:
            raise MicrophoneError("microphones: stop without start")
        stream, self._stream = self._stream, None
        stream.stop()
        stream.close()
        lost = [s for s in self.status_flags if "overflow" in s.lower()]
        if lost:
            raise MicrophoneError(f"the audio input overflowed {len(lost)} times: samples were lost")
        return self.ring.read()

    def close(self) -> None:
        if self._stream is not None:
            self._stream.stop()
            self._stream.close()
            self._stream = None


__all__ = ["INSTALL_HINT", "require_sounddevice", "RingBuffer", "SoundDeviceMicArray"]
