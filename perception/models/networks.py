"""The learned models behind `EndPointModel`: the multimodal network and the baselines B2-B5.

One class, `NetworkModel`, wraps each torch network with what turns observations into its inputs and its outputs
into a `Prediction`; its subclasses (registered as 'multimodal', 'b2', 'b3', 'b4', 'b5') only fix which network, which
audio representation and which output parameterisation:

| name | audio | track | output |
| --- | --- | --- | --- |
| multimodal (`default`) | GCC-PHAT frames + their steered response | table plane + polar about the array | 70 post points rel. to the last observed point |
| multimodal (`paper`) | the authors' spectrograms | relative, min-max normalised px | 135 normalised px |
| b2 | 16 kHz waveform crop | - | 135 points rel. to the reference point |
| b3 | - | table plane + polar | 70 post points rel. to the last observed point |
| b4 | GCC-PHAT frames + steered response | - | 135 points rel. to the reference point |
| b5 | GCC-PHAT frames + steered response | table plane + polar | 70 post points rel. to the last observed point |

Models that take the observed track as exact (post-point outputs) return the 65 observed points as observed; the
audio-only models predict all 135. The end location is the last predicted point on the table plane.
"""
from __future__ import annotations

import warnings
from typing import Any, Callable, Sequence

import numpy as np
import torch

from perception.audio.features import AudioFeatureConfig, audio_features
from perception.audio.gcc import GccConfig
from perception.audio.highpass import HighpassedClip
from perception.data.observation import Calibration, Observation
from perception.models import inputs as mi
from perception.models import nets
from perception.models import quality as mq
from perception.models.base import EndPointModel, Prediction, register
from perception.vision.trajectory import TrackNormalizer, from_relative, make_relative

CONFIGS = ("default", "paper")
END_WEIGHT = 10.0   # the end point's weight in the trajectory loss: the displacement error is measured there


