"""Measuring basins: every demo replayed in simulation at the offsets around its own target.

The simulator judges each replay exactly as an evaluation does (``policy.verify``). Measurement runs
in slices of demos and keeps what it has measured in a cache file, so a killed run goes on from the
last slice instead of starting again.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from policy.basins import BasinConfig, mirrored, offsets
from policy.policy import Policy, replayed
from policy.verify import verify
from sim.rollout import BatchRunner

SLICE_DEMOS = 16
"""Demos measured between two saves of the cache (about 2 minutes on 2 cores)."""


def inside(policy: Policy, targets: np.ndarray, offs: np.ndarray) -> np.ndarray:
    """(m, P): whether each demo's offset target lies in the workspace (only those are played)."""
    q = targets[:, None] + offs[None]  # (m, P, 2)
    return policy.sim_config.workspace.contains(q[..., 0], q[..., 1])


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
    ins = inside(policy, targets, offs).reshape(-1)
    flat = np.full(len(q), np.nan)
    if ins.any():
        acts = np.repeat(actions, p, axis=0)[ins]
        checked = verify(policy, q[ins], 1, runner=runner or BatchRunner(policy.sim_config), progress=progress,
                         samples=replayed(acts, policy.f_max_n))
        flat[ins] = [float(r.enclosed) for r in checked.results]
    return flat.reshape(m, p)


def measured(policy: Policy, targets: np.ndarray, actions: np.ndarray, offs: np.ndarray, cache: Path,
             runner: BatchRunner | None = None, progress: Callable[[int], None] | None = None,
             cancel: Callable[[], bool] | None = None) -> tuple[np.ndarray, float]:
    """:func:`measure`, slice by slice, kept in ``cache`` (.npz): (outcomes (m, P), seconds spent).

    A cache of other offsets or other demo targets is measured afresh. ``cancel`` is asked
    between slices; a cancelled run returns what it has, unmeasured demos all NaN.
    """
    m = len(targets)
    outcomes, done, secs = np.full((m, len(offs)), np.nan), np.zeros(m, dtype=bool), 0.0
    if cache.is_file():
        z = np.load(cache)
        same_demos = len(z["outcomes"]) == m and ("targets" not in z.files or np.array_equal(z["targets"], targets))
        if z["offsets"].shape == offs.shape and np.allclose(z["offsets"], offs) and same_demos:
            outcomes, secs = z["outcomes"].copy(), float(z["seconds"])
            done = z["done"].copy() if "done" in z.files else np.ones(m, dtype=bool)
    runner = runner or BatchRunner(policy.sim_config)
    for s0 in range(0, m, SLICE_DEMOS):
        idx = np.arange(s0, min(m, s0 + SLICE_DEMOS))
        if done[idx].all():
            if progress is not None:  # a resumed run's bar starts where the last one stopped
                progress(int(inside(policy, targets[idx], offs).sum()))
            continue
        if cancel is not None and cancel():
            break
        t0 = time.perf_counter()
        outcomes[idx] = measure(policy, targets[idx], actions[idx], offs, runner, progress)
        secs += time.perf_counter() - t0
        done[idx] = True
        tmp = cache.with_name(cache.stem + ".partial.npz")
        np.savez(tmp, offsets=offs, targets=targets, outcomes=outcomes, done=done, seconds=secs)
        tmp.replace(cache)
    return outcomes, secs


def memory_basins(probe: Policy, n_demos: int, cfg: BasinConfig, mirror: bool, cache: Path,
                  progress: Callable[[int, int], None] | None = None,
                  cancel: Callable[[], bool] | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """The basins of a replay memory, as a 'basin' policy holds them: per-demo offsets (M, P, 2) [m]
    and outcomes (M, P), or None if cancelled first.

    Args:
        probe: A replay policy whose memory holds the ``n_demos`` training demos first and, with
            ``mirror``, their mirror images after them (they take the mirror basins, unplayed).
        cache: Where :func:`measured` keeps its slices.
        progress: Called with (rollouts done, rollouts in all).
    """
    assert probe.memory is not None
    tg, acts = probe.memory[0][:n_demos], probe.memory[1][:n_demos]
    offs = offsets(cfg)
    total, done = int(inside(probe, tg, offs).sum()), [0]

    def count(k: int) -> None:
        done[0] += k
        if progress is not None:
            progress(done[0], total)

    runner = BatchRunner(probe.sim_config, n_threads=max(1, min(8, os.cpu_count() or 1)))
    outcomes, _ = measured(probe, tg, acts, offs, cache, runner, count, cancel)
    if done[0] < total:
        return None
    if mirror:
        _, per_demo, outcomes = mirrored(tg, offs, outcomes)
        return per_demo, outcomes
    return np.repeat(offs[None], n_demos, 0), outcomes
