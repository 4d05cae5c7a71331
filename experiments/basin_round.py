"""A basin policy's round of ``spiroflow improve``: it learns its tries, and adopts its own verified
grasps where its open-loop choice misses.

Its candidates are replays of its own demos, so every verified try, a miss as much as a grasp, is one
more measurement of the tried demo's basin at that target (:func:`learned`).

A basin policy's one open-loop sequence is a replay of one of its nearby demos. Where none of them
grasps, learning their basins better does not help: the memory lacks a sequence for that spot. A
verified search often finds one there all the same: a farther demo, or a draw of the flow beside the
basins. This round keeps that grasp as a new demo at the target it was found for, so the memory
grows where the policy lacked skill, and measures its basin as any added demo's is measured
(:func:`adopted_grasps`, then :func:`grown`). Its rollouts go where they teach: every target plays
the open-loop choice once, and only the targets it missed play the remaining N − 1 candidates.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from experiments.reporting import phase_counter
from policy.basins import add_tries, mirror_rows
from policy.policy import Policy, Samples
from policy.train import TrainConfig, train_to
from policy.verify import enclosing_best_first, verify
from sim.metrics import GraspResult

PhaseProgress = Callable[[str, int, int], None]


def _rows(s: Samples, rows: np.ndarray) -> Samples:
    return Samples(s.forces[rows], s.durations[rows], s.seed, s.steps)


def _grasp(s: Samples, demos: np.ndarray, group: list[GraspResult], row: int, c: int) -> dict[str, Any]:
    """Candidate ``1 + c`` of a target (its sample ``row``) as ``kept.json`` holds a grasp."""
    return {"forces": s.forces[row].tolist(), "duration_s": float(s.durations[row]), "result": group[c].to_dict(),
            "candidate": 1 + c, "demo": int(demos[row])}


def adopted_grasps(policy: Policy, targets: np.ndarray, n: int, r: int, steps: int, seed: int, runner: Any,
                   progress: PhaseProgress | None = None, tries: int = 1) -> dict[str, Any]:
    """Round ``r`` of a basin policy at ``targets`` (K, 2) [m] with ``n`` candidates per target.

    The open-loop choice (candidate 0) plays at every target; candidates 1..n−1 only where it
    missed. At each missed target that a later candidate grasps, the best (``grasp_rank``) is kept;
    with ``tries`` > 1 the next ``tries`` − 1 grasps there are kept beside it as its ``alternates``,
    best first, for ``experiments.recording.record_kept`` to fall back on.

    Returns what ``kept.json`` holds: the kept grasps (target, forces (80, 2) [N], duration [s],
    verdict, candidate), every try (its target, the memory demo it replayed or −1 for a draw of the
    flow beside the basins, and whether it grasped) and the round's counts."""
    k = len(targets)
    reps = np.repeat(targets, n, axis=0)  # (K·n, 2): a target's candidates are adjacent, candidate 0 first
    s = policy.sample(reps, steps=steps, seed=seed * 1000 + r)
    demos = policy.replay_indices(reps)  # (K·n,)
    first = np.arange(k) * n
    v0 = verify(policy, targets, 1, steps=steps, samples=_rows(s, first), runner=runner,
                progress=phase_counter(f"round {r}: open-loop choice", k, progress))
    hit0 = np.array([res.enclosed for res in v0.results], dtype=bool)  # (K,)
    missed = np.flatnonzero(~hit0)
    rest = (missed[:, None] * n + np.arange(1, n)[None]).reshape(-1)  # (m·(n−1),) their other candidates
    groups: list[list[GraspResult]] = []
    if len(rest):
        v = verify(policy, targets[missed], n - 1, steps=steps, samples=_rows(s, rest), runner=runner,
                   progress=phase_counter(f"round {r}: the misses' other candidates", len(rest), progress))
        groups = v.candidates
    kept = []
    for i, group in zip(missed, groups, strict=False):
        wins = enclosing_best_first(group)  # ties keep the candidates' order, as max() did
        if wins:
            found = [_grasp(s, demos, group, int(i) * n + 1 + c, c) for c in wins[:tries]]
            kept.append({"target": targets[i].tolist(), **found[0],
                         **({"alternates": found[1:]} if tries > 1 else {})})
    played = np.concatenate([first, rest]).astype(int)
    hits = [int(h) for h in hit0] + [int(res.enclosed) for g in groups for res in g]
    return {"round": r, "targets": k, "open_loop_grasped": int(hit0.sum()),
            "grasped_targets": int(hit0.sum()) + len(kept), "candidates_grasped": int(sum(hits)),
            "rollouts": len(played), "robust_rollouts": 0, "kept": kept,
            "tries": {"targets": reps[played].tolist(), "demos": demos[played].tolist(), "hits": hits}}


def grown(data: Path, learned: Policy, out: Path, log: Callable[[str], None], r: int = 0,
          progress: PhaseProgress | None = None) -> Path:
    """The basin policy ``learned`` grown by the demos of ``data`` it lacks (the adopted grasps of
    round ``r``): their basins measured at the ring offsets (``progress`` counts the rollouts),
    everything it has learnt kept (``policy.basin_grow``). Resumes from ``out`` (the measured slices
    are cached). Returns ``out/last.pt``."""
    phase = f"round {r}: the adopted demos' basins"
    t = train_to(data, TrainConfig(model="basin"), out, init=learned,
                 progress=None if progress is None else lambda p: progress(phase, p.step, p.total))
    log(f"  adopted {len(t.added[0])} grasps as demos; measured their basins ({grow_cost(out)[0]} rollouts)")
    return out / "last.pt"


def grow_cost(out: Path) -> tuple[int, float | None]:
    """What :func:`grown` spent in ``out`` measuring the adopted demos' basins: (rollouts, seconds);
    (0, None) where it measured none."""
    cache = out / "basins.npz"
    if not cache.is_file():
        return 0, None
    z = np.load(cache)
    return int(np.isfinite(z["outcomes"]).sum()), round(float(z["seconds"]), 1)


def learned(parent: Policy, tries: dict[str, Any], queries: np.ndarray, out: Path, log: Callable[[str], None]) -> Path:
    """The basin policy ``parent`` taught its tries: memory demo ``tries["demos"][i]`` replayed at
    ``queries[i]`` (T, 2) [m] grasped or not (``tries["hits"][i]``), each one more measurement of that
    demo's basin. Nothing is trained and no demo is added. Kept in (and read back from) ``out/last.pt``."""
    last = out / "last.pt"
    demos = np.array(tries["demos"], dtype=int)
    own = demos >= 0  # a draw of the flow beside the basins replays no demo: nothing to learn
    if not last.is_file():
        assert parent.memory is not None and parent.basins is not None
        mirror = bool(parent.meta.get("train_config", {}).get("mirror", True))
        basins = add_tries(parent.memory[0], *parent.basins, demos[own], queries[own],
                           np.array(tries["hits"])[own], mirror_rows(len(parent.memory[0]), mirror))
        meta = {**parent.meta, "basin_tries": int(parent.meta.get("basin_tries", 0)) + int(own.sum())}
        out.mkdir(parents=True, exist_ok=True)
        Policy("basin", None, parent.model_config, parent.norm, parent.sim_config, parent.memory, meta, basins,
               parent.fallback).save(last)
    log(f"  learnt {int(own.sum())} tries into the basins (no training)")
    return last
