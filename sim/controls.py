"""Turning a continuous force function U*(t) into per-step tendon controls, with validation."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from sim.config import SimConfig
from sim.errors import SimError
from sim.limits import TIME_SCALE_RANGE

ForceFn = Callable[[np.ndarray], np.ndarray]
"""A continuous force function: times (n,) [s] → tendon tensions (n, 2) [N] (left, right)."""

FORCE_TOLERANCE_N = 1e-6
"""Forces this far outside [0, F_max] are rounding, not a bad input, and are clipped."""


def validate_forces(forces: npt.ArrayLike, cfg: SimConfig, what: str = "forces") -> np.ndarray:
    """Check tensions are finite and in [0, F_max]; return them as float64 with shape (..., 2)."""
    arr = np.asarray(forces, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise SimError(f"{what} must have a last axis of 2 (left, right) tensions in N, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SimError(f"{what} contain NaN or inf; tensions must be finite numbers in 0..{cfg.f_max_n} N")
    lo, hi = float(arr.min()), float(arr.max())
    if lo < -FORCE_TOLERANCE_N or hi > cfg.f_max_n + FORCE_TOLERANCE_N:
        raise SimError(f"{what} must be in 0..{cfg.f_max_n} N (tendons can only pull), got {lo:.4g}..{hi:.4g} N")
    return np.clip(arr, 0.0, cfg.f_max_n)


def step_counts(duration_s: float, time_scale: float, cfg: SimConfig) -> tuple[int, int]:
    """Steps of the (time-scaled) force function and of the hold that follows it."""
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and 0 < duration_s <= 120):
        raise SimError(f"duration must be in (0, 120] s, got {duration_s!r}")
    lo, hi = TIME_SCALE_RANGE
    if not (isinstance(time_scale, (int, float)) and math.isfinite(time_scale) and lo <= time_scale <= hi):
        raise SimError(f"time_scale must be in [{lo:g}, {hi:g}], got {time_scale!r}")
    n_run = max(1, round(duration_s * time_scale / cfg.timestep_s))
    return n_run, round(cfg.hold_s / cfg.timestep_s)


def force_controls(force_fn: ForceFn, duration_s: float, time_scale: float, cfg: SimConfig) -> np.ndarray:
    """Sample U*(t/s) at every physics step of a run of length s·T, then hold U*(T).

    Executing at time scale s plays the same force pattern s times slower (s > 1) or faster
    (s < 1): the control at sim time t is U*(t/s). The hold of ``cfg.hold_s`` does not scale.

    Returns:
        Controls of shape (n_run + n_hold, 2) [N].
    """
    n_run, n_hold = step_counts(duration_s, time_scale, cfg)
    t = np.arange(n_run) * cfg.timestep_s / time_scale
    t = np.minimum(t, duration_s)
    run = np.asarray(force_fn(t), dtype=float)
    if run.shape != (n_run, 2):
        raise SimError(f"force function must map times (n,) to forces (n, 2), got shape {run.shape}")
    last = np.asarray(force_fn(np.array([float(duration_s)])), dtype=float).reshape(1, 2)
    ctrl = np.vstack([run, np.repeat(last, n_hold, axis=0)])
    return validate_forces(ctrl, cfg, "force function values")


HAND_WOBBLE_HZ = (0.2, 1.5)
"""Frequency band of the slow part of hand-like force noise [Hz]: a person's slider hand drifts and
corrects over seconds, not at the physics rate."""
HAND_WOBBLE_PARTIALS = 6


def hand_noise(n_steps: int, dt_s: float, sd_n: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth, hand-like force noise (n_steps, 2) [N]: per tendon a constant offset plus a slow wobble.

    Offset and wobble each carry half the variance, so each tendon's noise has standard deviation
    ``sd_n`` over a draw. The wobble is a sum of sinusoids at random frequencies in
    :data:`HAND_WOBBLE_HZ` with random phases, normalised to unit variance.
    """
    t = np.arange(n_steps) * dt_s  # (n,)
    out = np.empty((n_steps, 2))
    lo, hi = HAND_WOBBLE_HZ
    for k in range(2):
        freq = rng.uniform(lo, hi, HAND_WOBBLE_PARTIALS)  # (m,)
        phase = rng.uniform(0.0, 2 * np.pi, HAND_WOBBLE_PARTIALS)
        amp = rng.normal(0.0, 1.0, HAND_WOBBLE_PARTIALS)
        wobble = (amp[None, :] * np.sin(2 * np.pi * freq[None, :] * t[:, None] + phase[None, :])).sum(axis=1)
        wobble /= math.sqrt(0.5 * float(np.sum(amp**2))) or 1.0  # E[sin²] = 1/2: unit variance
        out[:, k] = sd_n * (rng.normal() + wobble) / math.sqrt(2.0)
    return out


def perturbed_controls(controls: np.ndarray, noise: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """``controls`` (n, 2) [N] plus ``noise`` (n, 2) [N], clipped to 0..F_max; the noise runs through the
    hold too (a holding hand still wobbles)."""
    return np.clip(np.asarray(controls, dtype=float) + noise, 0.0, cfg.f_max_n)
