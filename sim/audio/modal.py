"""Modal impact sound: the contact-force pulse and the modal response of the struck surface and the object.

The radiated pressure at 1 m is p = h * f: `force_train` gives the force as impulse per sample f[n] (N·s, summing to
the impulse J) and `modal_response` gives h[n] (Pa at 1 m per N·s), a sum of exponentially decaying sines:

    h(t) = P sum_k w_k phi_k exp(-s_k t) sin(2 pi f_k t),   s_k = (alpha + beta (2 pi f_k)^2) / 2.

Table modes come from a simply supported rectangular plate, with phi_k = sin(m pi x / Lx) sin(n pi y / Ly) at the
contact point, so the table's spectrum depends on where it is struck. Weights w_k sum to 1 (object modes
`object_share`, surface modes the rest, split evenly among the table's modes or by the configured hard-surface
amplitudes). The scale P makes a reference hit (`reference_hit`: one pulse of the mid-range contact duration at the
reference mass, at a generic table point) peak at `pressure_pa_at_1m_per_Ns` Pa at 1 m per N·s.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from sim.audio.config import ImpactSoundConfig, TablePlateConfig

_RING_DB = 60.0  # modes are synthesised until they decayed by this much
_FADE_S = 0.005  # fade-out at the end of a capped response (s)
_MAX_MODE_FRACTION_OF_FS = 0.46  # modes above this fraction of the sampling rate are left out


def rayleigh_decay_per_s(freq_hz: np.ndarray, alpha_per_s: float, beta_s: float) -> np.ndarray:
    """Amplitude decay rate (1/s) of modes at `freq_hz` under Rayleigh damping: (alpha + beta w²) / 2."""
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    return 0.5 * (alpha_per_s + beta_s * w * w)


def plate_modes(table: TablePlateConfig) -> tuple[np.ndarray, np.ndarray]:
    """Modes of the simply supported table plate up to `max_frequency_hz`, lowest first, at most `max_modes`.

    Returns:
        freq_hz: (K,) mode frequencies (Hz).
        mn: (K, 2) int mode indices (m along x, n along y), both >= 1.
    """
    lx, ly = table.size_m
    h = table.thickness_m
    d = table.youngs_modulus_pa * h ** 3 / (12.0 * (1.0 - table.poisson_ratio ** 2))
    k = math.pi ** 2 * math.sqrt(d / (table.density_kg_m3 * h)) / (2.0 * math.pi)  # f = k ((m/Lx)^2 + (n/Ly)^2)
    m_max = max(1, int(math.floor(lx * math.sqrt(table.max_frequency_hz / k))))
    n_max = max(1, int(math.floor(ly * math.sqrt(table.max_frequency_hz / k))))
    m, n = np.meshgrid(np.arange(1, m_max + 1), np.arange(1, n_max + 1), indexing="ij")
    f = k * ((m / lx) ** 2 + (n / ly) ** 2)
    keep = f <= table.max_frequency_hz
    f, m, n = f[keep], m[keep], n[keep]
    order = np.lexsort((n, m, f))[: table.max_modes]
    return f[order], np.stack([m[order], n[order]], axis=1)


def _mode_lengths(decay_per_s: np.ndarray, fs: int, max_len: int) -> np.ndarray:
    ln = _RING_DB / 20.0 * math.log(10.0)
    with np.errstate(divide="ignore"):
        n = np.ceil(ln / np.maximum(decay_per_s, 1e-9) * fs)
    return np.minimum(n, max_len).astype(int)


def _mode_bank(freq_hz: np.ndarray, decay_per_s: np.ndarray, fs: int, length: int) -> np.ndarray:
    """(K, length) rows exp(-s_k t) sin(2 pi f_k t), each computed only until it decayed by _RING_DB."""
    bank = np.zeros((len(freq_hz), length))
    lens = _mode_lengths(decay_per_s, fs, length)
    for k in range(len(freq_hz)):
        t = np.arange(lens[k]) / fs
        bank[k, : lens[k]] = np.exp(-decay_per_s[k] * t) * np.sin(2.0 * np.pi * freq_hz[k] * t)
    return bank


def _response_length(decay_per_s: np.ndarray, fs: int, max_ring_s: float) -> int:
    cap = max(1, int(round(max_ring_s * fs)))
    if len(decay_per_s) == 0:
        return 1
    return int(max(1, min(cap, _mode_lengths(decay_per_s, fs, cap).max())))


def _weighted_sum(weights: np.ndarray, bank: np.ndarray) -> np.ndarray:
    """weights (K,) times bank (K, L) -> (L,), summed in a fixed order.

    A BLAS matrix product splits the sum differently with the number of threads, which changes the last bits and
    breaks seed reproducibility across machines; numpy's own einsum loop does not.
    """
    return np.einsum("k,kl->l", weights, bank, optimize=False)


@functools.lru_cache(maxsize=4)
def _table_bank(table: TablePlateConfig, fs: int, max_ring_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cached (freq_hz (K,), mn (K, 2), bank (K, L) float32) of the table plate at sampling rate fs."""
    f, mn = plate_modes(table)
    keep = f < _MAX_MODE_FRACTION_OF_FS * fs
    f, mn = f[keep], mn[keep]
    s = rayleigh_decay_per_s(f, table.damping_alpha_per_s, table.damping_beta_s)
    length = _response_length(s, fs, max_ring_s)
    bank = _mode_bank(f, s, fs, length).astype(np.float32)
    bank.setflags(write=False)
    return f, mn, bank


