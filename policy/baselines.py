"""Regression baselines of the paper's Table (MLP, CNN, Transformer): target o → one action sequence.

They see the same normalised data as the flow policy and are trained with MSE to U1 for the same
number of iterations; being deterministic, they can only produce the conditional mean of the demos.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from data.curves import N_SAMPLES
from policy.actions import CHANNELS

REGRESSORS = ("mlp", "cnn", "transformer")


@dataclass(frozen=True)
class RegressorConfig:
    """Sizes of a regression baseline.

    Attributes:
        kind: 'mlp', 'cnn' or 'transformer'.
        n_steps: Sequence length N. channels: Action channels. cond_dim: Condition size.
        width: Hidden width. layers: Hidden layers (MLP), upsampling stages (CNN) or decoder layers.
        heads: Attention heads (transformer).
    """

    kind: str = "mlp"
    n_steps: int = N_SAMPLES
    channels: int = CHANNELS
    cond_dim: int = 2
    width: int = 256
    layers: int = 3
    heads: int = 4

    def __post_init__(self) -> None:
        if self.kind not in REGRESSORS:
            raise ValueError(f"unknown regressor {self.kind!r}; choose one of {', '.join(REGRESSORS)}")

    def to_dict(self) -> dict:
        return asdict(self)


class MLPRegressor(nn.Module):
    def __init__(self, c: RegressorConfig) -> None:
        super().__init__()
        dims = [c.cond_dim] + [c.width] * c.layers
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            layers += [nn.Linear(a, b), nn.SiLU()]
        self.net = nn.Sequential(*layers, nn.Linear(c.width, c.n_steps * c.channels))
        self.c = c

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        return self.net(cond).view(-1, self.c.n_steps, self.c.channels)  # (B, N, C)


class CNNRegressor(nn.Module):
    """Linear lift to a short sequence, then transposed convolutions doubling it to N."""

    def __init__(self, c: RegressorConfig) -> None:
        super().__init__()
        self.c = c
        self.stages = 3
        if c.n_steps % (2**self.stages):
            raise ValueError(f"the CNN baseline needs N divisible by {2**self.stages}, got {c.n_steps}")
        self.base_len = c.n_steps // 2**self.stages
        ch = c.width // 2
        self.lift = nn.Sequential(nn.Linear(c.cond_dim, c.width), nn.SiLU(), nn.Linear(c.width, ch * self.base_len))
        ups: list[nn.Module] = []
        for _ in range(self.stages):
            ups += [nn.ConvTranspose1d(ch, ch, 4, stride=2, padding=1), nn.SiLU(), nn.Conv1d(ch, ch, 5, padding=2), nn.SiLU()]
        self.up = nn.Sequential(*ups)
        self.out = nn.Conv1d(ch, c.channels, 5, padding=2)
        self.ch = ch

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        h = self.lift(cond).view(-1, self.ch, self.base_len)  # (B, ch, N/8)
        return self.out(self.up(h)).transpose(1, 2)  # (B, N, C)


class TransformerRegressor(nn.Module):
    """Learned per-timestep queries decoded against condition tokens (self- and cross-attention)."""

    def __init__(self, c: RegressorConfig) -> None:
        super().__init__()
        self.c = c
        d = c.width // 2
        self.queries = nn.Parameter(torch.randn(1, c.n_steps, d) * 0.02)
        self.cond = nn.Sequential(nn.Linear(c.cond_dim, d), nn.SiLU(), nn.Linear(d, 4 * d))
        layer = nn.TransformerDecoderLayer(d, c.heads, 4 * d, dropout=0.0, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, num_layers=max(1, c.layers - 1))
        self.out = nn.Linear(d, c.channels)
        self.d = d

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        b = cond.shape[0]
        mem = self.cond(cond).view(b, 4, self.d)  # (B, 4, d)
        x = self.decoder(self.queries.expand(b, -1, -1), mem)  # (B, N, d)
        return self.out(x)  # (B, N, C)


def make_regressor(c: RegressorConfig) -> nn.Module:
    return {"mlp": MLPRegressor, "cnn": CNNRegressor, "transformer": TransformerRegressor}[c.kind](c)
