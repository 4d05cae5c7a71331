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

The law is the tension while the cable is being pulled in; it has no hysteresis (a released cable
would hold more tension distally), which keeps it a function of the pose alone.
"""

from __future__ import annotations

from dataclasses import dataclass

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


class _Views:
    """Views into one MjData's buffers (they never move) and scratch arrays: a step then costs a few
    in-place ufuncs on 24 numbers beside MuJoCo's own work."""

    def __init__(self, data: mujoco.MjData, cap: Capstan) -> None:
        n = cap.n_units
        self.qpos, self.ctrl, self.qfrc = data.qpos[:n], data.ctrl[:2], data.qfrc_applied[:n]
        self.moment = data.actuator_moment[: 2 * n].reshape(2, n)  # (2, n) d(length)/dq · gear
        self.bend, self.decay, self.force = np.empty(n), np.empty(n), np.empty(2)

    def apply(self, cap: Capstan) -> None:
        """qfrc_applied = (T_i/F − 1) · the undecayed tensions' joint torques, at the current pose."""
        np.abs(self.qpos, out=self.bend)
        np.cumsum(self.bend, out=self.decay)
        self.decay -= self.bend  # Σ_{j<i} |q_j|
        self.decay *= -cap.mu
        np.exp(self.decay, out=self.decay)
        self.decay -= 1.0
        np.multiply(cap.gain, self.ctrl, out=self.force)
        np.multiply(self.decay, self.force @ self.moment, out=self.qfrc)


def step(model: mujoco.MjModel, data: mujoco.MjData, cap: Capstan, nstep: int = 1) -> None:
    """``nstep`` physics steps at ``data.ctrl`` with the tendon tensions decayed along the arm."""
    v = _Views(data, cap)
    for _ in range(nstep):
        mujoco.mj_step1(model, data)  # kinematics, moment arms at this pose
        v.apply(cap)
        mujoco.mj_step2(model, data)  # forces (with qfrc_applied) and integration


def run(model: mujoco.MjModel, data: mujoco.MjData, cap: Capstan, ctrl: np.ndarray) -> None:
    """Step through per-step tensions (k, 2) [N] from ``data``'s state (as ``step`` does, one by one)."""
    v = _Views(data, cap)
    for f in ctrl:
        v.ctrl[:] = f
        mujoco.mj_step1(model, data)
        v.apply(cap)
        mujoco.mj_step2(model, data)
