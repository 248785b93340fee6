"""The 4th-order Butterworth high-pass of the audio features, and one clip's high-passed signals, each computed once
and only where they are needed.

The GCC-PHAT features (`perception.audio.gcc`), the bounce peak picker (`perception.audio.features`) and the
classical localiser (`perception.audio.localisation`) all high-pass the same clip at 1 kHz:

- the channel mean, causal from rest at the first sample (`sosfilt`: the GCC crop's first impact);
- the channel mean, zero phase (`sosfiltfilt`: odd extension at both ends, steady-state starts; the bounce peaks);
- the seven channels of the GCC crop, causal from rest at the crop's first sample (the frame levels);
- the seven channels, zero phase, but only for a few ms around each impact (the localiser's onset envelope and GCC
  windows).

`HighpassedClip` holds one clip's results, so that a model that uses several of these features filters each signal
once, the seven channels in windows only, and passes that two of them have in common only once.

Every pass runs through `sosfilt`, a compiled (numba) loop over the two sections with scipy's operations in scipy's
order, so its samples are scipy's `sosfilt` samples bit for bit; it is several times faster on the seven float32
channels of the GCC crop, which scipy converts and filters one strided channel at a time.

Why a filter started elsewhere gives the same samples: the filter is linear and stable, so two runs over the same
input that start from different states differ by the free response to the difference of their states, which dies
away as the slowest pole's radius r to the power of the samples filtered. After `settle_samples` (1e-24 of the start;
1105 samples at 1 kHz / 48 kHz, r = 0.951) what is left is rounding only (about 1e-15 of the signal). Hence:

- the causal and the zero-phase filters of the mean share one forward pass (the zero-phase filter's, over the odd
  extension); the causal filter's first `settle` samples are filtered again from rest;
- a window of the channels' zero-phase filter, padded by `settle` samples on each side, equals the whole clip's; its
  forward pass is taken from the GCC crop's causal filter where the window lies `settle` samples or more inside the
  crop, so that only its backward pass runs. A window that reaches within `settle` samples of the clip's first or
  last sample is extended to it, so the clip's own edge treatment applies there unchanged.
"""
from __future__ import annotations

import functools
import math

import numpy as np


def _scipy_signal():
    """scipy.signal, imported on first use: it takes about 1 s, which a command's `--help` should not wait for."""
    from scipy import signal

    return signal

ORDER = 4
SETTLE_TOLERANCE = 1e-24


def highpass_sos(corner_hz: float, sample_rate: float) -> np.ndarray:
    """(2, 6) second-order sections of the 4th-order Butterworth high-pass at `corner_hz` (designed once per
    corner and rate; a fresh copy each call, since `sosfilt` wants a writable array).

    Raises:
        ValueError: the corner is not inside (0, sample_rate / 2).
    """
    return _design(float(corner_hz), float(sample_rate)).copy()


@functools.lru_cache(maxsize=32)
def _design(corner_hz: float, sample_rate: float) -> np.ndarray:
    return _scipy_signal().butter(ORDER, corner_hz, "highpass", fs=sample_rate, output="sos")


@functools.lru_cache(maxsize=32)
def _steady_state(corner_hz: float, sample_rate: float) -> np.ndarray:
    """`sosfilt_zi` of the design (it costs more than filtering a short window, so it is computed once)."""
    return _scipy_signal().sosfilt_zi(_design(corner_hz, sample_rate))


def passes(corner_hz: float, sample_rate: float) -> bool:
    """Whether a high-pass at `corner_hz` filters at all (the localiser's and peak picker's convention: a corner outside
    (0, fs / 2) means no filtering)."""
    return 0.0 < corner_hz < sample_rate / 2


@functools.lru_cache(maxsize=32)
def settle_samples(corner_hz: float, sample_rate: float) -> int:
    """Samples after which any start-up state of the high-pass has decayed below `SETTLE_TOLERANCE` of itself."""
    _, poles, _ = _scipy_signal().butter(ORDER, corner_hz, "highpass", fs=sample_rate, output="zpk")
    radius = float(np.max(np.abs(poles)))
    return int(math.ceil(math.log(SETTLE_TOLERANCE) / math.log(radius)))


def _edge(sos: np.ndarray) -> int:
    """`scipy.signal.sosfiltfilt`'s default odd-extension length for `sos` (15 for the 4th-order high-pass)."""
    ntaps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * ntaps


