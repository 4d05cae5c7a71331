"""Tendon displacement profiles Δl_i(t) = l_i(q(t)) − l_i(q0) for position-controlled hardware, and
their replay: the cables driven to those lengths by position-controlled winches, as the hardware
executes an exported plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from sim.controls import ForceFn, force_controls
from sim.env import Env, Trajectory
from sim.errors import SimError
from sim.metrics import GraspResult
from sim.model import TENDONS


def rest_tendon_lengths(env: Env) -> np.ndarray:
    """Tendon lengths l_i(q0) at the undeformed pose q0 = 0, shape (2,) [m]. Resets the env."""
    env.reset(seed=env.seed)
    env.data.qpos[: env.n_units] = 0.0
    mujoco.mj_forward(env.model, env.data)
    return env.observe().tendon_length


def tendon_displacement(
    env: Env, force_fn: ForceFn, duration: float, time_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, Trajectory]:
    """Execute U*(t) from rest at the env's target and return Δl over the run, hold included.

    Δl_i < 0 means tendon i was hauled in (shortened), which is what pulling on it does.

    Returns:
        (t (n+1,) [s] from 0, dl (n+1, 2) [m] with dl[0] = 0 at rest, the recorded trajectory).
    """
    ctrl = force_controls(force_fn, duration, time_scale, env.cfg)
    rest = rest_tendon_lengths(env)
    start = env.reset(seed=env.seed).tendon_length
    traj = env.run_controls(ctrl, record=True)
    assert traj is not None
    t = np.concatenate([[0.0], traj.t])
    lengths = np.vstack([start[None, :], traj.tendon_length])
    return t, lengths - rest[None, :], traj


def write_displacement_csv(path: str | Path, t: np.ndarray, dl: np.ndarray) -> Path:
    """Write ``t,dl_left,dl_right`` rows (s, m, m) under a header line; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.column_stack([t, dl]), delimiter=",", header="t,dl_left,dl_right", comments="", fmt="%.9g")
    return path


@dataclass(frozen=True)
class LengthServo:
    """A winch that holds a cable at a commanded length, with a tension limit.

    Tension = clip(kp·(l − l*) + kv·dl/dt, 0, F_max): a cable longer than commanded (or paying out)
    is pulled; it can never push. Stepped with the physics (500 Hz at dt = 2 ms), like a winch's
    servo loop. The loop is explicit, so it is stable only for moderate gains: measured on a held
    pull, kp = 3000 N/m with kv = 10 N·s/m holds the cable within 1 mm at the force the run used,
    while kp = 10 000 N/m, or kv ≥ 30 N·s/m, makes the two winches chatter between 0 and F_max.

    Attributes:
        kp_n_m: Tension per metre of length error [N/m] (3000: 1 mm → 3 N).
        kv_n_s_m: Tension per m/s of length rate [N·s/m].
    """

    kp_n_m: float = 3000.0
    kv_n_s_m: float = 10.0

    def __post_init__(self) -> None:
        if not (0 < self.kp_n_m <= 1e6 and 0 <= self.kv_n_s_m <= 1e4):
            raise SimError(f"LengthServo gains out of range: kp {self.kp_n_m} N/m, kv {self.kv_n_s_m} N·s/m")


def replay_displacement(env: Env, t: np.ndarray, dl: np.ndarray, servo: LengthServo = LengthServo(),
                        check_cage: bool = False) -> tuple[GraspResult, np.ndarray]:
    """Drive both cables to l(q0) + Δl(t) from rest at the env's target and judge the grasp.

    Args:
        env: The task, its object placed (``env.reset(target=...)``).
        t: Times (n,) [s] from 0, increasing; the last is where the replay ends and is judged
            (a :func:`tendon_displacement` profile includes its hold).
        dl: Displacements (n, 2) [m], linearly interpolated between the times.
        servo: The winches' gains.
        check_cage: Run the caging pull test when enclosed.

    Returns:
        (the grasp verdict, the tensions the winches applied, (steps, 2) [N]).
    """
    t, dl = np.asarray(t, dtype=float), np.asarray(dl, dtype=float).reshape(-1, 2)
    if len(t) != len(dl) or len(t) < 2 or not np.all(np.diff(t) > 0) or not np.all(np.isfinite(dl)):
        raise SimError("a displacement profile needs increasing times and finite Δl of the same length")
    goal0 = rest_tendon_lengths(env)  # (2,) [m]
    env.reset(seed=env.seed)
    dt, f_max = env.cfg.timestep_s, env.cfg.f_max_n
    steps = dt * np.arange(1, int(round(t[-1] / dt)) + 1)  # (n_steps,) [s]
    goal = goal0[None, :] + np.column_stack([np.interp(steps, t, dl[:, i]) for i in range(2)])  # (n_steps, 2)
    ids = [env.model.tendon(name).id for name in TENDONS]
    d = env.data
    tensions = np.empty_like(goal)
    for k in range(len(steps)):
        f = servo.kp_n_m * (d.ten_length[ids] - goal[k]) + servo.kv_n_s_m * d.ten_velocity[ids]
        tensions[k] = np.clip(f, 0.0, f_max)
        d.ctrl[:2] = tensions[k]
        env.advance()
    return env.judge(check_cage=check_cage), tensions
