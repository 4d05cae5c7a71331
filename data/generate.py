"""Expert-driven datasets: generate demos in a region, and extend a dataset where a policy fails."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from data import dataset
from data.demo import record_demo
from data.expert import Expert, ExpertConfig, ExpertResult, SolutionLibrary
from data.region import TRAINING_BAND, Region
from sim.config import ObjectSpec, SimConfig
from sim.env import Env
from sim.errors import SpiroflowError
from sim.rollout import BatchRunner

OnTarget = Callable[[ExpertResult], None]
"""Called after each target with the expert's result (drives progress bars)."""
MAX_ATTEMPTS_PER_DEMO = 3
"""``generate_demos`` draws up to this many targets per requested demo before giving up."""
VALID_RATIO = 0.1
DEMO_ROBUST_M = 0.006
"""Demos are scored over the target and four neighbours 6 mm away (ExpertConfig.robust_m): about
the spacing of 30 mirrored demos along the band. Measured at one target: a plain CEM solution
grasped 12 of 24 targets within 8 mm of its own, a robust one 24 of 24 (5× the rollouts)."""


class GenerateError(SpiroflowError):
    """The expert could not produce the requested demos."""


@dataclass(frozen=True)
class GenerateSummary:
    path: Path
    names: list[str]
    attempts: int
    failed_targets: list[tuple[float, float]]
    rollouts: int
    wall_s: float


def _demo_expert(cfg: SimConfig, expert_cfg: ExpertConfig | None, seed: int, n_threads: int) -> Expert:
    """The expert that makes demos: by default the full search budget (the best-scoring wrap is a
    cleaner training target than the first one that happens to cage) and the robust score."""
    ecfg = expert_cfg or ExpertConfig(seed=seed, stop_when_caged=False, restarts=0, robust_m=DEMO_ROBUST_M)
    return Expert(cfg, ecfg, BatchRunner(cfg, n_threads=n_threads))


def generate_demos(
    out: str | Path,
    n: int = 30,
    region: Region = TRAINING_BAND,
    seed: int = 0,
    obj: ObjectSpec = ObjectSpec(),
    cfg: SimConfig | None = None,
    expert_cfg: ExpertConfig | None = None,
    n_threads: int = 2,
    on_target: OnTarget | None = None,
) -> GenerateSummary:
    """Write ``n`` successful expert demos at targets spread over ``region`` to a new dataset.

    Targets come from a seeded low-discrepancy draw over the region, visited along the band; each
    is solved starting from its nearest solved neighbour (``Expert.solve(anchor=...)``); a failed
    one is skipped (and reported). Each demo is appended when found, so an interrupted run keeps
    what it made. The same seed gives the same dataset (apart from time stamps).
    """
    cfg = cfg or SimConfig()
    out = Path(out)
    if n < 1:
        raise GenerateError(f"n must be at least 1, got {n}")
    expert = _demo_expert(cfg, expert_cfg, seed, n_threads)
    env = Env(cfg)
    lib = SolutionLibrary()
    drawn = region.sample(MAX_ATTEMPTS_PER_DEMO * n, seed=seed)
    # The first n spread the region; the rest replace targets the expert fails at.
    targets = np.vstack([_along_band(drawn[:n]), drawn[n:]])
    dataset.create(out, cfg)
    names: list[str] = []
    failed: list[tuple[float, float]] = []
    rollouts, attempts = 0, 0
    t0 = time.perf_counter()
    for k, tgt in enumerate(targets):
        if len(names) == n:
            break
        attempts += 1
        target = (float(tgt[0]), float(tgt[1]))
        near = lib.nearest(target, k=1)
        # Continuation: each demo starts from its nearest solved neighbour and stays close to it,
        # so the demos share one strategy and vary smoothly with the target (learnable), as a
        # person's demos would; unrelated CEM optima 13 mm apart differed by > 5 N.
        res = expert.solve(target, obj, seed=seed * 100_003 + k, anchor=near[0] if len(near) else None)
        rollouts += res.rollouts
        if res.success:
            lib.add(target, res.params)
            demo, _ = record_demo(res.curve, res.duration_s, target, cfg, obj, "expert", seed=0, env=env)
            names += dataset.append(out, [demo])
        else:
            failed.append(target)
        if on_target is not None:
            on_target(res)
    if len(names) < n:
        raise GenerateError(
            f"the expert grasped only {len(names)} of {attempts} targets in region '{region.name}'; "
            f"{out} keeps those {len(names)} demos"
        )
    dataset.split(out, VALID_RATIO, seed)
    return GenerateSummary(out, names, attempts, failed, rollouts, time.perf_counter() - t0)


