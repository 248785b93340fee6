"""Classical acoustic localisation of impacts: onsets, GCC-PHAT pair delays, plane-wave bearings (B6's audio part).

Pipeline for one (7, N) full-scale clip at 48 kHz (an `Observation`'s audio):

1. **Impacts and onsets** (`detect_onsets`): `perception.audio.features.detect_bounce_peaks` finds the impact peaks of
   the high-passed 2 ms RMS envelope (the paper's bounce peaks). Each peak is refined to an onset on a finer envelope:
   the channel sum of the squared, high-passed (4th-order Butterworth at `highpass_hz`, zero phase) signals, smoothed
   over `onset_env_s`; the onset is the first sample after the last one below `onset_fraction` of the envelope's
   maximum within (peak - `search_back_s`, peak + `search_ahead_s`). Peaks that refine to the same onset count once.
   Leading peaks that are the gripper's release click, not an impact, are dropped first
   (`reject_release_click`, `perception.audio.release_click`).
2. **Pair delays** (`pair_delays`): in a `window_s` window starting `pre_onset_s` before each onset (a few ms: the
   direct sound and the table-top reflection, which arrives within a sample for a source on the table, before the
   room's first reflections), GCC-PHAT over the 21 microphone pairs (i < j): the cross-power spectrum
   X_i conj(X_j), PHAT-weighted (divided by its magnitude) and band-limited to `band_hz`, zero-padded `upsample`-fold
   before the inverse FFT (band-limited interpolation), the peak searched within +-`max_lag_s`, refined to a
   sub-sample lag by parabolic interpolation through the peak and its two neighbours. The lag tau_ij = t_i - t_j is
   the arrival time at microphone i minus that at microphone j (positive: the sound reached j first). The peak height
   (1 for a perfectly coherent pair) is the pair's strength.
3. **Bearing** (`plane_wave_bearing`): for a far-field plane wave from the horizontal direction u (unit, from the
   array towards the source) the arrival time at microphone m is t0 - p_m . u / c, so tau_ij = -(p_i - p_j) . s with
   the horizontal slowness s = u / c. A weighted least-squares fit of s to the 21 delays (weights: pair strengths) over
   the microphones' world xy (the seven microphones lie in one horizontal plane, so only the horizontal slowness is
   observable) gives the azimuth atan2(s_y, s_x) in the world frame (rad, counter-clockwise from +x), the apparent
   speed 1 / |s| (about c for a source near the array's plane) and the rms delay residual (s).

`localise_impacts` runs steps 1 and 2 and returns an `ImpactSet` that depends on the audio only (no calibration), so
it can be cached per drop; `ImpactSet.bearings(mic_positions_m)` then applies step 3 with a calibration's microphone
positions. Times are seconds from the clip's first sample (the recording is not synchronised with the cameras).

Cost (a few ms per clip; the features equal those of the whole-clip computation within rounding, onsets exactly):
the seven channels are high-passed only in windows around the bounce peaks (`perception.audio.highpass`; inside the GCC
crop of `perception.audio.gcc`, when the two share a `HighpassedClip`, only the backward pass runs); the channel
sum of the high-passed signals for the direct and reverberant energies is seven times the high-passed channel mean
(the filter is linear), which the peak picker has filtered already; the GCC-PHAT of all impacts runs as one batch,
its upsampled correlation evaluated at the searched lags only.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from perception.audio.features import PeakPickerConfig
from perception.audio.gcc import inverse_dft_at_lags
from perception.audio.highpass import HighpassedClip
from perception.audio.release_click import impact_peaks
from perception.errors import PerceptionError

N_MICS = 7
PAIRS: tuple[tuple[int, int], ...] = tuple(combinations(range(N_MICS), 2))   # 21 pairs (i, j), i < j
_I_IDX = np.array([p[0] for p in PAIRS])
_J_IDX = np.array([p[1] for p in PAIRS])
SPEED_OF_SOUND_MPS = 343.0


class LocalisationError(PerceptionError, ValueError):
    """Audio or microphone geometry given to the localiser has the wrong shape or values."""


@dataclass(frozen=True)
class LocaliserConfig:
    """Settings of onset detection and GCC-PHAT (see the module docstring). Times in s, frequencies in Hz.

    Attributes:
        highpass_hz: high-pass corner for the onset envelope and the GCC input.
        onset_env_s: smoothing of the fine onset envelope.
        onset_fraction: onset threshold as a fraction of the envelope maximum near the peak (0.1 = -10 dB).
        search_back_s, search_ahead_s: the search window around each bounce peak.
        pre_onset_s: the GCC window starts this long before the onset.
        window_s: GCC window length.
        band_hz: (low, high) band of the PHAT-weighted cross spectrum.
        upsample: zero-padding factor of the inverse FFT (interpolation before the parabolic peak refinement).
        max_lag_s: largest |lag| searched; at least the array's aperture over c (0.08 m / 343 m/s = 233 us).
        max_impacts: impacts kept per clip (the first ones; a drop has about 5-15 peaks).
        peak_picker: settings of `detect_bounce_peaks`.
        reject_release_click: drop the gripper's release click from the leading peaks
            (`perception.audio.release_click`). A stored configuration without the key predates the rule: False.
    """

    highpass_hz: float = 1000.0
    onset_env_s: float = 0.00025
    onset_fraction: float = 0.1
    search_back_s: float = 0.015
    search_ahead_s: float = 0.003
    pre_onset_s: float = 0.001
    window_s: float = 0.003
    band_hz: tuple[float, float] = (1000.0, 16000.0)
    upsample: int = 4
    max_lag_s: float = 0.0003
    max_impacts: int = 24
    peak_picker: PeakPickerConfig = PeakPickerConfig()
    reject_release_click: bool = True

    def __post_init__(self) -> None:
        for name in ("highpass_hz", "onset_env_s", "window_s", "max_lag_s", "search_back_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise LocalisationError(f"{name} must be a positive number, got {v!r}")
        if not 0.0 < self.onset_fraction < 1.0:
            raise LocalisationError(f"onset_fraction must lie in (0, 1), got {self.onset_fraction!r}")
        lo, hi = self.band_hz
        if not 0.0 <= lo < hi:
            raise LocalisationError(f"band_hz must be (low, high) with 0 <= low < high, got {self.band_hz!r}")
        if not (isinstance(self.upsample, int) and 1 <= self.upsample <= 32):
            raise LocalisationError(f"upsample must be an integer in 1..32, got {self.upsample!r}")
        if not (isinstance(self.max_impacts, int) and self.max_impacts >= 1):
            raise LocalisationError(f"max_impacts must be a positive integer, got {self.max_impacts!r}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["band_hz"] = list(self.band_hz)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "LocaliserConfig":
        data = dict(data)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise LocalisationError(f"localiser config: unknown key {unknown[0]!r}; valid keys are "
                                    f"{', '.join(sorted(names))}")
        if "peak_picker" in data and isinstance(data["peak_picker"], dict):
            data["peak_picker"] = PeakPickerConfig(**data["peak_picker"])
        if "band_hz" in data:
            data["band_hz"] = tuple(float(v) for v in data["band_hz"])
        data.setdefault("reject_release_click", False)     # saved before the rule existed
        return cls(**data)


def _check_shape(audio: np.ndarray) -> np.ndarray:
    x = np.asarray(audio)
    if x.ndim != 2 or x.shape[0] != N_MICS or x.shape[1] < 64:
        raise LocalisationError(f"audio must be ({N_MICS}, samples) with at least 64 samples, got {np.shape(audio)}")
    return x


def _check_finite(clip: HighpassedClip) -> None:
    # A NaN or infinite sample makes the channel mean non-finite; only a finite mean that overflowed (samples near
    # 1e308) needs the sample-by-sample look.
    if not np.all(np.isfinite(clip.mono)) and not np.all(np.isfinite(clip.audio)):
        raise LocalisationError("audio holds NaN or infinite samples")


@dataclass(frozen=True)
class Onsets:
    """Impact onsets of one clip.

    Attributes:
        times_s: (K,) onset times from the clip's first sample (s), ascending.
        peak_times_s: (K,) the bounce peak each onset belongs to (s).
        levels_db: (K,) the peak's envelope level above the clip's noise floor (dB).
    """

    times_s: np.ndarray
    peak_times_s: np.ndarray
    levels_db: np.ndarray


def detect_onsets(audio: np.ndarray, sample_rate: int, config: LocaliserConfig | None = None,
                  filtered: np.ndarray | None = None, clip: HighpassedClip | None = None) -> Onsets:
    """The impact onsets of a (7, N) clip (see the module docstring, step 1).

    Args:
        audio: (7, N) full-scale samples.
        sample_rate: Hz.
        config: localiser settings.
        filtered: the whole clip already high-passed at `config.highpass_hz`, or None (then only windows around the
            bounce peaks are filtered).
        clip: the clip's `HighpassedClip` (shares its filtered signals with other features), or None.
    """
    cfg = config or LocaliserConfig()
    x = _check_shape(audio)
    clip = clip if clip is not None else HighpassedClip(x, float(sample_rate))
    _check_finite(clip)
    return _detect_onsets(clip, cfg, filtered)


def _envelope_window(cfg: LocaliserConfig, fs: float) -> int:
    return max(1, int(round(cfg.onset_env_s * fs)))


def _search_windows(peak_times_s: np.ndarray, n: int, cfg: LocaliserConfig, fs: float) -> list[tuple[int, int]]:
    """(lo, hi) sample range searched for each bounce peak's onset."""
    back, ahead = int(round(cfg.search_back_s * fs)), int(round(cfg.search_ahead_s * fs))
    out = []
    for tp in peak_times_s:
        ip = int(round(tp * fs))
        out.append((max(0, ip - back), min(n, ip + ahead + 1)))
    return out