def table_mode_shapes(table: TablePlateConfig, mn: np.ndarray, position_xy_m: np.ndarray) -> np.ndarray:
    """(K,) plate mode shapes sin(m pi x/Lx) sin(n pi y/Ly) at a world (x, y), clamped onto the plate."""
    lx, ly = table.size_m
    x = float(np.clip(position_xy_m[0] - (table.centre_xy_m[0] - lx / 2.0), 0.0, lx))
    y = float(np.clip(position_xy_m[1] - (table.centre_xy_m[1] - ly / 2.0), 0.0, ly))
    return np.sin(mn[:, 0] * np.pi * x / lx) * np.sin(mn[:, 1] * np.pi * y / ly)


def object_modes(config: ImpactSoundConfig, mass_kg: float) -> tuple[np.ndarray, np.ndarray]:
    """The object's (freq_hz (M,), relative amplitude (M,)): the configured modes scaled by (m_ref/m)^(1/3)."""
    scale = (config.reference_mass_kg / mass_kg) ** (1.0 / 3.0)
    return (np.asarray(config.object_mode_frequencies_hz, dtype=float) * scale,
            np.asarray(config.object_mode_amplitudes, dtype=float))


def modal_response(surface: str, position_m: np.ndarray, mass_kg: float, config: ImpactSoundConfig,
                   fs: int) -> np.ndarray:
    """Pressure at 1 m per unit impulse, h (L,) in Pa/(N·s), for a hit at `position_m` on `surface`.

    'table' uses the plate modes weighted by their shapes at the contact point; 'floor' and 'robot' use the generic
    hard-surface modes. The object's own modes are added in every case. The scale makes the reference hit
    (`reference_hit`) on the table, or on a hard surface, peak at `pressure_pa_at_1m_per_Ns` Pa per N·s.
    """
    return _calibration(config, fs, surface == "table") * _shape_response(surface, position_m, mass_kg, config, fs)


def reference_hit(config: ImpactSoundConfig) -> tuple[np.ndarray, float]:
    """The calibration hit: world (x, y, 0) at 30 % / 40 % of the table's size from its (-x, -y) corner, and the
    contact duration in the middle of `contact_duration_range_s`, with the reference mass (one hit, no burst)."""
    t = config.table
    corner = np.asarray(t.centre_xy_m) - np.asarray(t.size_m) / 2.0
    xy = corner + np.array([0.3, 0.4]) * np.asarray(t.size_m)
    return np.array([xy[0], xy[1], 0.0]), 0.5 * sum(config.contact_duration_range_s)


@functools.lru_cache(maxsize=8)
def _calibration(config: ImpactSoundConfig, fs: int, table: bool) -> float:
    """Scale of the table's (or the hard surfaces') responses: the reference hit peaks at P per N·s."""
    position, duration = reference_hit(config)
    h = _shape_response("table" if table else "floor", position, config.reference_mass_kg, config, fs)
    q = force_train(np.zeros(1), np.ones(1), np.array([duration]), fs, config.contact_pulse)
    peak = float(np.max(np.abs(np.convolve(h[: int(0.05 * fs)], q))))
    return config.pressure_pa_at_1m_per_Ns / peak if peak > 0 else 0.0


