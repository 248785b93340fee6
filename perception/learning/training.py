"""Training of the learned models: the data arrays of a split, the optimisation loop, the recipe.

`TrainData.load(ds, model)` gathers what one split gives a model: its cached audio features (only from the
Observations), the observed tracks, and the truth targets. `fit(model, train, val, recipe)` runs Adam with a step
schedule, keeps the weights of the best validation epoch (mean end-location error), and returns the epoch log.
"""
from __future__ import annotations

import copy
import csv
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from perception.data.feature_cache import cached_features
from perception.data.observation import Calibration, ObservationDataset
from perception.models.networks import NetworkModel


@dataclass(frozen=True)
class Recipe:
    """Optimisation settings.

    Attributes:
        epochs: passes over the training split. batch_size: drops per step. lr: Adam's learning rate.
        milestones: epochs at which the learning rate is divided by `gamma_divisor`.
        weight_decay: Adam's L2 penalty. grad_clip: gradient-norm clip (0: none). seed: torch and shuffling seed.
        momentum: Adam's first-moment decay (beta1), which the paper calls its momentum: 0.9 for training, 0 for
            fine-tuning (then each step follows the batch's own gradient, scaled by Adam's running second moment).
        augment: `perception.learning.augment.AugmentConfig.to_dict()`, or None (no augmentation): each training
            example draws, per epoch, the clean drop or one of its K cached perturbed variants.
        modality_dropout: probability per training example and step that its audio-derived inputs are replaced by
            their encoding of a missing recording (`NetworkModel.without_audio`); 0: none.
    """

    epochs: int = 30
    batch_size: int = 16
    lr: float = 1e-3
    milestones: tuple[int, ...] = (10, 20)
    gamma_divisor: float = 5.0
    weight_decay: float = 1e-5
    grad_clip: float = 5.0
    seed: int = 0
    momentum: float = 0.9
    augment: dict | None = None
    modality_dropout: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.modality_dropout, (int, float)) and 0.0 <= self.modality_dropout < 1.0):
            raise ValueError(f"modality_dropout must be a probability in [0, 1), got {self.modality_dropout!r}")
        if self.augment is not None:
            from perception.learning.augment import AugmentConfig

            AugmentConfig.from_dict(self.augment)          # checked here, with its message

    def augment_config(self):
        """The `AugmentConfig`, or None."""
        from perception.learning.augment import AugmentConfig

        return None if self.augment is None else AugmentConfig.from_dict(self.augment)

    @classmethod
    def paper(cls, seed: int = 0) -> "Recipe":
        """The authors' recipe: Adam (momentum 0.9), lr 1e-4, batch 4, 30 epochs, lr / 5 at epochs 10 and 20."""
        return cls(epochs=30, batch_size=4, lr=1e-4, milestones=(10, 20), gamma_divisor=5.0, weight_decay=0.0,
                   grad_clip=0.0, seed=seed)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["milestones"] = list(self.milestones)
        d["augment"] = None if self.augment is None else dict(self.augment)
        return d