EXTEND_VALID_EVERY = 10
"""Every 10th added demo is held out for validation (the shipped split's ratio); the source's own
split is kept as it is, so a model's validation set only grows."""
ANCHOR_RADIUS_M = 0.03
"""An added demo continues from a solved neighbour this close (mirrored distance); farther ones are
only offered as warm starts: a neighbour's local optimum 5 cm away rarely fits."""


def spread_order(candidates: np.ndarray, k: int, avoid: np.ndarray | None = None) -> np.ndarray:
    """Indices of ``k`` candidates spread out by greedy farthest-point selection, in that order.

    Distances are mirrored (|x|, z) [m], because a demo serves its mirror image too (training adds
    mirrored demos). Each pick is the candidate farthest from everything in ``avoid`` (e.g. the
    targets that already have demos, (m, 2)) and from the earlier picks, so the picks fill the
    largest gaps first rather than clustering where failures are dense.
    """
    pts = np.column_stack([np.abs(candidates[:, 0]), candidates[:, 1]])  # (M, 2)
    k = min(int(k), len(pts))
    d = np.full(len(pts), np.inf)
    if avoid is not None and len(avoid):
        av = np.column_stack([np.abs(avoid[:, 0]), avoid[:, 1]])
        d = np.min(np.hypot(*(pts[:, None, :] - av[None]).transpose(2, 0, 1)), axis=1)
    order: list[int] = []
    for _ in range(k):
        i = int(np.argmax(d)) if np.isfinite(d).any() else 0
        order.append(i)
        d = np.minimum(d, np.hypot(*(pts - pts[i]).T))
        d[order] = -1.0
    return np.array(order, dtype=int)


@dataclass(frozen=True)
class ExtendSummary:
    """What ``extend_demos`` added: the new file, the added names and the targets it tried."""

    path: Path
    source: Path
    names: list[str]
    attempts: int
    failed_targets: list[tuple[float, float]]
    rollouts: int
    wall_s: float
    resumed: int


