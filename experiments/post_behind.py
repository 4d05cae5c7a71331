"""A post behind the object: each band demo of a dataset replayed at its own target.

The obstacle study found the tightened band demos (and the policy trained on them) failing when a
30 mm post stands 20 mm behind the object (radially outward, the study's ``behind`` placement).
This replays every demo of each dataset unchanged at its own target, without the post and with it
at each gap (enclosed or not), and counts, with the post at the first gap, the runs whose arm
touches the post before it touches the object (a sweep that swings out past the gap meets the post
before the wrap closes).

    spiroflow post-behind [--data A.h5 B.h5] [--gaps-mm 20 50] -o DIR
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from data import dataset
from experiments.conditions import arm_touches_obstacle, obstacle_for
from sim import BatchRunner, ObjectSpec, SimConfig
from sim.config import Obstacle
from sim.controls import force_controls
from sim.env import Env
from sim.rollout import Trial

POST_M = 0.030
"""The obstacle study's post diameter [m]."""


def post_at(target: tuple[float, float], gap_m: float, obj: ObjectSpec) -> Obstacle:
    """The study's post, ``gap_m`` [m] behind (radially outward of) the object at ``target``."""
    post = obstacle_for(target, "behind", gap_m, POST_M, obj)
    assert post is not None  # only the "none" placement has no obstacle
    return post


def touched_first(cfg: SimConfig, controls: np.ndarray, target: tuple[float, float], obj: ObjectSpec,
                  post: Obstacle) -> str:
    """What the arm touches first while it plays ``controls`` with ``post`` in place: "post",
    "object" or "none" (a unit within 1 mm of the post's surface counts as touching it)."""
    env = Env(cfg, (post,))
    env.reset(target=target, obj=obj)
    for f in controls:
        env.data.ctrl[:2] = f
        env.advance()
        if arm_touches_obstacle(env):
            return "post"
        if env.observe().contact_links:
            return "object"
    return "none"


def measure(path: Path, gaps_m: tuple[float, ...], cfg: SimConfig, obj: ObjectSpec) -> dict[str, Any]:
    """Enclosed counts without the post and at each gap, and how many runs meet the post (at the
    first gap) before they touch the object."""
    demos = dataset.read(path).demos
    ctrls = [force_controls(d.curve(cfg.f_max_n), d.duration_s, 1.0, cfg) for d in demos]
    targets = [(float(d.target[0]), float(d.target[1])) for d in demos]
    runner = BatchRunner(cfg, n_threads=2)
    row = {"data": path.name, "n": len(demos)}
    for gap in (None, *gaps_m):
        trials = [Trial(t, c, obj, 0, () if gap is None else (post_at(t, gap, obj),), cfg)
                  for t, c in zip(targets, ctrls, strict=True)]
        res = runner.run(trials, check_cage=False)
        row["no post" if gap is None else f"post {gap * 1000:.0f} mm"] = sum(r.enclosed for r in res)
    first = [touched_first(cfg, c, t, obj, post_at(t, gaps_m[0], obj))
             for t, c in zip(targets, ctrls, strict=True)]
    row["post_first"] = first.count("post")
    return row


def post_behind(paths: list[Path], gaps_mm: tuple[float, ...] = (20.0, 50.0)) -> dict[str, Any]:
    """:func:`measure` for each dataset, at the study's cylinder and post, in the default physics."""
    if not gaps_mm or any(not 0 < g <= 500 for g in gaps_mm):
        raise ValueError(f"gaps must be in (0, 500] mm, got {gaps_mm}")
    cfg, obj = SimConfig(), ObjectSpec("cylinder", 0.030)
    rows = [measure(p, tuple(g / 1000 for g in gaps_mm), cfg, obj) for p in paths]
    return {"gaps_mm": list(gaps_mm), "post_m": POST_M, "object": obj.to_dict(), "rows": rows}


def markdown(r: dict[str, Any]) -> str:
    """Enclosed without the post and at each gap, and the runs that meet the post first."""
    cols = ["no post", *(f"post {g:.0f} mm" for g in r["gaps_mm"])]
    lines = ["| demos | " + " | ".join(cols) + f" | runs that touch the post ({r['gaps_mm'][0]:.0f} mm) before the object |",
             "|---" * (len(cols) + 2) + "|"]
    lines += [f"| {row['data']} | " + " | ".join(f"{row[c]}/{row['n']}" for c in cols) + f" | {row['post_first']}/{row['n']} |"
              for row in r["rows"]]
    return "\n".join(lines)
