"""Running a study: every condition's trials in one batch (local threads or Ray), the table rows,
and the ``distribution`` study at one target.

Outputs per study: ``study.json`` (config, table, per-trial records), ``study.png`` and
``study.md`` (the table with 95 % Wilson intervals, the hardware and the wall time).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from data.expert import Expert
from experiments.conditions import (
    METHOD_LABELS,
    METHODS,
    Condition,
    StudyConfig,
    StudyError,
    conditions,
    obstacle_for,
    obstacle_touches_arm,
)
from experiments.coverage import expert_coverage
from experiments.output import markdown, study_plot
from experiments.plans import SHIPPED_EXPERT_PLANS, Plans, covers, load_expert_plans, make_plans
from experiments.reporting import Log, Progress, hardware, jsonable, pct
from policy.evaluate import force_band_plot, rate
from policy.policy import Policy
from sim.backends import make_runner
from sim.config import SimConfig
from sim.limits import STUDIES
from sim.metrics import GraspResult
from sim.rollout import Trial, make_trial


def _trials(cond: Condition, plans: Plans, cfg: StudyConfig, sim_cfg: SimConfig) -> tuple[list[Trial], list[dict]]:
    trials: list[Trial] = []
    meta: list[dict[str, Any]] = []
    for i, tgt in enumerate(plans.targets):
        target = (float(tgt[0]), float(tgt[1]))
        obst = obstacle_for(target, cond.placement, cond.gap_m, cfg.obstacle_size_m, cond.obj)
        blocked = obst is not None and obstacle_touches_arm(sim_cfg, obst, target)
        for m in METHODS:
            if blocked:
                meta.append({"target": list(target), "method": m, "skipped": "obstacle touches the arm at rest"})
                continue
            curve, dur = plans.by_method[m][i]
            trials.append(make_trial(curve, dur, target, sim_cfg, cond.obj, cond.time_scale,
                                     obstacles=(obst,) if obst is not None else ()))
            meta.append({"target": list(target), "method": m, "duration_s": dur * cond.time_scale,
                         "obstacle": None if obst is None else [obst.x_m, obst.z_m, obst.size_m]})
    return trials, meta


def condition_trials(
    cond: Condition, plans: Plans, cfg: StudyConfig, base: SimConfig
) -> tuple[list[Trial], list[dict]]:
    """Every method's plan at every target under ``cond``: (trials to run, one record per target and method)."""
    sim_cfg = replace(base, friction=base.friction * cond.friction_factor)
    trials, meta = _trials(cond, plans, cfg, sim_cfg)
    return trials, [{"condition": cond.label, **m} for m in meta]