@dataclass
class TrainData:
    """One split's arrays for one model.

    Attributes:
        audio: (n, ...) float16 audio features, or None for track-only models.
        observed_px: (n, 65, 2). complete_px: (n, 135, 2) truth. end_xy_m: (n, 2) truth.
        calibration: the split's calibration. seeds: (n,) drop seeds.
        localisation: (n, F) raw localisation features or None; localisation_names their names.
        audio_quality: (n, 2) `perception.models.quality.audio_quality` rows, for models with quality inputs.
        variants: the K augmented versions (`perception.learning.augment.Variants`) or None;
            variant_localisation: (n, K, F) their raw localisation features.
    """

    audio: np.ndarray | None
    observed_px: np.ndarray
    complete_px: np.ndarray
    end_xy_m: np.ndarray
    calibration: Calibration
    seeds: np.ndarray
    localisation: np.ndarray | None = None
    localisation_names: list | None = None
    audio_quality: np.ndarray | None = None
    variants: object | None = None
    variant_localisation: np.ndarray | None = None

    @classmethod
    def load(cls, ds: ObservationDataset, model: NetworkModel, progress: bool = True,
             augment=None) -> "TrainData":
        """The arrays of split `ds` for `model`; with `augment` (an `AugmentConfig`), also its K variants per drop
        (computed once, cached in the dataset's features folder)."""
        audio = None
        if model.feature_name is not None:
            audio = cached_features(ds, model.feature_name, model.feature_config(), model.audio_feature,
                                    progress=progress)
        loc = names = None
        if model.localisation is not None:
            from perception.models import b6

            impacts = b6.dataset_impacts(ds, model.localisation.config.localiser, progress=progress)
            loc, names, *_ = b6.design_matrix(impacts, ds.observed_px(), ds.calibration, model.localisation.config)
        quality = None
        if model.quality:
            from perception.models.quality import audio_quality

            quality = cached_features(ds, "audio_quality", {"version": 1},
                                      lambda obs: audio_quality(obs.audio, obs.sample_rate), progress=progress,
                                      code="perception.models.quality")
        variants = vloc = None
        if augment is not None:
            from perception.learning.augment import dataset_variants

            variants = dataset_variants(ds, model, augment, progress=progress)
            if model.localisation is not None and len(variants.observed_px):
                from perception.models import b6

                n, k = variants.observed_px.shape[:2]
                vloc = b6.design_matrix(variants.impacts.reshape((n * k,) + variants.impacts.shape[2:]),
                                        variants.observed_px.reshape(n * k, -1, 2), ds.calibration,
                                        model.localisation.config)[0].reshape(n, k, -1)
        return cls(audio, ds.observed_px(), ds.complete_px(), ds.end_xy_m(), ds.calibration,
                   np.asarray(ds.seeds), loc, names, quality, variants, vloc)

    def __len__(self) -> int:
        return len(self.observed_px)

    def subset(self, index: np.ndarray) -> "TrainData":
        return TrainData(None if self.audio is None else self.audio[index], self.observed_px[index],
                         self.complete_px[index], self.end_xy_m[index], self.calibration, self.seeds[index],
                         None if self.localisation is None else self.localisation[index], self.localisation_names,
                         None if self.audio_quality is None else self.audio_quality[index],
                         None if self.variants is None else self.variants.subset(index),
                         None if self.variant_localisation is None else self.variant_localisation[index])

    def localisation_rows(self, index) -> np.ndarray | None:
        return None if self.localisation is None else self.localisation[index]

    def quality_rows(self, index) -> np.ndarray | None:
        return None if self.audio_quality is None else self.audio_quality[index]

    def batch(self, idx: np.ndarray, version: np.ndarray | None = None) -> tuple:
        """(audio, observed_px, localisation, audio_quality) of examples `idx`, each in its `version` (0: the
        clean drop, k >= 1: its variant k; None: all clean)."""
        audio = None if self.audio is None else self.audio[idx]
        obs = self.observed_px[idx]
        loc = self.localisation_rows(idx)
        q = self.quality_rows(idx)
        if version is None or self.variants is None or not np.any(version > 0):
            return audio, obs, loc, q
        v = self.variants
        aug = np.flatnonzero(version > 0)
        rows, ks = idx[aug], version[aug] - 1
        obs = obs.copy()
        obs[aug] = v.observed_px[rows, ks]
        if audio is not None:
            audio = audio.copy()
            audio[aug] = v.audio[rows, ks]
        if loc is not None:
            loc = loc.copy()
            loc[aug] = self.variant_localisation[rows, ks]
        if q is not None:
            q = q.copy()
            q[aug] = v.audio_quality[rows, ks]
        return audio, obs, loc, q


@dataclass
class FitResult:
    """What `fit` did: per-epoch log rows, the best epoch (1-based) and its validation error."""

    log: list[dict] = field(default_factory=list)
    best_epoch: int = 0
    best_val_tde_cm: float = float("nan")
    seconds: float = 0.0


def reference_point(observed_px: np.ndarray, calibration: Calibration) -> np.ndarray:
    """(2,) mean first observed point on the table plane (m): the model's reference point."""
    return calibration.wrist_px_to_xy(observed_px[:, 0]).mean(axis=0)


def end_errors_cm(model: NetworkModel, data: TrainData, batch_size: int = 64) -> np.ndarray:
    """(n,) end-location errors (cm) of the model on a split's arrays."""
    ends = []
    for i in range(0, len(data), batch_size):
        sl = slice(i, i + batch_size)
        audio = None if data.audio is None else data.audio[sl]
        out = model.forward_arrays(audio, data.observed_px[sl], data.calibration, data.localisation_rows(sl),
                                   data.quality_rows(sl))
        ends.append(model.decode(out, data.observed_px[sl], data.calibration)[1])
    if not ends:
        return np.zeros(0)
    return 100.0 * np.linalg.norm(np.concatenate(ends) - data.end_xy_m, axis=1)