def _biquad_pair_loop(sos, x, state, y):  # pragma: no cover - compiled
    """Two second-order sections in direct form II transposed over each row of x (R, N) into y (R, N) float64,
    from and into state (R, 2, 2): scipy's `sosfilt` loop, the same operations in the same order."""
    b00, b01, b02, a01, a02 = sos[0, 0], sos[0, 1], sos[0, 2], sos[0, 4], sos[0, 5]
    b10, b11, b12, a11, a12 = sos[1, 0], sos[1, 1], sos[1, 2], sos[1, 4], sos[1, 5]
    for r in range(x.shape[0]):
        s00, s01, s10, s11 = state[r, 0, 0], state[r, 0, 1], state[r, 1, 0], state[r, 1, 1]
        for n in range(x.shape[1]):
            v = np.float64(x[r, n])
            o = b00 * v + s00
            s00 = b01 * v - a01 * o + s01
            s01 = b02 * v - a02 * o
            v = o
            o = b10 * v + s10
            s10 = b11 * v - a11 * o + s11
            s11 = b12 * v - a12 * o
            y[r, n] = o
        state[r, 0, 0], state[r, 0, 1], state[r, 1, 0], state[r, 1, 1] = s00, s01, s10, s11


@functools.cache
def _biquad_pair():
    """`_biquad_pair_loop` compiled by numba: on first use (numba takes about 0.3 s to import), cached on disk."""
    import numba

    return numba.njit(cache=True, nogil=True)(_biquad_pair_loop)


def sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray | None = None):
    """`scipy.signal.sosfilt(sos, x, axis=-1, zi=zi)`: the same samples (float64), by a compiled loop for the
    two-section filters of this module (several times faster than scipy's on multi-channel float32 input, which
    scipy converts and walks channel by channel); scipy's own for any other filter or dtype.

    Args:
        sos: (S, 6) second-order sections. x: (..., N) float32 or float64 signals.
        zi: (S, ..., 2) initial states (scipy's layout), or None (from rest).

    Returns:
        y (..., N) float64, or (y, zf) with the final states (S, ..., 2) when `zi` is given.
    """
    x = np.asarray(x)
    sos = np.asarray(sos, dtype=np.float64)
    if sos.shape != (2, 6) or x.dtype not in (np.float32, np.float64) or x.ndim == 0 or x.shape[-1] == 0:
        signal = _scipy_signal()
        return signal.sosfilt(sos, x, axis=-1) if zi is None else signal.sosfilt(sos, x, axis=-1, zi=zi)
    lead = x.shape[:-1]
    rows = x.reshape(-1, x.shape[-1])
    if zi is None:
        state = np.zeros((rows.shape[0], 2, 2))
    else:
        state = np.array(np.moveaxis(np.broadcast_to(zi, (2,) + lead + (2,)).reshape(2, -1, 2), 0, 1),
                         dtype=np.float64, order="C")                         # a writable copy
    y = np.empty(rows.shape, dtype=np.float64)
    _biquad_pair()(sos, rows, state, y)
    y = y.reshape(x.shape)
    if zi is None:
        return y
    return y, np.moveaxis(state, 1, 0).reshape((2,) + lead + (2,))


def _zi(zi: np.ndarray, ndim: int) -> np.ndarray:
    return zi.reshape((len(zi),) + (1,) * (ndim - 1) + (2,))


