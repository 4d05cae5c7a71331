"""Where the expert found nothing: search again behind the base plane and in the inner pocket.

Takes the targets a ``spiroflow coverage`` run failed (default: the shipped R_val coverage,
results/coverage_seed0.json), either behind the base plane (z < 0) or in the inner pocket beside the
excluded band (z ≥ 0), and searches each again under several expert variants: the coverage run's
own expert (a check that the same budget fails again), the tightening family at that budget, and
the tightening family with a larger budget (more CEM iterations, a larger population, more
restarts). Each variant starts from the grasped plans of the same coverage run nearest to the
target when the file records plans (as coverage itself warm-starts).

    spiroflow behind-base [--where behind|pocket] [--n 10] [--coverage FILE] -o DIR
    spiroflow behind-base --statics [--where behind|pocket] -o DIR

``--statics`` measures what limits it: how close the equilibrium poses of held tension pairs come
to those targets, for the nominal arm and a few designs.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from data.expert import Expert, ExpertConfig
from data.schedule_family import N_PARAMS, TIGHTEN_PARAMS, with_tightening
from data.stats import wilson_interval
from experiments.design import design_config
from experiments.reporting import Log
from sim.config import SimConfig
from sim.contact_timed import AWAY_M
from sim.controls import force_controls
from sim.env import Env
from sim.rollout import BatchRunner
from sim.schedule import RampSchedule

DEFAULT_COVERAGE = Path(__file__).resolve().parent.parent / "results" / "coverage_seed0.json"
"""The R_val coverage record whose failures are searched again by default."""
VARIANTS: dict[str, ExpertConfig] = {
    "8 parameters, coverage budget": ExpertConfig(tighten=False),
    "tighten": ExpertConfig(tighten=True),
    "tighten, 4.5x budget": ExpertConfig(tighten=True, iterations=8, population=48, restarts=2),
}
"""Expert variants, each at the coverage run's CEM seed per target."""


def failed_targets(coverage: dict[str, Any], where: str, n: int) -> list[tuple[float, float]]:
    """The first ``n`` failed targets of a coverage run behind the base (z < 0) or in the pocket (z ≥ 0)."""
    out = []
    for t in coverage["trials"]:
        behind = t["target"][1] < 0
        if not t["enclosed"] and behind == (where == "behind"):
            out.append((float(t["target"][0]), float(t["target"][1])))
    return out[:n]


def nearest_plans(coverage: dict[str, Any], target: tuple[float, float], k: int = 3) -> np.ndarray | None:
    """The parameter vectors (k, 8) of the coverage run's ``k`` grasped plans nearest ``target``
    (``None`` when the file records no plans)."""
    ok = [t for t in coverage["trials"] if t["enclosed"] and t.get("params")]
    if not ok:
        return None
    d = [np.hypot(t["target"][0] - target[0], t["target"][1] - target[1]) for t in ok]
    return np.array([ok[i]["params"] for i in np.argsort(d)[:k]])


def _warm_for(warm: np.ndarray | None, ecfg: ExpertConfig) -> np.ndarray | None:
    """Warm-start plans in the variant's parameter count: tightening appended to 8-parameter plans,
    or dropped from 10-parameter ones (it is the last two parameters)."""
    if warm is None:
        return None
    n = N_PARAMS + (TIGHTEN_PARAMS if ecfg.tighten else 0)
    return warm[:, :n] if warm.shape[1] > n else with_tightening(warm, n)


DESIGNS: dict[str, dict[str, float]] = {
    "nominal": {},
    "F_max 25 N": {"f_max_n": 25.0},
    "base 0.25 N·m/rad": {"k_base_nm": 0.25},
    "taper k ∝ s²": {"k_taper_exp": 2.0},
    "Δθ 40° (L = 1.02 m)": {"dtheta_deg": 40.0},
    "Δθ 35°, b 0.12, a 8 mm (L = 0.50 m)": {"dtheta_deg": 35.0, "b": 0.12, "a_m": 0.008},
    "Δθ 40°, b 0.10, a 8 mm (L = 0.49 m)": {"dtheta_deg": 40.0, "b": 0.10, "a_m": 0.008},
}
"""Arm designs whose equilibrium poses ``--statics`` measures (``experiments.design`` names)."""


