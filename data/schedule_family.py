"""The expert's search space: an 8-parameter family of smooth two-tendon ramp schedules (pack, sweep,
wrap, settle), optionally with 2 more for a final tightening phase, its encoding in the unit cube, the hand-made starting points, and a schedule as the
continuous curve a demo stores.

"Near" is the tendon on the target's side (left for x < 0), so one parameter vector means the
mirror-image motion for a mirrored target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from data.curves import ForceCurve, fit, sample
from sim.schedule import SCRIPTED_PHASES, RampSchedule

N_PARAMS = 8
"""(P1, t1, Bn, Bf, t2, A3, ρ, t3): see :func:`decode`."""
TIGHTEN_PARAMS = 2
"""(L, t4), appended to the 8 when the family has a tightening phase: see :func:`decode`."""
TIGHTEN_SEED_U = (1.0, 0.5)
"""u of the tightening that a hand-made or 8-parameter schedule gets: L = F_max over t4 = 0.6 s."""
PHASE_MIN_S = 0.2
"""Shortest ramp phase [s]: shorter ramps are not resolved by the 80-sample spline of I∘I^-1 in a
4 s demo, so a schedule relying on them would not survive the policy's action representation."""
SETTLE_S = 0.3
"""Constant-force tail inside T, so the sampled sequence ends flat before the simulator's hold."""


@dataclass(frozen=True)
class Tempo:
    """How fast a schedule of the family moves.

    Attributes:
        stretch: Every ramp phase lasts this many times its decoded duration (the settle tail
            excepted).
        max_rate_n_s: No tendon's force changes faster than this [N/s]: a phase lasts at least its
            largest force change over it. ``inf``: no limit.
    """

    stretch: float = 1.0
    max_rate_n_s: float = math.inf


FAMILIES = {"fast": Tempo(), "slow": Tempo(stretch=2.5, max_rate_n_s=4.0)}
"""The expert's schedule families. ``fast``: the swings CEM finds best (phases of 0.2–1.2 s, force
steps as quick as 0.2 s). ``slow``: the same four phases as a person at the sliders would play them
(an assumption, not a measurement: phases of 0.5–3 s and no tendon faster than 4 N/s, the whole
0–15 N range in about 4 s): approach, then wrap and tighten, with monotone ramps."""


def _paced(near_far: list[tuple[float, float, float]], tempo: Tempo) -> list[tuple[float, float, float]]:
    """The phases (duration, near, far) stretched and rate-limited by ``tempo``, from rest at 0 N."""
    out, prev = [], (0.0, 0.0)
    for d, n, f in near_far:
        change = max(abs(n - prev[0]), abs(f - prev[1]))
        out.append((max(tempo.stretch * d, change / tempo.max_rate_n_s), n, f))
        prev = (n, f)
    return out


def _signed_sq(u: float) -> float:
    s = 2.0 * u - 1.0
    return math.copysign(s * s, s)


def decode(u: Sequence[float] | np.ndarray, near_is_left: bool, f_max_n: float,
           tempo: Tempo = FAMILIES["fast"]) -> RampSchedule:
    """Map a parameter vector u ∈ [0, 1]^8 (or ^10, with tightening) to a schedule, paced by ``tempo``.

    Forces use F = F_max·u² (fine resolution at low force: the arm already curls 275° at 0.2 N).

    - Phase a (pack, t1 = 0.2–1.0 s): P1 = ±F_max/2·s², s = 2u₀−1. P1 > 0 pre-curls away with the
      far tendon, P1 < 0 curls toward the object with the near tendon.
    - Phase b (sweep, t2 = 0.2–1.2 s): near → Bn, far → Bf (both > 0: co-contraction).
    - Phase c (wrap, t3 = 0.2–1.2 s): near → A3, far → ρ·Bf.
    - Phase d (tighten, only with 10 parameters; t4 = 0.2–1.0 s): the wrapping tendon (the one
      pulling harder at the end of the wrap) → L, the other → 0. Held forces fix the wrap's shape
      by equilibrium, so a wrap that formed around a 30 mm cylinder stays open around a 20 mm one;
      pulling the wrapping tendon up closes it until the object stops it (docs/adapt.md).
    - Settle: held for SETTLE_S.
    """
    v = np.clip(np.asarray(u, dtype=float).ravel(), 0.0, 1.0)
    if v.size not in (N_PARAMS, N_PARAMS + TIGHTEN_PARAMS):
        raise ValueError(f"a schedule has {N_PARAMS} or {N_PARAMS + TIGHTEN_PARAMS} parameters, got {v.size}")
    u = v
    p1 = 0.5 * f_max_n * _signed_sq(u[0])
    t1 = PHASE_MIN_S + 0.8 * u[1]
    bn, bf = f_max_n * u[2] ** 2, f_max_n * u[3] ** 2
    t2 = PHASE_MIN_S + 1.0 * u[4]
    a3, rho = f_max_n * u[5] ** 2, u[6]
    t3 = PHASE_MIN_S + 1.0 * u[7]
    near_far = [
        (t1, max(-p1, 0.0), max(p1, 0.0)),
        (t2, bn, bf),
        (t3, a3, rho * bf),
    ]
    if v.size > N_PARAMS:
        level, t4 = f_max_n * u[8] ** 2, PHASE_MIN_S + 0.8 * u[9]
        near_far.append((t4, level, 0.0) if a3 >= rho * bf else (t4, 0.0, level))
    near_far = _paced(near_far, tempo)
    near_far.append((SETTLE_S, *near_far[-1][1:]))
    rows = [(d, n, f) if near_is_left else (d, f, n) for d, n, f in near_far]
    return RampSchedule.of(rows)