def extend_demos(
    source: str | Path,
    out: str | Path,
    targets: np.ndarray,
    n: int,
    obj: ObjectSpec = ObjectSpec(),
    expert_cfg: ExpertConfig | None = None,
    n_threads: int = 2,
    seed: int = 0,
    on_target: OnTarget | None = None,
) -> ExtendSummary:
    """A copy of ``source`` with ``n`` more expert demos at the first of ``targets`` the expert solves.

    The copy is built in ``OUT.partial`` (a valid dataset after every append, which is atomic) with
    a small ``OUT.partial.json`` progress record beside it, and renamed to ``out`` only when all
    ``n`` demos are in; ``source`` is never written. Run again with the same arguments after an
    interruption, it resumes after the last finished target. Targets are tried in the given
    order (spread them first: :func:`spread_order`); a failed one is skipped and reported.
    """
    source, out = Path(source), Path(out)
    if source.resolve() == out.resolve():
        raise GenerateError("the extended dataset must be a new file, not the source")
    if n < 1:
        raise GenerateError(f"n must be at least 1, got {n}")
    src = dataset.validate(source)
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    work, record = out.with_name(out.name + ".partial"), out.with_name(out.name + ".partial.json")
    plan = {"source": str(source.resolve()), "source_bytes": source.stat().st_size, "n": n, "seed": seed,
            "object": obj.to_dict(), "targets": np.round(targets, 9).tolist()}
    state, resumed = _progress(work, record, plan)
    if resumed == 0:
        dataset.merge([source], work)  # a copy with the source's masks
    cfg = src.cfg
    expert = _demo_expert(cfg, expert_cfg, seed, n_threads)
    env = Env(cfg)
    lib = SolutionLibrary()
    for tgt, u in state["solved"]:
        lib.add(tuple(tgt), np.array(u))
    t0 = time.perf_counter()
    for k in range(state["next"], len(targets)):
        if len(state["names"]) >= n:
            break
        target = (float(targets[k, 0]), float(targets[k, 1]))
        res = _solve_near(expert, lib, target, obj, seed * 100_003 + k)
        state["rollouts"] += res.rollouts
        if res.success:
            demo, _ = record_demo(res.curve, res.duration_s, target, cfg, obj, "expert", seed=0, env=env)
            mask = "valid" if (len(state["names"]) + 1) % EXTEND_VALID_EVERY == 0 else "train"
            state["names"] += dataset.append(work, [demo], mask=mask)
            state["solved"].append([list(target), [float(v) for v in res.params]])
        else:
            state["failed"].append(list(target))
        state["next"] = k + 1
        _write_json_atomic(record, {"plan": plan, "state": state})
        if on_target is not None:
            on_target(res)
    wall = time.perf_counter() - t0
    _publish(work, out, record, state, n)
    return ExtendSummary(out, source, list(state["names"]), state["next"], [tuple(t) for t in state["failed"]],
                         int(state["rollouts"]), wall, resumed)


def _publish(work: Path, out: Path, record: Path, state: dict[str, Any], n: int) -> None:
    """Rename the finished copy to ``out`` (checked first) and drop the progress record; with fewer
    than ``n`` demos added, keep both for a rerun and say so."""
    if len(state["names"]) < n:
        raise GenerateError(
            f"the expert grasped only {len(state['names'])} of {state['next']} targets; {work} keeps the "
            f"{len(state['names'])} added demos (more candidates or a larger search budget may find more)"
        )
    dataset.validate(work)
    os.replace(work, out)
    record.unlink(missing_ok=True)


def _solve_near(expert: Expert, lib: SolutionLibrary, target: tuple[float, float], obj: ObjectSpec,
                seed: int) -> ExpertResult:
    """The expert at ``target``: anchored to the nearest solved plan when one lies within
    ANCHOR_RADIUS_M (one family of demos), else warm-started from the four nearest; a success is
    added to ``lib``."""
    near = lib.nearest(target, k=4)
    close = len(lib) and _mirrored_distance(lib, target) <= ANCHOR_RADIUS_M
    res = expert.solve(target, obj, seed=seed, warm=None if close else near, anchor=near[0] if close else None)
    if res.success:
        lib.add(target, res.params)
    return res


def _progress(work: Path, record: Path, plan: dict[str, Any]) -> tuple[dict[str, Any], int]:
    """(the run's progress, demos already added): an earlier run's when its record matches ``plan``
    and its partial dataset is there, else a fresh start."""
    if work.exists() and record.exists():
        old = json.loads(record.read_text())
        if old.get("plan") == plan:
            return old["state"], len(old["state"]["names"])
    return {"next": 0, "names": [], "failed": [], "rollouts": 0, "solved": []}, 0


def _mirrored_distance(lib: SolutionLibrary, target: tuple[float, float]) -> float:
    t = np.array(lib.targets)
    return float(np.min(np.hypot(np.abs(t[:, 0]) - abs(target[0]), t[:, 1] - target[1])))


def _write_json_atomic(path: Path, payload: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(payload))
    os.replace(tmp, path)


def _along_band(targets: np.ndarray) -> np.ndarray:
    """Order targets by their mirrored angle from the rest axis (|atan2(x, z)|), then radius: a path
    along the band, so every target after the first has a close solved neighbour."""
    ang = np.abs(np.arctan2(targets[:, 0], targets[:, 1]))
    return targets[np.lexsort((np.hypot(targets[:, 0], targets[:, 1]), ang))]
