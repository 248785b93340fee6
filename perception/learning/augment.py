"""Training-time augmentation: K perturbed variants of every training drop, computed once and cached.

The perturbations are the robustness evaluation's own (`perception.robustness.perturbations`: noise at a level below
the impact peak, a dead channel, gain/phase mismatch, lost frames, track noise, a cut track), drawn at random per
(drop, variant). Each variant's audio features (GCC-PHAT frames), impact array (the classical localiser), audio
quality (`perception.models.quality`) and observed track are computed from the perturbed recording exactly as from a
real one, and cached on disk (`perception.data.feature_cache.FeatureCache`, keyed by this configuration and the code),
so a later run on the same data reads them. Per epoch, each training example draws one of its K + 1 versions (the clean
drop or a variant) uniformly.

Why K cached variants and not fresh draws per epoch: the GCC-PHAT frames and the localiser cost tens of ms per clip
(`bench` numbers in docs/models.md); a fresh draw every epoch costs that times the epoch count, every run, while
K variants cost it K times once per dataset and configuration. With K = 4 and 30 epochs each variant is seen about 6
times; the network's dropout and the per-epoch choice among 5 versions keep it from memorising one.

Draws: variant k of drop s uses `perception.robustness.perturbations.drop_rng(f"augment{seed}/{k}", s)`: the same
variant on every run, in any order or subset of drops.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from perception.robustness import perturbations as pt

NOISE_KINDS = ("white", "room")


class AugmentError(ValueError):
    """An augmentation setting out of range."""


@dataclass(frozen=True)
class AugmentConfig:
    """What a variant draws (each fault independently, with its probability).

    Attributes:
        variants: K, perturbed variants per drop. seed: the draws' seed.
        p_noise: probability of added noise; its kind uniform over `noise_kinds`, its level uniform in
            `noise_db` (dB below the impact peak).
        p_dead: probability of one dead channel (uniform over the 7).
        p_mismatch: probability of gain/phase mismatch, at a multiple of the spec uniform in (0, `mismatch_max`].
        p_lost: probability of lost frames, a fraction uniform in (0, `lost_max`].
        p_track_noise: probability of track noise, uniform in (0, `track_noise_px_max`] px.
        p_cut: probability of a cut track, keeping a fraction uniform in `cut_fraction` of the detections.
    """

    variants: int = 4
    seed: int = 0
    p_noise: float = 0.8
    noise_kinds: tuple[str, ...] = NOISE_KINDS
    noise_db: tuple[float, float] = (10.0, 60.0)
    p_dead: float = 0.15
    p_mismatch: float = 0.5
    mismatch_max: float = 3.0
    p_lost: float = 0.3
    lost_max: float = 0.3
    p_track_noise: float = 0.3
    track_noise_px_max: float = 3.0
    p_cut: float = 0.2
    cut_fraction: tuple[float, float] = (0.3, 0.8)

    def __post_init__(self) -> None:
        if int(self.variants) != self.variants or self.variants < 1:
            raise AugmentError(f"variants must be a whole number >= 1, got {self.variants!r}")
        for name in ("p_noise", "p_dead", "p_mismatch", "p_lost", "p_track_noise", "p_cut"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise AugmentError(f"{name} must be a probability in [0, 1], got {v!r}")
        bad = [k for k in self.noise_kinds if k not in NOISE_KINDS]
        if bad or not self.noise_kinds:
            raise AugmentError(f"noise kinds {list(self.noise_kinds)!r}: choose from {', '.join(NOISE_KINDS)}")
        lo, hi = self.noise_db
        if not (0.0 <= lo <= hi <= 120.0):
            raise AugmentError(f"noise_db {self.noise_db!r} must be (lo, hi) with 0 <= lo <= hi <= 120")
        c0, c1 = self.cut_fraction
        if not (0.0 < c0 <= c1 <= 1.0):
            raise AugmentError(f"cut_fraction {self.cut_fraction!r} must be (lo, hi) with 0 < lo <= hi <= 1")
        for name in ("mismatch_max", "lost_max", "track_noise_px_max"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise AugmentError(f"{name} must be >= 0, got {v!r}")
        if self.lost_max > 1:
            raise AugmentError(f"lost_max must be <= 1, got {self.lost_max!r}")

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("noise_kinds", "noise_db", "cut_fraction"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, data: dict) -> AugmentConfig:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise AugmentError(f"unknown augmentation settings {unknown}; valid: {', '.join(sorted(known))}")
        d = dict(data)
        for k in ("noise_kinds", "noise_db", "cut_fraction"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


def variant_rng(config: AugmentConfig, drop_seed: int, k: int) -> np.random.Generator:
    """The generator of variant `k` of drop `drop_seed`."""
    return pt.drop_rng(f"augment{int(config.seed)}/{int(k)}", drop_seed)


def augment_recording(rec: pt.Recording, rng: np.random.Generator, config: AugmentConfig,
                      mic_positions_m: np.ndarray | None = None) -> tuple[pt.Recording, dict]:
    """One random variant of a recording; info lists what was applied and its drawn parameters.

    Order: microphone faults (mismatch, then a dead channel), then noise (the level refers to the impact peak of the
    recording as the faults left it), then the track faults (lost frames, noise, cut)."""
    info: dict = {}
    # Every draw is made whether or not its fault is applied, so one fault's probability does not shift the others.
    u = rng.random(6)
    mismatch_x = rng.uniform(0.0, config.mismatch_max)
    dead_ch = int(rng.integers(0, rec.audio.shape[0]))
    kind = config.noise_kinds[int(rng.integers(0, len(config.noise_kinds)))]
    level = float(rng.uniform(*config.noise_db))
    lost = float(rng.uniform(0.0, config.lost_max))
    tnoise = float(rng.uniform(0.0, config.track_noise_px_max))
    cut = float(rng.uniform(*config.cut_fraction))
    sub_rngs = [np.random.default_rng(int(s)) for s in rng.integers(0, 2 ** 63, size=4)]
    if u[0] < config.p_mismatch and mismatch_x > 0:
        rec, i = pt.mic_mismatch(rec, sub_rngs[0], mismatch_x)
        info["mismatch_x_spec"] = mismatch_x
    if u[1] < config.p_dead:
        rec, _ = pt.dead_channel(rec, dead_ch)
        info["dead_channel"] = dead_ch
    if u[2] < config.p_noise and pt.impact_peak(rec.audio) > 0:
        if kind == "white":
            rec, i = pt.white_noise(rec, sub_rngs[1], level)
        else:
            rec, i = pt.room_noise(rec, sub_rngs[1], level, mic_positions_m)
        info.update(noise_kind=kind, noise_db=level, noise_rms=i["noise_rms"], impact_peak=i["impact_peak"])
    if u[3] < config.p_lost and lost > 0:
        rec, i = pt.lose_frames(rec, sub_rngs[2], lost)
        info["lost_fraction"] = lost
    if u[4] < config.p_track_noise and tnoise > 0:
        rec, _ = pt.track_noise(rec, sub_rngs[3], tnoise)
        info["track_noise_px"] = tnoise
    if u[5] < config.p_cut:
        rec, i = pt.cut_track(rec, cut)
        info["cut_fraction"] = cut
    return rec, info


@dataclass
class Variants:
    """The K augmented versions of n drops.

    Attributes:
        audio: (n, K, ...) audio features or None. impacts: (n, K, max_impacts, 47) or None.
        audio_quality: (n, K, 2) `perception.models.quality.audio_quality` rows. observed_px: (n, K, 65, 2).
    """

    audio: np.ndarray | None
    impacts: np.ndarray | None
    audio_quality: np.ndarray
    observed_px: np.ndarray

    @property
    def k(self) -> int:
        return self.observed_px.shape[1]

    def subset(self, index) -> Variants:
        return Variants(None if self.audio is None else self.audio[index],
                        None if self.impacts is None else self.impacts[index], self.audio_quality[index],
                        self.observed_px[index])


def drop_variants(drop, config: AugmentConfig, model, calibration) -> dict:
    """The K variants of one drop (a `perception.data.format.Drop`) for `model` (a `NetworkModel`): a dict of
    stacked arrays 'audio' (when the model reads audio), 'impacts' (when it reads the localisation features),
    'audio_quality', 'observed_px'."""
    from perception.audio.highpass import HighpassedClip
    from perception.models.quality import audio_quality

    rec = pt.recording_of(drop)
    pos = calibration.mic_positions_m
    out: dict = {"audio": [], "impacts": [], "audio_quality": [], "observed_px": []}
    for k in range(config.variants):
        r, _ = augment_recording(rec, variant_rng(config, int(drop.seed), k), config, pos)
        obs = r.observation()
        clip = HighpassedClip(obs.audio, obs.sample_rate)
        if model.audio_kind:
            out["audio"].append(model.audio_feature(obs, clip))
        if model.localisation is not None:
            out["impacts"].append(model.localisation.impacts(obs, clip))
        out["audio_quality"].append(audio_quality(obs.audio, obs.sample_rate))
        out["observed_px"].append(obs.observed_px)
    return {key: np.stack(v) for key, v in out.items() if v}


def dataset_variants(ds, model, config: AugmentConfig, progress: bool = True, cache_dir=None) -> Variants:
    """The variants of every drop of an `ObservationDataset` split for `model`, through the feature cache (one
    cache folder per array; a drop's arrays are computed together on the first miss)."""
    import sys

    from perception.data.feature_cache import FeatureCache
    from perception.data.format import CHECKSUM_KEY

    cfg = {"augment": config.to_dict(), "audio": model.feature_config() if model.audio_kind else None,
           "audio_kind": model.audio_kind,
           "localiser": None if model.localisation is None else model.localisation.config.localiser.to_dict(),
           "version": 1}
    code = [sys.modules[__name__], "perception.models.networks", "perception.models.quality"]
    keys = ["audio_quality", "observed_px"] + (["audio"] if model.audio_kind else []) + \
           (["impacts"] if model.localisation is not None else [])
    caches = {k: FeatureCache(ds.path, f"augment_{k}", cfg, code, cache_dir=cache_dir) for k in keys}
    seeds = list(ds.subset.seeds)
    it = range(len(seeds))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"augmented variants x{config.variants}", unit="drop", leave=False)
    got: dict = {k: [] for k in keys}
    for i in it:
        drop = ds.subset.load(seeds[i])              # checked: a drop edited without its checksum raises here
        checksum = str(drop[CHECKSUM_KEY])
        memo: dict = {}

        def compute(key, drop=drop, memo=memo):
            if not memo:
                memo.update(drop_variants(drop, config, model, ds.calibration))
            return memo[key]

        for k in keys:
            got[k].append(caches[k].get(seeds[i], checksum, lambda k=k: compute(k)))
    arr = {k: np.stack(v) if v else None for k, v in got.items()}
    n = len(seeds)
    return Variants(arr.get("audio"), arr.get("impacts"),
                    arr["audio_quality"].reshape(n, config.variants, 2) if n else np.zeros((0, config.variants, 2)),
                    arr["observed_px"].reshape(n, config.variants, -1, 2) if n else
                    np.zeros((0, config.variants, 65, 2)))


__all__ = ["AugmentConfig", "AugmentError", "Variants", "augment_recording", "dataset_variants", "drop_variants",
           "variant_rng"]
