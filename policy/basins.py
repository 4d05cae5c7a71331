"""Replay with measured basins: which of the nearby demos to replay at a new target.

A grasp in this simulator holds only within a few centimetres of the target it was made for, and not
evenly: one demo still grasps 2 cm to its left and not 1 cm behind it. Nearest-demo replay ignores
that. Here every demo is replayed offline at a ring pattern of offsets around its own target (its
*basin*, judged by the simulator), and at a query the policy replays, among its k nearest demos, the
one whose measured basin best covers the query's offset from it (a Gaussian-kernel estimate of the
success rate over the measured offsets). One open-loop sequence per target, no simulator at run time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from policy.actions import MIN_DURATION_S
from policy.policy import Policy, Samples
from policy.verify import verify
from sim.rollout import BatchRunner


@dataclass(frozen=True)
class BasinConfig:
    """How basins are measured and read.

    Attributes:
        rings_m: Radii of the offset rings around a demo's own target [m] (the target itself is offset 0).
        per_ring: Offsets on each ring, evenly spaced.
        k: Nearest demos considered at a query.
        bandwidth_m: Std of the Gaussian kernel over measured offsets [m].
        prior_weight: Kernel weight of a prior success of 0 in each estimate, so a query far from
            every measured offset of a demo estimates near 0 rather than from one distant outcome.
    """

    rings_m: tuple[float, ...] = (0.008, 0.016, 0.024)
    per_ring: tuple[int, ...] = (6, 8, 10)
    k: int = 8
    bandwidth_m: float = 0.006
    prior_weight: float = 1e-3

    def __post_init__(self) -> None:
        if len(self.rings_m) != len(self.per_ring) or min(self.per_ring, default=1) < 1:
            raise ValueError("rings_m and per_ring must pair up, each ring with at least one offset")
        if self.k < 1 or not self.bandwidth_m > 0 or not self.prior_weight > 0:
            raise ValueError("need k >= 1, bandwidth_m > 0 and prior_weight > 0")


def offsets(cfg: BasinConfig = BasinConfig()) -> np.ndarray:
    """The measured offsets (P, 2) [m]: (0, 0), then each ring's, rotated by a ring-dependent phase so
    rings do not line up."""
    out = [(0.0, 0.0)]
    for r, c in zip(cfg.rings_m, cfg.per_ring, strict=True):
        for a in np.arange(c) * 2 * np.pi / c + r * 100:
            out.append((r * np.cos(a), r * np.sin(a)))
    return np.array(out)


def replay_samples(actions: np.ndarray, f_max_n: float) -> Samples:
    """Physical demo actions (n, N, 3) as the Samples a policy would have drawn."""
    return Samples(np.clip(actions[..., :2], 0.0, f_max_n), np.maximum(actions[..., 2].mean(-1), MIN_DURATION_S), 0, 0)


def measure(policy: Policy, targets: np.ndarray, actions: np.ndarray, offs: np.ndarray,
            runner: BatchRunner | None = None, progress: Callable[[int], None] | None = None) -> np.ndarray:
    """Replay each demo at its target plus every offset: (m, P) of 1.0 (grasped), 0.0 (missed) or NaN
    (the offset target lies outside the workspace, not measured).

    Args:
        policy: Supplies the simulator configuration (any kind).
        targets: Demo targets (m, 2) [m]. actions: Their physical actions (m, N, 3).
        offs: Offsets (P, 2) [m].
    """
    m, p = len(targets), len(offs)
    q = (targets[:, None] + offs[None]).reshape(-1, 2)  # (m·P, 2)
    inside = policy.sim_config.workspace.contains(q[:, 0], q[:, 1])
    flat = np.full(len(q), np.nan)
    acts = np.repeat(actions, p, axis=0)[inside]
    checked = verify(policy, q[inside], 1, runner=runner or BatchRunner(policy.sim_config), progress=progress,
                     samples=replay_samples(acts, policy.f_max_n))
    flat[inside] = [float(r.enclosed) for r in checked.results]
    return flat.reshape(m, p)


def mirrored(targets: np.ndarray, offs: np.ndarray, outcomes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Basins of the mirror demos too (x → −x, tendons swapped: an exact symmetry of the arm), so the
    memory matches a mirrored training set: targets (2m, 2), per-demo offsets (2m, P, 2), outcomes (2m, P)."""
    m = len(targets)
    flip = np.array([-1.0, 1.0])
    t = np.concatenate([targets, targets * flip])
    o = np.concatenate([np.repeat(offs[None], m, 0), np.repeat((offs * flip)[None], m, 0)])
    return t, o, np.concatenate([outcomes, outcomes])


def ranked(queries: np.ndarray, targets: np.ndarray, offs: np.ndarray, outcomes: np.ndarray,
           cfg: BasinConfig = BasinConfig(), n: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` demos to replay at each query, best first, and their estimated success.

    Args:
        queries: (Q, 2) [m]. targets: Demo targets (M, 2) [m]. offs: Each demo's measured offsets
            (M, P, 2) [m]. outcomes: (M, P), NaN where not measured.
        n: Candidates per query (at most ``cfg.k``).

    Returns:
        Demo indices (Q, n) and estimates (Q, n) in [0, 1]; ties go to the nearer demo.
    """
    k = min(cfg.k, len(targets))
    n = min(n, k)
    d2 = ((queries[:, None] - targets[None]) ** 2).sum(-1)  # (Q, M)
    near = np.argsort(d2, axis=1, kind="stable")[:, :k]  # (Q, k), nearest first
    delta = queries[:, None, :] - targets[near]  # (Q, k, 2)
    measured = ~np.isnan(outcomes)
    w = np.exp(-0.5 * ((delta[:, :, None, :] - offs[near]) ** 2).sum(-1) / cfg.bandwidth_m**2) * measured[near]
    est = (w * np.nan_to_num(outcomes)[near]).sum(-1) / (w.sum(-1) + cfg.prior_weight)  # (Q, k)
    order = np.argsort(-(est - 1e-9 * np.arange(k)), axis=1, kind="stable")[:, :n]  # (Q, n)
    return np.take_along_axis(near, order, 1), np.take_along_axis(est, order, 1)