def _shape_response(surface: str, position_m: np.ndarray, mass_kg: float, config: ImpactSoundConfig,
                    fs: int) -> np.ndarray:
    f_obj, a_obj = object_modes(config, mass_kg)
    s_obj = rayleigh_decay_per_s(f_obj, config.object_damping_alpha_per_s, config.object_damping_beta_s)
    surface_share = 1.0 - config.object_share
    if surface == "table":
        f_tab, mn, bank = _table_bank(config.table, fs, config.max_ring_s)
        length = bank.shape[1]
        w = np.full(len(f_tab), surface_share / max(len(f_tab), 1))
        w *= table_mode_shapes(config.table, mn, np.asarray(position_m, dtype=float)[:2])
        h = _weighted_sum(w.astype(np.float32), bank).astype(float)
    else:
        f_s = np.asarray(config.hard_surface_mode_frequencies_hz, dtype=float)
        a_s = np.asarray(config.hard_surface_mode_amplitudes, dtype=float)
        s_s = rayleigh_decay_per_s(f_s, config.hard_surface_damping_alpha_per_s, config.hard_surface_damping_beta_s)
        keep = f_s < _MAX_MODE_FRACTION_OF_FS * fs
        length = _response_length(s_s[keep], fs, config.max_ring_s)
        total = a_s.sum()
        w = surface_share * a_s[keep] / total if total > 0 else np.zeros(int(keep.sum()))
        h = _weighted_sum(w, _mode_bank(f_s[keep], s_s[keep], fs, length))
    keep = f_obj < _MAX_MODE_FRACTION_OF_FS * fs
    total = a_obj.sum()
    if keep.any() and total > 0 and config.object_share > 0:
        n_obj = min(length, _response_length(s_obj[keep], fs, config.max_ring_s))
        w_obj = config.object_share * a_obj[keep] / total
        h[:n_obj] += _weighted_sum(w_obj, _mode_bank(f_obj[keep], s_obj[keep], fs, n_obj))
    n_fade = min(len(h), int(round(_FADE_S * fs)))
    if len(h) >= int(round(config.max_ring_s * fs)) and n_fade > 1:
        h[-n_fade:] *= 0.5 * (1.0 + np.cos(np.linspace(0.0, np.pi, n_fade)))
    return h


def _pulse_cdf(u: np.ndarray, shape: str) -> np.ndarray:
    """Cumulative area of the unit-area pulse at normalised time u in [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    if shape == "half_sine":
        return 0.5 * (1.0 - np.cos(np.pi * u))
    return u - np.sin(2.0 * np.pi * u) / (2.0 * np.pi)  # raised cosine 1 - cos(2 pi u)


def force_train(offsets_s: np.ndarray, impulses_Ns: np.ndarray, durations_s: np.ndarray, fs: int,
                shape: str = "half_sine") -> np.ndarray:
    """Impulse per sample f[n] (N·s) of a train of force pulses; sample n covers [(n - 1/2)/fs, (n + 1/2)/fs).

    Args:
        offsets_s: (H,) start of each pulse after sample 0's centre (s, >= 0).
        impulses_Ns: (H,) area of each pulse (N·s).
        durations_s: (H,) duration of each pulse (s, > 0).
        shape: 'half_sine' or 'raised_cosine'.

    Returns:
        (L,) float64 whose sum equals impulses_Ns.sum().
    """
    offsets_s, impulses_Ns, durations_s = (np.asarray(a, dtype=float) for a in (offsets_s, impulses_Ns, durations_s))
    end = float(np.max(offsets_s + durations_s)) if len(offsets_s) else 0.0
    n = int(math.ceil(end * fs + 0.5)) + 1
    edges = (np.arange(n + 1) - 0.5) / fs
    out = np.zeros(n)
    for t0, j, tau in zip(offsets_s, impulses_Ns, durations_s):
        out += j * np.diff(_pulse_cdf((edges - t0) / tau, shape))
    return out


def draw_hits(impulse_Ns: float, approach_speed_mps: float, mass_kg: float, config: ImpactSoundConfig,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split one logged impact into the hits that make its sound.

    With probability `micro_collision_probability` the impact is a burst of 2..`micro_collision_max_hits` corner/edge
    hits within `micro_collision_spread_s` (the first at 0), the impulse split by a flat Dirichlet draw; otherwise one
    hit. Each hit lasts U(contact_duration_range_s) (m/m_ref)^(2/5) (v/v_ref)^(-1/5) (Hertz). The number of random
    draws does not depend on the impulse, so the sound scales linearly with it.

    Returns:
        offsets_s (H,), impulses_Ns (H,), durations_s (H,).
    """
    burst = rng.random() < config.micro_collision_probability
    n_hits = int(rng.integers(2, config.micro_collision_max_hits + 1)) if burst else 1
    offsets = np.sort(rng.uniform(0.0, config.micro_collision_spread_s, n_hits))
    offsets -= offsets[0]
    fractions = rng.dirichlet(np.ones(n_hits)) if n_hits > 1 else np.ones(1)
    lo, hi = config.contact_duration_range_s
    speed = max(approach_speed_mps, 1e-3)
    hertz = (mass_kg / config.reference_mass_kg) ** 0.4 * (speed / config.reference_speed_mps) ** -0.2
    durations = rng.uniform(lo, hi, n_hits) * hertz
    return offsets, impulse_Ns * fractions, durations
