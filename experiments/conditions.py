"""The conditions of the paper's robustness studies: what changes from the nominal task per column
(object size and shape, execution-time scale, friction, an obstacle beside the target).

Every study but ``distribution`` runs the same uniform targets under each condition for three
planners side by side (``METHODS``):

* ``policy``: one sample of the checkpoint per target (trained on the nominal task: 30 mm
  cylinder, friction 0.10, the sampled duration, no obstacles);
* ``nearest``: nearest-demo replay from the policy's own dataset;
* ``expert``: the expert demonstrator's plan for the nominal task at that target, executed under
  the condition: an open-loop upper bound that was not re-planned for the change, like the policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from data.region import Region, region
from sim.config import ObjectSpec, Obstacle, SimConfig
from sim.env import Env
from sim.errors import SpiroflowError
from sim.limits import MAX_TARGETS, STUDIES, TIME_SCALE_RANGE
from sim.metrics import touching

METHODS = ("policy", "nearest", "expert")
METHOD_LABELS = {"policy": "flow policy", "nearest": "nearest demo", "expert": "expert (nominal plan)"}
PLACEMENTS = ("none", "behind", "left", "right")
"""Obstacle placements relative to the target, in the polar frame of the arm's base: ``behind``
radially outward (the far side of the object), ``left``/``right`` tangentially (−x/+x side)."""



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
        lo, hi = TIME_SCALE_RANGE
        if any(not (lo <= s <= hi) for s in self.time_scales):
            raise StudyError(f"time scales must be in {lo:g}..{hi:g}, got {self.time_scales}")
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
    return arm_touches_obstacle(env)


def arm_touches_obstacle(env: Env) -> bool:
    """Whether a unit of the arm is within 1 mm of the first obstacle's surface, in ``env``'s current
    state (the env was built with at least one obstacle)."""
    m = env.model
    units = set(env.index.unit_bodies.tolist())
    obstacle_geoms = {m.geom("obst0").id}
    return any(int(m.geom_bodyid[g]) in units for g, _ in touching(m, env.data, obstacle_geoms, dist_m=1e-3))