def _detect_onsets(clip: HighpassedClip, cfg: LocaliserConfig, filtered: np.ndarray | None = None) -> Onsets:
    from scipy.ndimage import uniform_filter1d

    fs = clip.sample_rate
    n = clip.n_samples
    peaks = impact_peaks(clip.audio, fs, cfg.peak_picker, cfg.reject_release_click, clip=clip)
    size = _envelope_window(cfg, fs)
    windows = _search_windows(peaks.times_s, n, cfg, fs)
    # The envelope at sample i averages the squared channel sum over [i - size // 2, i - size // 2 + size); `size`
    # samples of margin on each side make each window's envelope that of the whole clip (its edges, where 'nearest'
    # repeats the first or last sample, only where the window reaches them). The GCC window of `localise_impacts`
    # (pre_onset_s before an onset, window_s long) falls inside the same filtered span.
    pre, win = int(round(cfg.pre_onset_s * fs)), int(round(cfg.window_s * fs))
    if filtered is None:
        clip.prepare_channels(cfg.highpass_hz, [(lo - size - pre, hi + size + win) for lo, hi in windows])
    spans = [(lo, hi, max(0, lo - size), min(n, hi + size)) for lo, hi in windows]
    envelopes: dict[int, np.ndarray] = {}
    by_length: dict[int, list[int]] = {}                 # windows of one length are smoothed in one call
    for w, (lo, hi, a, b) in enumerate(spans):
        if hi - lo >= 3:
            by_length.setdefault(b - a, []).append(w)
    for members in by_length.values():
        hp = np.stack([filtered[:, a:b] if filtered is not None else clip.channels_zero_phase(cfg.highpass_hz, a, b)
                       for _, _, a, b in (spans[w] for w in members)])                  # (windows, 7, length)
        env = uniform_filter1d((hp * hp).sum(axis=1), size, axis=-1, mode="nearest")
        envelopes.update(zip(members, env))
    onsets, peak_t, levels = [], [], []
    for w, ((lo, hi, a, _), tp, lv) in enumerate(zip(spans, peaks.times_s, peaks.levels_db)):
        if hi - lo < 3:
            continue
        seg = envelopes[w][lo - a:hi - a]
        imax = int(np.argmax(seg))
        below = np.flatnonzero(seg[:imax + 1] < cfg.onset_fraction * seg[imax])
        i_on = lo + (int(below[-1]) + 1 if len(below) else 0)
        if onsets and i_on <= onsets[-1]:
            continue  # the same impact reached from two peaks
        onsets.append(i_on)
        peak_t.append(float(tp))
        levels.append(float(lv))
    return Onsets(np.asarray(onsets, dtype=float) / fs, np.asarray(peak_t, dtype=float),
                  np.asarray(levels, dtype=float))


