"""Grow a dataset where a policy fails: evaluate it, let the expert solve spread failure targets, append.

The learned policies do not extrapolate past their demonstrations (nearest-demo replay of the band
demos grasps most band targets and few of R_val), so more data where the policy misses is the
direct remedy. This is the loop a person would run by hand: try the policy over the workspace,
demonstrate where it failed, retrain.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data import dataset
from data.expert import ExpertConfig
from data.generate import MAX_ATTEMPTS_PER_DEMO, ExtendSummary, OnTarget, extend_demos, spread_order
from data.region import WHOLE, Region
from policy.policy import Policy, PolicyError
from policy.verify import execute
from sim.config import ObjectSpec
from sim.rollout import BatchRunner

CANDIDATE_SEED_SALT = 104_729
"""Added to the seed of the candidate draw, so the targets the dataset grows at are not the
evaluation's own targets (``evaluate`` draws with the plain seed)."""
CANDIDATES_PER_DEMO = 10
"""Uniform candidates evaluated per requested demo (at least 200): enough failures to spread over."""


@dataclass(frozen=True)
class Failures:
    """Where the policy failed among the candidates.

    Attributes:
        candidates: (M, 2) uniform targets [m] the policy was tried at.
        grasped: (M,) bool, one open-loop sample each.
        order: Indices of the failed candidates, spread out (farthest first from the dataset's targets).
    """

    candidates: np.ndarray
    grasped: np.ndarray
    order: np.ndarray


def find_failures(
    policy: Policy,
    known: np.ndarray,
    n_candidates: int,
    region: Region = WHOLE,
    seed: int = 0,
    obj: ObjectSpec = ObjectSpec(),
    steps: int = 30,
    n_threads: int = 2,
    progress: Callable[[int], None] | None = None,
) -> Failures:
    """Run one sample of ``policy`` at each of ``n_candidates`` uniform targets and order the failures.

    ``known`` (m, 2) are the targets that already have demos: the order starts where they are farthest.
    """
    cand = region.sample(n_candidates, seed=seed + CANDIDATE_SEED_SALT, spread=False)  # (M, 2)
    samples = policy.sample(cand, steps=steps, seed=seed + CANDIDATE_SEED_SALT)
    results = execute(policy, cand, samples, obj, runner=BatchRunner(policy.sim_config, n_threads=n_threads),
                      progress=progress)
    grasped = np.array([r.enclosed for r in results])
    failed = np.flatnonzero(~grasped)
    order = failed[spread_order(cand[failed], len(failed), known)] if len(failed) else failed
    return Failures(cand, grasped, order)


def check_compatible(policy: Policy, src: dataset.Dataset) -> None:
    """PolicyError unless ``policy`` acts in the dataset's simulator (its actions are forces of that F_max)."""
    if policy.sim_config != src.cfg:
        raise PolicyError(f"the policy was trained with another simulator configuration than {src.path} "
                          f"(F_max {policy.sim_config.f_max_n} N vs {src.cfg.f_max_n} N, or other settings)")


def extend(
    policy: Policy,
    source: str | Path,
    out: str | Path,
    n: int,
    region: Region = WHOLE,
    seed: int = 0,
    obj: ObjectSpec = ObjectSpec(),
    n_candidates: int | None = None,
    expert_cfg: ExpertConfig | None = None,
    n_threads: int = 2,
    steps: int = 30,
    on_target: OnTarget | None = None,
    on_candidates: Callable[[Failures], None] | None = None,
    progress: Callable[[int], None] | None = None,
) -> ExtendSummary:
    """``source`` plus ``n`` expert demos where ``policy`` fails, written to ``out`` (see ``extend_demos``).

    Raises PolicyError when the policy was trained under another simulator configuration (its
    actions would mean other forces) or never fails among the candidates.
    """
    src = dataset.validate(source)
    check_compatible(policy, src)
    m = n_candidates or max(200, CANDIDATES_PER_DEMO * n)
    known = np.array([d.target for d in src.demos]).reshape(-1, 2)
    fails = find_failures(policy, known, m, region, seed, obj, steps, n_threads, progress)
    if on_candidates is not None:
        on_candidates(fails)
    if not len(fails.order):
        raise PolicyError(f"the policy grasped all {m} candidate targets; nothing to add")
    targets = fails.candidates[fails.order[: MAX_ATTEMPTS_PER_DEMO * n]]
    return extend_demos(source, out, targets, n, obj, expert_cfg, n_threads, seed, on_target)
