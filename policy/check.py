"""A small fixed check of a policy: one open-loop sample and the best of a few, at band and R_val targets.

A validation MSE says how well a run fits its demos, not whether its samples grasp: a short run
can reach a low loss and still draw noise. The page therefore checks every policy it trains on the
same small set of targets (50 in the training band, 50 uniform in R_val by default), with the
paper's protocol (the first of the candidates, run open loop) and the best of 8 checked in
simulation, and compares it with the policy in use on the very same set.

The targets have their own seed, never the evaluation seeds (0 and 1) the docs' numbers use. With
100 targets a rate's 95 % interval is about ±10 points, but both policies meet the same targets,
so :func:`worse_than` compares them target by target (a paired test) and says "worse" only when
the new one loses significantly more targets than it wins.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from data.region import TRAINING_BAND, WHOLE
from policy.evaluate import rate
from policy.policy import Policy, PolicyError
from policy.verify import verify
from sim.limits import MAX_VERIFY
from sim.rollout import BatchRunner

CHECK_SEED = 31_415
"""Seed of the check's targets and candidate draws (not an evaluation seed)."""


@dataclass(frozen=True)
class CheckSet:
    """Which targets a policy is checked on, and how.

    Attributes:
        n_band: Targets in the training band (the region the shipped demos cover).
        n_rval: Uniform targets in R_val.
        best_of: Candidates sampled per target; the first is the one-sample result.
        seed: Seeds the targets and the draws.
        steps: Euler steps of the sampler.
    """

    n_band: int = 50
    n_rval: int = 50
    best_of: int = 8
    seed: int = CHECK_SEED
    steps: int = 30

    def __post_init__(self) -> None:
        for name, (v, lo, hi) in {"n_band": (self.n_band, 0, 1000), "n_rval": (self.n_rval, 0, 1000),
                                  "best_of": (self.best_of, 1, MAX_VERIFY), "steps": (self.steps, 1, 1000)}.items():
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise PolicyError(f"CheckSet.{name} must be an integer in {lo}..{hi}, got {v!r}")
        if self.n_band + self.n_rval == 0:
            raise PolicyError("CheckSet needs at least one target")

    @property
    def rollouts(self) -> int:
        return (self.n_band + self.n_rval) * self.best_of


def check_policy(policy: Policy, cs: CheckSet = CheckSet(), runner: BatchRunner | None = None,
                 progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run the check. Returns ``{"set", "one_sample", "best_of", "band", "r_val"}``: each rate is
    :func:`policy.evaluate.rate` (successes, n, Wilson 95 % interval), overall and per region."""
    runner = runner or BatchRunner(policy.sim_config)
    out: dict[str, Any] = {"set": asdict(cs)}
    every = []
    for key, region, n in (("band", TRAINING_BAND, cs.n_band), ("r_val", WHOLE, cs.n_rval)):
        if n == 0:
            continue
        targets = region.sample(n, seed=cs.seed, spread=False)  # (n, 2) [m]
        v = verify(policy, targets, cs.best_of, steps=cs.steps, seed=cs.seed, runner=runner, progress=progress)
        hits = np.array([[r.enclosed for r in g] for g in v.candidates], dtype=bool)  # (n, best_of)
        out[key] = {"one_sample": rate(hits[:, 0]), "best_of": rate(np.asarray(hits.any(axis=1)))}
        every.append(hits)
    hits = np.concatenate(every)  # (n_band + n_rval, best_of)
    out["one_sample"], out["best_of"] = rate(hits[:, 0]), rate(np.asarray(hits.any(axis=1)))
    # per target, band first: two checks on the same set compare target by target (worse_than)
    out["hits"] = {"one_sample": hits[:, 0].tolist(), "best_of": hits.any(axis=1).tolist()}
    return out


def paired_p(lost: int, won: int) -> float:
    """One-sided exact McNemar test: the chance of losing at least ``lost`` of the ``lost + won``
    targets where two policies disagree, if neither were better."""
    n = lost + won
    return sum(math.comb(n, i) for i in range(lost, n + 1)) / 2**n if n else 1.0


def same_set(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two checks were made on the same targets and draws (only those compare)."""
    return bool(a.get("set") == b.get("set"))


def worse_than(new: dict[str, Any], ref: dict[str, Any], alpha: float = 0.05) -> str | None:
    """Why ``new`` is worse than ``ref`` on their common set, or None when it is not.

    Both were run on the same targets, so they are compared target by target: ``new`` is worse on a
    rate when it loses significantly more of the targets where the two disagree than it wins (the
    one-sided exact McNemar test at ``alpha``). Raises PolicyError for checks of different sets.
    """
    if not same_set(new, ref):
        raise PolicyError("the two checks were made on different target sets")
    said = []
    for key, what in (("one_sample", "one sample"), ("best_of", f"best of {new['set']['best_of']}")):
        a, b = np.asarray(new["hits"][key], dtype=bool), np.asarray(ref["hits"][key], dtype=bool)
        lost, won = int(np.sum(b & ~a)), int(np.sum(a & ~b))
        p = paired_p(lost, won)
        if p < alpha:
            said.append(f"{what} {100 * a.mean():.0f} % against {100 * b.mean():.0f} % (it lost {lost} of the "
                        f"targets the policy in use grasps and won {won}; paired test p = {p:.3f})")
    return "; ".join(said) or None


def difference(new: dict[str, Any], ref: dict[str, Any]) -> str:
    """The two checks side by side in words, with the paired test of each rate."""
    parts = []
    for key, what in (("one_sample", "one sample"), ("best_of", f"best of {new['set']['best_of']}")):
        a, b = np.asarray(new["hits"][key], dtype=bool), np.asarray(ref["hits"][key], dtype=bool)
        lost, won = int(np.sum(b & ~a)), int(np.sum(a & ~b))
        parts.append(f"{what} {100 * a.mean():.0f} % against {100 * b.mean():.0f} % (won {won}, lost {lost} of the "
                     f"same targets; p = {paired_p(lost, won):.2f})")
    return "; ".join(parts)
