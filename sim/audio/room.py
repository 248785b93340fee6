"""Room reverberation: image sources from pyroomacoustics' ShoeBox, plus a statistical late tail.

For each contact point the room's reflections (every image source of order 1..N, the direct path excluded, since
`propagation` renders it) are summed into a reflections-only room impulse response (RIR) per microphone. The
image positions, visibility and wall attenuations come from pyroomacoustics' image-source model; the RIR is built
here with a 32-tap Hann-windowed-sinc fractional delay per image, amplitude attenuation / distance (the convention of
pyroomacoustics, whose direct path has gain 1/r like ours), and index 0 at zero propagation time: there is no
fixed filter latency to undo (pyroomacoustics' own `compute_rir` would delay everything by 40 samples).

The image order N is capped for speed. Every image of order > N lies farther than D_c (the smallest distance an
order-(N+1) image can have: per axis with k reflections, at least (k - 1) room lengths away), so the RIR is complete up
to t_c = D_c / c (42 ms for order 8 in a 6 x 5 x 3 m room). With `late_tail`, the images are faded out over the last
10 ms before t_c and a diffuse noise tail (spatially coherent across the array like a diffuse field) decaying at the
nominal RT60 takes over, its level matched to the image sources' energy in the window before the fade. RIRs are
cached per cell of `rir_cell_m` (computed at the cell centre); the tail is one per drop.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pyroomacoustics as pra

from sim.audio.config import RoomConfig
from sim.audio.noise import diffuse_noise

_HALF_TAPS = 16  # the fractional-delay kernel spans 2 * _HALF_TAPS samples
_FADE_S = 0.010  # crossfade from image sources to the tail (s)
_MATCH_S = 0.020  # window before the crossfade where the tail's level is matched (s)
_TAIL_DB = 60.0  # the tail runs until it decayed by this much from t = 0
_WALL_MARGIN_M = 0.005  # sources are kept this far inside the walls


@dataclass(frozen=True)
class RoomDraw:
    """The room of one drop (after any randomisation).

    Attributes:
        size_m: (3,) shoebox size (m).
        world_origin_in_room_m: (3,) room coordinates of the world origin (m).
        rt60_s: nominal reverberation time (s).
        absorption: energy absorption of every wall (from Sabine's formula).
        image_order: image-source order used.
        complete_s: time up to which the image sources are complete (s); inf when the order is not capped.
    """

    size_m: tuple
    world_origin_in_room_m: tuple
    rt60_s: float
    absorption: float
    image_order: int
    complete_s: float


def complete_distance_m(size_m, order: int) -> float:
    """Smallest distance from a microphone to any image of order > `order` in a shoebox of `size_m` (m)."""
    best = math.inf
    n = order + 1
    for kx in range(n + 1):
        for ky in range(n + 1 - kx):
            kz = n - kx - ky
            d = math.sqrt(sum((max(k - 1, 0) * s) ** 2 for k, s in zip((kx, ky, kz), size_m)))
            best = min(best, d)
    return best


def _sabine(rt60_s: float, size_m, c: float) -> tuple[float, int]:
    size = np.asarray(size_m, dtype=float)
    volume = float(np.prod(size))
    surface = 2.0 * sum(a * b for a, b in itertools.combinations(size, 2))
    absorption = min(24.0 * math.log(10.0) * volume / (c * surface * rt60_s), 0.99)
    radii = [a * b / math.hypot(a, b) for a, b in itertools.combinations(size, 2)]
    return absorption, int(math.ceil(c * rt60_s / min(radii) - 1))


def draw_room(config: RoomConfig, mics_world_m: np.ndarray, speed_of_sound_mps: float,
              rng: np.random.Generator) -> RoomDraw:
    """The room of one drop: the configured one, or a random one when `config.randomize`.

    Randomisation draws RT60 ~ U(rt60_range_s), each size scaled by U(1 - j, 1 + j), and the origin moved by
    U(-o, o) in x and y, then keeps the microphones at least 0.1 m inside the walls.

    Raises:
        ValueError: the microphones do not fit inside the room.
    """
    size = np.asarray(config.size_m, dtype=float)
    origin = np.asarray(config.world_origin_in_room_m, dtype=float)
    rt60 = config.rt60_s
    if config.randomize:
        rt60 = float(rng.uniform(*config.rt60_range_s))
        j = config.size_jitter_fraction
        size = size * rng.uniform(1.0 - j, 1.0 + j, 3)
        # Scale and jitter the table's place in x and y only: the floor stays table.height_m below the table top.
        origin = origin.copy()
        origin[:2] = origin[:2] * size[:2] / np.asarray(config.size_m)[:2] + rng.uniform(-1, 1, 2) * config.origin_jitter_m
    mics_room = np.asarray(mics_world_m, dtype=float) + origin
    margin = 0.1
    lo = margin - mics_room.min(axis=0)
    hi = size - margin - mics_room.max(axis=0)
    if np.any(lo > hi):
        raise ValueError(f"the microphones do not fit in a room of size {size.round(3).tolist()} m")
    if config.randomize:
        origin = origin + np.clip(0.0, lo, hi)
    elif np.any(lo > 0) or np.any(hi < 0):
        raise ValueError(f"microphones at room coordinates {mics_room.round(3).tolist()} lie outside (or within "
                         f"{margin} m of the walls of) the {size.tolist()} m room; move room.world_origin_in_room_m")
    absorption, order = _sabine(rt60, size, speed_of_sound_mps)
    used = min(order, config.max_image_order)
    complete = complete_distance_m(size, used) / speed_of_sound_mps if used < order else math.inf
    return RoomDraw(tuple(size.tolist()), tuple(origin.tolist()), rt60, absorption, used, complete)


_LUT_STEPS = 1024  # fractional delays are rounded to 1/1024 sample (10 ns) for the kernel lookup
_TAPS = np.arange(-_HALF_TAPS + 1, _HALF_TAPS + 1)
_X = _TAPS[None, :] - (np.arange(_LUT_STEPS + 1) / _LUT_STEPS)[:, None]
_KERNELS = np.sinc(_X) * 0.5 * (1.0 + np.cos(np.pi * _X / _HALF_TAPS))  # (steps + 1, 2H) Hann-windowed sinc


def _fractional_kernel(frac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tap offsets (2H,) and Hann-windowed sinc weights (..., 2H) for fractional delays `frac` in [0, 1)."""
    return _TAPS, _KERNELS[np.rint(np.asarray(frac) * _LUT_STEPS).astype(np.int64)]


class RoomReverb:
    """Reflections-only room responses of one drop, cached per spatial cell.

    Args:
        config: room settings.
        mics_world_m: (7, 3) microphone positions (world, m).
        fs: sampling rate (Hz).
        speed_of_sound_mps: c (m/s).
        rng: draws the room (when randomised), the image jitter and the tail noise.
    """

    def __init__(self, config: RoomConfig, mics_world_m: np.ndarray, fs: int, speed_of_sound_mps: float,
                 rng: np.random.Generator):
        self.config = config
        self.fs = int(fs)
        self.c = float(speed_of_sound_mps)
        self.mics_world_m = np.asarray(mics_world_m, dtype=float)
        self.draw = draw_room(config, self.mics_world_m, self.c, rng)
        self._rng = rng
        self._origin = np.asarray(self.draw.world_origin_in_room_m)
        self._size = np.asarray(self.draw.size_m)
        self._mics_room = self.mics_world_m + self._origin
        self._cache: dict[tuple, np.ndarray] = {}
        self._tail: tuple[int, np.ndarray] | None = None
        self.has_tail = bool(config.late_tail and math.isfinite(self.draw.complete_s))

    # --- early part ---------------------------------------------------------------------------------------------
    def cell_of(self, position_m: np.ndarray) -> tuple:
        """The cache cell (integer triple) of a world position."""
        return tuple(np.floor(np.asarray(position_m, dtype=float) / self.config.rir_cell_m).astype(int).tolist())

    def early_rir(self, position_m: np.ndarray) -> np.ndarray:
        """(7, Le) reflections-only RIR for a source in the cell of world `position_m`; index 0 is zero delay."""
        key = self.cell_of(position_m)
        rir = self._cache.get(key)
        if rir is None:
            centre = (np.asarray(key, dtype=float) + 0.5) * self.config.rir_cell_m
            rir = self._compute(centre)
            self._cache[key] = rir
            if self.has_tail and self._tail is None:
                self._tail = self._make_tail(rir)
        return rir

    @property
    def n_cached(self) -> int:
        """How many RIRs were computed."""
        return len(self._cache)

    def _images(self, source_world_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        src = np.clip(np.asarray(source_world_m, dtype=float) + self._origin, _WALL_MARGIN_M,
                      self._size - _WALL_MARGIN_M)
        room = pra.ShoeBox(self._size.tolist(), fs=self.fs, materials=pra.Material(self.draw.absorption),
                           max_order=self.draw.image_order, air_absorption=False, ray_tracing=False)
        room.add_source(src.tolist())
        room.add_microphone_array(self._mics_room.T.copy())
        room.image_source_model()
        source = room.sources[0]
        reflected = source.orders >= 1
        images = source.images[:, reflected].astype(float)
        visible = room.visibility[0][:, reflected].astype(bool)  # (7, n)
        damping = np.asarray(source.damping, dtype=float).reshape(-1, source.images.shape[1])[0, reflected]
        if self.config.image_jitter_m > 0:
            images = images + self._rng.uniform(-self.config.image_jitter_m, self.config.image_jitter_m,
                                                images.shape)
        return images, visible, damping

    def _compute(self, source_world_m: np.ndarray) -> np.ndarray:
        images, visible, damping = self._images(source_world_m)
        dist = np.linalg.norm(images.T[None, :, :] - self._mics_room[:, None, :], axis=2)  # (7, n)
        delay = dist / self.c * self.fs
        amp = np.where(visible, damping[None, :] / np.maximum(dist, 1e-3), 0.0)
        if self.has_tail:
            t_end = self.draw.complete_s * self.fs
            t_fade = t_end - _FADE_S * self.fs
            u = np.clip((delay - t_fade) / (t_end - t_fade), 0.0, 1.0)
            amp = amp * 0.5 * (1.0 + np.cos(np.pi * u))
        keep = amp != 0.0
        if not keep.any():
            return np.zeros((len(self._mics_room), 1))
        mic_idx = np.nonzero(keep)[0]
        d, a = delay[keep], amp[keep]
        whole = np.floor(d).astype(np.int64)
        taps, weights = _fractional_kernel(d - whole)
        length = int(whole.max()) + _HALF_TAPS + 1
        index = (whole[:, None] + taps[None, :]).clip(0, length - 1) + (mic_idx * length)[:, None]
        rir = np.bincount(index.ravel(), weights=(weights * a[:, None]).ravel(),
                          minlength=len(self._mics_room) * length)
        return rir.reshape(len(self._mics_room), length)

    # --- late tail ----------------------------------------------------------------------------------------------
    def _make_tail(self, reference_rir: np.ndarray) -> tuple[int, np.ndarray]:
        fs, rt60 = self.fs, self.draw.rt60_s
        t_end = self.draw.complete_s
        t_fade = t_end - _FADE_S
        t0 = max(t_fade - _MATCH_S, 0.0)
        a, b = int(t0 * fs), min(int(t_fade * fs), reference_rir.shape[1])
        rate = 3.0 * math.log(10.0) / rt60  # amplitude decay exp(-rate t) reaches -60 dB at RT60
        seg = reference_rir[:, a:b] if b > a else np.zeros((reference_rir.shape[0], 0))
        t = np.arange(a, max(a, b)) / fs
        model = np.exp(-2.0 * rate * t)
        energy = float(np.mean(np.square(seg))) if seg.size else 0.0
        level = math.sqrt(energy / float(np.mean(model))) if energy > 0 and len(model) else 0.0
        start = int(math.floor(t_fade * fs))
        stop = int(math.ceil(rt60 * _TAIL_DB / 60.0 * fs))
        n = max(stop - start, 1)
        t = (start + np.arange(n)) / fs
        u = np.clip((t - t_fade) / (t_end - t_fade), 0.0, 1.0)
        envelope = level * np.exp(-rate * t) * 0.5 * (1.0 - np.cos(np.pi * u))
        noise = diffuse_noise(self.mics_world_m, n, fs, self.c, self._rng, slope_db_per_octave=0.0,
                              band_hz=(20.0, 0.45 * fs))
        return start, noise * envelope[None, :]

    def tail(self) -> tuple[int, np.ndarray] | None:
        """(start sample, (7, Lt) tail) of the late reverberation, in the same units as `early_rir`, or None."""
        return self._tail
