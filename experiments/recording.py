"""A round's kept grasps recorded as demos, exactly as a saved demo is recorded.

What trains and replays is a demo's stored form (forces at the dataset rate in float32, fitted
again), which differs from the sampled curve by a little. The grasps here are brittle, so a grasp
that needs that little is not kept. An adopting basin round can name, per missed target, the next
best grasps found there (``alternates``): they are tried in rank order, and the first whose stored
form grasps becomes the demo.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from data.demo import Demo, record_demo
from data.schema import stored_forces
from experiments.reporting import phase_counter
from policy.policy import Policy, Samples
from sim.env import Env
from sim.errors import SpiroflowError


class RecordingError(SpiroflowError):
    """A verified grasp that did not enclose when recorded (the batch and the single Env disagree)."""


def _replayed(env: Env, g: dict[str, Any], f_max: float) -> Demo | None:
    """Grasp ``g`` (its forces (80, 2) [N], duration [s], target [m]) recorded as a ``policy`` demo,
    or None where its stored form, played back, does not enclose."""
    s = Samples(np.array([g["forces"]]), np.array([g["duration_s"]]), 0, 0)
    demo, res = record_demo(s.curve(0, f_max), g["duration_s"], tuple(g["target"]), env=env, source="policy")
    if not res.enclosed:  # the batch and the single Env step the same controls: this would be a bug
        raise RecordingError(f"a verified grasp at {g['target']} did not enclose when recorded")
    stored = replace(demo, forces=stored_forces(demo.forces))
    _, again = record_demo(stored.curve(f_max), demo.duration_s, demo.target, env=env, source="policy")
    return demo if again.enclosed else None


def record_kept(policy: Policy, kept: dict[str, Any], parent: str,
                progress: Callable[[str, int, int], None] | None = None) -> list[Demo]:
    """Each kept grasp recorded as a saved demo is (the same physics; its verdict checked again), and
    kept only if the recorded demo, played back from its stored forces, grasps as well; where it does
    not, its ``alternates`` in turn (``progress``: per kept grasp)."""
    env = Env(policy.sim_config)
    f_max = policy.sim_config.f_max_n
    demos = []
    tick = phase_counter(f"round {kept['round']}: recording the kept grasps", len(kept["kept"]), progress)
    tick(0)  # two single-Env rollouts per grasp: long enough that the phase must show from its start
    for g in kept["kept"]:
        for option in [g, *g.get("alternates", [])]:
            demo = _replayed(env, {**option, "target": g["target"]}, f_max)
            if demo is not None:
                demos.append(replace(demo, provenance={"improve_round": kept["round"], "parent": parent}))
                break
        tick(1)
    return demos