def equilibrium_reach(cfg: SimConfig, targets: np.ndarray, grid: int = 13) -> np.ndarray:
    """For each target (k, 2) [m], the closest any unit centre comes to it over the equilibrium poses
    of held tension pairs on a ``grid`` × ``grid`` lattice of [0, F_max]² (free space) [m], (k,).

    A held pair fixes the pose by equilibrium (the arm is force-driven), so these poses are where a
    wrap can end unless the object itself holds the arm elsewhere."""
    env = Env(cfg)
    units = [i for i in range(env.model.nbody) if env.model.body(i).name[1:].isdigit()]
    best = np.full(len(targets), np.inf)
    for a in np.linspace(0.0, cfg.f_max_n, grid):
        for b in np.linspace(0.0, cfg.f_max_n, grid):
            env.reset(target=(-0.2, 0.2))
            env.data.mocap_pos[0] = AWAY_M
            mujoco.mj_forward(env.model, env.data)
            s = RampSchedule.of([(1.0, a, b), (1.0, a, b)])
            env.run_controls(force_controls(s, s.duration, 1.0, cfg))  # 1 s ramp, 1 s + the hold at (a, b)
            xz = env.data.xpos[units][:, [0, 2]]  # (n_units, 2)
            best = np.minimum(best, np.linalg.norm(xz[None] - targets[:, None], axis=2).min(axis=1))
    return best


def statics(coverage_path: Path, where: str, log: Log = print) -> dict[str, Any]:
    """:func:`equilibrium_reach` of every failed target of ``where`` for each of ``DESIGNS``."""
    cov = json.loads(coverage_path.read_text())
    targets = np.array(failed_targets(cov, where, 10_000))
    rows = []
    for name, values in DESIGNS.items():
        d = equilibrium_reach(design_config(values), targets)
        rows.append({"design": name, "targets": len(targets), "median_m": float(np.median(d)), "min_m": float(d.min()),
                     "within_30mm": int((d < 0.03).sum())})
        log(f"  {name}: closest unit {100 * np.median(d):.1f} cm (median), {100 * d.min():.1f} cm (min)")
    return {"kind": "statics", "coverage": coverage_path.name, "where": where, "rows": rows}


def search_again(coverage_path: Path, where: str, n: int, threads: int = 2, log: Log = print) -> dict[str, Any]:
    """Each expert variant of ``VARIANTS`` at the first ``n`` failed targets of ``where``."""
    cov = json.loads(coverage_path.read_text())
    cfg = SimConfig.from_dict(cov["sim_config"]) if "sim_config" in cov else SimConfig()
    targets = failed_targets(cov, where, n)
    runner = BatchRunner(cfg, n_threads=threads)
    rows, records = [], []
    for name, ecfg in VARIANTS.items():
        expert = Expert(cfg, replace(ecfg, seed=int(cov["seed"])), runner)
        t0 = time.perf_counter()
        hits = 0
        for k, target in enumerate(targets):
            res = expert.solve(target, warm=_warm_for(nearest_plans(cov, target), ecfg), seed=int(cov["seed"]) * 100_003 + k)
            hits += bool(res.result.enclosed)
            records.append({"variant": name, "target": list(target), "enclosed": res.result.enclosed,
                            "caged": res.result.caged, "links_in_contact": res.result.links_in_contact,
                            "rollouts": res.rollouts, "params": [float(v) for v in res.params]})
            log(f"  {name}: ({target[0]:+.3f}, {target[1]:+.3f}) enclosed={res.result.enclosed} "
                f"links={res.result.links_in_contact} rollouts={res.rollouts}")
        lo, hi = wilson_interval(hits, len(targets))
        rows.append({"variant": name, "enclosed": hits, "n": len(targets), "ci95": [lo, hi],
                     "wall_s": round(time.perf_counter() - t0, 1)})
    return {"kind": "search", "coverage": coverage_path.name, "where": where, "rows": rows, "trials": records}


def markdown(r: dict[str, Any]) -> str:
    """The table of :func:`search_again` or :func:`statics`."""
    if r["kind"] == "statics":
        lines = [f"Failed targets of {r['coverage']} ({r['where']}): closest unit centre over 13 × 13 held tension "
                 "pairs", "", "| design | targets | closest (median) | closest (min) | within 30 mm |", "|---|---|---|---|---|"]
        lines += [f"| {row['design']} | {row['targets']} | {100 * row['median_m']:.1f} cm | {100 * row['min_m']:.1f} cm | "
                  f"{row['within_30mm']} |" for row in r["rows"]]
        return "\n".join(lines)
    lines = [f"Failed targets of {r['coverage']} ({r['where']}), searched again:", "",
             "| expert variant | enclosed | 95 % CI | wall |", "|---|---|---|---|"]
    lines += [f"| {row['variant']} | {row['enclosed']} / {row['n']} | {100 * row['ci95'][0]:.0f}–{100 * row['ci95'][1]:.0f} % "
              f"| {row['wall_s']:.0f} s |" for row in r["rows"]]
    return "\n".join(lines)