def condition_row(cond: Condition, records: list[dict], results: list[GraspResult], cage: bool) -> dict[str, Any]:
    """Fill ``records`` (in place) with the results of their trials and return the condition's table row."""
    it = iter(results)
    for rec in records:
        if "skipped" not in rec:
            r = next(it)
            rec.update(success=bool(r.enclosed), **r.to_dict())
    row: dict[str, Any] = {"condition": cond.label, "value": cond.value,
                           "skipped_targets": sum(1 for r in records if "skipped" in r) // len(METHODS)}
    for m in METHODS:
        ran = [r for r in records if r["method"] == m and "skipped" not in r]
        ok = np.array([r["success"] for r in ran], dtype=bool)
        caged = np.array([r["caged"] for r in ran], dtype=bool)
        row[m] = {**rate(ok), "caged_rate": float(caged.mean()) if cage and len(caged) else None}
    return row


def run_conditions(
    conds: list[Condition], plans: Plans, cfg: StudyConfig, base: SimConfig, progress: Progress | None = None,
    timing: dict[str, float] | None = None,
) -> tuple[list[dict[str, Any]], list[dict]]:
    """Execute every condition's trials in one batch (the threads stay busy across conditions).

    Returns (one table row per condition, every per-trial record); ``timing`` gets the seconds
    spent building the trials and running them, and the rollout threads' busy seconds.
    """
    t0 = time.perf_counter()
    per_cond = [condition_trials(c, plans, cfg, base) for c in conds]
    trials = [tr for trs, _ in per_cond for tr in trs]
    t1 = time.perf_counter()
    runner = make_runner(cfg.backend, base, (), cfg.n_threads, cfg.address)
    results = runner.run(trials, check_cage=cfg.cage, progress=progress) if trials else []
    if timing is not None:
        timing.update(trials_s=t1 - t0, rollouts_s=time.perf_counter() - t1)
        busy = getattr(runner, "busy", None)  # local threads report theirs; a Ray cluster does not
        if busy is not None:
            timing.update({f"thread_{k}": v for k, v in busy().items()})
    rows, records, k = [], [], 0
    for cond, (trs, recs) in zip(conds, per_cond, strict=True):
        rows.append(condition_row(cond, recs, results[k : k + len(trs)], cfg.cage))
        records += recs
        k += len(trs)
    return rows, records



def run_study(
    name: str,
    policy: Policy,
    nearest: Policy,
    out_dir: str | Path,
    cfg: StudyConfig = StudyConfig(),
    expert_file: str | Path | None = None,
    log: Log = print,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run one study and write ``study.json``, ``study.png`` and ``study.md`` into ``out_dir``.

    Args:
        name: One of STUDIES.
        policy: The policy under test. nearest: The nearest-demo baseline on its dataset.
        expert_file: A coverage JSON holding the expert's plans for the study's targets; ``None``
            takes the shipped plans when they cover the targets (the defaults), else runs the
            expert search here first (about 5–10 s per target on 2 cores) and keeps its coverage
            files in ``out_dir/expert``.
        progress: Called with (rollouts done, rollouts total).
    """
    if name not in STUDIES:
        raise StudyError(f"unknown study {name!r}; choose one of {', '.join(STUDIES)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if name == "distribution":
        result = _distribution(policy, nearest, out, cfg, log)
    else:
        result = _grid_study(name, policy, nearest, out, cfg, expert_file, log, progress)
    result.update(study=name, wall_s=round(time.perf_counter() - t0, 1), hardware=hardware(),
                  policy={"kind": policy.kind, "params": policy.num_params(), "meta": jsonable(policy.meta)},
                  config=jsonable(asdict(cfg)))
    trials = result.pop("trials")
    (out / "study.json").write_text(json.dumps({**result, "trials": trials}, indent=1))
    (out / "study.md").write_text(markdown(result))
    result["trials"] = trials
    return result


def _grid_study(
    name: str, policy: Policy, nearest: Policy, out: Path, cfg: StudyConfig,
    expert_file: str | Path | None, log: Log, progress: Callable[[int, int], None] | None,
) -> dict[str, Any]:
    reg = cfg.target_region()
    targets = reg.sample(cfg.n, seed=cfg.seed, spread=False)
    base = policy.sim_config
    t_exp = time.perf_counter()
    if expert_file is None and base == SimConfig() and covers(SHIPPED_EXPERT_PLANS, targets):
        expert_file = SHIPPED_EXPERT_PLANS
    if expert_file is None:
        log(f"searching the expert's plans for {cfg.n} targets (pass --expert COVERAGE.json to reuse them) ...")
        expert_coverage(out / "expert", cfg.n, cfg.seed, cfg=base, n_threads=cfg.n_threads, region=reg)
        expert_file = out / "expert" / "coverage.json"
    expert = load_expert_plans(expert_file, targets, base)
    t_exp = time.perf_counter() - t_exp
    t0 = time.perf_counter()
    plans = make_plans(policy, nearest, targets, cfg, expert)
    timing = {"expert_plans_s": t_exp, "sampling_s": time.perf_counter() - t0}
    conds = conditions(name, cfg)
    total = len(conds) * len(targets) * len(METHODS)
    done = 0

    def tick(k: int) -> None:
        nonlocal done
        done += k
        if progress is not None:
            progress(done, total)

    rows, records = run_conditions(conds, plans, cfg, base, tick, timing)
    for row in rows:
        log(f"  {row['condition']}: " + ", ".join(f"{METHOD_LABELS[m]} {pct(row[m])}" for m in METHODS))
    t0 = time.perf_counter()
    study_plot(name, rows, out / "study.png", len(targets), reg.name)
    timing["figure_s"] = time.perf_counter() - t0
    return {"rows": rows, "n_targets": len(targets), "region": reg.name, "expert_plans": str(expert_file),
            "expert_s": round(t_exp, 1), "trials": records, "rollouts": len([r for r in records if "success" in r]),
            "timing": {k: round(v, 3) for k, v in timing.items()}}


def _distribution(policy: Policy, nearest: Policy, out: Path, cfg: StudyConfig, log: Log) -> dict[str, Any]:
    base = policy.sim_config
    target = base.workspace.validate(cfg.dist_target)
    m = cfg.dist_samples
    tgts = np.tile(np.array(target), (m, 1))
    samples = policy.sample(tgts, steps=cfg.steps, seed=cfg.seed)
    trials = [make_trial(samples.curve(i, base.f_max_n), float(samples.durations[i]), target, base) for i in range(m)]
    near = nearest.sample(tgts[:1], steps=cfg.steps, seed=cfg.seed)
    trials.append(make_trial(near.curve(0, base.f_max_n), float(near.durations[0]), target, base))
    log(f"searching the expert's plan at {target} ...")
    ex = Expert(base).solve(target, seed=cfg.seed)
    trials.append(make_trial(ex.curve, ex.duration_s, target, base))
    res = make_runner(cfg.backend, base, (), cfg.n_threads, cfg.address).run(trials, check_cage=cfg.cage)
    ok = np.array([r.enclosed for r in res[:m]])
    f = samples.forces  # (M, N, 2)
    spread_n = float(f.std(axis=0).mean())  # mean over time and tendons of the per-instant std [N]
    band = {
        tendon: {"mean": f[:, :, ch].mean(0).tolist(), "p5": np.percentile(f[:, :, ch], 5, axis=0).tolist(),
                 "p95": np.percentile(f[:, :, ch], 95, axis=0).tolist()}
        for ch, tendon in enumerate(("left", "right"))
    }
    title = (f"{m} samples at ({target[0]:.3f}, {target[1]:.3f}) m, {samples.steps} Euler steps: "
             f"{int(ok.sum())}/{m} grasp (grey: failed)")
    force_band_plot(samples, out / "study.png", title, ok)
    def caged(rs: list[GraspResult]) -> float | None:
        return float(np.mean([r.caged for r in rs])) if cfg.cage else None

    row = {"condition": "distribution", "value": m,
           "policy": {**rate(ok), "caged_rate": caged(res[:m])},
           "nearest": {**rate(np.array([res[m].enclosed])), "caged_rate": caged(res[m : m + 1])},
           "expert": {**rate(np.array([res[m + 1].enclosed])), "caged_rate": caged(res[m + 1 :])}}
    log(f"  {int(ok.sum())}/{m} samples grasp; force spread (mean std) {spread_n:.2f} N")
    records = [{"sample": i, "duration_s": float(samples.durations[i]), "success": bool(ok[i]), **res[i].to_dict()}
               for i in range(m)]
    return {"rows": [row], "target": list(target), "n_samples": m, "force_std_n": spread_n,
            "durations_s": {"mean": float(samples.durations.mean()), "min": float(samples.durations.min()),
                            "max": float(samples.durations.max())},
            "band": band, "trials": records, "rollouts": len(trials)}
