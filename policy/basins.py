"""Replay with measured basins: which of the nearby demos to replay at a new target.

A grasp in this simulator holds only within a few centimetres of the target it was made for, and not
evenly: one demo still grasps 2 cm to its left and not 1 cm behind it. Nearest-demo replay ignores
that. Here every demo is replayed offline at a ring pattern of offsets around its own target (its
*basin*, judged by the simulator), and at a query the policy replays, among its k nearest demos, the
one whose measured basin best covers the query's offset from it (a Gaussian-kernel estimate of the
success rate over the measured offsets). One open-loop sequence per target, no simulator at run time.

This module holds the pure parts (the offsets, the mirror, the ranking); ``policy.basin_measure``
plays the demos to measure the basins.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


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
        flow_from: With a flow beside the policy (``Policy.fallback``), a target's candidates from
            this rank on are the flow's draws instead of further demos: past its best demos the
            memory offers only ever farther ones, while the flow draws new sequences.
    """

    rings_m: tuple[float, ...] = (0.008, 0.016, 0.024)
    per_ring: tuple[int, ...] = (6, 8, 10)
    k: int = 8
    bandwidth_m: float = 0.006
    prior_weight: float = 1e-3
    flow_from: int = 16

    def __post_init__(self) -> None:
        if len(self.rings_m) != len(self.per_ring) or min(self.per_ring, default=1) < 1:
            raise ValueError("rings_m and per_ring must pair up, each ring with at least one offset")
        if self.k < 1 or self.flow_from < 1 or not self.bandwidth_m > 0 or not self.prior_weight > 0:
            raise ValueError("need k >= 1, flow_from >= 1, bandwidth_m > 0 and prior_weight > 0")

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "rings_m": list(self.rings_m), "per_ring": list(self.per_ring)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BasinConfig:
        return cls(**{**d, "rings_m": tuple(d.get("rings_m", cls.rings_m)),
                      "per_ring": tuple(int(c) for c in d.get("per_ring", cls.per_ring))})


def offsets(cfg: BasinConfig = BasinConfig()) -> np.ndarray:
    """The measured offsets (P, 2) [m]: (0, 0), then each ring's, rotated by a ring-dependent phase so
    rings do not line up."""
    out = [(0.0, 0.0)]
    for r, c in zip(cfg.rings_m, cfg.per_ring, strict=True):
        for a in np.arange(c) * 2 * np.pi / c + r * 100:
            out.append((r * np.cos(a), r * np.sin(a)))
    return np.array(out)


