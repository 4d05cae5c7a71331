"""Tendon displacement profiles Δl_i(t) = l_i(q(t)) − l_i(q0) for position-controlled hardware."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from sim.controls import ForceFn, force_controls
from sim.env import Env, Trajectory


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