def encode(params: Sequence[float], f_max_n: float) -> np.ndarray:
    """Inverse of :func:`decode` for physical (P1, t1, Bn, Bf, t2, A3, ρ, t3[, L, t4]) in N and s,
    clipped to range."""
    p1, t1, bn, bf, t2, a3, rho, t3 = (float(v) for v in params[:N_PARAMS])
    s = math.copysign(math.sqrt(min(abs(p1) / (0.5 * f_max_n), 1.0)), p1)

    def sq(f: float) -> float:
        return math.sqrt(min(max(f, 0.0) / f_max_n, 1.0))

    u = [(s + 1) / 2, (t1 - PHASE_MIN_S) / 0.8, sq(bn), sq(bf), t2 - PHASE_MIN_S, sq(a3), rho, t3 - PHASE_MIN_S]
    if len(params) > N_PARAMS:
        level, t4 = (float(v) for v in params[N_PARAMS:])
        u += [sq(level), (t4 - PHASE_MIN_S) / 0.8]
    return np.clip(np.array(u), 0.0, 1.0)


def with_tightening(u: np.ndarray, n_params: int) -> np.ndarray:
    """Parameter vectors (k, 8 or 10) as (k, n_params): 8-parameter ones get ``TIGHTEN_SEED_U``."""
    u = np.atleast_2d(np.asarray(u, dtype=float))
    if u.shape[1] == n_params:
        return u
    if u.shape[1] == N_PARAMS and n_params == N_PARAMS + TIGHTEN_PARAMS:
        return np.hstack([u, np.tile(TIGHTEN_SEED_U, (len(u), 1))])
    raise ValueError(f"cannot use {u.shape[1]}-parameter schedules in a {n_params}-parameter search")


def scripted_params() -> tuple[float, ...]:
    """The scripted grasp's phases (pack, approach, wrap) as this family's physical parameters
    (P1, t1, Bn, Bf, t2, A3, ρ, t3): its pack is the signed near/far pull P1, its wrap ρ = far / Bf."""
    (t1, n1, f1), (t2, bn, bf), (t3, a3, far3), _ = SCRIPTED_PHASES
    return (f1 - n1, t1, bn, bf, t2, a3, far3 / bf, t3)


def hand_seeds(f_max_n: float, n_params: int = N_PARAMS) -> np.ndarray:
    """Hand-made starting schedules (the prototype study's hook wraps plus the scripted grasp),
    shape (6, n_params) (tightened as ``with_tightening`` does when n_params is 10)."""
    f = f_max_n
    phys = [
        (0.3, 1.0, 0.0, 0.0, 1.0, f / 2, 0.0, 1.2),  # uncurl, then curl
        (f / 3, 1.0, f / 2.5, f / 3, 1.2, f, 0.0, 1.2),  # pack, reach, relax, grasp
        (-0.3, 0.6, 0.1, 0.0, 0.8, f / 2, 0.0, 1.0),  # toward-first
        (0.0, 0.3, 2.0, 1.5, 1.0, 0.4 * f, 0.5, 1.0),  # co-contraction
        scripted_params(),  # the scripted hook grasp (sim.schedule.SCRIPTED_PHASES)
        (-0.63, 0.52, 4.69, 5.03, 0.44, 0.0, 0.59, 1.01),  # a far-rim hook: reaches the rim targets the others miss
    ]
    return with_tightening(np.array([encode(p, f) for p in phys]), n_params)


def schedule_curve(sched: RampSchedule, f_max_n: float) -> ForceCurve:
    """I(I^-1(schedule)): a ramp schedule as 80 samples fitted back to a continuous curve.

    The expert's U* is this curve, not the raw ramps: it lies in the spline space of I, so
    I(I^-1(U*)) reproduces it and a demo loses nothing in the policy's action representation
    (raw 0.2 s ramps do not survive the fit, and some grasps are lost with them).
    """
    return fit(None, sample(sched, sched.duration), sched.duration, f_max_n)


def plan_curve(u: np.ndarray, target: tuple[float, float], f_max_n: float, family: str = "fast") -> ForceCurve:
    """U*(t) of parameters ``u`` at ``target`` in ``family``: the ramp schedule, sampled by I^-1 and
    fitted by I (what the expert executes and a plans file's ``params`` mean)."""
    return schedule_curve(decode(u, target[0] < 0, f_max_n, FAMILIES[family]), f_max_n)
