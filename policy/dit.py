"""The paper's velocity network v_θ(U_τ, τ, o): action encoder → DiT blocks → 1-D CNN action decoder.

- Action Encoder: linear layers per timestep (or per temporal patch of p timesteps), plus a learned
  position embedding.
- State Encoder: linear projections of the target o into a few condition tokens.
- DiT blocks: temporal self-attention, cross-attention to the state tokens and an MLP, each
  modulated by τ through adaLN (scale, shift, gate; gates zero-initialised so every block starts as
  the identity).
- Action Decoder: a 1-D CNN over time back to the action channels; its last layer is zero-initialised
  so the initial velocity is 0 (DiT's FinalLayer).

τ-embedding pitfall (docs/policy.md, "Network"): DiT's sinusoidal embedder was made for integer steps
in [0, 1000); fed raw τ ∈ [0, 1] its code is nearly linear in τ. τ is scaled by 1000 first.

Sampling runs the fixed Euler grid through :meth:`VelocityDiT.prepare`, which computes the state
tokens' cross-attention keys/values once per sample and every block's τ-modulation once per grid
step; the per-step work is then only what depends on U_τ.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from data.curves import N_SAMPLES
from policy.actions import CHANNELS

TAU_SCALE = 1000.0
"""τ ∈ [0, 1] is embedded as τ·1000 (diffusion-step units), see the module docstring."""


@dataclass(frozen=True)
class DiTConfig:
    """Velocity-network sizes. The named sizes are :data:`SIZES`.

    Attributes:
        n_steps: Action sequence length N.
        channels: Action channels per step (2 forces + 1 duration).
        cond_dim: Condition size (target x, z).
        width: Transformer width d.
        layers: DiT blocks.
        heads: Attention heads.
        mlp_ratio: MLP hidden width / d.
        cond_tokens: State-encoder tokens the actions cross-attend to.
        patch: Timesteps per token (1 = the paper; 4 or 8 = DiT-style temporal patches, fewer tokens).
        decoder_kernel: Kernel size of the 1-D CNN decoder.
        cond_octaves: Fourier features of the target ahead of the state encoder: sin and cos of
            2^k·π·o for k < cond_octaves beside o itself (0 = o alone, as the paper). A small MLP of
            two raw coordinates can only vary smoothly over the workspace (its spectral bias), while a
            grasp here holds within a few centimetres of its own target (Tancik et al., "Fourier
            Features Let Networks Learn High Frequency Functions in Low Dimensional Domains", 2020).
    """

    n_steps: int = N_SAMPLES
    channels: int = CHANNELS
    cond_dim: int = 2
    width: int = 256
    layers: int = 6
    heads: int = 8
    mlp_ratio: float = 4.0
    cond_tokens: int = 4
    patch: int = 1
    decoder_kernel: int = 5
    cond_octaves: int = 0

    def __post_init__(self) -> None:
        if min(self.layers, self.width, self.heads, self.cond_tokens, self.patch) < 1:
            raise ValueError("DiTConfig sizes must be positive")
        if not 0 <= self.cond_octaves <= 12:
            raise ValueError(f"cond_octaves must be in 0..12, got {self.cond_octaves}")
        if self.n_steps % self.patch:
            raise ValueError(f"patch {self.patch} must divide the sequence length {self.n_steps}")
        if self.width % self.heads:
            raise ValueError(f"width {self.width} must be divisible by heads {self.heads}")

    @property
    def tokens(self) -> int:
        return self.n_steps // self.patch

    @property
    def cond_features(self) -> int:
        """Inputs of the state encoder: o and, per octave, its sin and cos."""
        return self.cond_dim * (1 + 2 * self.cond_octaves)

    def to_dict(self) -> dict:
        return asdict(self)


SIZES = {
    "paper": DiTConfig(width=256, layers=6, heads=8),  # ≈ 11 M parameters, as in the paper
    "light": DiTConfig(width=136, layers=1, heads=4),  # ≈ 0.7 M, the paper's single-layer variant
}


def timestep_embedding(tau: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    """Sinusoidal features of τ·TAU_SCALE, (B,) → (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=tau.device) / half)  # (half,)
    args = (tau.float() * TAU_SCALE)[:, None] * freqs[None]  # (B, half)
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


