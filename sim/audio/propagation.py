"""Free-field propagation from a point source to the microphones, plus the table top's reflection.

Each source reaches each microphone along two paths: the direct one (delay r/c, gain 1/r) and its image mirrored
through the table plane z = 0 (delay r'/c, gain R/r'), the latter only when source and microphone lie above the table
top and the reflection point falls on the table's outline. A source on the table (z = 0) coincides with its image:
the two add within a sample (+6 dB for R = 1), as they do for a real source on a table. Occlusion is not modelled
(a source on the floor reaches the microphones directly, through the table).

Delays are applied in the frequency domain (an exact phase shift of the zero-padded signal, i.e. band-limited
interpolation), accurate to far below a sample; the spectrum is tapered to zero between 20 and 22.5 kHz at 48 kHz
(0.42-0.47 fs: the microphones' band) so that fractional shifts do not ring.
"""
from __future__ import annotations

import numpy as np
from scipy import fft as sfft

from sim.audio.config import TablePlateConfig

MIN_DISTANCE_M = 0.01  # 1/r is capped at this distance
SURFACE_TOLERANCE_M = 0.005  # contact points this far below the table top (penetration) still count as on it
PAD = 64  # samples of zero padding on each side of a shifted signal
_TAPER_START, _TAPER_END = 0.42, 0.47  # band edge of the anti-ringing taper, as fractions of fs


def table_image_paths(source_m: np.ndarray, mics_m: np.ndarray, table: TablePlateConfig,
                      speed_of_sound_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Delays (s) and gains (1/m) of the direct path (last index 0) and the table-image path (last index 1).

    Args:
        source_m: (3,) or (R, 3) source positions (world, m).
        mics_m: (M, 3) microphone positions (world, m).

    Returns:
        delays_s, gains: (M, 2) for one source, (R, M, 2) for R sources.
    """
    src = np.asarray(source_m, dtype=float)
    single = src.ndim == 1
    src = src.reshape(-1, 1, 3)  # (R, 1, 3)
    mics = np.asarray(mics_m, dtype=float)[None]  # (1, M, 3)
    d_direct = np.linalg.norm(mics - src, axis=2)  # (R, M)
    image = src * np.array([1.0, 1.0, -1.0])  # for z in (-tolerance, 0) the image lies just above, as it should
    d_image = np.linalg.norm(mics - image, axis=2)
    zs = np.maximum(src[..., 2], 0.0)  # (R, 1)
    zm = np.maximum(mics[..., 2], 0.0)  # (1, M)
    total = zs + zm
    u = np.divide(zs, total, out=np.zeros(np.broadcast_shapes(zs.shape, zm.shape)), where=total > 0)
    hit_xy = src[..., :2] + u[..., None] * (mics[..., :2] - src[..., :2])  # (R, M, 2)
    lx, ly = table.size_m
    cx, cy = table.centre_xy_m
    on_table = (np.abs(hit_xy[..., 0] - cx) <= lx / 2) & (np.abs(hit_xy[..., 1] - cy) <= ly / 2)
    valid = on_table & (src[..., 2] >= -SURFACE_TOLERANCE_M) & (mics[..., 2] >= 0.0)
    delays = np.stack([d_direct, d_image], axis=2) / speed_of_sound_mps
    gains = np.stack([1.0 / np.maximum(d_direct, MIN_DISTANCE_M),
                      np.where(valid, table.reflection_coefficient / np.maximum(d_image, MIN_DISTANCE_M), 0.0)],
                     axis=2)
    return (delays[0], gains[0]) if single else (delays, gains)


def phase_ramp(delays_samples: np.ndarray, n_fft: int, n_bins: int, first_bin: int = 0) -> np.ndarray:
    """(..., n_bins) exp(-2j pi k d / n_fft) for k = first_bin .. first_bin + n_bins - 1: the spectrum of a delay by
    d samples. Built by a running product (7x faster than exp; phase error ~1e-12 rad over 1e5 bins)."""
    d = np.asarray(delays_samples, dtype=float)
    out = np.empty(d.shape + (n_bins,), dtype=complex)
    out[..., 0] = np.exp(-2j * np.pi * first_bin * d / n_fft)
    out[..., 1:] = np.exp(-2j * np.pi * d / n_fft)[..., None]
    np.cumprod(out, axis=-1, out=out)
    return out


def band_taper(n_fft: int) -> np.ndarray:
    """(n_fft // 2 + 1,) gains of the anti-ringing taper over the rfft bins: 1, a raised-cosine roll-off, then 0."""
    f = np.arange(n_fft // 2 + 1) / n_fft
    x = np.clip((f - _TAPER_START) / (_TAPER_END - _TAPER_START), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * x))


def render_batch(out: np.ndarray, signals: np.ndarray, starts: np.ndarray, delays_s: np.ndarray,
                 gains: np.ndarray, fs: int) -> None:
    """Add R source signals, each delayed and scaled along P paths per channel, into `out` (in place).

    Channel m receives sum_p gains[r, m, p] * signals[r](t - starts[r]/fs - delays_s[r, m, p]) for each r. Parts
    falling outside `out` are dropped.

    Args:
        out: (M, N) float buffer.
        signals: (R, L) source signals.
        starts: (R,) sample index of `out` at which each signal's sample 0 is emitted (may be fractional).
        delays_s: (R, M, P) propagation delays (s).
        gains: (R, M, P) path gains.
        fs: sampling rate (Hz).
    """
    signals = np.atleast_2d(np.asarray(signals, dtype=float))
    n_src, length = signals.shape
    starts = np.asarray(starts, dtype=float).reshape(n_src)
    total = starts[:, None, None] + np.asarray(delays_s, dtype=float) * fs  # (R, M, P) samples
    used = np.where(gains != 0.0, total, np.inf)
    first = np.min(used.reshape(n_src, -1), axis=1)
    live = np.isfinite(first)
    if not live.any():
        return
    base = np.floor(np.where(live, first, 0.0)).astype(np.int64) - PAD
    rel = total - base[:, None, None]
    rel = np.where(gains != 0.0, rel, 0.0)
    n_fft = sfft.next_fast_len(int(length + np.ceil(rel.max()) + PAD + 1), real=True)
    spec = sfft.rfft(signals, n=n_fft, axis=1) * band_taper(n_fft)  # (R, F)
    n_bins = n_fft // 2 + 1
    if np.allclose(rel, rel[..., :1], rtol=0.0, atol=1e-9):  # the paths coincide (a source on the table)
        response = gains.sum(axis=2)[..., None] * phase_ramp(rel[..., 0], n_fft, n_bins)
    else:
        response = np.einsum("rmp,rmpf->rmf", gains, phase_ramp(rel, n_fft, n_bins))
    blocks = sfft.irfft(spec[:, None, :] * response, n=n_fft, axis=2)  # (R, M, n_fft)
    n_out = out.shape[1]
    for r in np.flatnonzero(live):
        lo, hi = base[r], base[r] + n_fft
        a, b = max(lo, 0), min(hi, n_out)
        if a < b:
            out[:, a:b] += blocks[r, :, a - lo: b - lo]
