"""The timbre of an impact: its spectrum's shape and how fast each band dies away, which tell the table's top apart.

Why: how far the object slides and rolls after an impact depends on the table-top's friction and restitution, and
the localisation features (GCC-PHAT delays, PHAT-whitened, and levels) carry nothing of the surface. A struck plate
rings at modes set by its stiffness and density and decays at its damping, so the spectrum of the first tens of ms
after an impact, and its decay per band, differ between tops: on the realistic development set DC150 (four
materials drawn uniformly) a logistic regression on the loudest impact's numbers names the material 81 % of the time
(5-fold cross-validation over 149 drops; the most common material is 28 % of them).

For one impact at onset t (s) of a (7, N) clip: the channel mean (no high-pass: the plate's lowest modes lie at a few
hundred Hz) over an attack window [t, t + ATTACK_S) and a decay window [t + ATTACK_S, t + 2 ATTACK_S), each
Hann-windowed; the energy in each of N_BANDS bands, log-spaced from BANDS_HZ[0] to BANDS_HZ[-1]. Returned per impact
(2 N_BANDS,): the attack's band levels minus their mean over bands (the spectrum's shape, independent of how hard
the impact was and how far the microphones are), then each band's decay-window level minus its attack level (how
fast it rings down), all in dB / 10. NaN where a window runs past the clip or a band holds no energy.
"""
from __future__ import annotations

import numpy as np

N_BANDS = 12
BANDS_HZ = np.geomspace(150.0, 18000.0, N_BANDS + 1)
"""Band edges (Hz): 12 bands of about 0.58 octave each."""
ATTACK_S = 0.04
"""Length of the attack and of the decay window (s)."""
N_COLUMNS = 2 * N_BANDS


def impact_timbre(audio: np.ndarray, sample_rate: float, onsets_s: np.ndarray) -> np.ndarray:
    """(K, N_COLUMNS) timbre of the impacts at `onsets_s` (K,) (s from the clip's first sample) of a (7, N) clip
    (module docstring)."""
    x = np.asarray(audio, dtype=np.float64)
    x = x.mean(axis=0) if x.ndim == 2 else x
    on = np.asarray(onsets_s, dtype=float).reshape(-1)
    out = np.full((len(on), N_COLUMNS), np.nan)
    fs = float(sample_rate)
    w = round(ATTACK_S * fs)
    if w < 16 or len(on) == 0:
        return out
    freqs = np.fft.rfftfreq(w, 1.0 / fs)
    band = np.digitize(freqs, BANDS_HZ) - 1                   # -1 below the first edge, N_BANDS above the last
    inside = (band >= 0) & (band < N_BANDS)
    window = np.hanning(w)
    for k, t in enumerate(on):
        i0 = round(t * fs) if np.isfinite(t) else -1
        if i0 < 0 or i0 + 2 * w > len(x):
            continue
        segs = np.stack([x[i0:i0 + w], x[i0 + w:i0 + 2 * w]])
        power = np.abs(np.fft.rfft((segs - segs.mean(axis=1, keepdims=True)) * window, axis=1)) ** 2
        energy = np.stack([np.bincount(band[inside], p[inside], minlength=N_BANDS) for p in power])
        with np.errstate(divide="ignore"):
            level = np.where(energy > 0, 10.0 * np.log10(np.where(energy > 0, energy, 1.0)), np.nan)
        attack, decay = level
        if np.all(np.isfinite(attack)):
            out[k, :N_BANDS] = (attack - attack.mean()) / 10.0
        out[k, N_BANDS:] = (decay - attack) / 10.0
    return out


__all__ = ["ATTACK_S", "BANDS_HZ", "N_BANDS", "N_COLUMNS", "impact_timbre"]
