"""A post behind the object: each band demo of a dataset replayed at its own target.

The obstacle study found the tightened band demos (and the policy trained on them) failing when a
30 mm post stands 20 mm behind the object (radially outward, the study's ``behind`` placement).
This replays every demo of each dataset unchanged at its own target, without the post and with it
at each gap (enclosed or not), and counts, with the post at the first gap, the runs whose arm
touches the post before it touches the object (a sweep that swings out past the gap meets the post
before the wrap closes).

    .venv/bin/python -m benchmarks.post_behind [--data A.h5 B.h5] [--gaps-mm 20 50]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from data import dataset
from data.dataset import DEFAULT_DATASET
from experiments.conditions import arm_touches_obstacle, obstacle_for
from sim import BatchRunner, ObjectSpec, SimConfig
from sim.config import Obstacle
from sim.controls import force_controls
from sim.env import Env
from sim.rollout import Trial

GOLDEN_DEMOS = Path(__file__).resolve().parent.parent / "tests" / "golden_demos.h5"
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


def measure(path: Path, gaps_m: tuple[float, ...], cfg: SimConfig, obj: ObjectSpec) -> dict:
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", type=Path, default=[DEFAULT_DATASET, GOLDEN_DEMOS])
    ap.add_argument("--gaps-mm", nargs="+", type=float, default=[20.0, 50.0])
    a = ap.parse_args()
    cfg, obj = SimConfig(), ObjectSpec("cylinder", 0.030)
    gaps = tuple(g / 1000 for g in a.gaps_mm)
    rows = [measure(p, gaps, cfg, obj) for p in a.data]
    cols = ["no post", *(f"post {g:.0f} mm" for g in a.gaps_mm)]
    print("| demos | " + " | ".join(cols) + f" | runs that touch the post ({a.gaps_mm[0]:.0f} mm) before the object |")
    print("|---" * (len(cols) + 2) + "|")
    for r in rows:
        print(f"| {r['data']} | " + " | ".join(f"{r[c]}/{r['n']}" for c in cols) + f" | {r['post_first']}/{r['n']} |")


if __name__ == "__main__":
    main()