def fourier_features(cond: torch.Tensor, octaves: int) -> torch.Tensor:
    """(B, c) → (B, c·(1 + 2·octaves)): o, then sin(2^k·π·o) and cos(2^k·π·o) for k < octaves."""
    if octaves == 0:
        return cond
    freqs = math.pi * 2.0 ** torch.arange(octaves, dtype=cond.dtype, device=cond.device)  # (K,)
    ang = (cond[:, :, None] * freqs).flatten(1)  # (B, c·K)
    return torch.cat([cond, torch.sin(ang), torch.cos(ang)], dim=1)


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """x·(1 + scale) + shift with per-sample (B, d) modulations broadcast over tokens."""
    return x * (1 + scale[:, None]) + shift[:, None]


class Attention(nn.Module):
    """Multi-head attention with separate query and key/value projections (self or cross)."""

    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, d)

    def keys_values(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Project context tokens (B, M, d) → keys, values (B, h, M, d/h)."""
        b, m, d = ctx.shape
        kv = self.kv(ctx).view(b, m, 2, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        return kv[0], kv[1]

    def forward(self, x: torch.Tensor, kv: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        b, n, d = x.shape
        q = self.q(x).view(b, n, self.heads, d // self.heads).transpose(1, 2)  # (B, h, N, d/h)
        y = F.scaled_dot_product_attention(q, kv[0], kv[1])  # (B, h, N, d/h)
        return self.out(y.transpose(1, 2).reshape(b, n, d))


def _zero_init(layer: nn.Module) -> None:
    """Zero a linear or convolution layer's weight and bias: the branch it ends starts as a no-op."""
    assert isinstance(layer, (nn.Linear, nn.Conv1d)) and layer.bias is not None
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)