def _parabolic(y_m: np.ndarray, y_0: np.ndarray, y_p: np.ndarray) -> np.ndarray:
    """Offset in (-0.5, 0.5) of a parabola's vertex through (-1, y_m), (0, y_0), (1, y_p)."""
    den = y_m - 2.0 * y_0 + y_p
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(den < 0, 0.5 * (y_m - y_p) / den, 0.0)
    return np.clip(d, -0.5, 0.5)


def pair_delays(segment: np.ndarray, sample_rate: float, config: LocaliserConfig | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """GCC-PHAT delays of the 21 microphone pairs over one (7, L) segment (module docstring, step 2).

    Returns:
        delays_s: (21,) tau_ij = t_i - t_j for the pairs of `PAIRS` (s).
        strengths: (21,) GCC-PHAT peak heights (about 1 for a coherent pair, near 0 for noise).
    """
    seg = np.asarray(segment, dtype=np.float64)
    if seg.ndim != 2 or seg.shape[0] != N_MICS or seg.shape[1] < 8:
        raise LocalisationError(f"segment must be ({N_MICS}, samples >= 8), got {seg.shape}")
    d, s = pair_delays_batch(seg[None], sample_rate, config)
    return d[0], s[0]


@functools.lru_cache(maxsize=16)
def _gcc_setup(length: int, sample_rate: float, band_lo: float, band_hi: float, upsample: int, max_lag_s: float
               ) -> tuple[np.ndarray, int, slice, int, np.ndarray]:
    """What `pair_delays_batch` needs for L-sample windows: (taper (L,), nfft, the band's rfft bins as a slice,
    max_lag (upsampled samples), the inverse-DFT matrix (2 * band bins, 2 * max_lag + 1), rows interleaved re, im)."""
    nfft = 1 << int(np.ceil(np.log2(2 * length)))
    taper = np.hanning(length + 2)[1:-1] ** 0.5          # soft edges, little loss of the direct sound
    taper.flags.writeable = False
    freqs = np.fft.rfftfreq(nfft, 1.0 / sample_rate)
    inside = np.flatnonzero((freqs >= band_lo) & (freqs <= band_hi))
    band = slice(int(inside[0]), int(inside[-1]) + 1) if len(inside) else slice(0, 0)
    n_up = nfft * upsample
    max_lag = int(np.ceil(max_lag_s * sample_rate * upsample))
    # The zero-padded inverse real FFT of n_up points at lags -max_lag..max_lag only, scaled so that a coherent pair
    # peaks near 1.
    idft = inverse_dft_at_lags(np.arange(band.start, band.stop), np.arange(-max_lag, max_lag + 1), n_up,
                               n_up / max(1, len(inside)) / 2.0)
    idft.flags.writeable = False
    return taper, nfft, band, max_lag, idft


def pair_delays_batch(segments: np.ndarray, sample_rate: float, config: LocaliserConfig | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """`pair_delays` of K (7, L) segments at once: (K, 7, L) -> delays_s (K, 21) s, strengths (K, 21).

    The upsampled cross-correlation is evaluated at the searched lags only (a matrix product with the inverse DFT
    of those lags: the same values as the zero-padded inverse FFT, within rounding, a few times cheaper).
    """
    cfg = config or LocaliserConfig()
    seg = np.asarray(segments, dtype=np.float64)
    if seg.ndim != 3 or seg.shape[1] != N_MICS or seg.shape[2] < 8:
        raise LocalisationError(f"segments must be (K, {N_MICS}, samples >= 8), got {seg.shape}")
    fs = float(sample_rate)
    K, _, L = seg.shape
    taper, nfft, band, max_lag, idft = _gcc_setup(L, fs, float(cfg.band_hz[0]), float(cfg.band_hz[1]),
                                                  int(cfg.upsample), float(cfg.max_lag_s))
    X = np.fft.rfft(seg * taper, n=nfft, axis=-1)[..., band]          # (K, 7, band bins)
    conj = np.conj(X)
    cross = np.empty((K, len(PAIRS), X.shape[-1]), dtype=X.dtype)      # (K, 21, band bins)
    p = 0
    for i in range(N_MICS - 1):                                        # the pairs (i, i+1..6), in `PAIRS` order
        np.multiply(X[:, i:i + 1], conj[:, i + 1:], out=cross[:, p:p + N_MICS - 1 - i])
        p += N_MICS - 1 - i
    cross /= np.maximum(np.abs(cross), 1e-30)                          # PHAT
    lags = cross.view(np.float64) @ idft                               # (K, 21, 2 max_lag + 1): lags -max_lag..
    k = np.argmax(lags, axis=-1)                                       # (K, 21)
    width = lags.shape[-1]
    peak = np.take_along_axis(lags, k[..., None], axis=-1)[..., 0]
    y_m = np.take_along_axis(lags, np.clip(k - 1, 0, width - 1)[..., None], axis=-1)[..., 0]
    y_p = np.take_along_axis(lags, np.clip(k + 1, 0, width - 1)[..., None], axis=-1)[..., 0]
    d = _parabolic(y_m, peak, y_p)
    d = np.where((k == 0) | (k == width - 1), 0.0, d)
    lag_up = k - max_lag + d
    return lag_up / (fs * cfg.upsample), peak


@dataclass(frozen=True)
class ImpactSet:
    """The impacts of one clip with their pair delays (audio only: independent of any calibration).

    Attributes:
        onsets: the impact onsets (`Onsets`), K of them (at most `max_impacts`).
        delays_s: (K, 21) GCC-PHAT pair delays tau_ij = t_i - t_j (s), pairs as in `PAIRS`.
        strengths: (K, 21) GCC-PHAT peak heights.
        direct_db: (K,) energy of the high-passed channel sum in the GCC window (dB full scale).
        drr_db: (K,) that energy over the energy of the next 5-30 ms (dB; a direct-to-reverberant ratio, which falls
            with distance).
    """

    onsets: Onsets
    delays_s: np.ndarray
    strengths: np.ndarray
    direct_db: np.ndarray
    drr_db: np.ndarray

    def __len__(self) -> int:
        return len(self.onsets.times_s)

    def bearings(self, mic_positions_m: np.ndarray, speed_of_sound_mps: float = SPEED_OF_SOUND_MPS) -> "Bearings":
        """The plane-wave bearing of every impact (see `plane_wave_bearing`)."""
        return Bearings(*plane_wave_bearings(self.delays_s, mic_positions_m, self.strengths))

    # --- a flat array form for caches: (max_impacts, 1 + 3 + 2 * 21) with NaN rows beyond K ---------------------
    ROW = 3 + 2 + 2 * len(PAIRS)

    def to_array(self, max_impacts: int) -> np.ndarray:
        """(max_impacts, 47) float64: per impact onset, peak time, level, direct dB, DRR dB, 21 delays, 21
        strengths; NaN rows after the last impact."""
        out = np.full((max_impacts, self.ROW), np.nan)
        k = min(len(self), max_impacts)
        o = self.onsets
        out[:k, 0] = o.times_s[:k]
        out[:k, 1] = o.peak_times_s[:k]
        out[:k, 2] = o.levels_db[:k]
        out[:k, 3] = self.direct_db[:k]
        out[:k, 4] = self.drr_db[:k]
        out[:k, 5:5 + len(PAIRS)] = self.delays_s[:k]
        out[:k, 5 + len(PAIRS):] = self.strengths[:k]
        return out

    @classmethod
    def from_array(cls, arr: np.ndarray) -> "ImpactSet":
        """Inverse of `to_array` (rows with a NaN onset are dropped)."""
        a = np.asarray(arr, dtype=float)
        if a.ndim != 2 or a.shape[1] != cls.ROW:
            raise LocalisationError(f"impact array must be (K, {cls.ROW}), got {a.shape}")
        a = a[np.isfinite(a[:, 0])]
        return cls(Onsets(a[:, 0], a[:, 1], a[:, 2]), a[:, 5:5 + len(PAIRS)], a[:, 5 + len(PAIRS):], a[:, 3], a[:, 4])


@dataclass(frozen=True)
class Bearings:
    """Per-impact plane-wave fits.

    Attributes:
        azimuth_rad: (K,) world-frame azimuth of the direction from the array to the source (rad, from +x towards +y).
        apparent_speed_mps: (K,) 1 / |horizontal slowness| (about c for a well-fitted source near the array plane;
            much larger for an incoherent impact).
        residual_s: (K,) rms residual of the 21 delays after the fit (s).
    """

    azimuth_rad: np.ndarray
    apparent_speed_mps: np.ndarray
    residual_s: np.ndarray


def check_mic_positions(mic_positions_m) -> np.ndarray:
    """(7, 3) finite microphone positions (m), checked."""
    if mic_positions_m is None:
        raise LocalisationError("the calibration has no microphone positions (mic_positions_m is None); bearings "
                                "need the array geometry")
    m = np.asarray(mic_positions_m, dtype=float)
    if m.shape != (N_MICS, 3) or not np.all(np.isfinite(m)):
        raise LocalisationError(f"mic_positions_m must be finite ({N_MICS}, 3) metres, got shape {m.shape}")
    return m


def plane_wave_bearing(delays_s: np.ndarray, mic_positions_m: np.ndarray, weights: np.ndarray | None = None
                       ) -> tuple[float, float, float]:
    """Weighted least-squares horizontal plane-wave fit to 21 pair delays (module docstring, step 3).

    Args:
        delays_s: (21,) tau_ij = t_i - t_j (s) for `PAIRS`.
        mic_positions_m: (7, 3) world microphone positions in channel order (m); only x, y are used.
        weights: (21,) non-negative pair weights (default: equal).

    Returns:
        (azimuth_rad, apparent_speed_mps, residual_s).
    """
    tau = np.asarray(delays_s, dtype=float).reshape(-1)
    if tau.shape != (len(PAIRS),):
        raise LocalisationError(f"delays_s must be ({len(PAIRS)},), got {np.shape(delays_s)}")
    w = np.ones(len(PAIRS)) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    az, speed, res = plane_wave_bearings(tau[None], mic_positions_m, w[None])
    return float(az[0]), float(speed[0]), float(res[0])


def plane_wave_bearings(delays_s: np.ndarray, mic_positions_m: np.ndarray, weights: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`plane_wave_bearing` of K impacts at once: delays_s, weights (K, 21) -> azimuth_rad, apparent_speed_mps,
    residual_s (K,) each.

    The two-parameter weighted least-squares problem is solved by its normal equations (the array's baselines make
    them well conditioned: the same solution as an SVD least-squares solver within rounding); a rank-deficient
    problem (too few usable pairs) gets the minimum-norm solution of `numpy.linalg.lstsq`, as before.
    """
    mics = check_mic_positions(mic_positions_m)
    D = mics[_I_IDX, :2] - mics[_J_IDX, :2]                                      # (21, 2) pair baselines
    tau = np.asarray(delays_s, dtype=float).reshape(-1, len(PAIRS))
    w = np.clip(np.asarray(weights, dtype=float).reshape(-1, len(PAIRS)), 0, None)
    ok = np.isfinite(tau) & np.isfinite(w)
    sw = np.sqrt(np.where(ok, w, 0.0)) + 1e-9 * ok
    A = -D[None] * sw[..., None]                                                 # (K, 21, 2)
    b = np.where(ok, tau, 0.0) * sw                                              # (K, 21)
    G = np.einsum("kpi,kpj->kij", A, A)                                          # (K, 2, 2) normal matrix
    r = np.einsum("kpi,kp->ki", A, b)
    det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] * G[:, 1, 0]
    trace = G[:, 0, 0] + G[:, 1, 1]
    well = det > 1e-10 * trace ** 2                                              # condition number below ~1e10
    safe = np.where(well, det, 1.0)
    s = np.stack([G[:, 1, 1] * r[:, 0] - G[:, 0, 1] * r[:, 1],
                  G[:, 0, 0] * r[:, 1] - G[:, 1, 0] * r[:, 0]], axis=1) / safe[:, None]
    for k in np.flatnonzero(~well):
        s[k] = np.linalg.lstsq(A[k], b[k], rcond=None)[0]
    fit = np.einsum("pi,ki->kp", D, s)                                           # -(model delays)
    n_ok = ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        resid = np.sqrt(np.where(ok, (tau + fit) ** 2, 0.0).sum(axis=1) / n_ok)
    resid = np.where(n_ok > 0, resid, np.nan)
    norm = np.hypot(s[:, 0], s[:, 1])
    with np.errstate(divide="ignore"):
        speed = np.where(norm > 0, 1.0 / np.where(norm > 0, norm, 1.0), np.inf)
    return np.arctan2(s[:, 1], s[:, 0]), speed, resid


def localise_impacts(audio: np.ndarray, sample_rate: int, config: LocaliserConfig | None = None,
                     clip: HighpassedClip | None = None) -> ImpactSet:
    """Onsets and GCC-PHAT pair delays of every impact of a (7, N) clip (module docstring, steps 1-2).

    Args:
        audio: (7, N) full-scale samples.
        sample_rate: Hz.
        config: localiser settings.
        clip: the clip's `HighpassedClip`, to share its filtered signals with other features (None: made here).

    Raises:
        LocalisationError: the audio is not (7, N) finite samples.
    """
    cfg = config or LocaliserConfig()
    x = _check_shape(audio)
    fs = float(sample_rate)
    clip = clip if clip is not None else HighpassedClip(x, fs)
    _check_finite(clip)
    on = _detect_onsets(clip, cfg)
    k = min(len(on.times_s), cfg.max_impacts)
    on = Onsets(on.times_s[:k], on.peak_times_s[:k], on.levels_db[:k])
    pre, win = int(round(cfg.pre_onset_s * fs)), int(round(cfg.window_s * fs))
    tail0, tail1 = int(round(0.005 * fs)), int(round(0.030 * fs))
    n = x.shape[1]
    delays = np.full((k, len(PAIRS)), np.nan)
    strengths = np.zeros((k, len(PAIRS)))
    direct = np.full(k, np.nan)
    drr = np.full(k, np.nan)
    starts = [min(max(0, int(round(t * fs)) - pre), max(0, n - win)) for t in on.times_s]
    if k == 0 or min(win, n) < 8:                   # no impact, or windows too short for GCC-PHAT
        return ImpactSet(on, delays, strengths, direct, drr)
    segs = np.stack([clip.channels_zero_phase(cfg.highpass_hz, i0, i0 + win) for i0 in starts])
    delays[:], strengths[:] = pair_delays_batch(segs, fs, cfg)
    # The channel sum of the high-passed signals: N_MICS times the high-passed mean (the filter is linear).
    mono = N_MICS * clip.mono_zero_phase(cfg.highpass_hz)
    i0 = np.asarray(starts)
    e_direct = np.maximum(np.mean(mono[i0[:, None] + np.arange(min(win, n))] ** 2, axis=1), 1e-30)
    direct[:] = 10.0 * np.log10(e_direct)
    for m in range(k):                                   # the tail may run past the clip's end: its own length
        tail = mono[i0[m] + tail0:i0[m] + tail1]
        if len(tail):
            drr[m] = 10.0 * np.log10(e_direct[m] / max(float(np.mean(tail ** 2)), 1e-30))
    return ImpactSet(on, delays, strengths, direct, drr)


def expected_delays(source_m: np.ndarray, mic_positions_m: np.ndarray,
                    speed_of_sound_mps: float = SPEED_OF_SOUND_MPS) -> np.ndarray:
    """(21,) exact pair delays tau_ij = t_i - t_j (s) of a point source at `source_m` (3,) (spherical wave)."""
    mics = check_mic_positions(mic_positions_m)
    t = np.linalg.norm(mics - np.asarray(source_m, dtype=float)[None], axis=1) / speed_of_sound_mps
    return np.array([t[i] - t[j] for i, j in PAIRS])


def near_field_range(delays_s: np.ndarray, strengths: np.ndarray, mic_positions_m: np.ndarray, azimuth_rad: float,
                     source_z_m: float = 0.01, ranges_m: np.ndarray | None = None,
                     speed_of_sound_mps: float = SPEED_OF_SOUND_MPS) -> tuple[float, float]:
    """Range along a bearing from the wavefront's curvature: the distance r from the array's centroid (m) whose point
    source at (centre + r (cos az, sin az), source_z_m) best explains the 21 delays (strength-weighted squared error),
    searched over `ranges_m` (default 0.08-1.2 m in 1 cm steps). Returns (range_m, rms residual s).

    Range is poorly conditioned for an 8 cm array (the curvature is a few us at 0.4 m); treat it as a weak cue.
    """
    mics = check_mic_positions(mic_positions_m)
    r = np.arange(0.08, 1.2001, 0.01) if ranges_m is None else np.asarray(ranges_m, dtype=float)
    c = mics[:, :2].mean(axis=0)
    pts = np.column_stack([c[0] + r * np.cos(azimuth_rad), c[1] + r * np.sin(azimuth_rad), np.full(len(r), source_z_m)])
    t = np.linalg.norm(pts[:, None, :] - mics[None], axis=2) / speed_of_sound_mps          # (G, 7)
    model = t[:, _I_IDX] - t[:, _J_IDX]                                                       # (G, 21)
    tau = np.asarray(delays_s, dtype=float)
    w = np.clip(np.nan_to_num(np.asarray(strengths, dtype=float)), 0, None)
    ok = np.isfinite(tau)
    cost = ((np.where(ok, tau, 0.0)[None] - model) ** 2 * np.where(ok, w, 0.0)[None]).sum(axis=1)
    g = int(np.argmin(cost))
    return float(r[g]), float(np.sqrt(cost[g] / max(w[ok].sum(), 1e-12)))


def azimuth_to(point_xy_m: np.ndarray, mic_positions_m: np.ndarray) -> np.ndarray:
    """(...,) world azimuth (rad) from the array's centroid to xy points (..., 2)."""
    c = check_mic_positions(mic_positions_m)[:, :2].mean(axis=0)
    p = np.asarray(point_xy_m, dtype=float)
    return np.arctan2(p[..., 1] - c[1], p[..., 0] - c[0])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


__all__ = ["PAIRS", "N_MICS", "SPEED_OF_SOUND_MPS", "LocaliserConfig", "LocalisationError", "Onsets", "ImpactSet",
           "Bearings", "detect_onsets", "pair_delays", "pair_delays_batch", "plane_wave_bearing", "plane_wave_bearings",
           "localise_impacts", "expected_delays",
           "azimuth_to", "wrap_angle", "near_field_range", "check_mic_positions"]
