"""Network building blocks shared by the multimodal model and the learned baselines (torch).

Shapes: B = batch, T = audio frames, 65 observed points, 70 post points, 135 = 65 + 70.

- `GccAudioEncoder`: the default audio branch over GCC-PHAT frames (perception.gcc_features): a per-frame projection
  of the 21 pair correlations and the 7 levels, two 1-D convolutions over time (the first with stride 2), a BiGRU,
  and attention pooling with a few learned queries -> (B, T', 128) sequence and (B, pooled) summary.
- `TrackEncoder`: the default trajectory branch over the observed track on the table plane: a GRU over the 65 steps
  plus a linear read of the whole track -> (B, 256).
- `StepDecoder`: the per-step decoder: a context vector and a learned embedding per output step through a small MLP
  -> (B, steps, 2).
- `PaperAudioEncoder`: the authors' Conv3d audio branch (shared/facts/paper.md), for the `paper` configuration.
"""
from __future__ import annotations

import torch
from torch import nn

N_PAIRS = 21
N_CHANNELS = 7


class GccAudioEncoder(nn.Module):
    """(B, T, 21 * lags + 7) GCC-PHAT frames -> sequence (B, ceil(T / 2), 2 * gru_hidden), summary (B, heads * 2 gru).

    Args:
        n_lags: lags per pair in the features (2 * max_lag + 1).
        width: channels of the per-frame projection and the convolutions.
        gru_hidden: hidden size of each direction of the BiGRU.
        heads: learned attention-pooling queries.
        dropout: dropout after the projection.
    """

    def __init__(self, n_lags: int, width: int = 96, gru_hidden: int = 64, heads: int = 4, dropout: float = 0.1):
        super().__init__()
        self.n_gcc = N_PAIRS * n_lags
        self.gcc_proj = nn.Linear(self.n_gcc, width - 16)
        self.level_proj = nn.Linear(N_CHANNELS, 16)
        self.norm = nn.LayerNorm(width)
        self.drop = nn.Dropout(dropout)
        self.conv1 = nn.Conv1d(width, width, kernel_size=5, stride=2, padding=2)
        self.conv2 = nn.Conv1d(width, width, kernel_size=5, padding=2)
        self.gru = nn.GRU(width, gru_hidden, batch_first=True, bidirectional=True)
        self.attn = nn.Linear(2 * gru_hidden, heads)
        self.out_dim = heads * 2 * gru_hidden
        self.seq_dim = 2 * gru_hidden

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        gcc, level = x[..., :self.n_gcc], x[..., self.n_gcc:]
        h = torch.cat([self.gcc_proj(gcc), self.level_proj(level)], dim=-1)
        h = self.drop(torch.relu(self.norm(h)))                   # (B, T, width)
        h = torch.relu(self.conv1(h.transpose(1, 2)))             # (B, width, T')
        h = h + torch.relu(self.conv2(h))
        seq, _ = self.gru(h.transpose(1, 2))                      # (B, T', 2 gru)
        w = torch.softmax(self.attn(seq), dim=1)                  # (B, T', heads)
        pooled = torch.einsum("bth,btc->bhc", w, seq).flatten(1)  # (B, heads * 2 gru)
        return seq, pooled


class TrackEncoder(nn.Module):
    """(B, 65, F) observed track features -> (B, out_dim): GRU final state + a linear read of the whole track."""

    def __init__(self, n_in: int, n_steps: int = 65, hidden: int = 128):
        super().__init__()
        self.gru = nn.GRU(n_in, hidden, batch_first=True)
        self.flat = nn.Linear(n_steps * n_in, hidden)
        self.out_dim = 2 * hidden

    def forward(self, track: torch.Tensor) -> torch.Tensor:
        _, h = self.gru(track)
        return torch.cat([h[-1], torch.relu(self.flat(track.flatten(1)))], dim=-1)


class StepDecoder(nn.Module):
    """Context (B, C) -> (B, steps, 2): one shared MLP applied per output step to [context, step embedding]."""

    def __init__(self, context_dim: int, steps: int, embed: int = 32, hidden: int = 128, dropout: float = 0.1):
        super().__init__()
        self.steps = steps
        self.embed = nn.Parameter(torch.randn(steps, embed) * 0.1)
        self.mlp = nn.Sequential(nn.Linear(context_dim + embed, hidden), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(hidden, 64), nn.ReLU(), nn.Linear(64, 2))

    def forward(self, context: torch.Tensor) -> torch.Tensor:
        B = context.shape[0]
        ctx = context[:, None, :].expand(B, self.steps, context.shape[1])
        emb = self.embed[None].expand(B, -1, -1)
        return self.mlp(torch.cat([ctx, emb], dim=-1))


class _PaperBiGRU(nn.Module):
    """The authors' bidirectional GRU encoder, sequence-first (T, B, 64) -> (T, B, 128).

    Their encoder class also creates a `spatial_embedding` Linear(64, 64) that its forward pass never uses; it is
    kept so that the network has the authors' 1,505,764 parameters.
    """

    def __init__(self):
        super().__init__()
        self.encoder = nn.GRU(64, 64, 1, bidirectional=True)
        self.spatial_embedding = nn.Linear(64, 64)   # unused, as in the authors' code

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.encoder(x)
        return out


class PaperAudioEncoder(nn.Module):
    """The authors' audio branch: (B, 559, 257, 14) spectrograms -> (B, 128, 555) (shared/facts/paper.md).

    Four blocks Conv3d -> ReLU -> BatchNorm3d -> MaxPool3d over (time, frequency, channel), then
    BiGRU(64) -> Linear 128->64 -> tanh -> BiGRU(64) -> tanh.
    """

    INPUT_SHAPE = (559, 257, 14)
    SPEC = ((1, (5, 5, 14), (1, 1, 3), (1, 8, 1), (1, 4, 1)),
            (64, (5, 5, 7), (1, 1, 2), (1, 8, 1), (1, 4, 1)),
            (64, (3, 3, 5), (1, 1, 1), (1, 4, 1), (1, 2, 1)),
            (64, (3, 3, 3), (1, 0, 0), (1, 4, 1), (1, 2, 1)))

    def __init__(self):
        super().__init__()
        blocks = []
        for c_in, k, pad, pool, stride in self.SPEC:
            blocks += [nn.Conv3d(c_in, 64, k, padding=pad), nn.ReLU(), nn.BatchNorm3d(64),
                       nn.MaxPool3d(pool, stride=stride)]
        self.conv = nn.Sequential(*blocks)
        self.gru1 = _PaperBiGRU()
        self.ln = nn.Linear(128, 64)
        self.gru2 = _PaperBiGRU()

    def forward(self, spec: torch.Tensor) -> torch.Tensor:
        if tuple(spec.shape[1:]) != self.INPUT_SHAPE:
            raise ValueError(f"paper audio branch: input {tuple(spec.shape[1:])}, it needs (B, 559, 257, 14) "
                             "spectrograms (perception.audio_features, kind 'paper')")
        h = self.conv(spec[:, None])                    # (B, 64, 555, 1, 1)
        x = h[..., 0, 0].permute(2, 0, 1)               # (T', B, 64)
        x = torch.tanh(self.ln(self.gru1(x)))
        x = torch.tanh(self.gru2(x))
        return x.permute(1, 2, 0)                       # (B, 128, 555)