class LocalisationInput:
    """The classical acoustic-localisation features as a network input (the default multimodal model).

    The same per-drop features as B6's (`perception.models.b6.design_matrix`: impact bearings from GCC-PHAT
    plane-wave fits, their triangulation with the track line, impact timing and levels, track kinematics), computed
    from the Observation and the Calibration only. Each feature enters as its z-score (the training split's mean and
    standard deviation, clipped to +-6), a missing-value flag (a missing value, e.g. no well-localised impact, has
    z-score 0) and, with `bins`, its piecewise-linear encoding (Gorishniy, Rubachev and Babenko, "On Embeddings for
    Numerical Features in Tabular Deep Learning", NeurIPS 2022): `bins` numbers, one per interval between the
    training split's quantiles, each rising from 0 to 1 across its interval (0 for a missing value). An interval is
    empty where a value repeats (a count, a clipped range): there it is 1 above the value, so that it tells what the
    interval below it does not (that one is already 1 at the value). That encoding lets the MLP place thresholds where
    the data are dense, as trees do.

    Args:
        b6_config: `perception.models.b6.B6Config.to_dict()` (the localiser settings).
        names: feature names. mean, std: (F,) training statistics (None until `fit`).
        bins: intervals of the piecewise-linear encoding (0: none, as the models trained before it).
        edges: (F, bins + 1) training quantiles (None until `fit`).
    """

    DEFAULT_BINS = 16

    def __init__(self, b6_config: dict | None = None, names=None, mean=None, std=None, bins: int = DEFAULT_BINS,
                 edges=None):
        from perception.models import b6

        self.config = b6.B6Config.from_dict(b6_config) if b6_config else b6.B6Config()
        self.names = list(names) if names is not None else None
        self.mean = None if mean is None else np.asarray(mean, dtype=np.float64)
        self.std = None if std is None else np.asarray(std, dtype=np.float64)
        if int(bins) != bins or bins < 0:
            raise ValueError(f"bins must be a whole number >= 0, got {bins!r}")
        self.bins = int(bins)
        self.edges = None if edges is None else np.asarray(edges, dtype=np.float64).reshape(-1, self.bins + 1)

    @property
    def n_features(self) -> int:
        """Features per drop: `perception.models.b6.feature_names` of the B6 settings (75, or 99 with timbre)."""
        from perception.models import b6

        return len(b6.feature_names(self.config))

    @property
    def n_inputs(self) -> int:
        return (2 + self.bins) * (len(self.names) if self.names is not None else self.n_features)

    def impacts(self, observation: Observation, clip: HighpassedClip | None = None) -> np.ndarray:
        from perception.models import b6

        return b6.impact_array(observation, self.config.localiser, clip)

    def raw(self, impacts: np.ndarray, observed_px: np.ndarray, calibration: Calibration) -> np.ndarray:
        from perception.models import b6

        if self.names is not None and self.names != list(b6.feature_names(self.config)):
            raise ValueError("the localisation features this model was trained with differ from those this code "
                             "computes (perception.models.b6.feature_names); retrain it")
        return b6.design_matrix(impacts, observed_px, calibration, self.config)[0]

    def fit(self, X: np.ndarray, names: list[str]) -> None:
        """Fit the input statistics on the training split's (n, F) features (NaN: missing)."""
        if X.shape[1] != self.n_features:
            raise ValueError(f"{X.shape[1]} localisation features, the network is built for {self.n_features}")
        self.names = list(names)
        self.mean = np.nanmean(X, axis=0)
        self.std = np.nanstd(X, axis=0)
        self.mean[~np.isfinite(self.mean)] = 0.0
        self.std[~(self.std > 1e-12)] = 1.0
        if self.bins:
            q = np.linspace(0.0, 1.0, self.bins + 1)
            self.edges = np.stack([np.quantile(col[np.isfinite(col)], q) if np.isfinite(col).any()
                                   else np.zeros(self.bins + 1) for col in np.asarray(X, dtype=np.float64).T])

    def standardise(self, X: np.ndarray) -> np.ndarray:
        """(n, F) raw features -> (n, (2 + bins) F) network input: z-scores, missing flags, encodings (float32)."""
        if self.mean is None or (self.bins and self.edges is None):
            raise ValueError("localisation statistics not fitted (LocalisationInput.fit)")
        X = np.asarray(X, dtype=np.float64)
        z = (X - self.mean) / self.std
        missing = ~np.isfinite(z)
        z[missing] = 0.0
        parts = [np.clip(z, -6.0, 6.0), missing]
        if self.bins:
            lo, hi = self.edges[None, :, :-1], self.edges[None, :, 1:]          # (1, F, bins)
            width = hi - lo
            x = np.where(np.isfinite(X), X, -np.inf)[:, :, None]             # missing: below every interval
            with np.errstate(invalid="ignore", divide="ignore"):
                ramp = np.where(width > 0, np.clip((x - lo) / np.where(width > 0, width, 1.0), 0.0, 1.0),
                                (x > hi).astype(np.float64))
            parts.append(ramp.reshape(len(X), -1))
        return np.concatenate(parts, axis=1).astype(np.float32)

    def same_statistics(self, other: "LocalisationInput") -> bool:
        """Whether two inputs were fitted to the same training data (for an ensemble)."""
        return (self.bins == other.bins and np.array_equal(self.mean, other.mean)
                and (self.edges is None) == (other.edges is None)
                and (self.edges is None or np.array_equal(self.edges, other.edges)))

    def to_dict(self) -> dict:
        return {"b6_config": self.config.to_dict(), "names": self.names,
                "mean": None if self.mean is None else self.mean.tolist(),
                "std": None if self.std is None else self.std.tolist(), "bins": self.bins,
                "edges": None if self.edges is None else self.edges.tolist()}

    @classmethod
    def from_dict(cls, data: dict | None) -> "LocalisationInput":
        """From `to_dict()`; None: a fresh input with the default encoding. A dict without "bins" is a model
        trained before the piecewise-linear encoding existed: no encoding."""
        if data is None:
            return cls()
        return cls(data.get("b6_config"), data.get("names"), data.get("mean"), data.get("std"), data.get("bins", 0),
                   data.get("edges"))


