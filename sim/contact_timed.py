"""Contact-timed execution: play a force sequence as planned, but start its wrap when the arm first
touches the object, sensed only as a motor rig senses it (the tendons' displacements).

An open-loop schedule wraps at a fixed time: if the object sits further along the swing than the
plan assumed, the wrap starts before the arm reaches it; if nearer, after the arm has hit it. The
SpiRob's automatic grasp instead switches phase on sensed contact. This executor does the same with
one sequence of tensions:

1. Before running, a digital twin (the same simulator) plays the sequence twice at the planned
   target: once with the object, once with it lifted out of the way. The first step where the
   tendon lengths differ by more than ``threshold_m`` is the planned contact step k*: the wrap
   begins after it. A third twin run, in free space, plays the sequence up to k* and then holds
   its tensions there: the tendon lengths of an arm that touches nothing (the reference).
2. Executing, after each step the measured tendon lengths are compared with the reference. Contact
   is the first step where they differ by more than ``threshold_m`` on either tendon.
3. Before contact the sequence is played up to k* and then held at k* (the arm keeps swinging under
   the approach's tensions) for at most ``max_wait_s``; at contact, or when the wait runs out, the
   rest of the sequence after k* is played. Contact before k* skips the rest of the approach.

At the planned target the twin and the execution agree step for step, so the executor plays exactly
the open-loop sequence there. Only tendon lengths are used, never the simulator's contact list.
In simulation the twin is exact; on hardware the threshold must sit above the model's error
(docs/adapt.md measures the executor at several thresholds).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim import capstan
from sim.capstan import Capstan
from sim.env import Env
from sim.errors import SimError
from sim.metrics import GraspResult
from sim.model import TENDONS

AWAY_M = (0.0, 1.0, 0.0)
"""Where the twin's free-space runs put the object [m]: 1 m above the table, out of the arm's reach."""


@dataclass(frozen=True)
class ContactTiming:
    """How contact is sensed and how long the wrap waits for it.

    Attributes:
        threshold_m: Tendon-length difference from the free-space reference that counts as contact [m].
        max_wait_s: Longest time the sequence is held at its planned contact step waiting for contact [s].
    """

    threshold_m: float = 0.001
    max_wait_s: float = 1.0

    def __post_init__(self) -> None:
        if not (0.0 < self.threshold_m <= 0.05):
            raise SimError(f"contact threshold must be in (0, 0.05] m, got {self.threshold_m!r}")
        if not (0.0 <= self.max_wait_s <= 10.0):
            raise SimError(f"max_wait_s must be in [0, 10] s, got {self.max_wait_s!r}")


@dataclass(frozen=True)
class ContactPlan:
    """What the executor knows of one sequence before it runs (from the twin).

    Attributes:
        contact_step: Planned contact step k* (the wrap starts after it); -1 when the twin never
            touches the object, and the sequence is then played open loop.
        reference: Free-space tendon lengths after each step of the held sequence, (k* + 1 + wait, 2) [m].
        threshold_m: Contact threshold [m].
    """

    contact_step: int
    reference: np.ndarray = field(repr=False)
    threshold_m: float

    @property
    def wait_steps(self) -> int:
        """Steps the sequence may be held at k* (the reference's length past k*)."""
        return max(0, len(self.reference) - self.contact_step - 1)


def tendon_ids(model: mujoco.MjModel) -> np.ndarray:
    """Indices of the left and right tendons, (2,)."""
    return np.array([model.tendon(name).id for name in TENDONS])


def first_difference(a: np.ndarray, b: np.ndarray, threshold_m: float) -> int:
    """First row where two tendon-length traces (n, 2) [m] differ by more than ``threshold_m`` (-1: none)."""
    n = min(len(a), len(b))
    hit = np.flatnonzero(np.abs(a[:n] - b[:n]).max(axis=1) > threshold_m)
    return int(hit[0]) if hit.size else -1


def held(controls: np.ndarray, step: int, wait_steps: int) -> np.ndarray:
    """The controls (n, 2) up to and including ``step``, then ``controls[step]`` for ``wait_steps`` more."""
    return np.vstack([controls[: step + 1], np.repeat(controls[step : step + 1], wait_steps, axis=0)])


def run(model: mujoco.MjModel, data: mujoco.MjData, controls: np.ndarray, plan: ContactPlan,
        cap: Capstan | None = None) -> int:
    """Play ``controls`` (n, 2) [N] from the current state of ``data``, contact-timed by ``plan``.

    Returns:
        The step after which contact was sensed (-1: none before the wait ran out or no plan).
    """
    n = len(controls)
    k_star, ref, thr = plan.contact_step, plan.reference, plan.threshold_m
    if k_star < 0:
        capstan.play(model, data, cap, controls)
        return -1
    ids = tendon_ids(model)
    sensed = -1
    for step in range(len(ref)):  # before contact: the approach up to k*, then k* held (the reference covers both)
        data.ctrl[:2] = controls[min(step, k_star)]
        capstan.advance(model, data, cap)
        if np.abs(data.ten_length[ids] - ref[step]).max() > thr:
            sensed = step
            break
    # Contact (or the wait ran out): the wrap, i.e. the rest of the sequence after k*.
    capstan.play(model, data, cap, controls[min(k_star + 1, n):])
    return sensed


def calibrate(env: Env, controls: np.ndarray, timing: ContactTiming = ContactTiming()) -> ContactPlan:
    """The twin's plan for ``controls`` (n, 2) [N] at ``env``'s current target, object and seed.

    Three runs of ``env`` from its reset state: free space, with the object (the planned contact
    step), and free space under the sequence held at that step (the reference). ``env`` is left reset.
    """
    free = _trace(env, controls, away=True)
    with_object = _trace(env, controls, away=False)
    k_star = first_difference(with_object, free, timing.threshold_m)
    if k_star < 0:
        env.reset(seed=env.seed)
        return ContactPlan(-1, np.empty((0, 2)), timing.threshold_m)
    wait = round(timing.max_wait_s / env.cfg.timestep_s)
    reference = _trace(env, held(controls, k_star, wait), away=True)
    env.reset(seed=env.seed)
    return ContactPlan(k_star, reference, timing.threshold_m)


def _trace(env: Env, controls: np.ndarray, away: bool) -> np.ndarray:
    """Tendon lengths (n, 2) [m] after each step of ``controls`` from ``env``'s reset state."""
    env.reset(seed=env.seed)
    if away:
        env.data.mocap_pos[0] = AWAY_M
        mujoco.mj_forward(env.model, env.data)
    rec = env.run_controls(controls, record=True)
    assert rec is not None
    return rec.tendon_length


def execute(env: Env, controls: np.ndarray, plan: ContactPlan, check_cage: bool = False) -> tuple[GraspResult, int]:
    """Reset ``env``, play ``controls`` (n, 2) [N] contact-timed by ``plan`` and judge the grasp.

    Returns:
        (the grasp, the step after which contact was sensed or -1).
    """
    env.reset(seed=env.seed)
    sensed = run(env.model, env.data, controls, plan, env.capstan)
    return env.judge(check_cage=check_cage), sensed