def fit(model: NetworkModel, train: TrainData, val: TrainData | None, recipe: Recipe, progress: bool = True,
        log_csv: Path | None = None, log=print) -> FitResult:
    """Train `model.net` in place; keep the weights of the best validation epoch (the last epoch without `val`).

    The epoch log (epoch, lr, train_loss, val_tde_cm, seconds) is appended to `log_csv` as each epoch ends, so an
    interrupted run keeps what it did.
    """
    torch.manual_seed(recipe.seed)
    rng = np.random.default_rng(recipe.seed)
    if model.localisation is not None and model.localisation.mean is None:
        model.localisation.fit(train.localisation, train.localisation_names)   # training statistics only
    net = model.net
    opt = torch.optim.Adam(net.parameters(), lr=recipe.lr, betas=(recipe.momentum, 0.999),
                           weight_decay=recipe.weight_decay)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=list(recipe.milestones),
                                                 gamma=1.0 / recipe.gamma_divisor)
    targets = model.targets(train.complete_px, train.end_xy_m, train.observed_px, train.calibration)
    variant_targets = None
    if train.variants is not None and len(train):
        # The post-point targets are relative to the last observed point, which a cut or a noisy track moves.
        n, k = train.variants.observed_px.shape[:2]
        variant_targets = model.targets(np.repeat(train.complete_px, k, axis=0), np.repeat(train.end_xy_m, k, axis=0),
                                        train.variants.observed_px.reshape(n * k, -1, 2), train.calibration
                                        ).reshape((n, k) + tuple(targets.shape[1:]))
    if recipe.modality_dropout > 0 and not (model.audio_kind and model.takes_track):
        raise ValueError(f"modality dropout needs a model that reads both audio and the track, not {model.name!r}")
    result = FitResult()
    best_state = copy.deepcopy(net.state_dict())
    t_start = time.perf_counter()
    writer = None
    if log_csv is not None:
        log_csv.parent.mkdir(parents=True, exist_ok=True)
        fh = open(log_csv, "w", newline="")
        writer = csv.DictWriter(fh, fieldnames=["epoch", "lr", "train_loss", "val_tde_cm", "seconds"])
        writer.writeheader()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=recipe.epochs * int(np.ceil(len(train) / recipe.batch_size)), unit="step",
                   desc=f"train {model.name}", leave=True)
    try:
        for epoch in range(1, recipe.epochs + 1):
            t0 = time.perf_counter()
            net.train()
            order = rng.permutation(len(train))
            losses = []
            lr = opt.param_groups[0]["lr"]
            for i in range(0, len(order), recipe.batch_size):
                idx = order[i:i + recipe.batch_size]
                if len(idx) < 2 and len(order) > 1:      # BatchNorm needs two samples; the last stray one waits
                    continue
                version = None
                if variant_targets is not None:
                    version = rng.integers(0, train.variants.k + 1, len(idx))     # 0: clean, k: variant k
                audio, obs, loc, q = train.batch(idx, version)
                if recipe.modality_dropout > 0:
                    audio, loc, q = model.without_audio(rng.random(len(idx)) < recipe.modality_dropout, audio, loc, q)
                target = targets[idx]
                if version is not None and np.any(version > 0):
                    target = target.clone()
                    aug = np.flatnonzero(version > 0)
                    target[aug] = variant_targets[idx[aug], version[aug] - 1]
                out = net(*model.make_inputs(audio, obs, train.calibration, loc, q))
                loss = model.loss(out, target)
                opt.zero_grad()
                loss.backward()
                if recipe.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(net.parameters(), recipe.grad_clip)
                opt.step()
                losses.append(loss.item())
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(epoch=epoch, loss=f"{np.mean(losses):.4f}")
            sched.step()
            val_tde = float(np.mean(end_errors_cm(model, val))) if val is not None and len(val) else float("nan")
            row = {"epoch": epoch, "lr": lr, "train_loss": float(np.mean(losses)) if losses else float("nan"),
                   "val_tde_cm": val_tde, "seconds": time.perf_counter() - t0}
            result.log.append(row)
            if writer is not None:
                writer.writerow(row)
                fh.flush()
            if val is None or not np.isfinite(val_tde) or not (val_tde >= result.best_val_tde_cm):
                result.best_epoch, result.best_val_tde_cm = epoch, val_tde
                best_state = copy.deepcopy(net.state_dict())
            if bar is not None:
                bar.write(f"epoch {epoch:2d}  lr {lr:.1e}  loss {row['train_loss']:.4f}  "
                          f"val end error {val_tde:.2f} cm  ({row['seconds']:.1f} s)")
            else:
                log(f"epoch {epoch:2d}  lr {lr:.1e}  loss {row['train_loss']:.4f}  val end error {val_tde:.2f} cm")
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            fh.close()
    net.load_state_dict(best_state)
    net.eval()
    result.seconds = time.perf_counter() - t_start
    return result
