"""Rectified flow and the DiT: conventions, exact straight-flow integration, shapes, determinism, caching."""

import numpy as np
import pytest
import torch

from policy.dit import SIZES, DiTConfig, VelocityDiT, fourier_features, timestep_embedding
from policy.flow import euler_grid, euler_sample, flow_loss, interpolate, sample_tau


def test_interpolation_convention_noise_at_zero_data_at_one():
    u0, u1 = torch.zeros(2, 5, 3), torch.ones(2, 5, 3)
    assert torch.equal(interpolate(u0, u1, torch.tensor([0.0, 0.0])), u0)
    assert torch.equal(interpolate(u0, u1, torch.tensor([1.0, 1.0])), u1)
    assert torch.allclose(interpolate(u0, u1, torch.tensor([0.25, 0.75]))[:, 0, 0], torch.tensor([0.25, 0.75]))


def test_loss_is_zero_for_the_true_straight_velocity():
    """With a known U1, the oracle velocity (U1 − U_τ)/(1 − τ) = U1 − U0 gives zero loss."""
    u1 = torch.randn(16, 80, 3, generator=torch.Generator().manual_seed(1))  # not the global RNG: tests before may have seeded it with 0
    gen = torch.Generator().manual_seed(0)

    def oracle(u, tau):
        return (u1 - u) / (1 - tau).view(-1, 1, 1)

    assert float(flow_loss(oracle, u1, generator=gen)) < 1e-6
    gen = torch.Generator().manual_seed(0)
    assert float(flow_loss(lambda u, tau: torch.zeros_like(u), u1, generator=gen)) > 0.5


@pytest.mark.parametrize("steps", [1, 4, 30])
def test_euler_integrates_a_straight_flow_exactly(steps):
    """A constant velocity field v = U1 − U0 is integrated exactly by any number of Euler steps."""
    u0, u1 = torch.randn(3, 80, 3), torch.randn(3, 80, 3)
    out = euler_sample(lambda u, k: u1 - u0, u0, steps)
    assert torch.allclose(out, u1, atol=1e-5)
    assert torch.allclose(euler_grid(4), torch.tensor([0.0, 0.25, 0.5, 0.75]))


def test_tau_samplers_match_their_densities():
    g = torch.Generator().manual_seed(0)
    u = sample_tau(200_000, "uniform", g)
    assert abs(float(u.mean()) - 0.5) < 0.005
    b = sample_tau(200_000, "beta", g)
    # τ = 0.999(1 − X), X ~ Beta(1.5, 1): E[X] = 0.6 → E[τ] = 0.3996; more mass near τ = 0 (noise).
    assert abs(float(b.mean()) - 0.3996) < 0.005 and float((b < 0.5).float().mean()) > 0.6
    ln = sample_tau(200_000, "logit_normal", g)
    assert abs(float(ln.median()) - 0.5) < 0.01 and 0 < float(ln.min()) and float(ln.max()) < 1
    with pytest.raises(ValueError, match="uniform, beta, logit_normal"):
        sample_tau(3, "cosine")


def test_named_sizes_have_the_papers_parameter_counts():
    paper, light = VelocityDiT(SIZES["paper"]).num_params(), VelocityDiT(SIZES["light"]).num_params()
    assert 9.5e6 < paper < 12e6 and 0.6e6 < light < 0.8e6


def test_tau_embedding_is_not_nearly_linear():
    """The τ·1000 scaling spreads τ = 0.50 and 0.51 apart (raw τ would give nearly equal codes)."""
    e = timestep_embedding(torch.tensor([0.5, 0.51]), 256)
    raw = torch.cat([torch.cos(torch.tensor([[0.5], [0.51]]) * torch.exp(-torch.arange(128) * np.log(1e4) / 128))] * 2, 1)
    assert float((e[0] - e[1]).norm()) > 10 * float((raw[0] - raw[1]).norm())


@pytest.mark.parametrize(("patch", "octaves"), [(1, 0), (4, 0), (4, 6)])
def test_shapes_zero_init_and_cached_sampling_path(patch, octaves):
    torch.manual_seed(0)
    net = VelocityDiT(DiTConfig(width=32, layers=2, heads=4, patch=patch, cond_octaves=octaves))
    u, tau, cond = torch.randn(5, 80, 3), torch.rand(5), torch.randn(5, 2)
    assert torch.equal(net(u, tau, cond), torch.zeros(5, 80, 3))  # zero-initialised decoder and gates
    for p in net.parameters():  # perturb so the check below is not trivially 0 == 0
        p.data.add_(0.05 * torch.randn_like(p))
    taus = euler_grid(3)
    prep = net.prepare(cond, taus)
    for k in range(3):
        full = net(u, taus[k].expand(5), cond)
        assert full.shape == (5, 80, 3) and full.abs().max() > 1e-3
        assert torch.allclose(net.velocity_at(u, k, prep), full, atol=1e-5)


def test_fourier_features_of_the_target():
    o = torch.tensor([[0.25, -0.5], [1.0, 0.0]])
    assert torch.equal(fourier_features(o, 0), o)
    f = fourier_features(o, 3)  # (B, 2·(1 + 2·3)): o, then sin and cos of 2^k·π·o, coordinate-major, k = 0, 1, 2
    assert f.shape == (2, 14) and DiTConfig(cond_octaves=3).cond_features == 14
    assert torch.equal(f[:, :2], o)
    k = torch.tensor([1.0, 2.0, 4.0]) * np.pi
    np.testing.assert_allclose(f[0, 2:8].numpy(), torch.sin(torch.cat([0.25 * k, -0.5 * k])).numpy(), atol=1e-6)
    np.testing.assert_allclose(f[1, 8:].numpy(), torch.cos(torch.cat([1.0 * k, 0.0 * k])).numpy(), atol=1e-6)
    # the highest octave separates targets 2 cm apart (0.08 normalised units) that the raw input barely does
    near = fourier_features(torch.tensor([[0.0, 0.3], [0.08, 0.3]]), 6)
    assert float((near[0] - near[1]).norm()) > 10 * 0.08


def test_bad_configs():
    with pytest.raises(ValueError, match="patch 3 must divide"):
        DiTConfig(patch=3)
    with pytest.raises(ValueError, match="divisible by heads"):
        DiTConfig(width=30, heads=4)
    with pytest.raises(ValueError, match="cond_octaves"):
        DiTConfig(cond_octaves=13)
