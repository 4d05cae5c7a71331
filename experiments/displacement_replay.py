"""What the hardware executes, replayed: each demo's tendon displacements Δl(t) driven by position-
controlled winches (``sim.displacement.replay_displacement``), against its force-driven result.

``spiroflow export`` hands Δl(t) to a robot whose winches hold cable lengths. For every demo of a
dataset, the demo's forces are played (the force-driven verdict), its Δl(t) is recorded from that
run, and Δl(t) is replayed through length servos of each gain given, at the demo's own target and
at the object moved by ``shift_mm`` in the 8 directions of a square. A plan that is a fast swing
depends on the arm's momentum under a given tension; a winch that holds lengths drives the same
path with other forces, so the verdicts need not agree.

    spiroflow displacement-replay [--data D] [--kp 1000 2000 3000] [--shift-mm 10] -o DIR
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from data import dataset
from experiments.reporting import Log
from policy.evaluate import rate
from sim.displacement import LengthServo, replay_displacement, tendon_displacement
from sim.env import Env
from sim.errors import SpiroflowError

OFFSETS = [(dx, dz) for dx in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dz) != (0, 0)]
"""Unit directions of the shifted objects (the square's corners and edge midpoints)."""


class DisplacementReplayError(SpiroflowError):
    """Settings that cannot make the comparison."""


def _shifted(env: Env, target: tuple[float, float], shift_m: float) -> list[tuple[float, float]]:
    out = []
    for dx, dz in OFFSETS:
        p = (target[0] + dx * shift_m, target[1] + dz * shift_m)
        if bool(env.cfg.workspace.contains(p[0], p[1])):
            out.append(p)
    return out


def displacement_replay(data: str | Path, kps: tuple[float, ...] = (1000.0, 2000.0, 3000.0), shift_mm: float = 10.0,
                        kv: float = LengthServo.kv_n_s_m, log: Log = print) -> dict[str, Any]:
    """The comparison over every demo of ``data`` (each gain ``kp`` with the rate gain ``kv``).
    Returns per gain the share enclosed at the demos' own targets and at the shifted ones, beside
    the force-driven shares."""
    if not kps or any(k <= 0 for k in kps) or shift_mm < 0:
        raise DisplacementReplayError("need at least one positive gain and a shift >= 0 mm")
    ds = dataset.read(data)
    f_max = ds.cfg.f_max_n
    env = Env(ds.cfg)
    own: dict[str, list[bool]] = {"force": [], **{f"kp_{k:g}": [] for k in kps}}
    moved: dict[str, list[bool]] = {key: [] for key in own}
    rms: dict[str, list[float]] = {f"kp_{k:g}": [] for k in kps}
    for d in ds.demos:
        env.reset(target=d.target, obj=d.obj)
        t, dl, traj = tendon_displacement(env, d.curve(f_max), d.duration_s)
        own["force"].append(env.judge(check_cage=False).enclosed)
        places = _shifted(env, d.target, shift_mm / 1000.0)
        for p in places:
            env.reset(target=p)
            moved["force"].append(env.execute(d.curve(f_max), d.duration_s, check_cage=False).enclosed)
        for k in kps:
            servo = LengthServo(k, kv)
            env.reset(target=d.target)
            r, tension = replay_displacement(env, t, dl, servo)
            own[f"kp_{k:g}"].append(r.enclosed)
            m = min(len(tension), len(traj.forces))
            rms[f"kp_{k:g}"].append(float(np.sqrt(np.mean((tension[:m] - traj.forces[:m]) ** 2))))
            for p in places:
                env.reset(target=p)
                moved[f"kp_{k:g}"].append(replay_displacement(env, t, dl, servo)[0].enclosed)
        log(f"  {d.name}: force {own['force'][-1]}, " + ", ".join(f"kp {k:g} {own[f'kp_{k:g}'][-1]}" for k in kps))
    return {"data": Path(data).name, "n_demos": len(ds.demos), "shift_mm": shift_mm, "kv_n_s_m": kv,
            "servo_defaults": asdict(LengthServo()),
            "own_target": {key: rate(np.array(v, dtype=bool)) for key, v in own.items()},
            "shifted": {key: rate(np.array(v, dtype=bool)) for key, v in moved.items()},
            "rms_tension_difference_n": {key: float(np.mean(v)) for key, v in rms.items()}}


def markdown(r: dict[str, Any]) -> str:
    """The verdicts per drive: own target, shifted, and how far the winches' tensions are from the demo's."""
    def pct(x: dict[str, Any]) -> str:
        return f"{100 * x['success_rate']:.1f} % ({100 * x['ci95'][0]:.1f}–{100 * x['ci95'][1]:.1f})"

    lines = [f"| drive | enclosed at the demo's target (n = {r['n_demos']}) | object moved {r['shift_mm']:g} mm "
             "| RMS tension − demo force [N] |", "| --- | --- | --- | --- |"]
    for key, v in r["own_target"].items():
        name = "forces (as recorded)" if key == "force" else f"cable lengths, winch kp = {key[3:]} N/m"
        d = r["rms_tension_difference_n"].get(key)
        lines.append(f"| {name} | {pct(v)} | {pct(r['shifted'][key])} | {'–' if d is None else f'{d:.2f}'} |")
    return "\n".join(lines)