class DiTBlock(nn.Module):
    """Self-attention over time, cross-attention to the state tokens and an MLP, each adaLN-modulated by τ."""

    def __init__(self, d: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.norm3 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.self_attn = Attention(d, heads)
        self.cross_attn = Attention(d, heads)
        hidden = int(d * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(d, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, d))
        # 9 modulations: (shift, scale, gate) for each of the three sub-layers; zero-init → identity block.
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 9 * d))
        _zero_init(self.ada[1])

    def modulations(self, c: torch.Tensor) -> torch.Tensor:
        """τ-embedding (B, d) → stacked modulations (B, 9, d)."""
        return self.ada(c).view(c.shape[0], 9, -1)

    def forward(self, x: torch.Tensor, mods: torch.Tensor, cross_kv: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        m = mods.unbind(dim=1)  # 9 × (B, d)
        h = modulate(self.norm1(x), m[0], m[1])
        x = x + m[2][:, None] * self.self_attn(h, self.self_attn.keys_values(h))
        h = modulate(self.norm2(x), m[3], m[4])
        x = x + m[5][:, None] * self.cross_attn(h, cross_kv)
        h = modulate(self.norm3(x), m[6], m[7])
        return x + m[8][:, None] * self.mlp(h)


@dataclass
class Prepared:
    """What sampling reuses across Euler steps: per-block cross K/V and per-step modulations.

    Attributes:
        cross_kv: One (keys, values) pair per block, each (B, h, M, d/h).
        mods: Per grid step, per block modulations (B, 9, d); and the final layer's (B, 2, d).
        final: Per grid step, the final layer's (shift, scale), (B, 2, d).
    """

    cross_kv: list[tuple[torch.Tensor, torch.Tensor]]
    mods: list[list[torch.Tensor]]
    final: list[torch.Tensor]


class VelocityDiT(nn.Module):
    """v_θ(U_τ, τ, o) on normalised actions (B, N, C) and targets (B, 2)."""

    def __init__(self, cfg: DiTConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, p = cfg.width, cfg.patch
        self.action_enc = nn.Sequential(nn.Linear(cfg.channels * p, d), nn.SiLU(), nn.Linear(d, d))
        self.pos = nn.Parameter(torch.randn(1, cfg.tokens, d) * 0.02)
        self.state_enc = nn.Sequential(nn.Linear(cfg.cond_features, d), nn.SiLU(), nn.Linear(d, cfg.cond_tokens * d))
        self.state_pos = nn.Parameter(torch.randn(1, cfg.cond_tokens, d) * 0.02)
        self.tau_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(DiTBlock(d, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.layers))
        self.final_norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        k = cfg.decoder_kernel
        self.decoder = nn.Sequential(
            nn.Conv1d(d, d // 2, k, padding=k // 2), nn.SiLU(), nn.Conv1d(d // 2, cfg.channels * p, k, padding=k // 2)
        )
        self._init_weights()

    def _blocks(self) -> list[DiTBlock]:
        """The transformer blocks, typed (``nn.ModuleList`` iterates as plain modules)."""
        return cast(list[DiTBlock], list(self.blocks))

    def _init_weights(self) -> None:
        for mod in self.modules():
            if isinstance(mod, nn.Linear) and mod.weight.shape[0] != 9 * self.cfg.width:
                nn.init.xavier_uniform_(mod.weight)
                nn.init.zeros_(mod.bias)
        for lin in (self.tau_mlp[0], self.tau_mlp[2]):
            assert isinstance(lin, nn.Linear)
            nn.init.normal_(lin.weight, std=0.02)
        _zero_init(self.final_ada[1])
        _zero_init(self.decoder[2])

    def num_params(self) -> int:
        return sum(p.numel() for p in self.parameters())

    # -- pieces ----------------------------------------------------------------------------------
    def tau_embed(self, tau: torch.Tensor) -> torch.Tensor:
        """(B,) → (B, d)."""
        return self.tau_mlp(timestep_embedding(tau, self.cfg.width))

    def state_tokens(self, cond: torch.Tensor) -> torch.Tensor:
        """(B, 2) → (B, M, d)."""
        b = cond.shape[0]
        feats = fourier_features(cond, self.cfg.cond_octaves)  # (B, 2·(1 + 2K))
        return self.state_enc(feats).view(b, self.cfg.cond_tokens, self.cfg.width) + self.state_pos

    def _encode(self, u: torch.Tensor) -> torch.Tensor:
        b = u.shape[0]
        p = self.cfg.patch
        return self.action_enc(u.reshape(b, self.cfg.tokens, p * self.cfg.channels)) + self.pos  # (B, N/p, d)

    def _decode(self, x: torch.Tensor, final_mods: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        h = modulate(self.final_norm(x), final_mods[:, 0], final_mods[:, 1])  # (B, N/p, d)
        y = self.decoder(h.transpose(1, 2)).transpose(1, 2)  # (B, N/p, C·p)
        return y.reshape(b, self.cfg.n_steps, self.cfg.channels)

    # -- training path -----------------------------------------------------------------------
    def forward(self, u: torch.Tensor, tau: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Velocity (B, N, C) at U_τ (B, N, C), τ (B,), condition (B, 2)."""
        c = self.tau_embed(tau)  # (B, d)
        ctx = self.state_tokens(cond)  # (B, M, d)
        x = self._encode(u)
        for blk in self._blocks():
            x = blk(x, blk.modulations(c), blk.cross_attn.keys_values(ctx))
        return self._decode(x, self.final_ada(c).view(c.shape[0], 2, -1))

    # -- sampling path: everything that does not depend on U_τ is computed once --------------------
    @torch.no_grad()
    def prepare(self, cond: torch.Tensor, taus: torch.Tensor) -> Prepared:
        """Precompute cross K/V for the condition (B, 2) and modulations for the τ grid (K,)."""
        b = cond.shape[0]
        ctx = self.state_tokens(cond)
        cross = [blk.cross_attn.keys_values(ctx) for blk in self._blocks()]
        c_all = self.tau_embed(taus)  # (K, d): the same for every sample
        mods, final = [], []
        for k in range(len(taus)):
            ck = c_all[k : k + 1]
            mods.append([blk.modulations(ck).expand(b, -1, -1) for blk in self._blocks()])
            final.append(self.final_ada(ck).view(1, 2, -1).expand(b, -1, -1))
        return Prepared(cross, mods, final)

    @torch.no_grad()
    def velocity_at(self, u: torch.Tensor, k: int, prep: Prepared) -> torch.Tensor:
        """Velocity at grid step k with precomputed context; equals ``forward`` at τ_k."""
        x = self._encode(u)
        for blk, mods, kv in zip(self._blocks(), prep.mods[k], prep.cross_kv, strict=True):
            x = blk(x, mods, kv)
        return self._decode(x, prep.final[k])
