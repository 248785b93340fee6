"""The torch networks: the multimodal model (`default` and `paper` configurations) and the learned baselines B2-B5.

Every network maps model inputs (built by `perception.models.inputs`) to trajectory outputs:

| network | inputs | output |
| --- | --- | --- |
| `MultimodalNet` (default) | GCC + SRP frames (B, T, D), track (B, 65, 7) | (B, 70, 2) post points, table plane, rel. to the last observed point |
| `PaperMultimodalNet` | spectrograms (B, 559, 257, 14), relative normalised track (B, 65, 2) | (B, 135, 2) in [0, 1] |
| `B2DelayCNN` | waveform crop (B, S, 7) | (B, 135, 2) table plane, rel. to the reference point |
| `B3SocialLite` | track (B, 65, 7) | (B, 70, 2) rel. to the last observed point |
| `B4SeldLite` | GCC + SRP frames | (B, 135, 2) rel. to the reference point |
| `B5Fusion` | GCC + SRP frames, track (optionally the quality inputs, B, 4) | (B, 70, 2) rel. to the last observed point |

Table-plane outputs are in units of `perception.models.inputs.XY_SCALE_M` (0.1 m).
"""
from __future__ import annotations

import torch
from torch import nn

from perception.models.layers import GccAudioEncoder, PaperAudioEncoder, StepDecoder, TrackEncoder

OBS = 65
POST = 70
COMPLETE = 135


class MultimodalNet(nn.Module):
    """The default multimodal network: audio encoder, trajectory encoder, fusion, per-step decoder.

    The audio encoder reads GCC-PHAT frames and their steered response (where each impact came from, and when); the
    trajectory encoder reads the observed track on the table plane; with `n_localisation`, a third branch reads the
    classical per-impact localisation features (bearings, triangulation with the track line, timing, levels); their
    summaries (and, with `n_quality`, the sensor-quality inputs of `perception.models.quality`: clip SNR, dead
    channels, track cut) are fused by an MLP into one context, and a per-step decoder
    turns the context and a learned embedding of each of the 70 unseen steps into that step's position. The 65
    observed points complete the 135-point trajectory as they were observed.
    """

    def __init__(self, n_lags: int, n_srp: int = 0, track_features: int = 7, width: int = 96, fusion: int = 256,
                 dropout: float = 0.1, n_localisation: int = 0, n_quality: int = 0):
        super().__init__()
        self.audio = GccAudioEncoder(n_lags, n_srp, width=width, dropout=dropout)
        self.track = TrackEncoder(track_features)
        self.n_quality = n_quality
        self.localisation = None
        extra = 0
        if n_localisation:
            extra = 128
            self.localisation = nn.Sequential(nn.Linear(n_localisation, 128), nn.ReLU(), nn.Dropout(dropout),
                                              nn.Linear(128, extra), nn.ReLU())
        self.fusion = nn.Sequential(nn.Linear(self.audio.out_dim + self.track.out_dim + extra + n_quality, fusion),
                                    nn.ReLU(),
                                    nn.Dropout(dropout), nn.Linear(fusion, fusion), nn.ReLU())
        self.decoder = StepDecoder(fusion, POST, dropout=dropout)

    def forward(self, audio: torch.Tensor, track: torch.Tensor, localisation: torch.Tensor | None = None,
                quality: torch.Tensor | None = None):
        _, a = self.audio(audio)
        parts = [a, self.track(track)]
        if self.localisation is not None:
            parts.append(self.localisation(localisation))
        if self.n_quality:
            parts.append(quality)          # (B, n_quality) straight into the fusion layer
        return self.decoder(self.fusion(torch.cat(parts, dim=-1)))


