"""Each planner's force function per study target: one seeded policy sample, the nearest demo, and
the expert's plan (from a ``spiroflow coverage`` file with the same targets, the shipped one for the
default targets, or searched here)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from data.curves import ForceCurve
from data.dataset import DEFAULT_DATASET
from data.schedule_family import plan_curve
from experiments.conditions import StudyConfig, StudyError
from policy.policy import Policy
from sim.config import SimConfig


@dataclass
class Plans:
    """Each method's force function per target: (curve, duration [s]) lists of equal length."""

    targets: np.ndarray  # (n, 2) [m]
    by_method: dict[str, list[tuple[ForceCurve, float]]] = field(default_factory=dict)



SHIPPED_EXPERT_PLANS = DEFAULT_DATASET.parent / "expert_plans_train.json"
"""The expert's plans for the default study targets (region 'train', n 200, seed 0; the paper's
SimConfig), made by ``spiroflow coverage --region train --n 200 --seed 0`` (the tightening family,
the default; 19 min on 2 cores): it grasps all 200 (95 % CI 98.1–100 %), 199 of them caged. Studies
with those targets use it instead of searching."""


def _key(x: float, z: float) -> tuple[float, float]:
    """A target as a dict key: the coverage JSON round-trips floats exactly, rounding absorbs the rest."""
    return round(float(x), 12), round(float(z), 12)


def _plan_table(path: Path) -> tuple[dict[str, Any], dict[tuple[float, float], list[float]]]:
    """(the coverage JSON, its stored plans by target); raises the JSON/OS errors of a bad file."""
    d = json.loads(path.read_text())
    return d, {_key(*t["target"]): t["params"] for t in d["trials"] if t.get("params") is not None}


def covers(path: Path, targets: np.ndarray) -> bool:
    """Whether the coverage JSON at ``path`` holds a plan for every one of ``targets``."""
    try:
        _, table = _plan_table(path)
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return all(_key(x, z) in table for x, z in targets)


def own_dataset(policy: Policy, checkpoint: str | Path | None = None) -> Path | None:
    """The dataset a policy was trained on, where it is on this machine: the shipped dataset that
    the record beside its ``checkpoint`` names (``<name>.json``'s ``trained_on``, as ``make policy``
    writes it), the path the checkpoint names, or a shipped dataset of that name (a checkpoint made on
    another machine names that machine's path); None when none is here."""
    names: list[Path] = []
    side = Path(checkpoint).with_suffix(".json") if checkpoint else None
    if side is not None and side.is_file():
        try:
            trained_on = json.loads(side.read_text()).get("trained_on")
        except (OSError, ValueError, AttributeError):
            trained_on = None
        if isinstance(trained_on, str) and trained_on:  # a name, never a path from the file
            names.append(DEFAULT_DATASET.parent / Path(trained_on).name)
    own = policy.meta.get("dataset")
    if own:
        names += [Path(str(own)), DEFAULT_DATASET.parent / Path(str(own)).name]
    return next((path for path in names if path.is_file()), None)


def nearest_baseline(policy: Policy, data: str | Path | None = None,
                     checkpoint: str | Path | None = None) -> tuple[Policy, str]:
    """Nearest-demo replay on ``data``, else the policy's own training dataset (:func:`own_dataset`
    of the policy loaded from ``checkpoint``), else the shipped one."""
    from policy.train import TrainConfig, Trainer

    if data is None:
        data = own_dataset(policy, checkpoint) or DEFAULT_DATASET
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
    family = str(d.get("expert_config", {}).get("family", "fast"))
    out = []
    for x, z in targets:
        params = table.get(_key(x, z))
        if params is None:
            raise StudyError(
                f"{path} has no expert plan for target ({x:.4f}, {z:.4f}): it was made for other targets "
                f"(region {d.get('region', 'all')!r}, n {d.get('n')}, seed {d.get('seed')}); make one with "
                "`spiroflow coverage --region R --n N --seed S` matching the study"
            )
        curve = plan_curve(np.asarray(params, dtype=float), (float(x), float(z)), sim_cfg.f_max_n, family)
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
