"""How well a grasp survives the errors hardware and a person's hand add: the object a little off its
target, and smooth force noise on the tendons.

A verified grasp is one sequence that enclosed the object at one target, in a simulator that
forgives nothing. Some of them work only there: move the cylinder 10 mm or wobble the tendons by
0.3 N and they miss. :func:`survival` plays each grasp again under a small fixed set of such
perturbations and gives the share it still encloses. ``spiroflow improve --robust`` keeps the
candidates that survive the most; :func:`own_basin` measures the same share for what a policy
produces by itself (its one-sample grasps).

The perturbations (8 per grasp):

- the object moved 10 mm in +x, −x, +z and −z (a point outside R_val is left out);
- smooth hand-like force noise of sd 0.3 N on each tendon (``sim.controls.hand_noise``), 4 draws.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from data.region import WHOLE, Region
from data.stats import wilson_interval
from policy.policy import Policy, Samples
from policy.verify import CHUNK_TRIALS, execute
from sim.controls import hand_noise, perturbed_controls
from sim.rollout import BatchRunner, Trial, make_trial

SHIFT_M = 0.010
"""How far the object is moved from the target [m] (a placement error of the hardware's size)."""
NOISE_SD_N = 0.3
"""Hand-like force noise [N]: a person's slider hand, or a motor's tension error."""
NOISE_DRAWS = 4
SHIFTS = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
"""Directions of the object shift, as (x, z) unit steps."""
PERTURBATIONS = len(SHIFTS) + NOISE_DRAWS
ROBUST_TOP = 4
"""Verified candidates per target played under the perturbations (the best by rank): the rest of
them would cost rollouts for targets that already have several robust grasps to choose from."""


def perturbed(policy: Policy, target: tuple[float, float], samples: Samples, i: int,
              key: Sequence[int]) -> list[Trial]:
    """The trials of sample ``i`` at ``target`` under each perturbation (shifts outside R_val left
    out); ``key`` seeds its noise draws, so a candidate gets the same noise wherever it runs."""
    cfg = policy.sim_config
    base = make_trial(samples.curve(i, cfg.f_max_n), float(samples.durations[i]), target, cfg)
    out = []
    for dx, dz in SHIFTS:  # the same controls (built once), the object elsewhere
        pos = (target[0] + dx * SHIFT_M, target[1] + dz * SHIFT_M)
        if bool(cfg.workspace.contains(*pos)):
            out.append(replace(base, target=cfg.workspace.validate(pos)))
    for d in range(NOISE_DRAWS):
        noise = hand_noise(len(base.controls), cfg.timestep_s, NOISE_SD_N, np.random.default_rng([*key, d]))
        out.append(replace(base, controls=perturbed_controls(base.controls, noise, cfg)))
    return out


def survival(policy: Policy, targets: np.ndarray, samples: Samples, keys: Sequence[Sequence[int]],
             runner: Any | None = None, progress: Callable[[int], None] | None = None) -> np.ndarray:
    """Share of the perturbations under which each sample (row i at ``targets[i]`` (C, 2) [m]) still
    encloses the object (C,), in [0, 1]; ``keys[i]`` seeds row i's noise."""
    held, played = survived(policy, targets, samples, keys, runner, progress)
    return held / np.maximum(played, 1)


def survived(policy: Policy, targets: np.ndarray, samples: Samples, keys: Sequence[Sequence[int]],
             runner: Any | None = None, progress: Callable[[int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, the perturbed rollouts that still enclosed and those played (C,), (C,). Runs in
    slices, so that a few thousand grasps never hold all their controls at once."""
    runner = runner or BatchRunner(policy.sim_config)
    per = max(1, CHUNK_TRIALS // PERTURBATIONS)
    held = np.zeros(len(targets))
    played = np.zeros(len(targets))
    for c0 in range(0, len(targets), per):
        trials: list[Trial] = []
        owner: list[int] = []
        for i in range(c0, min(c0 + per, len(targets))):
            t = perturbed(policy, (float(targets[i][0]), float(targets[i][1])), samples, i, keys[i])
            trials += t
            owner += [i] * len(t)
        for i, r in zip(owner, runner.run(trials, check_cage=False, progress=progress), strict=True):
            played[i] += 1
            held[i] += bool(r.enclosed)
    return held, played


def own_basin(policy: Policy, n: int = 200, seed: int = 0, steps: int = 30, region: Region = WHOLE,
              runner: Any | None = None) -> dict[str, Any]:
    """The basin of what ``policy`` produces by itself: one sample at each of ``n`` uniform targets
    of ``region`` (the evaluation's draw for ``seed``), and each grasp among them played under the
    perturbations.

    Returns ``grasps`` (of ``n``), ``share`` (the mean surviving share over those grasps) with its
    ``ci95`` over the pooled perturbed rollouts, and ``rollouts``."""
    runner = runner or BatchRunner(policy.sim_config)
    targets = region.sample(n, seed=seed, spread=False)  # (n, 2): as ``evaluate`` draws them
    s = policy.sample(targets, steps=steps, seed=seed)
    ok = np.array([r.enclosed for r in execute(policy, targets, s, runner=runner)])
    rows = np.flatnonzero(ok)
    grasps = Samples(s.forces[rows], s.durations[rows], s.seed, s.steps)
    held, played = survived(policy, targets[rows], grasps, [(seed, int(i)) for i in rows], runner=runner)
    shares = held / np.maximum(played, 1)
    lo, hi = wilson_interval(float(held.sum()), max(1, int(played.sum())))  # over the pooled perturbed rollouts
    return {"n": n, "seed": seed, "grasps": len(rows), "share": float(shares.mean()) if len(rows) else None,
            "ci95": [lo, hi] if len(rows) else None, "rollouts": n + int(played.sum()),
            "perturbations": {"shift_m": SHIFT_M, "shifts": len(SHIFTS), "noise_sd_n": NOISE_SD_N,
                              "noise_draws": NOISE_DRAWS}}
