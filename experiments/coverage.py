"""How much of a region the expert demonstrator grasps: one CEM search per uniform target, warm-started
from the nearest solved one (``spiroflow coverage``; the ceiling every policy is measured against)."""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from data.expert import Expert, ExpertConfig, SolutionLibrary
from data.generate import OnTarget
from data.plots import target_map
from data.region import TRAINING_BAND, WHOLE, Region
from data.stats import wilson_interval
from sim.config import ObjectSpec, SimConfig
from sim.rollout import BatchRunner


def expert_coverage(
    out_dir: str | Path,
    n: int = 200,
    seed: int = 0,
    obj: ObjectSpec = ObjectSpec(),
    cfg: SimConfig | None = None,
    expert_cfg: ExpertConfig | None = None,
    n_threads: int = 2,
    on_target: OnTarget | None = None,
    region: Region = WHOLE,
) -> dict[str, Any]:
    """Share of i.i.d. uniform targets of ``region`` (default R_val) the expert grasps, with a Wilson 95 % interval.

    Writes ``coverage.json`` (summary and per-target records, each with the expert's plan: its
    parameter vector ``params``, decoded by :meth:`data.expert.Expert.curve`), ``coverage.png``
    (map with the training region) and ``coverage.md`` into ``out_dir``; returns the summary dict.
    The targets are ``region.sample(n, seed, spread=False)``, the same draw as policy evaluation
    and the studies, so their per-target plans can be replayed on the same targets.
    """
    cfg = cfg or SimConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    expert = Expert(cfg, expert_cfg or ExpertConfig(seed=seed), BatchRunner(cfg, n_threads=n_threads))
    lib = SolutionLibrary()
    targets = region.sample(n, seed=seed, spread=False)
    records = []
    t0 = time.perf_counter()
    for k, tgt in enumerate(targets):
        target = (float(tgt[0]), float(tgt[1]))
        res = expert.solve(target, obj, warm=lib.nearest(target), seed=seed * 100_003 + k)
        if res.success:
            lib.add(target, res.params)
        records.append({
            "target": list(target), "success": res.success, "in_training_region": bool(TRAINING_BAND.contains(*target)),
            "duration_s": res.duration_s, "rollouts": res.rollouts, **res.result.to_dict(),
            "params": [float(v) for v in res.params],
        })
        if on_target is not None:
            on_target(res)
    wall = time.perf_counter() - t0
    ok = np.array([r["success"] for r in records])
    caged = np.array([r["caged"] for r in records])
    in_train = np.array([r["in_training_region"] for r in records])
    lo, hi = wilson_interval(int(ok.sum()), n)
    summary = {
        "n": n, "seed": seed, "object": obj.to_dict(), "region": region.name,
        "success_rate": float(ok.mean()), "ci95": [lo, hi],
        "caged_rate": float(caged.mean()), "caged_ci95": list(wilson_interval(int(caged.sum()), n)),
        "training_region": TRAINING_BAND.name, "training_region_share": TRAINING_BAND.share(),
        "training_region_n": int(in_train.sum()),
        "training_region_success_rate": float(ok[in_train].mean()) if in_train.any() else None,
        "rollouts": int(sum(r["rollouts"] for r in records)), "wall_s": round(wall, 1),
        "expert_config": asdict(expert.ecfg),
        "sim_config": cfg.to_dict(),  # the physics the plans were found in (basin replays them in it)
    }
    _write(out, summary, records, targets, ok, caged, region, cfg)
    return summary


def _write(out: Path, summary: dict[str, Any], records: list[dict[str, Any]], targets: np.ndarray, ok: np.ndarray,
           caged: np.ndarray, region: Region, cfg: SimConfig) -> None:
    """``coverage.json`` (summary and per-target plans), ``coverage.png`` (the map) and ``coverage.md``."""
    n, wall = summary["n"], summary["wall_s"]
    lo, hi = summary["ci95"]
    seed = summary["seed"]
    where = "R_val" if region is WHOLE else f"region '{region.name}'"
    title = (f"expert coverage of {where}: {100 * ok.mean():.1f} % grasped (95 % CI {100 * lo:.1f}–{100 * hi:.1f} %), "
             f"n = {n}, seed {seed}")
    target_map(targets, ok, out / "coverage.png", title, TRAINING_BAND, cfg.workspace)
    (out / "coverage.json").write_text(json.dumps({**summary, "trials": records}, indent=1))
    (out / "coverage.md").write_text(
        "| measure | value |\n| --- | --- |\n"
        f"| targets (uniform over {where}) | {n} |\n"
        f"| grasped (enclosed) | {100 * ok.mean():.1f} % (95 % CI {100 * lo:.1f}–{100 * hi:.1f} %) |\n"
        f"| caged | {100 * caged.mean():.1f} % |\n"
        f"| training region share of R_val | {100 * TRAINING_BAND.share():.2f} % |\n"
        f"| rollouts | {summary['rollouts']} |\n| wall time | {wall:.0f} s |\n"
    )