def mirrored(targets: np.ndarray, offs: np.ndarray, outcomes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Basins of the mirror demos too (x → −x, tendons swapped: an exact symmetry of the arm), so the
    memory matches a mirrored training set: targets (2m, 2), per-demo offsets (2m, P, 2), outcomes (2m, P)."""
    m = len(targets)
    flip = np.array([-1.0, 1.0])
    t = np.concatenate([targets, targets * flip])
    o = np.concatenate([np.repeat(offs[None], m, 0), np.repeat((offs * flip)[None], m, 0)])
    return t, o, np.concatenate([outcomes, outcomes])


def estimates(queries: np.ndarray, targets: np.ndarray, offs: np.ndarray, outcomes: np.ndarray,
              demos: np.ndarray, cfg: BasinConfig = BasinConfig()) -> np.ndarray:
    """The estimated success (Q, b) in [0, 1] of replaying demos ``demos`` (Q, b) at each query: a
    Gaussian-kernel average of each demo's measured outcomes at the offsets nearest the query's own
    offset from it, shrunk toward 0 by ``cfg.prior_weight``."""
    delta = queries[:, None, :] - targets[demos]  # (Q, b, 2)
    measured = ~np.isnan(outcomes[demos])  # (Q, b, P)
    w = np.exp(-0.5 * ((delta[:, :, None, :] - offs[demos]) ** 2).sum(-1) / cfg.bandwidth_m**2) * measured
    return (w * np.nan_to_num(outcomes[demos])).sum(-1) / (w.sum(-1) + cfg.prior_weight)


def _best_first(est: np.ndarray) -> np.ndarray:
    """Column order (Q, b) by falling estimate; ties go to the earlier (nearer) column."""
    return np.argsort(-(est - 1e-9 * np.arange(est.shape[1])), axis=1, kind="stable")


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
    d2 = ((queries[:, None] - targets[None]) ** 2).sum(-1)  # (Q, M)
    near = np.argsort(d2, axis=1, kind="stable")[:, :k]  # (Q, k), nearest first
    est = estimates(queries, targets, offs, outcomes, near, cfg)  # (Q, k)
    order = _best_first(est)[:, : min(n, k)]
    return np.take_along_axis(near, order, 1), np.take_along_axis(est, order, 1)


def candidates(queries: np.ndarray, targets: np.ndarray, offs: np.ndarray, outcomes: np.ndarray,
               cfg: BasinConfig = BasinConfig(), n: int = 1) -> np.ndarray:
    """``n`` demos to try at each query, best first: the ``cfg.k`` nearest ranked by their estimate
    (as :func:`ranked`), then the next ``cfg.k`` nearest ranked among themselves, and so on; past
    the last demo the list starts again. (Q, n) demo indices.

    The first candidate is the open-loop choice; the rest are what a verified grasp checks next.
    Ranking all of them at once would let a far demo with one lucky offset outrank a near one.
    """
    m = len(targets)
    d2 = ((queries[:, None] - targets[None]) ** 2).sum(-1)  # (Q, M)
    order = np.argsort(d2, axis=1, kind="stable")  # (Q, M), nearest first
    want = min(n, m)
    out = np.empty((len(queries), want), dtype=int)
    for c0 in range(0, want, cfg.k):
        block = order[:, c0 : c0 + cfg.k]  # (Q, b): the next b nearest
        best = np.take_along_axis(block, _best_first(estimates(queries, targets, offs, outcomes, block, cfg)), 1)
        out[:, c0 : c0 + cfg.k] = best[:, : want - c0]
    return out[:, np.arange(n) % want]


def with_measurements(offs: np.ndarray, outcomes: np.ndarray, demos: np.ndarray, new_offs: np.ndarray,
                      new_outcomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Basins (M, P, 2) and (M, P) with more measured replays added: demo ``demos[i]`` played at
    offset ``new_offs[i]`` (2,) [m] from its own target gave ``new_outcomes[i]`` (1 or 0). Each
    demo's row grows by its new measurements; shorter rows are padded with NaN (not measured)."""
    m = len(offs)
    rows_o = [list(offs[j][~np.isnan(outcomes[j])]) for j in range(m)]
    rows_s = [list(outcomes[j][~np.isnan(outcomes[j])]) for j in range(m)]
    for j, o, s in zip(demos, new_offs, new_outcomes, strict=True):
        rows_o[int(j)].append(np.asarray(o, dtype=float))
        rows_s[int(j)].append(float(s))
    return padded([(np.array(o).reshape(-1, 2), np.array(s)) for o, s in zip(rows_o, rows_s, strict=True)])


def padded(rows: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Basins (M, P, 2) and (M, P) from per-demo rows of measured offsets (p_j, 2) [m] and outcomes
    (p_j,), each padded with NaN (not measured) to the longest."""
    p = max([1, *(len(s) for _, s in rows)])
    offs, outs = np.zeros((len(rows), p, 2)), np.full((len(rows), p), np.nan)
    for j, (o, s) in enumerate(rows):
        offs[j, : len(s)], outs[j, : len(s)] = o, s
    return offs, outs


def mirror_rows(n_rows: int, mirrored_memory: bool) -> np.ndarray | None:
    """Each memory row's mirror-image row (a mirrored memory holds the demos, then their mirror
    images in the same order), or None for a memory without mirrors."""
    if not mirrored_memory:
        return None
    half = n_rows // 2
    return (np.arange(n_rows) + half) % n_rows


def add_tries(targets: np.ndarray, offs: np.ndarray, outcomes: np.ndarray, demos: np.ndarray, queries: np.ndarray,
              hits: np.ndarray, mirror_of: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Basins that have learnt from tries: memory demo ``demos[i]`` (targets (M, 2) [m]) replayed at
    ``queries[i]`` (2,) [m] grasped (``hits[i]`` 1) or not (0). Each try is a measurement of that
    demo's basin at the offset ``queries[i] − targets[demos[i]]``; with ``mirror_of`` (from
    :func:`mirror_rows`) the mirror demo learns the mirror try too (an exact symmetry of the arm)."""
    d = queries - targets[demos]  # (T, 2)
    rows, delta, y = [demos], [d], [hits]
    if mirror_of is not None:
        rows.append(mirror_of[demos])
        delta.append(d * np.array([-1.0, 1.0]))
        y.append(hits)
    return with_measurements(offs, outcomes, np.concatenate(rows), np.concatenate(delta),
                             np.concatenate(y).astype(float))
