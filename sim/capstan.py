"""Capstan (cable) friction in the tendons: tension that decays along each cable with its bend.

A cable pulled through the holes of a bent chain rubs on each hole's edge. By the capstan (Euler–
Eytelwein) law the tension after a bend of angle θ over a surface with friction μ is T·e^(−μθ), so
the tension that reaches unit i, pulled with F at the base, is

    T_i = F · exp(−μ · Σ_{j<i} |q_j|)

(kokushin/SpiRobs-Simulator uses this law for the SpiRob; the SpiRob authors attribute the arm's
"base first, tip stays packed" motion to cable friction, Wang & Freris, RoboSoft 2024). MuJoCo's
tendons carry one tension along their whole path, so the decay is applied as joint torques: each
step computes the actuators' joint torques at the current pose and adds (T_i/F − 1) of them back
through ``qfrc_applied``, between ``mj_step1`` (positions, moment arms) and ``mj_step2`` (forces,
integration). With μ = 0 nothing is added and a step is exactly ``mj_step``.

Every path that steps a model with friction (``Env``, the batched runner, the caging pulls) goes
through :func:`run`, one compiled loop (numba, without the GIL, so worker threads share the cores
as they do inside ``mujoco.rollout``): the same arithmetic in the same order, so the paths agree
bit for bit.

The law is the tension while the cable is being pulled in; it has no hysteresis (a released cable
would hold more tension distally), which keeps it a function of the pose alone.
"""

from __future__ import annotations

import ctypes
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from sim.errors import SimError


@dataclass(frozen=True)
class Capstan:
    """What one model's capstan steps need: μ [1/rad], the arm's joint count and actuator gains."""

    mu: float
    n_units: int
    gain: np.ndarray  # (2,): actuator force per unit of ctrl

    @classmethod
    def of(cls, model: mujoco.MjModel, mu: float, n_units: int) -> Capstan | None:
        """The capstan of ``model`` (None when μ = 0: plain ``mj_step`` then)."""
        if mu <= 0:
            return None
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        cols = np.asarray(data.moment_colind[: 2 * n_units]).reshape(2, n_units)
        if model.nu < 2 or not np.array_equal(cols, np.tile(np.arange(n_units), (2, 1))) \
                or not np.array_equal(data.moment_rowadr[:2], [0, n_units]):
            # The fast path reads the two tendon actuators' moment rows as one (2, n) block.
            raise SimError("capstan friction needs the two tendon actuators to span exactly the arm's joints")
        return cls(float(mu), int(n_units), np.asarray(model.actuator_gainprm[:2, 0], dtype=float).copy())


def tension_ratio(qpos: np.ndarray, mu: float) -> np.ndarray:
    """T_i / F for each unit i, base first: exp(−μ · Σ_{j<i} |q_j|), shape (n,). qpos [rad]."""
    bend = np.abs(qpos)
    return np.exp(-mu * (np.cumsum(bend) - bend))


@functools.cache
def _mujoco_steps() -> tuple[Any, Any]:
    """``mj_step1`` and ``mj_step2`` of the MuJoCo library the bindings loaded, callable from
    compiled code (pointers passed as 64-bit integers: the x86-64 and arm64 ABIs pass both alike)."""
    lib = ctypes.CDLL(str(next(Path(mujoco.__file__).parent.glob("libmujoco.so*"))))
    out = []
    for name in ("mj_step1", "mj_step2"):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = [ctypes.c_uint64, ctypes.c_uint64], None
        out.append(fn)
    return out[0], out[1]


@functools.cache
def _kernel() -> Any:
    """The step loop, compiled once per process (~1.5 s; numba cannot cache code that calls through
    ctypes pointers). It runs without the GIL: a Python loop around ``mj_step1``/``mj_step2`` took
    the GIL back twice a step, and two threads then ran 1.2× one instead of 1.8×."""
    import numba

    step1, step2 = _mujoco_steps()

    @numba.njit(nogil=True)
    def kernel(m, d, forces, ctrl, qpos, qfrc, moment, gain, mu):
        n = qpos.shape[0]
        for k in range(forces.shape[0]):
            ctrl[0], ctrl[1] = forces[k, 0], forces[k, 1]
            step1(m, d)  # kinematics, moment arms at this pose
            f0, f1 = gain[0] * ctrl[0], gain[1] * ctrl[1]
            bent = 0.0  # Σ_{j<i} |q_j|
            for i in range(n):
                # (T_i/F − 1) times the joint torque of the undecayed tensions
                qfrc[i] = (math.exp(-mu * bent) - 1.0) * (f0 * moment[0, i] + f1 * moment[1, i])
                bent += abs(qpos[i])
            step2(m, d)  # forces (with qfrc_applied) and integration

    return kernel


def run(model: mujoco.MjModel, data: mujoco.MjData, cap: Capstan, forces: np.ndarray) -> None:
    """Step through per-step tensions (k, 2) [N] from ``data``'s state, with the tensions decayed
    along the arm (``data.ctrl[:2]`` holds the last of them afterwards)."""
    n = cap.n_units
    f = np.ascontiguousarray(forces, dtype=float).reshape(-1, 2)
    _kernel()(model._address, data._address, f, data.ctrl[:2], data.qpos[:n], data.qfrc_applied[:n],
              data.actuator_moment[: 2 * n].reshape(2, n), cap.gain, cap.mu)


def step(model: mujoco.MjModel, data: mujoco.MjData, cap: Capstan, nstep: int = 1) -> None:
    """``nstep`` physics steps at ``data.ctrl``'s tensions (as ``run`` with them held)."""
    run(model, data, cap, np.repeat(data.ctrl[None, :2], nstep, axis=0))


def advance(model: mujoco.MjModel, data: mujoco.MjData, cap: Capstan | None, nstep: int = 1) -> None:
    """``nstep`` steps at ``data.ctrl``'s tensions, with cable friction when ``cap`` is given
    (``None``: MuJoCo's own tendons, the model without it)."""
    if cap is None:
        mujoco.mj_step(model, data, nstep=nstep)
    else:
        step(model, data, cap, nstep)


def play(model: mujoco.MjModel, data: mujoco.MjData, cap: Capstan | None, forces: np.ndarray) -> None:
    """Open loop through per-step tensions (k, 2) [N], with cable friction when ``cap`` is given."""
    if cap is None:
        for f in forces:
            data.ctrl[:2] = f
            mujoco.mj_step(model, data)
    else:
        run(model, data, cap, forces)
