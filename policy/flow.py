"""Rectified flow in the paper's convention — written once, here.

    U_τ = (1 − τ)·U0 + τ·U1,   U0 ~ N(0, I) noise at τ = 0,   U1 data at τ = 1,
    target velocity  U1 − U0,   Euler integration from τ = 0 to τ = 1.

LeRobot/openpi use the opposite direction (t = 1 is noise, target noise − actions); do not mix them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numpy as np
import torch

U = TypeVar("U", torch.Tensor, np.ndarray)
"""An action batch (B, N, C): a torch tensor in the policy, a numpy array in the ONNX sampler."""

TAU_SAMPLERS = ("uniform", "beta", "logit_normal")
"""How training draws τ: uniform (the paper), Beta(1.5, 1) mapped to put more mass at the noisy
end (τ = 0.999·(1 − u), as LeRobot's Multi-task DiT), or logit-normal(0, 1) (SD3)."""

VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""v(U_τ (B, N, C), τ (B,)) → velocity (B, N, C), with the condition already bound."""


def sample_tau(n: int, kind: str = "uniform", generator: torch.Generator | None = None) -> torch.Tensor:
    """Draw n flow times τ ∈ [0, 1] for training, shape (n,)."""
    if kind == "uniform":
        return torch.rand(n, generator=generator)
    if kind == "beta":
        # torch's Beta has no generator argument: draw it from uniforms by inverse CDF.
        # Beta(1.5, 1) has CDF u^1.5, so u = U^(1/1.5).
        u = torch.rand(n, generator=generator) ** (1.0 / 1.5)
        return 0.999 * (1.0 - u)
    if kind == "logit_normal":
        return torch.sigmoid(torch.randn(n, generator=generator))
    raise ValueError(f"unknown tau sampler {kind!r}; choose one of {', '.join(TAU_SAMPLERS)}")


def interpolate(u0: torch.Tensor, u1: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """U_τ = (1 − τ)·U0 + τ·U1; u0, u1 (B, N, C), tau (B,)."""
    t = tau.view(-1, *([1] * (u1.dim() - 1)))
    return (1.0 - t) * u0 + t * u1


def flow_loss(
    velocity: VelocityFn, u1: torch.Tensor, tau_kind: str = "uniform", generator: torch.Generator | None = None
) -> torch.Tensor:
    """MSE between v(U_τ, τ) and the straight-line velocity U1 − U0 (paper eq. 3), averaged over elements."""
    # drawn on the (CPU) generator, then moved: the same draws whatever device computes
    u0 = torch.randn(u1.shape, generator=generator, dtype=u1.dtype).to(u1.device)  # (B, N, C)
    tau = sample_tau(u1.shape[0], tau_kind, generator).to(u1.dtype).to(u1.device)  # (B,)
    target = u1 - u0
    pred = velocity(interpolate(u0, u1, tau), tau)
    return torch.mean((pred - target) ** 2)


def euler_grid(steps: int) -> torch.Tensor:
    """The τ grid of an Euler integration with ``steps`` steps: τ_k = k/steps, k = 0..steps-1, shape (steps,)."""
    if steps < 1:
        raise ValueError(f"Euler steps must be at least 1, got {steps}")
    return torch.arange(steps, dtype=torch.float32) / steps


@torch.no_grad()
def euler_sample(velocity_at_step: Callable[[U, int], U], u0: U, steps: int) -> U:
    """Integrate dU/dτ = v from τ = 0 (U0) to τ = 1 with ``steps`` equal Euler steps (torch or numpy
    arrays alike: the exported ONNX sampler integrates numpy arrays with the same loop).

    Args:
        velocity_at_step: v(U (B, N, C), k) at τ = k/steps; taking the step index lets a model
            use modulations precomputed for the fixed grid.
        u0: Starting noise (B, N, C).
        steps: Number of Euler steps.
    """
    u = u0
    dt = 1.0 / steps
    for k in range(steps):
        u = u + dt * velocity_at_step(u, k)
    return u
