"""The basin of an open-loop plan: how much of the world around its own target one expert schedule
still grasps.

A plan is searched for one object at one target. If the soft arm adapts, the same schedule, played
unchanged, also encloses the object a little off that target, a smaller or larger cylinder, a prism,
and the schedule played slower or faster. The basin measures that, per plan and averaged over plans
spread across the training band: the number every change to the physics or to the expert is judged
by, beside the expert's coverage of R_val (docs/adapt.md).

Perturbations (each one the plan's schedule unchanged, success = ``GraspResult.enclosed``):

=============  ================================================================================
shift_10mm     the object moved over a 5 × 5 grid over ±10 mm in x and z (5 mm pitch)
shift_20mm     the same over ±20 mm (10 mm pitch)
size_Nmm       a cylinder of N mm at the target (20, 40, 60)
triangle, …    each prism (the nominal size) at the target
time_S         the schedule played over S·T (0.5, 0.8, 1.5, 2), object at the target
force_noise_X  the schedule with smooth hand-like force noise of sd X N on each tendon (0.3, 1):
               a per-tendon offset plus a slow wobble (``sim.controls.hand_noise``), 8 draws
=============  ================================================================================

A grasp a person can repeat at the sliders is one that survives the last two rows.

Grid points outside R_val are dropped. A plan's grid points are strongly correlated, so the
effective sample size is nearer the number of plans than the number of rollouts: the interval given
is the Wilson interval over the plans' mean share with the plan count as n, which is honest about that.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from data.schedule_family import FAMILIES, N_PARAMS, TIGHTEN_PARAMS, plan_curve, with_tightening
from data.stats import wilson_interval
from experiments.reporting import Log, Progress, hardware, plt, write_result
from sim.backends import make_runner
from sim.config import SHAPES, ObjectSpec, Shape, SimConfig
from sim.contact_timed import ContactPlan, ContactTiming, calibrate
from sim.controls import hand_noise, perturbed_controls
from sim.env import Env
from sim.errors import SpiroflowError
from sim.limits import BACKENDS, EXECUTORS
from sim.rollout import Trial, make_trial

SHIFTS_MM = {"shift_10mm": 10.0, "shift_20mm": 20.0}
"""Half-width [mm] of each shift grid (at 5 × 5 points: pitch 5 and 10 mm)."""
SIZES_MM = (20, 40, 60)
PRISMS = cast(tuple[Shape, ...], tuple(s for s in SHAPES if s != "cylinder"))
TIME_SCALES = (0.5, 0.8, 1.5, 2.0)
FORCE_NOISE_N = {"force_noise_0.3N": 0.3, "force_noise_1N": 1.0}
"""Standard deviation [N] of each hand-noise level."""
NOISE_DRAWS = 8
"""Noise draws per plan and level (seeded by plan, level and draw)."""
PERTURBATIONS: tuple[str, ...] = (
    *SHIFTS_MM, *(f"size_{d}mm" for d in SIZES_MM), *PRISMS, *(f"time_{s:g}" for s in TIME_SCALES), *FORCE_NOISE_N
)
"""Every perturbation, in table order (the keys of ``share``)."""
MAX_PLANS = 200


class BasinError(SpiroflowError):
    """A plans file or basin setting that cannot be used (bad input)."""


@dataclass(frozen=True)
class BasinConfig:
    """How a basin is measured.

    Attributes:
        n_plans: Plans spread evenly over the polar angle of their targets (the band's width).
        grid: Points per axis of each shift grid (odd, so the target itself is on it; 5 gives
            pitches of 5 and 10 mm).
        n_threads: Local rollout threads.
        backend: 'local' threads or 'ray'.
        address: Ray cluster address (Ray only).
        executor: 'open' (each schedule open loop, the paper's protocol) or 'contact' (the wrap timed
            by contact sensed through the tendons, :mod:`sim.contact_timed`).
        contact_threshold_m: Tendon-length difference that counts as contact [m] ('contact' only).
    """

    n_plans: int = 10
    grid: int = 5
    n_threads: int = 2
    backend: str = "local"
    address: str | None = None
    executor: str = "open"
    contact_threshold_m: float = ContactTiming.threshold_m

    def __post_init__(self) -> None:
        if not 1 <= self.n_plans <= MAX_PLANS:
            raise BasinError(f"n_plans must be 1..{MAX_PLANS}, got {self.n_plans}")
        if self.grid < 1 or self.grid % 2 == 0 or self.grid > 11:
            raise BasinError(f"grid must be odd and 1..11 points per axis, got {self.grid}")
        if self.backend not in BACKENDS:
            raise BasinError(f"unknown backend {self.backend!r}; choose one of {', '.join(BACKENDS)}")
        if self.executor not in EXECUTORS:
            raise BasinError(f"unknown executor {self.executor!r}; choose one of {', '.join(EXECUTORS)}")
        ContactTiming(self.contact_threshold_m)  # its own range check


@dataclass(frozen=True)
class Plan:
    """One expert plan: its target [m], its schedule parameters, the object it was searched for and
    its schedule family (``data.schedule_family.FAMILIES``)."""

    target: tuple[float, float]
    params: tuple[float, ...]
    obj: ObjectSpec = ObjectSpec()
    family: str = "fast"


def load_plans(path: str | Path) -> tuple[list[Plan], SimConfig]:
    """The enclosing plans of a ``spiroflow coverage`` JSON (the shipped ``expert_plans_train.json`` is
    one) and the physics they were searched in (the default ``SimConfig`` for files that do not say)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
        cfg = SimConfig.from_dict(d["sim_config"]) if "sim_config" in d else SimConfig()
        obj = ObjectSpec(d["object"]["shape"], float(d["object"]["size"])) if "object" in d else ObjectSpec()
        family = str(d.get("expert_config", {}).get("family", "fast"))
        if family not in FAMILIES:
            raise ValueError(f"unknown schedule family {family!r}")
        plans = [Plan((float(t["target"][0]), float(t["target"][1])), tuple(float(u) for u in t["params"]), obj, family)
                 for t in d["trials"] if t.get("params") is not None and t.get("enclosed", t.get("success"))]
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as e:  # SimError is a ValueError
        raise BasinError(f"{path}: not a coverage JSON with expert plans ({type(e).__name__}: {e})") from None
    if not plans:
        raise BasinError(f"{path}: holds no enclosing expert plan (make one with `spiroflow coverage`)")
    return plans, cfg


def spread(plans: Sequence[Plan], k: int) -> list[Plan]:
    """``k`` plans evenly spread over their targets' polar angle (all of them when there are fewer)."""
    order = sorted(plans, key=lambda p: math.atan2(p.target[0], p.target[1]))
    if k >= len(order):
        return order
    return [order[int(i)] for i in np.round(np.linspace(0, len(order) - 1, k))]


def grid_offsets(half_m: float, n: int) -> np.ndarray:
    """The ``n`` × ``n`` offsets [m] of a grid over ±``half_m``: (n², 2) as (dx, dz), row-major in dz."""
    ax = np.linspace(-half_m, half_m, n) if n > 1 else np.zeros(1)  # (n,)
    dz, dx = np.meshgrid(ax, ax, indexing="ij")
    return np.column_stack([dx.ravel(), dz.ravel()])


def _cases(plan: Plan, cfg: SimConfig, grid: int) -> list[tuple[str, tuple[float, float], ObjectSpec, float]]:
    """Every (perturbation, object position, object, time scale) of one plan inside R_val."""
    x0, z0 = plan.target
    out = []
    for name, half_mm in SHIFTS_MM.items():
        for dx, dz in grid_offsets(half_mm / 1000, grid):
            out.append((name, (x0 + float(dx), z0 + float(dz)), plan.obj, 1.0))
    out += [(f"size_{d}mm", plan.target, ObjectSpec("cylinder", d / 1000), 1.0) for d in SIZES_MM]
    out += [(s, plan.target, ObjectSpec(s, plan.obj.size_m), 1.0) for s in PRISMS]
    out += [(f"time_{s:g}", plan.target, plan.obj, s) for s in TIME_SCALES]
    out += [(name, plan.target, plan.obj, 1.0) for name in FORCE_NOISE_N for _ in range(NOISE_DRAWS)]
    return [c for c in out if bool(cfg.workspace.contains(*c[1]))]


def _noisy(tr: Trial, name: str, plan_i: int, draw: int, cfg: SimConfig) -> Trial:
    """The trial with hand noise of level ``name`` (draw ``draw``), or unchanged for other perturbations."""
    if name not in FORCE_NOISE_N:
        return tr
    rng = np.random.default_rng([plan_i, list(FORCE_NOISE_N).index(name), draw])
    noise = hand_noise(len(tr.controls), cfg.timestep_s, FORCE_NOISE_N[name], rng)
    return replace(tr, controls=perturbed_controls(tr.controls, noise, cfg))


def basin(
    plans: Sequence[Plan], cfg: SimConfig | None = None, bcfg: BasinConfig = BasinConfig(),
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Play each plan unchanged under every perturbation (one batch) and tally what stays enclosed.

    Returns ``share`` (perturbation → share enclosed, the mean over plans), ``table`` (one row per
    perturbation: share, its interval, pooled enclosed / rollouts, per-plan shares) and ``records``
    (one per rollout).
    """
    cfg = cfg or SimConfig()
    chosen = spread(plans, bcfg.n_plans)
    trials: list[Trial] = []
    meta: list[dict[str, Any]] = []
    twin = Env(cfg) if bcfg.executor == "contact" else None
    for i, plan in enumerate(chosen):
        curve = plan_curve(np.asarray(plan.params), plan.target, cfg.f_max_n, plan.family)
        contact: dict[float, ContactPlan] = {}
        draws: dict[str, int] = {}
        for name, pos, obj, ts in _cases(plan, cfg, bcfg.grid):
            draws[name] = draws.get(name, -1) + 1
            tr = _noisy(make_trial(curve, curve.duration_s, pos, cfg, obj, ts), name, i, draws[name], cfg)
            if twin is not None:
                if ts not in contact:  # the twin knows the plan's target, object and speed, not the perturbation
                    twin.reset(target=plan.target, obj=plan.obj)
                    contact[ts] = calibrate(twin, tr.controls, ContactTiming(bcfg.contact_threshold_m))
                tr = replace(tr, contact=contact[ts])
            trials.append(tr)
            meta.append({"plan": i, "perturbation": name, "object_xz": list(pos), "object": obj.to_dict(),
                         "time_scale": ts})
    t0 = time.perf_counter()
    runner = make_runner(bcfg.backend, cfg, (), bcfg.n_threads, bcfg.address)
    results = runner.run(trials, check_cage=False, progress=progress)
    wall = time.perf_counter() - t0
    records = [{**m, "enclosed": r.enclosed, "links_in_contact": r.links_in_contact} for m, r in zip(meta, results, strict=True)]
    table = [_row(p, records, len(chosen)) for p in PERTURBATIONS]
    return {
        "share": {row["perturbation"]: row["share"] for row in table},
        "table": table,
        "plans": [{"target": list(p.target), "params": list(p.params), "object": p.obj.to_dict(), "family": p.family}
                  for p in chosen],
        "config": asdict(bcfg),
        "rollouts": len(trials),
        "wall_s": round(wall, 2),
        "hardware": hardware(),
        "records": records,
    }


def _row(name: str, records: list[dict[str, Any]], n_plans: int) -> dict[str, Any]:
    """One perturbation's share: each plan's enclosed fraction, averaged over the plans that had points."""
    per_plan = []
    for i in range(n_plans):
        flags = [r["enclosed"] for r in records if r["plan"] == i and r["perturbation"] == name]
        per_plan.append(sum(flags) / len(flags) if flags else None)
    shares = [s for s in per_plan if s is not None]
    k = sum(r["enclosed"] for r in records if r["perturbation"] == name)
    n = sum(r["perturbation"] == name for r in records)
    share: float | None = None
    ci: list[float | None] = [None, None]
    if shares:
        share = float(np.mean(shares))
        # Plans, not rollouts, are the independent samples: the interval treats the mean share as
        # share·n_plans successes of n_plans (the grid points of one plan move together).
        ci = list(wilson_interval(share * len(shares), len(shares)))
    return {"perturbation": name, "share": share, "ci95": ci, "plans": len(shares), "enclosed": k, "rollouts": n,
            "per_plan": per_plan}


GOALS = {"shift_10mm": None, "shift_20mm": 0.90, "size_20mm": 0.70, "size_40mm": 0.70, "size_60mm": 0.70,
         "triangle": 0.70, "square": 0.70, "hexagon": 0.70, "star": 0.70, "time_0.5": 0.80, "time_0.8": None,
         "time_1.5": 0.90, "time_2": 0.80, "force_noise_0.3N": 0.90, "force_noise_1N": 0.70}
"""The goal per perturbation of a grasp that adapts (share enclosed, mean over plans); None: reported only."""


def with_default_tightening(plans: list[Plan]) -> list[Plan]:
    """8-parameter plans with the default tightening appended (the wrapping tendon to F_max over 0.6 s)."""
    return [replace(p, params=tuple(with_tightening(np.array(p.params), N_PARAMS + TIGHTEN_PARAMS)[0])) for p in plans]


def _goal(p: str, share: float | None) -> str:
    goal = GOALS.get(p)
    if goal is None:
        return " |  |"
    return f" ≥ {100 * goal:.0f} % | {'' if share is None else ('yes' if share >= goal else 'no')} |"


def markdown(r: dict[str, Any]) -> str:
    """The basin table as Markdown (share with its interval, pooled rollouts, the goal and whether it is met)."""
    lines = ["| Perturbation | Enclosed (mean over plans) | 95 % CI (plans as n) | Rollouts enclosed | goal | met |",
             "|---|---|---|---|---|---|"]
    for row in r["table"]:
        p = row["perturbation"]
        if row["share"] is None:
            lines.append(f"| {p} | – | – | 0 / 0 |" + _goal(p, None))
            continue
        lo, hi = row["ci95"]
        lines.append(f"| {p} | {100 * row['share']:.1f} % | {100 * lo:.0f}–{100 * hi:.0f} % | "
                     f"{row['enclosed']} / {row['rollouts']} |" + _goal(p, row["share"]))
    hw = r["hardware"]
    executor = r["config"].get("executor", "open")
    how = "open loop" if executor == "open" else f"contact-timed (threshold {1000 * r['config']['contact_threshold_m']:g} mm)"
    lines.append(f"\n{len(r['plans'])} plans {how}, {r['rollouts']} rollouts in {r['wall_s']:.1f} s "
                 f"({r['config']['backend']}, {hw['cores']} cores: {hw['cpu']})")
    return "\n".join(lines)


def plot(r: dict[str, Any], path: Path) -> None:
    """The ±20 mm grid of every plan (grasped / missed / outside R_val) and the share per perturbation."""
    n = len(r["plans"])
    cols = min(n, 5)
    rows = math.ceil(n / cols) + 1
    fig = plt.figure(figsize=(2.4 * cols, 2.4 * rows))
    for i, plan in enumerate(r["plans"]):
        ax = fig.add_subplot(rows, cols, i + 1)
        pts = [rec for rec in r["records"] if rec["plan"] == i and rec["perturbation"] == "shift_20mm"]
        for ok, style in ((True, dict(c="tab:green", marker="o")), (False, dict(c="tab:red", marker="x"))):
            xy = np.array([[1000 * (q["object_xz"][0] - plan["target"][0]), 1000 * (q["object_xz"][1] - plan["target"][1])]
                           for q in pts if q["enclosed"] == ok]).reshape(-1, 2)
            ax.scatter(xy[:, 0], xy[:, 1], s=28, label="enclosed" if ok else "missed", **style)  # type: ignore[arg-type]
        ax.set(xlim=(-25, 25), ylim=(-25, 25), aspect="equal", xticks=[-20, 0, 20], yticks=[-20, 0, 20],
               title=f"({plan['target'][0]:+.3f}, {plan['target'][1]:.3f}) m", xlabel="Δx [mm]")
        ax.title.set_fontsize(8)
        if i % cols == 0:
            ax.set_ylabel("Δz [mm]")
    ax = fig.add_subplot(rows, 1, rows)
    shares = np.array([100 * (row["share"] or 0.0) for row in r["table"]])
    ci = np.array([[100 * (c if c is not None else 0.0) for c in row["ci95"]] for row in r["table"]])  # (P, 2)
    err = np.abs(ci - shares[:, None]).T  # (2, P): below, above
    ax.bar(range(len(shares)), shares, color="tab:blue", yerr=err, capsize=3, ecolor="0.3")
    ax.set(xticks=range(len(shares)), ylim=(0, 100), ylabel="enclosed [%]",
           title="share enclosed per perturbation (mean over plans, 95 % CI)")
    ax.set_xticklabels([row["perturbation"] for row in r["table"]], rotation=30, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(r: dict[str, Any], out_dir: str | Path, log: Log = print) -> dict[str, Any]:
    """basin.json, basin.md and basin.png under ``out_dir``; returns the summary (no records)."""
    write_result(r, out_dir, "basin", markdown(r), plot, log)
    return {k: v for k, v in r.items() if k != "records"}
