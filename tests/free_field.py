"""Synthetic array recordings for the audio tests: impact-like bursts from point sources, propagated to the 7
microphones in free field with exact fractional delays (FFT phase) and 1/(4 pi r) spreading."""
from __future__ import annotations

import numpy as np

from rig.mic_array import mic_positions_from_mapping

FS = 48000
"""Sample rate (Hz)."""
C = 343.0
"""Speed of sound (m/s)."""
MICS = mic_positions_from_mapping({"radius_m": 0.04, "centre_xy_m": (0.45, -0.35), "height_m": 0.04})
"""(7, 3) the array's microphone positions (m)."""
IMPACT_MODES_HZ = (2100, 3900, 6200, 8800)
"""The default burst's decaying modes (Hz)."""


def burst(n: int, rng, freqs=IMPACT_MODES_HZ, tau_s: float = 0.004) -> np.ndarray:
    """(n,) a broadband impact: a 0.3 ms raised-cosine pulse plus modes at `freqs` (Hz) decaying with time constant
    `tau_s` (s), each of random phase."""
    t = np.arange(n) / FS
    pulse = np.where(t < 3e-4, 0.5 - 0.5 * np.cos(2 * np.pi * t / 3e-4), 0.0)
    return 2.0 * pulse + 0.3 * sum(np.exp(-t / tau_s) * np.sin(2 * np.pi * f * t + rng.uniform(0, 6)) for f in freqs)


def free_field(events, n: int, rng, noise: float = 1e-4) -> np.ndarray:
    """(7, n) float32 recordings of `events`, each (source (3,) m, onset s, amplitude, mode frequencies Hz, decay
    time constant s): a `burst` emitted at the onset, plus white noise of standard deviation `noise`."""
    f = np.fft.rfftfreq(n, 1 / FS)
    out = np.zeros((7, n))
    for source_m, t0, amp, freqs, tau_s in events:
        s = np.zeros(n)
        i0 = int(t0 * FS)
        s[i0:] = amp * burst(n - i0, rng, freqs, tau_s)
        S = np.fft.rfft(s)
        dist = np.linalg.norm(MICS - np.asarray(source_m)[None], axis=1)
        for m in range(7):
            out[m] += np.fft.irfft(S * np.exp(-2j * np.pi * f * dist[m] / C), n=n) / (4 * np.pi * dist[m])
    return (out + rng.normal(0, noise, out.shape)).astype(np.float32)
