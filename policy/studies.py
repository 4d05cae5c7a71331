"""The paper's robustness studies: object size and shape, execution-time scaling, friction
mismatch, obstacles beside the target, and the force distribution at one target.

Every study but ``distribution`` runs the same uniform targets under each condition through the
batched rollouts (local threads or Ray), for three planners side by side:

* ``policy``: one sample of the checkpoint per target (trained on the nominal task: 30 mm
  cylinder, friction 0.10, the sampled duration, no obstacles);
* ``nearest``: nearest-demo replay from the policy's own dataset;
* ``expert``: the expert demonstrator's plan for the nominal task at that target (from a
  ``spiroflow coverage`` file with the same targets, or searched here), executed under the
  condition: an open-loop upper bound that was not re-planned for the change, like the policy.

Outputs per study: ``study.json`` (config, table, per-trial records), ``study.png`` and
``study.md`` (the table with 95 % Wilson intervals, the hardware and the wall time).
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import matplotlib

from sim.errors import SpiroflowError

matplotlib.use("Agg")  # headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from data.curves import ForceCurve  # noqa: E402
from data.dataset import DEFAULT_DATASET  # noqa: E402
from data.expert import Expert  # noqa: E402
from data.generate import expert_coverage  # noqa: E402
from data.region import Region, region  # noqa: E402
from policy.evaluate import force_band_plot, rate  # noqa: E402
from policy.policy import Policy  # noqa: E402
from sim.backends import make_runner  # noqa: E402
from sim.config import ObjectSpec, Obstacle, SimConfig  # noqa: E402
from sim.env import Env  # noqa: E402
from sim.limits import MAX_TARGETS, STUDIES
from sim.metrics import GraspResult  # noqa: E402
from sim.rollout import Trial, make_trial  # noqa: E402

METHODS = ("policy", "nearest", "expert")
METHOD_LABELS = {"policy": "flow policy", "nearest": "nearest demo", "expert": "expert (nominal plan)"}
PLACEMENTS = ("none", "behind", "left", "right")
"""Obstacle placements relative to the target, in the polar frame of the arm's base: ``behind``
radially outward (the far side of the object), ``left``/``right`` tangentially (−x/+x side)."""

Log = Callable[[str], None]
Progress = Callable[[int], None]


class StudyError(SpiroflowError):
    """Bad study input: unknown study, mismatched expert plans, invalid values."""


@dataclass(frozen=True)
class StudyConfig:
    """Settings of the studies; the conditions are the paper's.

    Attributes:
        n: Uniform targets per condition (the paper's figures use 50 on hardware).
        seed: Seeds the targets and the policy's sampling noise.
        steps: Euler steps of the flow policy.
        region: Where targets are drawn: 'train' (default: where the policy and the expert both
            work, so a condition's effect is visible) or 'all' (R_val).
        sizes_m: Cylinder diameters [m] (the policy saw 30 mm only).
        shapes: Prism cross-sections (circumscribed diameter ``shape_size_m``); the cylinder is the reference.
        shape_size_m: Size of the shapes [m].
        time_scales: Factors on the sampled duration (T/5 … 2T).
        friction_factors: Factors on the nominal friction 0.10 (±50 %).
        placements: Obstacle placements (see PLACEMENTS).
        obstacle_size_m: Diameter of the cylindrical obstacle [m].
        obstacle_gaps_m: Free gaps between the object and the obstacle [m]: close (the wrap must
            squeeze past) and roomy.
        dist_target: Target of the distribution study (x, z) [m] (in the training region).
        dist_samples: Samples drawn there (the paper: 100).
        cage: Also run the caging pull test on every enclosed grasp and report the caged rates
            (several times the physics of the grasps themselves).
        n_threads: Local rollout threads.
        backend: 'local' or 'ray'.
        address: Ray cluster address (None: $RAY_ADDRESS, else a local instance).
    """

    n: int = 200
    seed: int = 0
    steps: int = 30
    region: str = "train"
    sizes_m: tuple[float, ...] = (0.020, 0.030, 0.040, 0.050, 0.060)
    shapes: tuple[str, ...] = ("cylinder", "triangle", "square", "hexagon", "star")
    shape_size_m: float = 0.030
    time_scales: tuple[float, ...] = (0.2, 0.33, 0.5, 1.0, 1.5, 2.0)
    friction_factors: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5)
    placements: tuple[str, ...] = PLACEMENTS
    obstacle_size_m: float = 0.030
    obstacle_gaps_m: tuple[float, ...] = (0.020, 0.050)
    dist_target: tuple[float, float] = (-0.16, 0.265)
    dist_samples: int = 100
    cage: bool = False
    n_threads: int = 2
    backend: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.n, int) and 1 <= self.n <= MAX_TARGETS):
            raise StudyError(f"n must be an integer in 1..{MAX_TARGETS}, got {self.n!r}")
        if not (isinstance(self.dist_samples, int) and 1 <= self.dist_samples <= 10_000):
            raise StudyError(f"the distribution needs 1..10000 samples, got {self.dist_samples!r}")
        if any(not (0.05 <= s <= 5.0) for s in self.time_scales):
            raise StudyError(f"time scales must be in 0.05..5, got {self.time_scales}")
        if any(not (0.0 < f <= 10.0) for f in self.friction_factors):
            raise StudyError(f"friction factors must be in (0, 10], got {self.friction_factors}")
        bad = set(self.placements) - set(PLACEMENTS)
        if bad:
            raise StudyError(f"unknown obstacle placement(s) {sorted(bad)}; choose from {', '.join(PLACEMENTS)}")
        if not (all(0.0 < g <= 0.2 for g in self.obstacle_gaps_m) and 0.005 <= self.obstacle_size_m <= 0.1):
            raise StudyError("obstacle gap must be in (0, 0.2] m and its size in [0.005, 0.1] m")

    def target_region(self) -> Region:
        try:
            return region(self.region)
        except ValueError as e:
            raise StudyError(str(e)) from None


@dataclass(frozen=True)
class Condition:
    """One column of a study: what changes from the nominal task."""

    label: str
    value: float | str
    obj: ObjectSpec = ObjectSpec()
    friction_factor: float = 1.0
    time_scale: float = 1.0
    placement: str = "none"
    gap_m: float = 0.0


@dataclass
class Plans:
    """Each method's force function per target: (curve, duration [s]) lists of equal length."""

    targets: np.ndarray  # (n, 2) [m]
    by_method: dict[str, list[tuple[ForceCurve, float]]] = field(default_factory=dict)


def conditions(name: str, cfg: StudyConfig) -> list[Condition]:
    """The conditions of study ``name`` (nominal first where it is one of them)."""
    if name == "size":
        return [Condition(f"{1000 * s:.0f} mm", s, obj=ObjectSpec("cylinder", s)) for s in cfg.sizes_m]
    if name == "shape":
        return [Condition(s, s, obj=ObjectSpec(s, cfg.shape_size_m)) for s in cfg.shapes]  # type: ignore[arg-type]
    if name == "timescale":
        return [Condition(f"{s:g}·T", s, time_scale=s) for s in cfg.time_scales]
    if name == "friction":
        return [Condition(f"μ = {0.10 * f:.3f} ({f:g}×)", f, friction_factor=f) for f in cfg.friction_factors]
    if name == "obstacles":
        out = [Condition("none", "none")] if "none" in cfg.placements else []
        return out + [Condition(f"{p}, {1000 * g:.0f} mm gap", f"{p}:{g:g}", placement=p, gap_m=g)
                      for g in cfg.obstacle_gaps_m for p in cfg.placements if p != "none"]
    raise StudyError(f"unknown study {name!r}; choose one of {', '.join(STUDIES)}")


def obstacle_for(
    target: tuple[float, float], placement: str, gap_m: float, size_m: float, obj: ObjectSpec
) -> Obstacle | None:
    """The cylindrical obstacle (diameter ``size_m``) beside ``target``, ``gap_m`` clear of the object."""
    if placement == "none":
        return None
    x, z = target
    r = math.hypot(x, z)
    radial, left = np.array([x, z]) / r, np.array([-z, x]) / r  # left: counter-clockwise, toward −x for x < 0
    if left[0] > 0:
        left = -left
    off = obj.size_m / 2 + gap_m + size_m / 2
    d = {"behind": radial, "left": left, "right": -left}[placement]
    c = np.array([x, z]) + off * d
    return Obstacle("cylinder", float(c[0]), float(c[1]), size_m)


def obstacle_touches_arm(sim_cfg: SimConfig, obstacle: Obstacle, target: tuple[float, float]) -> bool:
    """Whether the obstacle overlaps the arm at rest (such a placement is not a fair test: skipped)."""
    env = Env(sim_cfg, (obstacle,))
    env.reset(target=target)
    m, d = env.model, env.data
    obst = m.geom("obst0").id
    units = set(env.index.unit_bodies.tolist())
    for c in d.contact[: d.ncon]:
        other = c.geom2 if c.geom1 == obst else c.geom1 if c.geom2 == obst else None
        if other is not None and int(m.geom_bodyid[other]) in units and c.dist <= 1e-3:
            return True
    return False


# -- plans -------------------------------------------------------------------------------------
SHIPPED_EXPERT_PLANS = DEFAULT_DATASET.parent / "expert_plans_train.json"
"""The expert's plans for the default study targets (region 'train', n 200, seed 0; the paper's
SimConfig), made by ``spiroflow coverage --region train --n 200 --seed 0`` (25 min on 2 cores):
it grasps all 200 (95 % CI 98.1–100 %). Studies with those targets use it instead of searching."""


def _key(x: float, z: float) -> tuple[float, float]:
    """A target as a dict key: the coverage JSON round-trips floats exactly, rounding absorbs the rest."""
    return round(float(x), 12), round(float(z), 12)


def _plan_table(path: Path) -> tuple[dict[str, Any], dict[tuple[float, float], list[float]]]:
    """(the coverage JSON, its stored plans by target); raises the JSON/OS errors of a bad file."""
    d = json.loads(path.read_text())
    return d, {_key(*t["target"]): t["params"] for t in d["trials"] if t.get("params") is not None}


def _covers(path: Path, targets: np.ndarray) -> bool:
    try:
        _, table = _plan_table(path)
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return all(_key(x, z) in table for x, z in targets)


def nearest_baseline(policy: Policy, data: str | Path | None = None) -> tuple[Policy, str]:
    """Nearest-demo replay on ``data``, else the policy's own training dataset, else the shipped one."""
    from policy.train import TrainConfig, Trainer

    if data is None:
        own = policy.meta.get("dataset")
        data = own if own and Path(own).is_file() else DEFAULT_DATASET
    mirror = bool(policy.meta.get("train_config", {}).get("mirror", True))
    trainer = Trainer(data, TrainConfig(model="nearest", iters=0, mirror=mirror), Path("."))
    return trainer.policy(), str(data)


def load_expert_plans(path: str | Path, targets: np.ndarray, sim_cfg: SimConfig) -> list[tuple[ForceCurve, float]]:
    """The expert's plan per study target from a ``spiroflow coverage`` JSON with those targets."""
    path = Path(path)
    try:
        d, table = _plan_table(path)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise StudyError(f"{path}: not a coverage JSON ({type(e).__name__})") from None
    expert = Expert(sim_cfg)
    out = []
    for x, z in targets:
        params = table.get(_key(x, z))
        if params is None:
            raise StudyError(
                f"{path} has no expert plan for target ({x:.4f}, {z:.4f}): it was made for other targets "
                f"(region {d.get('region', 'all')!r}, n {d.get('n')}, seed {d.get('seed')}); make one with "
                "`spiroflow coverage --region R --n N --seed S` matching the study"
            )
        curve = expert.curve(np.asarray(params, dtype=float), (float(x), float(z)))
        out.append((curve, curve.duration_s))
    return out


def make_plans(
    policy: Policy, nearest: Policy, targets: np.ndarray, cfg: StudyConfig, expert: list[tuple[ForceCurve, float]]
) -> Plans:
    """Sample the policy once per target (seeded), take the nearest demo, attach the expert plans."""
    f_max = policy.sim_config.f_max_n
    plans = Plans(targets)
    for name, pol in (("policy", policy), ("nearest", nearest)):
        s = pol.sample(targets, steps=cfg.steps, seed=cfg.seed)
        plans.by_method[name] = [(s.curve(i, f_max), float(s.durations[i])) for i in range(len(targets))]
    plans.by_method["expert"] = expert
    return plans


# -- running -----------------------------------------------------------------------------------
def _trials(cond: Condition, plans: Plans, cfg: StudyConfig, sim_cfg: SimConfig) -> tuple[list[Trial], list[dict]]:
    trials, meta = [], []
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


def hardware() -> dict[str, Any]:
    """What ran it: CPU model and count, OS, Python (stated beside every timing)."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "system": f"{platform.system()} {platform.release()}",
            "python": platform.python_version()}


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
                  policy={"kind": policy.kind, "params": policy.num_params(), "meta": _jsonable(policy.meta)},
                  config=_jsonable(asdict(cfg)))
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
    if expert_file is None and base == SimConfig() and _covers(SHIPPED_EXPERT_PLANS, targets):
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
        log(f"  {row['condition']}: " + ", ".join(f"{METHOD_LABELS[m]} {_pct(row[m])}" for m in METHODS))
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


# -- output --------------------------------------------------------------------------------------
def _pct(r: dict[str, Any]) -> str:
    if not r["n"]:
        return "–"
    lo, hi = r["ci95"]
    return f"{100 * r['success_rate']:.1f} % ({100 * lo:.1f}–{100 * hi:.1f})"


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, default=str))


def markdown(r: dict[str, Any]) -> str:
    """The study's table with its 95 % intervals, the hardware and the wall time."""
    hw = r["hardware"]
    lines = [f"## Study `{r['study']}`", ""]
    if r["study"] == "distribution":
        row = r["rows"][0]
        tx, tz = r["target"]
        lines += [
            f"{r['n_samples']} samples of the {r['policy']['kind']} policy at ({tx:.3f}, {tz:.3f}) m: "
            f"**{row['policy']['successes']}/{row['policy']['n']} grasp** ({_pct(row['policy'])}); "
            f"force spread (std across samples, averaged over time and tendons) {r['force_std_n']:.2f} N; "
            f"durations {r['durations_s']['min']:.2f}–{r['durations_s']['max']:.2f} s.",
            f"Nearest demo at that target: {'grasps' if row['nearest']['successes'] else 'fails'}; "
            f"expert: {'grasps' if row['expert']['successes'] else 'fails'}.", "",
        ]
    else:
        where = "R_val" if r["region"] == "all" else f"the training region '{r['region']}'"
        lines += [f"{r['n_targets']} uniform targets in {where}, one execution per planner and condition; "
                  "success = enclosed, with the 95 % Wilson interval.", "",
                  "| condition | " + " | ".join(METHOD_LABELS[m] for m in METHODS) + " | caged (policy) |",
                  "| --- | " + " | ".join("---" for _ in METHODS) + " | --- |"]
        for row in r["rows"]:
            skip = f" ({row['skipped_targets']} targets skipped: obstacle on the arm)" if row["skipped_targets"] else ""
            cg = row["policy"]["caged_rate"]
            lines.append(f"| {row['condition']}{skip} | " + " | ".join(_pct(row[m]) for m in METHODS)
                         + f" | {'not tested (--cage)' if cg is None else f'{100 * cg:.1f} %'} |")
        lines += ["", f"Expert plans: `{r['expert_plans']}` ({r['expert_s']:.0f} s to load or search)."]
    lines += ["", f"{r['rollouts']} rollouts in {r['wall_s']:.0f} s on {hw['cores']} cores ({hw['cpu']}), "
              f"backend {r['config']['backend']}.", ""]
    return "\n".join(lines)


def study_plot(name: str, rows: list[dict[str, Any]], out: Path, n: int, region_name: str) -> Path:
    """Success rate per condition with 95 % intervals, one line per planner."""
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    x = np.arange(len(rows))
    colors = {"policy": "#2166ac", "nearest": "#e08214", "expert": "#1a9850"}
    for j, m in enumerate(METHODS):
        p = np.array([np.nan if r[m]["success_rate"] is None else r[m]["success_rate"] for r in rows])
        lo = np.array([r[m]["ci95"][0] for r in rows])
        hi = np.array([r[m]["ci95"][1] for r in rows])
        xs = x + (j - 1) * 0.08
        ax.errorbar(xs, 100 * p, yerr=[100 * np.clip(p - lo, 0, 1), 100 * np.clip(hi - p, 0, 1)], fmt="o-", capsize=3, color=colors[m],
                    label=METHOD_LABELS[m])
    ax.set_xticks(x, [r["condition"] for r in rows], rotation=15)
    ax.set_ylim(-3, 103)
    ax.set_ylabel("grasp success [%]")
    ax.set_title(f"study '{name}': {n} targets in region '{region_name}' (95 % intervals)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