class PaperMultimodalNet(nn.Module):
    """The authors' multimodal network, layer by layer (shared/facts/paper.md), 1,505,764 parameters.

    Inputs: spectrograms (B, 559, 257, 14) and the relative, min-max normalised observed track (B, 65, 2).
    Output: (B, 135, 2) normalised relative complete trajectory (sigmoid).
    """

    def __init__(self):
        super().__init__()
        self.audio = PaperAudioEncoder()
        self.vision_encoder1 = nn.Linear(65, 256)
        self.vision_encoder2 = nn.Linear(256, 555)
        self.vision_encoder3 = nn.Linear(2, 128)
        self.fusion_module1 = nn.Linear(555, 256)
        self.fusion_module2 = nn.Linear(256, 135)
        self.traj_predictor1 = nn.Linear(256, 64)
        self.dropout = nn.Dropout(0.2)
        self.traj_predictor2 = nn.Linear(64, 16)
        self.dropout1 = nn.Dropout(0.1)
        self.traj_predictor3 = nn.Linear(16, 2)

    def forward(self, spec: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        v = torch.relu(self.vision_encoder1(obs.transpose(1, 2)))       # (B, 2, 256)
        v = torch.relu(self.vision_encoder2(v)).transpose(1, 2)         # (B, 555, 2)
        v = torch.relu(self.vision_encoder3(v)).transpose(1, 2)         # (B, 128, 555)
        a = self.audio(spec)                                            # (B, 128, 555)
        x = torch.cat([a, v], dim=1)                                    # (B, 256, 555)
        x = self.fusion_module2(torch.relu(self.fusion_module1(x)))     # (B, 256, 135)
        x = x.transpose(1, 2)                                           # (B, 135, 256)
        x = self.dropout(torch.relu(self.traj_predictor1(x)))
        x = self.dropout1(torch.relu(self.traj_predictor2(x)))
        return torch.sigmoid(self.traj_predictor3(x))                  # (B, 135, 2)


class B2DelayCNN(nn.Module):
    """B2, audio-delay CNN: the 7-channel waveform as a (S, 7) image through three convolutions with kernels
    (16, 7), (8, 7), (4, 7), each followed by batch normalisation and max pooling over time, then an MLP ->
    (B, 135, 2).

    The first (16, 7) kernel spans all 7 microphones of the (S, 7) image: without padding across the channels it
    leaves a width of one, i.e. it is a 1-D convolution over time with the 7 microphones as input channels (so the
    kernel sees the delays between them), and that is how it is computed here (a Conv2d over a width-7 image costs
    ten times more on a CPU for the same result). The later (8, 7) and (4, 7) kernels, padded across the width-one
    feature map, reduce to (8, 1) and (4, 1). Pooling acts on time only.
    """

    def __init__(self, n_samples: int, channels: tuple[int, int, int] = (16, 32, 32), pools=(8, 8, 8),
                 hidden: int = 256, dropout: float = 0.2):
        super().__init__()
        layers, c_in = [], 7
        for c, k, p in zip(channels, (16, 8, 4), pools):
            layers += [nn.Conv1d(c_in, c, k, padding=k // 2), nn.BatchNorm1d(c), nn.ReLU(), nn.MaxPool1d(p)]
            c_in = c
        self.conv = nn.Sequential(*layers)
        self.time_pool = nn.AdaptiveAvgPool1d(16)
        self.mlp = nn.Sequential(nn.Flatten(), nn.Linear(c_in * 16, hidden), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(hidden, COMPLETE * 2))

    def forward(self, wave: torch.Tensor) -> torch.Tensor:
        h = self.time_pool(self.conv(wave.transpose(1, 2)))        # (B, C, 16)
        return self.mlp(h).view(-1, COMPLETE, 2)


class B3SocialLite(nn.Module):
    """B3, Social-GAN-lite: 2-D points embedded to 64, LSTM encoder (64), LSTM decoder (128) that predicts the step
    between consecutive positions for the 70 unseen points, recursively from the last observed point.

    Our track features carry 7 numbers per point (the table-plane position relative to the reference point and to
    the last observed point, and its direction and distance from the microphone array,
    `perception.models.inputs.track_features`); the embedding reads all 7.
    """

    def __init__(self, track_features: int = 7, embed: int = 64, enc_hidden: int = 64, dec_hidden: int = 128):
        super().__init__()
        self.embed = nn.Linear(track_features, embed)
        self.encoder = nn.LSTM(embed, enc_hidden, batch_first=True)
        self.step_embed = nn.Linear(2, embed)
        self.init_h = nn.Linear(enc_hidden, dec_hidden)
        self.decoder = nn.LSTMCell(embed, dec_hidden)
        self.out = nn.Linear(dec_hidden, 2)
        self.enc_hidden = enc_hidden

    def encode(self, track: torch.Tensor) -> torch.Tensor:
        _, (h, _) = self.encoder(torch.relu(self.embed(track)))
        return h[-1]                                                    # (B, 64)

    def forward(self, track: torch.Tensor) -> torch.Tensor:
        h_enc = self.encode(track)
        h = torch.tanh(self.init_h(h_enc))
        c = torch.zeros_like(h)
        pos = torch.zeros(track.shape[0], 2, dtype=track.dtype)          # last observed point = origin
        step = track[:, -1, 2:4] - track[:, -2, 2:4]                     # last observed step
        out = []
        for _ in range(POST):
            h, c = self.decoder(torch.relu(self.step_embed(step)), (h, c))
            step = self.out(h)
            pos = pos + step
            out.append(pos)
        return torch.stack(out, dim=1)                                  # (B, 70, 2)


class B4SeldLite(nn.Module):
    """B4, SELDnet-lite: the multimodal model's audio branch alone, straight to the per-step trajectory decoder."""

    def __init__(self, n_lags: int, n_srp: int = 0, width: int = 96, dropout: float = 0.1):
        super().__init__()
        self.audio = GccAudioEncoder(n_lags, n_srp, width=width, dropout=dropout)
        self.decoder = StepDecoder(self.audio.out_dim, COMPLETE, dropout=dropout)

    def forward(self, audio: torch.Tensor) -> torch.Tensor:
        _, a = self.audio(audio)
        return self.decoder(a)                                          # (B, 135, 2)


class B5Fusion(nn.Module):
    """B5: B3's encoder output and B4's audio-encoder output (attention-pooled) fused by one linear layer, reshaped
    to the 70 unseen points; with `n_quality`, the sensor-quality inputs (as the multimodal network's) enter that
    layer too."""

    def __init__(self, n_lags: int, n_srp: int = 0, track_features: int = 7, width: int = 96, dropout: float = 0.1,
                 n_quality: int = 0):
        super().__init__()
        self.social = B3SocialLite(track_features)
        self.audio = GccAudioEncoder(n_lags, n_srp, width=width, dropout=dropout)
        self.n_quality = n_quality
        self.fuse = nn.Linear(self.social.enc_hidden + self.audio.out_dim + n_quality, POST * 2)

    def forward(self, audio: torch.Tensor, track: torch.Tensor, quality: torch.Tensor | None = None) -> torch.Tensor:
        _, a = self.audio(audio)
        parts = [self.social.encode(track), a]
        if self.n_quality:
            parts.append(quality)          # (B, n_quality)
        return self.fuse(torch.cat(parts, dim=-1)).view(-1, POST, 2)


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
