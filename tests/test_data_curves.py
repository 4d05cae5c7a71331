"""Curve operators I and I^-1: fit → resample fidelity, variable T, jittered stamps, force bounds."""

import numpy as np
import pytest

from data.curves import N_SAMPLES, CurveError, fit, sample, sample_times
from sim import RampSchedule

F_MAX = 15.0
FIT_TOL_N = 0.3
"""Fit → resample error bound for schedules with ramps ≥ T/8: 2 % of F_max (measured worst case
over 300 random schedules: 0.21 N, median 0.08 N)."""


def smooth_schedule(rng: np.random.Generator, duration: float) -> RampSchedule:
    """A random 3–5 phase smooth schedule within [0, F_max] whose ramps are ≥ T/8 long."""
    k = int(rng.integers(3, 6))
    d = (0.125 + rng.dirichlet(np.ones(k)) * (1 - 0.125 * k)) * duration
    f = rng.uniform(0.0, F_MAX, (k, 2))
    return RampSchedule.of(np.column_stack([d, f]))


@pytest.mark.parametrize("seed", range(8))
def test_fit_resample_recovers_known_function(seed):
    rng = np.random.default_rng(seed)
    duration = float(rng.uniform(1.5, 8.0))  # variable T
    fn = smooth_schedule(rng, duration)
    u = sample(fn, duration)
    assert u.shape == (N_SAMPLES, 2)
    curve = fit(None, u, duration_s=duration, f_max_n=F_MAX)
    dense = np.linspace(0, duration, 1000)
    assert np.abs(curve(dense) - fn(dense)).max() < FIT_TOL_N  # between samples too
    np.testing.assert_allclose(sample(curve, duration), u, atol=FIT_TOL_N)


@pytest.mark.parametrize("seed", range(6))
def test_fit_of_jittered_uneven_recording(seed):
    rng = np.random.default_rng(100 + seed)
    duration = float(rng.uniform(2.0, 6.0))
    fn = smooth_schedule(rng, duration)
    rate = float(rng.uniform(30, 500))  # any recording rate
    t = np.arange(0, duration, 1 / rate) + rng.normal(0, 0.2 / rate, int(np.ceil(duration * rate)))
    t = np.clip(t, 0, duration)
    t[: len(t) // 3] = np.sort(rng.uniform(0, duration / 3, len(t) // 3))  # uneven density
    noisy = fn(t) + rng.normal(0, 0.05, (len(t), 2))
    curve = fit(t, noisy, duration_s=duration, f_max_n=F_MAX)
    ref = sample(fn, duration)
    assert np.abs(sample(curve, duration) - ref).max() < 1.5 * FIT_TOL_N  # 0.05 N noise on top


def test_fitted_forces_stay_within_bounds():
    t = sample_times(2.0)
    u = np.where((t > 0.5) & (t < 1.0), F_MAX, 0.0)[:, None].repeat(2, axis=1)  # a square pulse overshoots
    curve = fit(t, u, f_max_n=F_MAX)
    dense = curve(np.linspace(-1, 3, 4000))
    assert dense.min() >= 0.0 and dense.max() <= F_MAX
    # Outside [0, T] the curve holds its end values (execution after T is the hold).
    np.testing.assert_array_equal(curve(np.array([5.0])), curve(np.array([2.0])))


def test_unsorted_and_duplicate_stamps_are_accepted():
    t = np.linspace(0, 1, 50)
    u = np.column_stack([t, 1 - t]) * 5
    perm = np.random.default_rng(0).permutation(50)
    a = fit(t, u)
    b = fit(np.concatenate([t[perm], t[:3]]), np.concatenate([u[perm], u[:3]]))
    np.testing.assert_allclose(a(t), b(t), atol=1e-9)


@pytest.mark.parametrize(
    "t, u, words",
    [
        (np.arange(3.0), np.zeros((3, 2)), "at least 4"),
        (np.arange(5.0), np.zeros((5, 3)), r"shape \(n, 2\)"),
        (np.arange(4.0), np.zeros((5, 2)), "time stamps"),
        (np.array([0, 1, np.nan, 3.0]), np.zeros((4, 2)), "finite"),
        (np.arange(4.0), np.full((4, 2), np.inf), "finite"),
    ],
)
def test_bad_input_raises(t, u, words):
    with pytest.raises(CurveError, match=words):
        fit(t, u)


def test_bad_duration_raises():
    with pytest.raises(CurveError, match="positive"):
        sample_times(0.0)