class NetworkModel(EndPointModel):
    """A torch network with its input and output transforms (see the module docstring).

    Args:
        config: 'default' or 'paper' ('paper' only for 'multimodal').
        ref_xy: (2,) reference point on the table plane (m): the mean first observed point of the training set.
        gcc: the GCC-PHAT feature settings.
        normalizer: the track normaliser ('paper' configuration).
        net_kwargs: keyword arguments of the network.
        state_dict: trained weights (None: freshly initialised, seeded by the caller).
        quality: read the sensor-quality inputs (`perception.models.quality`: clip SNR, dead channels, track cut);
            False for every model trained before they existed.
    """

    audio_kind: str | None = "gcc"     # 'gcc', 'wave', 'paper' or None
    takes_track: bool = True
    uses_localisation: bool = False    # the classical per-impact localisation features (`LocalisationInput`)
    supports_quality: bool = False     # may read the sensor-quality inputs (`perception.models.quality`)
    output_kind: str = "post"          # 'post' (rel. to the last observed point), 'complete' (rel. to ref), 'paper'

    def __init__(self, config: str = "default", ref_xy=(0.5, 0.0), gcc: GccConfig | None = None,
                 normalizer: TrackNormalizer | None = None, net_kwargs: dict | None = None, state_dict=None,
                 localisation: dict | None = None, extra_state_dicts: list | None = None,
                 end_weight: float = END_WEIGHT, quality: bool = False):
        if config not in CONFIGS:
            raise ValueError(f"config {config!r} is not valid; choose one of {', '.join(CONFIGS)}")
        if config == "paper" and self.name != "multimodal":
            raise ValueError(f"the 'paper' configuration exists for 'multimodal' only, not {self.name!r}")
        self.config = config
        self.ref_xy = np.asarray(ref_xy, dtype=float).reshape(2)
        self.gcc = gcc or GccConfig()
        self.normalizer = normalizer
        self.net_kwargs = dict(net_kwargs or {})
        self.end_weight = float(end_weight)
        self.training = {}
        if config == "paper":
            self.audio_kind, self.output_kind = "paper", "paper"
            self.uses_localisation = False
            if normalizer is None:
                raise ValueError("the 'paper' configuration needs the dataset's track normaliser")
        self.localisation = LocalisationInput.from_dict(localisation) if self.uses_localisation else None
        if quality and not (self.supports_quality and config == "default"):
            raise ValueError(f"the quality inputs exist for the default multimodal model and B5 only, not "
                             f"{self.name!r} ({config})")
        self.quality = bool(quality)
        self.net = self.build_net()
        if state_dict is not None:
            self.net.load_state_dict(state_dict)
        self.net.eval()
        self._trace_cache: dict = {}                    # see `_traced`
        # Further trained copies of the network whose outputs are averaged with `net`'s (an ensemble of seeds).
        self.extra_members: list[torch.nn.Module] = []
        for sd in extra_state_dicts or []:
            member = self.build_net()
            member.load_state_dict(sd)
            member.eval()
            self.extra_members.append(member)

    # --- to be fixed by subclasses ------------------------------------------------------------------------------
    def build_net(self) -> torch.nn.Module:
        raise NotImplementedError

    # --- inputs -------------------------------------------------------------------------------------------------
    @property
    def feature_name(self) -> str | None:
        """Name of the per-drop audio feature (for the training cache), None for track-only models."""
        return {"gcc": "gcc", "wave": "wave16k", "paper": "paper_spectrogram", None: None}[self.audio_kind]

    def feature_config(self) -> dict:
        if self.audio_kind == "paper":
            return {"paper": AudioFeatureConfig.paper().to_dict(), "dtype": "float16", "version": 1}
        return {"gcc": self.gcc.to_dict(), "version": 1}

    def audio_feature(self, observation: Observation, clip: HighpassedClip | None = None) -> np.ndarray | None:
        """One drop's audio input (see the module docstring). `clip`: the audio's `HighpassedClip` when the
        localisation features of the drop share its filtered signals, or None."""
        if self.audio_kind == "gcc":
            return mi.gcc_input(observation, self.gcc, clip)
        if self.audio_kind == "wave":
            return mi.waveform_input(observation, self.gcc, clip)
        if self.audio_kind == "paper":
            return audio_features(observation.audio, AudioFeatureConfig.paper()).astype(np.float16)
        return None

    def make_inputs(self, audio: np.ndarray | None, observed_px: np.ndarray, calibration: Calibration,
                    localisation: np.ndarray | None = None, audio_quality: np.ndarray | None = None) -> list:
        """The network's input tensors for a batch: audio (B, ...) features, observed (B, 65, 2) wrist px, raw
        localisation features (B, F) for the models that use them, (B, 2) `perception.models.quality.audio_quality`
        rows for a model with `quality` (its track part is computed here from `observed_px`)."""
        out = []
        if self.audio_kind == "gcc":
            a = np.asarray(audio, dtype=np.float32)
            out.append(torch.from_numpy(np.concatenate([a, mi.srp_frames(a, calibration, self.gcc)], axis=-1)))
        elif self.audio_kind is not None:
            out.append(torch.from_numpy(np.asarray(audio, dtype=np.float32)))
        if self.takes_track:
            if self.config == "paper":
                rel = np.stack([self.normalizer.transform(make_relative(o)) for o in observed_px])
                out.append(torch.from_numpy(rel.astype(np.float32)))
            else:
                out.append(torch.from_numpy(mi.track_features(observed_px, calibration, self.ref_xy)))
        if self.localisation is not None:
            if localisation is None:
                raise ValueError(f"{self.name} needs its localisation features")
            out.append(torch.from_numpy(self.localisation.standardise(localisation)))
        if self.quality:
            if audio_quality is None:
                raise ValueError(f"{self.name} needs the audio-quality rows of its inputs")
            out.append(torch.from_numpy(mq.quality_array(audio_quality, observed_px, calibration)))
        return out

    def without_audio(self, mask: np.ndarray, audio: np.ndarray | None, localisation: np.ndarray | None,
                      audio_quality: np.ndarray | None) -> tuple:
        """Modality dropout: copies of a batch's audio-derived inputs with the rows where `mask` (B,) is True
        replaced by their encoding of a missing recording: all-zero audio features (what a silent clip gives: its
        GCC frames are gated to zero), NaN localisation features (each then enters as missing: z-score 0, missing
        flag 1, encoding 0), the audio quality of a silent clip. The track inputs are left alone."""
        mask = np.asarray(mask, dtype=bool)
        if audio is not None:
            audio = np.array(audio, copy=True)
            audio[mask] = 0
        if localisation is not None:
            localisation = np.array(localisation, dtype=np.float64, copy=True)
            localisation[mask] = np.nan
        if audio_quality is not None:
            audio_quality = np.array(audio_quality, dtype=np.float64, copy=True)
            audio_quality[mask] = mq.SILENT_AUDIO_QUALITY
        return audio, localisation, audio_quality

    # --- outputs ------------------------------------------------------------------------------------------------
    def targets(self, complete_px: np.ndarray, end_xy_m: np.ndarray, observed_px: np.ndarray,
                calibration: Calibration) -> torch.Tensor:
        """Training targets in the network's output space, from truth."""
        if self.output_kind == "paper":
            t = np.stack([self.normalizer.transform(make_relative(c)) for c in complete_px])
        elif self.output_kind == "post":
            last = mi.table_xy(observed_px[:, -1], calibration)
            t = (mi.post_targets_xy(complete_px, end_xy_m, calibration) - last[:, None]) / mi.XY_SCALE_M
        else:
            t = (mi.complete_targets_xy(complete_px, end_xy_m, calibration) - self.ref_xy) / mi.XY_SCALE_M
        return torch.from_numpy(t.astype(np.float32))

    def loss(self, output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """'paper': the authors' sum-reduced MSE; otherwise the mean squared error over the points with the end point
        weighted `end_weight` times."""
        if self.output_kind == "paper":
            return torch.nn.functional.mse_loss(output, target, reduction="sum")
        w = torch.ones(output.shape[1])
        w[-1] = self.end_weight
        return (((output - target) ** 2).sum(-1) * w).mean() / w.mean()

    def decode(self, output: np.ndarray, observed_px: np.ndarray,
               calibration: Calibration) -> tuple[np.ndarray, np.ndarray]:
        """Network outputs -> (B, 135, 2) wrist px and (B, 2) end xy (m)."""
        if self.output_kind == "paper":
            traj = np.stack([from_relative(self.normalizer.inverse_transform(o), obs[0])
                             for o, obs in zip(output, observed_px)])
            return traj, mi.table_xy(traj[:, -1], calibration)
        if self.output_kind == "post":
            last = mi.table_xy(observed_px[:, -1], calibration)
            xy = output * mi.XY_SCALE_M + last[:, None]
            post_px = calibration.xy_to_wrist_px(xy.reshape(-1, 2)).reshape(xy.shape)
            return np.concatenate([observed_px, post_px], axis=1), xy[:, -1]
        xy = output * mi.XY_SCALE_M + self.ref_xy
        return calibration.xy_to_wrist_px(xy.reshape(-1, 2)).reshape(xy.shape), xy[:, -1]

    # --- EndPointModel ------------------------------------------------------------------------------------------
    def forward_arrays(self, audio, observed_px: np.ndarray, calibration: Calibration,
                       localisation: np.ndarray | None = None, audio_quality: np.ndarray | None = None) -> np.ndarray:
        with torch.no_grad():
            inputs = self.make_inputs(audio, observed_px, calibration, localisation, audio_quality)
            members = [self.net] + self.extra_members
            if inputs and inputs[0].shape[0] == 1:         # one drop (the robot's case): the traced networks
                members = [self._traced(m, inputs) for m in members]   # (eval mode is part of the trace)
            else:
                self.net.eval()
            out = members[0](*inputs).numpy().astype(np.float64)
            for member in members[1:]:
                out += member(*inputs).numpy().astype(np.float64)
        return out / len(members)

    def _traced(self, member: torch.nn.Module, inputs: list) -> Callable:
        """`member` recorded by `torch.jit.trace` for inputs of these shapes, kept: the same operations in the same
        order (identical outputs), without the Python cost of calling the modules (about a third of a one-drop
        forward pass; `torch.export` saves nothing). Not frozen: it reads the member's parameters, so it follows
        their in-place training. Eval mode is recorded (dropout off): for inference only. Where tracing is not
        available (TorchScript is deprecated in torch 2.x), the member itself."""
        key = (member,) + tuple((tuple(t.shape), t.dtype) for t in inputs)
        fn = self._trace_cache.get(key)
        if fn is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", torch.jit.TracerWarning)   # shapes are part of the key
                warnings.simplefilter("ignore", DeprecationWarning)
                try:
                    fn = torch.jit.trace(member.eval(), tuple(inputs), check_trace=False)
                except Exception:                      # noqa: BLE001 - any tracing failure: run the member as is
                    fn = member
            self._trace_cache[key] = fn
        return fn

    def _predict_batch(self, observations: list[Observation], calibration: Calibration) -> list[Prediction]:
        observed = np.stack([o.observed_px for o in observations])
        audio, impacts = [], []
        quality = np.stack([mq.audio_quality(o.audio, o.sample_rate) for o in observations]) if self.quality else None
        for o in observations:
            # One HighpassedClip per drop: its audio features and its localisation features filter the audio once
            # (the audio features first: the localiser's windows inside the GCC crop reuse its causal filter).
            clip = HighpassedClip(o.audio, o.sample_rate)
            if self.audio_kind:
                audio.append(self.audio_feature(o, clip))
            if self.localisation is not None:
                impacts.append(self.localisation.impacts(o, clip))
        loc = self.localisation.raw(np.stack(impacts), observed, calibration) if impacts else None
        out = self.forward_arrays(np.stack(audio) if audio else None, observed, calibration, loc, quality)
        traj, end = self.decode(out, observed, calibration)
        return [Prediction(t, e) for t, e in zip(traj, end)]

    def state(self) -> dict[str, Any]:
        return {"config": self.config, "ref_xy": self.ref_xy.tolist(), "gcc": self.gcc.to_dict(),
                "normalizer": None if self.normalizer is None else self.normalizer.to_dict(),
                "net_kwargs": self.net_kwargs, "state_dict": self.net.state_dict(),
                "localisation": None if self.localisation is None else self.localisation.to_dict(),
                "extra_state_dicts": [m.state_dict() for m in self.extra_members], "end_weight": self.end_weight,
                "quality": self.quality}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> "NetworkModel":
        norm = state.get("normalizer")
        return cls(state["config"], state["ref_xy"], GccConfig.from_dict(state["gcc"]),
                   TrackNormalizer.from_dict(norm) if norm else None, state.get("net_kwargs", {}),
                   state["state_dict"], state.get("localisation"), state.get("extra_state_dicts"),
                   state.get("end_weight", END_WEIGHT), bool(state.get("quality", False)))

    def describe(self) -> str:
        k = 1 + len(self.extra_members)
        members = f", ensemble of {k}" if k > 1 else ""
        quality = ", quality inputs" if self.quality else ""
        return f"{self.name} ({self.config}, {nets.count_parameters(self.net):,} parameters{members}{quality})"

    def members(self) -> list["NetworkModel"]:
        """The ensemble's members as single models (a single model: itself, copied)."""
        state = self.state()
        out = []
        for sd in [state["state_dict"]] + list(state["extra_state_dicts"]):
            m = type(self).from_state(dict(state, state_dict=sd, extra_state_dicts=[]))
            m.training = dict(self.training)
            out.append(m)
        return out

    @classmethod
    def ensemble(cls, models: Sequence["NetworkModel"]) -> "NetworkModel":
        """One model averaging the outputs of several trained copies (same configuration, reference point, input
        statistics; e.g. different seeds). Raises ValueError when they differ."""
        first = models[0]
        for m in models[1:]:
            if type(m) is not type(first) or m.config != first.config or not np.allclose(m.ref_xy, first.ref_xy) \
                    or (m.localisation is None) != (first.localisation is None) or \
                    (m.localisation is not None and not m.localisation.same_statistics(first.localisation)) or \
                    m.quality != first.quality:
                raise ValueError("ensemble members must share model, configuration, reference point and input "
                                 "statistics (train them on the same dataset)")
        sds = [m.net.state_dict() for m in models[1:]]
        for m in models[1:]:
            sds += [x.state_dict() for x in m.extra_members]
        state = dict(first.state(), extra_state_dicts=[x.state_dict() for x in first.extra_members] + sds)
        out = type(first).from_state(state)
        out.training = dict(first.training)
        return out


@register
class MultimodalModel(NetworkModel):
    name = "multimodal"
    uses_localisation = True
    supports_quality = True

    def build_net(self):
        if self.config == "paper":
            return nets.PaperMultimodalNet()
        return nets.MultimodalNet(self.gcc.n_lags, len(mi.SRP_AZIMUTHS_RAD),
                                  n_localisation=self.localisation.n_inputs,
                                  n_quality=mq.N_QUALITY if self.quality else 0, **self.net_kwargs)


@register
class B2Model(NetworkModel):
    name = "b2"
    audio_kind = "wave"
    takes_track = False
    output_kind = "complete"
    uses_track = False

    def build_net(self):
        n = self.gcc.window_samples // mi.B2_DECIMATE
        return nets.B2DelayCNN(n, **self.net_kwargs)


@register
class B3Model(NetworkModel):
    name = "b3"
    audio_kind = None
    uses_audio = False

    def build_net(self):
        return nets.B3SocialLite(**self.net_kwargs)


@register
class B4Model(NetworkModel):
    name = "b4"
    takes_track = False
    output_kind = "complete"
    uses_track = False

    def build_net(self):
        return nets.B4SeldLite(self.gcc.n_lags, len(mi.SRP_AZIMUTHS_RAD), **self.net_kwargs)


@register
class B5Model(NetworkModel):
    name = "b5"
    supports_quality = True

    def build_net(self):
        return nets.B5Fusion(self.gcc.n_lags, len(mi.SRP_AZIMUTHS_RAD),
                             n_quality=mq.N_QUALITY if self.quality else 0, **self.net_kwargs)


NETWORK_MODELS = ("multimodal", "b2", "b3", "b4", "b5")
