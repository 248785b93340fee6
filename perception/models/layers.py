"""Network building blocks shared by the multimodal model and the learned baselines (torch).

Shapes: B = batch, T = audio frames, 65 observed points, 70 post points, 135 = 65 + 70.

- `GccAudioEncoder`: the default audio branch over GCC-PHAT frames (perception.audio.gcc): a per-frame projection
  of the 21 pair correlations and the 7 levels, three 1-D convolutions over time (the first with stride 2), and
  attention pooling with a few learned queries -> (B, T', width) sequence and (B, pooled) summary.
- `TrackEncoder`: the default trajectory branch over the observed track on the table plane: MLPs over the whole
  track and over its last points -> (B, 256).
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
    """(B, T, 21 * lags + 7 [+ n_srp]) GCC-PHAT frames [and their steered response over n_srp azimuths] ->
    sequence (B, ceil(T / 2), width), summary (B, heads * width).

    A per-frame projection of the 21 pair correlations, the 7 levels and the steered response, three 1-D convolutions over time (the
    first with stride 2, the last dilated: a receptive field of about 100 ms, a few impacts), and attention pooling
    with `heads` learned queries. No recurrent layer: on a CPU a GRU over the frames costs most of a training step.

    Args:
        n_lags: lags per pair in the features (2 * max_lag + 1).
        width: channels of the projection and the convolutions.
        heads: learned attention-pooling queries.
        dropout: dropout after the projection.
    """

    def __init__(self, n_lags: int, n_srp: int = 0, width: int = 96, heads: int = 4, dropout: float = 0.1):
        super().__init__()
        self.n_gcc = N_PAIRS * n_lags
        self.n_srp = n_srp
        srp_width = 32 if n_srp else 0
        self.gcc_proj = nn.Linear(self.n_gcc, width - 16 - srp_width)
        self.level_proj = nn.Linear(N_CHANNELS, 16)
        self.srp_proj = nn.Linear(n_srp, srp_width) if n_srp else None
        self.norm = nn.LayerNorm(width)
        self.drop = nn.Dropout(dropout)
        self.conv1 = nn.Conv1d(width, width, kernel_size=5, stride=2, padding=2)
        self.conv2 = nn.Conv1d(width, width, kernel_size=5, padding=2)
        self.conv3 = nn.Conv1d(width, width, kernel_size=5, padding=4, dilation=2)
        self.attn = nn.Conv1d(width, heads, kernel_size=1)
        self.out_dim = heads * width
        self.seq_dim = width

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n_level = self.n_gcc + N_CHANNELS
        parts = [self.gcc_proj(x[..., :self.n_gcc]), self.level_proj(x[..., self.n_gcc:n_level])]
        if self.srp_proj is not None:
            parts.append(self.srp_proj(x[..., n_level:n_level + self.n_srp]))
        h = self.drop(torch.relu(self.norm(torch.cat(parts, dim=-1)))).transpose(1, 2)  # (B, width, T)
        h = torch.relu(self.conv1(h))                              # (B, width, T')
        h = h + torch.relu(self.conv2(h))
        h = h + torch.relu(_dilated_conv(self.conv3, h))
        w = torch.softmax(self.attn(h), dim=2)                     # (B, heads, T')
        pooled = torch.einsum("bht,bct->bhc", w, h).flatten(1)     # (B, heads * width)
        return h.transpose(1, 2), pooled


def _dilated_conv(conv: nn.Conv1d, x: torch.Tensor) -> torch.Tensor:
    """`conv(x)` for a stride-1 Conv1d with dilation 2 and padding 2 * (kernel // 2), computed as the undilated kernel
    over the even and over the odd samples (the same products and sums: on the CPU, torch's dilated convolution is a
    slow per-channel loop, several times slower than two undilated ones)."""
    k = conv.kernel_size[0]
    if (conv.dilation[0] != 2 or conv.stride[0] != 1 or conv.groups != 1 or conv.padding_mode != "zeros"
            or conv.padding[0] != 2 * (k // 2) or k % 2 == 0 or x.shape[-1] < 2 * k):
        return conv(x)
    out = x.new_empty(x.shape[:-2] + (conv.out_channels, x.shape[-1]))
    for parity in (0, 1):
        out[..., parity::2] = nn.functional.conv1d(x[..., parity::2], conv.weight, conv.bias, padding=k // 2)
    return out


class TrackEncoder(nn.Module):
    """(B, 65, F) observed track features -> (B, out_dim): an MLP over the whole track and one over its last
    `tail` points (where the object left the view, at full weight)."""

    def __init__(self, n_in: int, n_steps: int = 65, hidden: int = 128, tail: int = 8):
        super().__init__()
        self.tail = tail
        self.whole = nn.Sequential(nn.Linear(n_steps * n_in, 2 * hidden), nn.ReLU(), nn.Linear(2 * hidden, hidden),
                                   nn.ReLU())
        self.last = nn.Sequential(nn.Linear(tail * n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.out_dim = 2 * hidden

    def forward(self, track: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.whole(track.flatten(1)), self.last(track[:, -self.tail:].flatten(1))], dim=-1)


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
                             "spectrograms (perception.audio.features, kind 'paper')")
        h = self.conv(spec[:, None])                    # (B, 64, 555, 1, 1)
        x = h[..., 0, 0].permute(2, 0, 1)               # (T', B, 64)
        x = torch.tanh(self.ln(self.gru1(x)))
        x = torch.tanh(self.gru2(x))
        return x.permute(1, 2, 0)                       # (B, 128, 555)