def _forward(sos: np.ndarray, zi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(..., N + 2 edge) forward pass of `sosfiltfilt` over the odd extension of (..., N) signals."""
    edge = _edge(sos)
    ext = np.concatenate([2 * x[..., :1] - x[..., edge:0:-1], x, 2 * x[..., -1:] - x[..., -2:-edge - 2:-1]], axis=-1)
    y, _ = sosfilt(sos, ext, zi=_zi(zi, x.ndim) * ext[..., :1])
    return y


def _backward(sos: np.ndarray, zi: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """The backward pass of `sosfiltfilt` over a forward pass (..., M): (..., M), in forward order."""
    y, _ = sosfilt(sos, forward[..., ::-1], zi=_zi(zi, forward.ndim) * forward[..., -1:])
    return y[..., ::-1]


def zero_phase(sos: np.ndarray, x: np.ndarray, zi: np.ndarray | None = None) -> np.ndarray:
    """(..., N) zero-phase filtering along the last axis, identical to `scipy.signal.sosfiltfilt(sos, x, axis=-1)`.

    Args:
        sos: (S, 6) second-order sections.
        x: (..., N) float64 signals.
        zi: (S, 2) `scipy.signal.sosfilt_zi(sos)` when the caller has it, or None.

    Raises:
        ValueError: the signals are not longer than the odd extension (as `sosfiltfilt`).
    """
    edge = _edge(sos)
    if x.shape[-1] <= edge:
        return _scipy_signal().sosfiltfilt(sos, x, axis=-1)               # raises sosfiltfilt's error
    zi = _scipy_signal().sosfilt_zi(sos) if zi is None else zi
    return _backward(sos, zi, _forward(sos, zi, x))[..., edge:-edge]


class HighpassedClip:
    """One clip's high-passed signals (see the module docstring), computed on first use and kept.

    Args:
        audio: (C, N) samples (e.g. an `Observation`'s float32 full-scale audio) or one (N,) signal; the filters
            run in float64. Not copied: do not change it while this object is in use.
        sample_rate: Hz.
    """

    def __init__(self, audio: np.ndarray, sample_rate: float):
        self.audio = np.asarray(audio)
        if self.audio.ndim not in (1, 2):
            raise ValueError(f"audio must be (channels, samples) or (samples,), got shape {self.audio.shape}")
        self.sample_rate = float(sample_rate)
        self._mono: np.ndarray | None = None
        self._mono_forward: dict[float, np.ndarray] = {}
        self._mono_zero_phase: dict[float, np.ndarray] = {}
        self._mono_causal: dict[float, np.ndarray] = {}
        # Per corner: the channels' causal runs (start, stop, (C, stop - start)) and zero-phase windows (same form).
        self._causal: dict[float, list[tuple[int, int, np.ndarray]]] = {}
        self._windows: dict[float, list[tuple[int, int, np.ndarray]]] = {}
        self.derived: dict = {}
        """Other features' results on this clip, kept so that features sharing the clip compute them once; keyed by
        what made them (e.g. `perception.audio.release_click.bounce_peaks`: its name and the picker's settings)."""

    @property
    def n_samples(self) -> int:
        return int(self.audio.shape[-1])

    @property
    def mono(self) -> np.ndarray:
        """(N,) float64 channel mean (the signal itself for a (N,) clip)."""
        if self._mono is None:
            a = self.audio
            self._mono = np.asarray(a, dtype=np.float64) if a.ndim == 1 else np.mean(a, axis=0, dtype=np.float64)
        return self._mono

    def _filter(self, corner_hz: float) -> tuple[np.ndarray, np.ndarray, int]:
        key = float(corner_hz)
        return highpass_sos(key, self.sample_rate), _steady_state(key, self.sample_rate), \
            settle_samples(key, self.sample_rate)

    def _forward_of_mono(self, key: float) -> np.ndarray:
        if key not in self._mono_forward:
            sos, zi, _ = self._filter(key)
            self._mono_forward[key] = _forward(sos, zi, self.mono)
        return self._mono_forward[key]

    def mono_zero_phase(self, corner_hz: float) -> np.ndarray:
        """(N,) zero-phase high-pass of the channel mean (equal to `sosfiltfilt`); the mean itself for a corner
        outside (0, fs / 2).

        Raises:
            ValueError: the clip is not longer than the odd extension (15 samples; as `sosfiltfilt`).
        """
        key = float(corner_hz)
        if not passes(key, self.sample_rate):
            return self.mono
        if key not in self._mono_zero_phase:
            sos, zi, _ = self._filter(key)
            edge = _edge(sos)
            if self.n_samples <= edge:
                return zero_phase(sos, self.mono, zi)            # raises sosfiltfilt's error
            self._mono_zero_phase[key] = _backward(sos, zi, self._forward_of_mono(key))[edge:-edge]
        return self._mono_zero_phase[key]

    def mono_causal(self, corner_hz: float) -> np.ndarray:
        """(N,) causal high-pass of the channel mean from rest at the first sample (`sosfilt`, within rounding).

        Raises:
            ValueError: the corner is not inside (0, fs / 2).
        """
        key = float(corner_hz)
        if key not in self._mono_causal:
            sos, zi, settle = self._filter(key)
            x = self.mono
            if len(x) > 2 * settle:
                edge = _edge(sos)
                y = self._forward_of_mono(key)[edge:edge + len(x)].copy()
                y[:settle] = sosfilt(sos, x[:settle])
            else:
                y = sosfilt(sos, x)
            self._mono_causal[key] = y
        return self._mono_causal[key]

    def channels_causal(self, corner_hz: float, start: int, stop: int) -> np.ndarray:
        """(C, stop - start) causal high-pass of every channel over samples [start, stop), from rest at `start`
        (exactly `sosfilt` of those samples in float64). Kept: later zero-phase windows inside it reuse it as their
        forward pass. Do not write to the result.

        Raises:
            ValueError: the corner is not inside (0, fs / 2).
        """
        key = float(corner_hz)
        start, stop = max(0, int(start)), min(self.n_samples, int(stop))
        for a, b, y in self._causal.get(key, []):
            if a == start and b == stop:
                return y
        sos, _, _ = self._filter(key)
        y = sosfilt(sos, self.audio[..., start:stop])                  # float64 out: its one copy
        self._causal.setdefault(key, []).append((start, stop, y))
        return y

    def channels_zero_phase(self, corner_hz: float, start: int, stop: int) -> np.ndarray:
        """(C, stop - start) zero-phase high-pass of every channel over samples [start, stop), equal within rounding
        to `scipy.signal.sosfiltfilt` over the whole clip (see the module docstring); the raw samples (float64) for a
        corner outside (0, fs / 2). The result may be a view of a kept window: do not write to it."""
        n = self.n_samples
        start, stop = max(0, int(start)), min(n, int(stop))
        if not passes(corner_hz, self.sample_rate):
            return np.asarray(self.audio[..., start:stop], dtype=np.float64)
        windows = self._windows.setdefault(float(corner_hz), [])
        for a, b, y in windows:
            if a <= start and stop <= b:
                return y[..., start - a:stop - a]
        self.prepare_channels(corner_hz, [(start, stop)])
        a, b, y = windows[-1]
        return y[..., start - a:stop - a]

    def prepare_channels(self, corner_hz: float, intervals) -> None:
        """Filter the channels (zero phase) over the union of sample intervals [(start, stop), ...] at once:
        intervals closer than two settle paddings share one window (cheaper than filtering the gap's padding twice).
        """
        if not passes(corner_hz, self.sample_rate):
            return
        key = float(corner_hz)
        sos, zi, pad = self._filter(key)
        edge = _edge(sos)
        windows = self._windows.setdefault(key, [])
        n = self.n_samples
        merged: list[list[int]] = []
        for a, b in sorted((max(0, int(a)), min(n, int(b))) for a, b in intervals):
            if b <= a:
                continue
            if merged and a - merged[-1][1] < 2 * pad:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        backward_only: dict[int, list[tuple[int, int, np.ndarray]]] = {}   # by length: (a, b, forward [a, hi))
        for a, b in merged:
            lo, hi = max(0, a - pad), min(n, b + pad)      # at 0 or n the clip's own edge treatment applies
            run = self._causal_run_covering(key, a, hi, pad) if 0 < lo and hi < n else None
            if run is not None:                            # only the backward pass, over the settled forward pass
                s, forward = run
                backward_only.setdefault(hi - a, []).append((a, b, forward[..., a - s:hi - s]))
                continue
            if hi - lo > edge:
                y = _backward(sos, zi, _forward(sos, zi, np.asarray(self.audio[..., lo:hi], dtype=np.float64)))
                y = y[..., edge + a - lo:edge + b - lo]
            else:
                y = zero_phase(sos, np.asarray(self.audio[..., lo:hi], dtype=np.float64), zi)   # raises
            windows.append((a, b, y))
        for length, jobs in backward_only.items():        # windows of one length: one filter call for all
            stacked = np.stack([f for _, _, f in jobs])                             # (windows, C, length)
            y = _backward(sos, zi, stacked.reshape(-1, length)).reshape(stacked.shape)
            for (a, b, _), yw in zip(jobs, y):
                windows.append((a, b, yw[..., :b - a]))

    def _causal_run_covering(self, key: float, a: int, hi: int, settle: int):
        """(start, (C, L) run) of a kept causal run whose settled part covers [a, hi), or None."""
        for s, e, y in self._causal.get(key, []):
            if s + settle <= a and hi <= e:
                return s, y
        return None


__all__ = ["HighpassedClip", "highpass_sos", "passes", "settle_samples", "sosfilt", "zero_phase", "ORDER"]
