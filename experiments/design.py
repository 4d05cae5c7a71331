"""A design sweep: the arm's modelling choices within the SpiRob family against the two numbers that
matter for grasping, the expert's coverage of R_val and the basin of its plans.

Each design is the default ``SimConfig`` with some of ``DESIGN_PARAMS`` changed (the arm keeps its
24 units and two force-driven tendons; the object and R_val stay). Per design the expert searches
plans at ``n`` uniform R_val targets (``spiroflow coverage``), and ``K`` of its enclosing plans,
spread over their polar angle, go through the basin (``spiroflow basin``). Designs are independent,
so on the Ray backend each one is a task of its own (``spiroflow design-sweep --backend ray``).
"""

from __future__ import annotations

import itertools
import math
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from data.expert import ExpertConfig
from data.generate import OnTarget
from experiments.basin import PERTURBATIONS, BasinConfig, basin, load_plans
from experiments.coverage import expert_coverage
from experiments.reporting import Log, hardware, plt, write_result
from sim.config import SimConfig
from sim.errors import SpiroflowError
from sim.limits import DESIGN_PARAMS


class DesignError(SpiroflowError):
    """A design parameter that is unknown or out of its range (bad input)."""


def design_config(values: dict[str, float], base: SimConfig | None = None) -> SimConfig:
    """``base`` (default ``SimConfig()``) with ``values`` of ``DESIGN_PARAMS`` applied."""
    cfg = base or SimConfig()
    for name, v in values.items():
        if name not in DESIGN_PARAMS:
            raise DesignError(f"unknown design parameter {name!r}; choose from {', '.join(DESIGN_PARAMS)}")
        what, lo, hi = DESIGN_PARAMS[name]
        if not (math.isfinite(v) and lo <= v <= hi):
            raise DesignError(f"design parameter {name} ({what}) must be in {lo:g}..{hi:g}, got {v:g}")
        kw: dict[str, Any] = {name: v}
        if name in ("a_m", "b"):
            cfg = replace(cfg, spiral=replace(cfg.spiral, **kw))
        elif name == "dtheta_deg":
            cfg = replace(cfg, spiral=replace(cfg.spiral, dtheta_rad=math.radians(v)),
                          joint_limit_rad=math.radians(v - 1.0))
        else:
            cfg = replace(cfg, **kw)
    return cfg


def parse_grid(specs: Sequence[str]) -> list[dict[str, float]]:
    """``["k_base_nm=0.3,0.5", "f_max_n=15,25"]`` → every combination, as one dict per design."""
    axes: dict[str, list[float]] = {}
    for spec in specs:
        name, eq, vals = spec.partition("=")
        name = name.strip()
        try:
            values = [float(v) for v in vals.split(",") if v.strip()]
        except ValueError:
            values = []
        if not eq or not values:
            raise DesignError(f"--grid {spec!r}: expected NAME=V1,V2,... (e.g. k_base_nm=0.3,0.5)")
        if name in axes:
            raise DesignError(f"--grid names {name} twice")
        for v in values:
            design_config({name: v})  # checks the name and the range now, before any work
        axes[name] = values
    if not axes:
        return [{}]
    names = list(axes)
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*(axes[k] for k in names))]


@dataclass(frozen=True)
class SweepConfig:
    """How each design is measured.

    Attributes:
        n: Uniform R_val targets for the expert's coverage.
        seed: Seeds the targets and the search (the same targets for every design).
        n_plans: Enclosing plans that go through the basin.
        tighten: Search the expert's 10-parameter family with the tightening phase.
        n_threads: Rollout threads per design.
    """

    n: int = 40
    seed: int = 0
    n_plans: int = 5
    tighten: bool = ExpertConfig.tighten
    n_threads: int = 2


