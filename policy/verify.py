"""Grasps verified in simulation: sample N candidate sequences per target, roll all of them out, keep the best.

The policy is a distribution; at one target some of its samples grasp and others do not. A planner
with a digital twin checks its candidates before sending one to the hardware: here the twin is the
same batched MuJoCo rollout and judgement as everywhere else (``BatchRunner``), so the chosen
sequence, executed again (live in the page, or on the robot), gives the result it was chosen for.
N = 1 is the paper's open-loop protocol: the single sample is executed unchecked.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from policy.policy import Policy, PolicyError, Samples
from sim.config import ObjectSpec
from sim.limits import MAX_VERIFY
from sim.metrics import GraspResult
from sim.rollout import BatchRunner, Trial, make_trial

CHUNK_TRIALS = 2048
"""Trials alive at once: their precomputed controls cost ~40 kB each, so 1000 targets × 100
candidates are run in slices instead of all at once."""


def execute(
    policy: Policy,
    targets: np.ndarray,
    samples: Samples,
    obj: ObjectSpec = ObjectSpec(),
    time_scale: float = 1.0,
    runner: BatchRunner | None = None,
    check_cage: bool = False,
    progress: Callable[[int], None] | None = None,
    on_result: Callable[[int, GraspResult], None] | None = None,
) -> list[GraspResult]:
    """Run each sampled sequence open loop at its target: Û1* = I(Û1) over s·T, then hold and judge
    (``on_result(i, result)`` as each finishes, see ``BatchRunner.run``)."""
    runner = runner or BatchRunner(policy.sim_config)
    return runner.run(trials_of(policy, targets, samples, obj, time_scale), check_cage=check_cage, progress=progress,
                      on_result=on_result)


def trials_of(policy: Policy, targets: np.ndarray, samples: Samples, obj: ObjectSpec = ObjectSpec(),
              time_scale: float = 1.0) -> list[Trial]:
    """One Trial per sampled sequence at its target: I(Û1) sampled at every physics step, then the hold."""
    cfg = policy.sim_config
    return [
        make_trial(samples.curve(i, cfg.f_max_n), float(samples.durations[i]), (float(targets[i][0]), float(targets[i][1])), cfg, obj,
                   time_scale)
        for i in range(len(targets))
    ]


def grasp_rank(r: GraspResult) -> tuple[bool, int, float, bool]:
    """The order candidates are compared by: enclosed first, then links in contact, coverage [deg], caged."""
    return (bool(r.enclosed), int(r.links_in_contact), float(r.coverage_deg), bool(r.caged))


def enclosing_best_first(results: list[GraspResult]) -> list[int]:
    """Indices of the results that enclose, best first by :func:`grasp_rank` (equals in their order)."""
    return sorted((k for k, r in enumerate(results) if r.enclosed), key=lambda k: grasp_rank(results[k]), reverse=True)


def best_index(results: list[GraspResult]) -> int:
    """Index of the best result by :func:`grasp_rank` (the first of equals)."""
    return max(range(len(results)), key=lambda i: (grasp_rank(results[i]), -i))


@dataclass(frozen=True)
class Verified:
    """The chosen sequence per target and what its candidates did.

    Attributes:
        samples: The chosen sequence per target: forces (M, N, 2) [N], durations (M,) [s].
        results: GraspResult of each chosen sequence (M,).
        grasped: (M,) how many of the ``n_verify`` candidates enclosed the object.
        chosen: (M,) index of the chosen candidate among its target's candidates.
        n_verify: Candidates per target.
        candidates: All candidates' results, M lists of ``n_verify`` (kept for plots and reports).
        controls_s: Wall seconds spent building the trials' controls (I(Û1) at every physics step).
    """

    samples: Samples
    results: list[GraspResult]
    grasped: np.ndarray
    chosen: np.ndarray
    n_verify: int
    candidates: list[list[GraspResult]]
    controls_s: float = 0.0


def verify(
    policy: Policy,
    targets: np.ndarray,
    n_verify: int,
    steps: int = 30,
    seed: int = 0,
    noise_scale: float = 1.0,
    obj: ObjectSpec = ObjectSpec(),
    time_scale: float = 1.0,
    runner: BatchRunner | None = None,
    check_cage: bool = False,
    progress: Callable[[int], None] | None = None,
    samples: Samples | None = None,
) -> Verified:
    """For each target row (M, 2) [m], sample ``n_verify`` sequences, run them all and keep the best.

    Candidates of target i are rows i·N..i·N+N−1 of one ``policy.sample`` call over the targets
    repeated N times (``samples`` may pass that draw in), so N = 1 is exactly the single-sample
    protocol with the same seed. The chosen one is the best by :func:`grasp_rank`.
    """
    if isinstance(n_verify, bool) or not isinstance(n_verify, int) or not 1 <= n_verify <= MAX_VERIFY:
        raise PolicyError(f"verify must be an integer in 1..{MAX_VERIFY}, got {n_verify!r}")
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    m, n = len(targets), n_verify
    reps = np.repeat(targets, n, axis=0)  # (M·N, 2): candidates of one target are adjacent
    s = samples if samples is not None else policy.sample(reps, steps=steps, seed=seed, noise_scale=noise_scale)
    if len(s.durations) != m * n:
        raise PolicyError(f"expected {m * n} candidate samples, got {len(s.durations)}")
    runner = runner or BatchRunner(policy.sim_config)
    results: list[GraspResult] = []
    per = max(1, CHUNK_TRIALS // n) * n  # whole targets per slice
    controls_s = 0.0
    for c0 in range(0, m * n, per):
        part = Samples(s.forces[c0 : c0 + per], s.durations[c0 : c0 + per], s.seed, s.steps)
        t0 = time.perf_counter()
        trials = trials_of(policy, reps[c0 : c0 + per], part, obj, time_scale)
        controls_s += time.perf_counter() - t0
        results += runner.run(trials, check_cage=check_cage, progress=progress)
    groups = [results[i * n : (i + 1) * n] for i in range(m)]
    chosen = np.array([best_index(g) for g in groups], dtype=int)
    rows = np.arange(m) * n + chosen
    return Verified(
        samples=Samples(s.forces[rows], s.durations[rows], s.seed, s.steps),
        results=[g[k] for g, k in zip(groups, chosen, strict=True)],
        grasped=np.array([sum(r.enclosed for r in g) for g in groups], dtype=int),
        chosen=chosen, n_verify=n, candidates=groups, controls_s=controls_s,
    )


def choose(
    policy: Policy,
    targets: np.ndarray,
    n_verify: int = 1,
    steps: int = 30,
    seed: int = 0,
    noise_scale: float = 1.0,
    obj: ObjectSpec = ObjectSpec(),
    time_scale: float = 1.0,
    runner: BatchRunner | None = None,
    check_cage: bool = False,
    run_single: bool = True,
) -> tuple[Samples, Verified | None]:
    """The one sample-then-verify of the page, the API, ``spiroflow sample`` and ``spiroflow export``.

    ``n_verify`` = N > 1: the best of N candidates per target row (M, 2) [m], checked in simulation
    (:func:`verify`). N = 1 is the paper's single open-loop sample: it is executed (and judged) only
    when ``run_single``; otherwise the second value is None. Returns the chosen sequences and the
    verification."""
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    if n_verify == 1 and not run_single:
        return policy.sample(targets, steps=steps, seed=seed, noise_scale=noise_scale), None
    v = verify(policy, targets, n_verify, steps=steps, seed=seed, noise_scale=noise_scale, obj=obj,
               time_scale=time_scale, runner=runner, check_cage=check_cage)
    return v.samples, v