def evaluate_design(values: dict[str, float], scfg: SweepConfig,
                    on_target: OnTarget | None = None) -> dict[str, Any]:
    """One design's coverage and basin (no files kept: a Ray worker runs this too); ``on_target``
    hears each searched target (local runs only: a callback does not cross to a Ray worker)."""
    cfg = design_config(values)
    ecfg = ExpertConfig(seed=scfg.seed, tighten=scfg.tighten)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        cov = expert_coverage(tmp, scfg.n, scfg.seed, cfg=cfg, expert_cfg=ecfg, n_threads=scfg.n_threads,
                              on_target=on_target)
        try:
            plans, _ = load_plans(Path(tmp) / "coverage.json")
        except SpiroflowError:  # no enclosing plan at all: no basin
            plans = []
    b = basin(plans, cfg, BasinConfig(n_plans=scfg.n_plans, n_threads=scfg.n_threads)) if plans else None
    return {
        "design": values, "sim_config": cfg.to_dict(),
        "coverage": {k: cov[k] for k in ("n", "success_rate", "ci95", "caged_rate", "rollouts")},
        "basin": None if b is None else {"share": b["share"], "plans": len(b["plans"]), "rollouts": b["rollouts"]},
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def design_sweep(
    designs: Sequence[dict[str, float]], scfg: SweepConfig = SweepConfig(), backend: str = "local",
    address: str | None = None, on_design: Callable[[dict[str, Any]], None] | None = None,
    on_target: OnTarget | None = None,
) -> dict[str, Any]:
    """Every design's coverage and basin: one after another here, or one Ray task each
    (``on_target``: each searched target, local backend only)."""
    t0 = time.perf_counter()
    if backend == "ray":
        from sim.backends import connect

        ray = connect(address)
        remote = ray.remote(num_cpus=scfg.n_threads)(evaluate_design)
        refs = [remote.remote(d, scfg) for d in designs]
        rows = []
        for ref in refs:
            rows.append(ray.get(ref))
            if on_design is not None:
                on_design(rows[-1])
    else:
        rows = []
        for d in designs:
            rows.append(evaluate_design(d, scfg, on_target))
            if on_design is not None:
                on_design(rows[-1])
    return {"config": asdict(scfg), "backend": backend, "designs": rows, "wall_s": round(time.perf_counter() - t0, 1),
            "hardware": hardware()}


def _label(values: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in values.items()) or "default"


def markdown(r: dict[str, Any]) -> str:
    """One row per design: coverage with its interval, then the basin's shares."""
    cols = ["shift_20mm", "size_20mm", "size_40mm", "time_0.5", "time_2"]
    lines = ["| design | R_val coverage (95 % CI) | " + " | ".join(cols) + " | mean basin | wall [s] |",
             "|---" * (len(cols) + 4) + "|"]
    for row in r["designs"]:
        c = row["coverage"]
        cov = f"{100 * c['success_rate']:.1f} % ({100 * c['ci95'][0]:.0f}–{100 * c['ci95'][1]:.0f}), n = {c['n']}"
        share = (row["basin"] or {}).get("share", {})
        cells = ["–" if share.get(k) is None else f"{100 * share[k]:.0f} %" for k in cols]
        vals = [v for v in share.values() if v is not None]
        mean = f"{100 * np.mean(vals):.0f} %" if vals else "–"
        lines.append(f"| {_label(row['design'])} | {cov} | " + " | ".join(cells) + f" | {mean} | {row['wall_s']:.0f} |")
    return "\n".join(lines)


def plot(r: dict[str, Any], path: Path) -> None:
    """R_val coverage against the mean basin share, one point per design, with the coverage interval."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for row in r["designs"]:
        c = row["coverage"]
        vals = [v for v in ((row["basin"] or {}).get("share") or {}).values() if v is not None]
        y = 100 * float(np.mean(vals)) if vals else 0.0
        x = 100 * c["success_rate"]
        ax.errorbar([x], [y], xerr=[[x - 100 * c["ci95"][0]], [100 * c["ci95"][1] - x]], fmt="o", capsize=3)
        ax.annotate(_label(row["design"]), (x, y), fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.set(xlabel="expert coverage of R_val [%]", ylabel=f"basin, mean over {len(PERTURBATIONS)} perturbations [%]",
           xlim=(0, 100), ylim=(0, 100), title="design sweep")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(r: dict[str, Any], out_dir: str | Path, log: Log = print) -> None:
    """sweep.json, sweep.md and sweep.png under ``out_dir``."""
    write_result(r, out_dir, "sweep", markdown(r), plot, log)

