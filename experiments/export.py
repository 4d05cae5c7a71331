"""Hardware export: the sampled force function and its tendon-displacement profiles Δl(t) (the
paper's eq. 9, for position-controlled motors), and an ONNX export of the velocity network with
a sampler that runs from the exported file.

Files written by :func:`export_plan` (times in s from the start, forces in N, Δl in m; Δl < 0
means the tendon is hauled in):

* ``forces.csv``        ``t,F_left,F_right``: the force function Û1*(t) as executed (time-scaled, hold included);
* ``displacement.csv``  ``t,dl_left,dl_right``: Δl_i(t) = l_i(q(t)) − l_i(q0) from executing it in MuJoCo;
* ``export.json``       both series, the 80 sampled knots, the duration, the simulated grasp verdict;
* ``export.png``        forces and Δl over time.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from experiments.reporting import plt
from policy.actions import Normalizer
from policy.flow import euler_grid, euler_sample
from policy.policy import Policy, PolicyError, Samples
from policy.verify import choose
from sim.config import ObjectSpec
from sim.controls import force_controls
from sim.displacement import tendon_displacement, write_displacement_csv
from sim.env import Env
from sim.limits import TIME_SCALE_RANGE

ONNX_OPSET = 17
ONNX_FILE = "velocity.onnx"
SAMPLER_FILE = "sampler.json"
PARITY_TOL = 1e-4
"""Largest |ONNX − PyTorch| velocity accepted (float32; measured ~1e-5 on the light DiT)."""


def resample(t: np.ndarray, y: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear resampling of y (n, k) at times t (n,) [s] onto a uniform grid at ``rate_hz``."""
    if not (np.isfinite(rate_hz) and 1.0 <= rate_hz <= 10_000.0):
        raise PolicyError(f"rate must be in 1..10000 Hz, got {rate_hz}")
    grid = np.arange(0.0, t[-1] + 1e-12, 1.0 / rate_hz)
    return grid, np.column_stack([np.interp(grid, t, y[:, j]) for j in range(y.shape[1])])


def export_plan(
    policy: Policy,
    target: tuple[float, float],
    out_dir: str | Path,
    steps: int = 30,
    seed: int = 0,
    time_scale: float = 1.0,
    obj: ObjectSpec = ObjectSpec(),
    rate_hz: float | None = None,
    verify_n: int = 1,
) -> dict[str, Any]:
    """Sample one force sequence at ``target`` (x, z) [m], execute it in simulation and write the motor
    profiles; returns the summary (paths, duration, grasp verdict, peak |Δl|).

    ``verify_n`` = N > 1 exports the best of N samples checked in simulation (:mod:`policy.verify`).
    ``seed`` makes the files repeatable; ``time_scale`` plays the force function over s·T (the
    paper's 0.2–2×); ``rate_hz`` resamples the CSVs to a command rate (None: the physics rate, 1/dt).
    """
    lo, hi = TIME_SCALE_RANGE
    if not (np.isfinite(time_scale) and lo <= time_scale <= hi):
        raise PolicyError(f"time scale must be in {lo:g}..{hi:g}, got {time_scale}")
    cfg = policy.sim_config
    target = cfg.workspace.validate(target)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s, grasped = _one_sequence(policy, target, steps, seed, obj, time_scale, verify_n)
    curve, duration = s.curve(0, cfg.f_max_n), float(s.durations[0])
    env = Env(cfg)
    env.reset(target=target, obj=obj)
    t, dl, _ = tendon_displacement(env, curve, duration, time_scale)
    verdict = env.judge()
    ctrl = force_controls(curve, duration, time_scale, cfg)
    forces = np.vstack([ctrl[:1], ctrl])  # (n+1, 2): the first command holds from t = 0
    tf = t
    if rate_hz is not None:
        (tf, forces), (t, dl) = resample(t, forces, rate_hz), resample(t, dl, rate_hz)
    np.savetxt(out / "forces.csv", np.column_stack([tf, forces]), delimiter=",", header="t,F_left,F_right",
               comments="", fmt="%.9g")
    write_displacement_csv(out / "displacement.csv", t, dl)
    knots_t = np.linspace(0.0, duration * time_scale, s.forces.shape[1])
    summary = {
        "target": list(target), "object": obj.to_dict(), "policy": policy.kind, "seed": seed, "steps": s.steps,
        "verify": verify_n, "verify_grasped": grasped,
        "duration_s": duration, "time_scale": time_scale, "executed_s": duration * time_scale,
        "hold_s": cfg.hold_s, "rate_hz": rate_hz or 1.0 / cfg.timestep_s,
        "grasp": verdict.to_dict(), "peak_dl_m": np.abs(dl).max(axis=0).tolist(),
        "files": {k: str(out / k) for k in ("forces.csv", "displacement.csv", "export.json", "export.png")},
    }
    payload = {**summary, "units": {"t": "s", "forces": "N", "dl": "m (negative: hauled in)"},
               "knots": {"t": knots_t.tolist(), "forces": s.forces[0].tolist()},
               "forces": {"t": tf.tolist(), "values": forces.tolist()},
               "displacement": {"t": t.tolist(), "values": dl.tolist()}}
    (out / "export.json").write_text(json.dumps(payload))
    _plot(tf, forces, t, dl, out / "export.png",
          f"target ({target[0]:.3f}, {target[1]:.3f}) m, T = {duration:.2f} s × {time_scale:g}; "
          f"simulated: {'grasped' if verdict.enclosed else 'not grasped'}")
    return summary


def _one_sequence(policy: Policy, target: tuple[float, float], steps: int, seed: int, obj: ObjectSpec,
                  time_scale: float, verify_n: int) -> tuple[Samples, int | None]:
    """The sequence to export: the best of ``verify_n`` checked in simulation (and how many of them
    grasped), or with N = 1 the single sample unchecked (None)."""
    s, v = choose(policy, np.array([target]), verify_n, steps=steps, seed=seed, obj=obj, time_scale=time_scale,
                  run_single=False)
    return s, None if v is None else int(v.grasped[0])


def _plot(tf: np.ndarray, f: np.ndarray, t: np.ndarray, dl: np.ndarray, out: Path, title: str) -> None:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for j, (name, color) in enumerate((("left", "#b2182b"), ("right", "#2166ac"))):
        a1.plot(tf, f[:, j], color=color, label=f"F_{name}")
        a2.plot(t, 1000 * dl[:, j], color=color, label=f"Δl_{name}")
    a1.set_ylabel("tension [N]")
    a2.set_ylabel("Δl [mm] (< 0: hauled in)")
    a2.set_xlabel("t [s]")
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


# -- ONNX ------------------------------------------------------------------------------------------
def _onnx_modules() -> tuple[Any, Any]:
    try:
        import onnx
        import onnxruntime
    except ImportError:
        raise PolicyError("ONNX export needs onnx and onnxruntime: pip install 'spiroflow[export]'") from None
    return onnx, onnxruntime


def export_onnx(policy: Policy, out_dir: str | Path, seed: int = 0) -> dict[str, Any]:
    """Write the velocity network v(U_τ, τ, o) as ONNX (dynamic batch) plus ``sampler.json``, and check parity.

    Parity: the ONNX Runtime output against PyTorch's on seeded random inputs of batch 1 and 7;
    raises PolicyError beyond ``PARITY_TOL``.
    """
    if policy.kind != "flow" or policy.net is None:
        raise PolicyError(f"ONNX export is for flow policies (the velocity network); this one is {policy.kind!r} "
                          "(--policy flow is the shipped flow)")
    _, ort = _onnx_modules()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    net = policy.dit.eval()
    cfg = net.cfg
    gen = torch.Generator().manual_seed(seed)
    example = (torch.randn(2, cfg.n_steps, cfg.channels, generator=gen), torch.rand(2, generator=gen),
               torch.randn(2, 2, generator=gen))
    path = out / ONNX_FILE
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript-based exporter's deprecation notice
        torch.onnx.export(net, example, str(path), input_names=["u", "tau", "cond"], output_names=["v"],
                          dynamic_axes={k: {0: "batch"} for k in ("u", "tau", "cond", "v")},
                          opset_version=ONNX_OPSET, dynamo=False)
    (out / SAMPLER_FILE).write_text(json.dumps({
        "normalizer": policy.norm.to_dict(), "n_steps": cfg.n_steps, "channels": cfg.channels,
        "opset": ONNX_OPSET, "inputs": {"u": "(B, N, C) normalised actions", "tau": "(B,) flow time in [0, 1]",
                                        "cond": "(B, 2) normalised target"}}, indent=1))
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    err = 0.0
    for b in (1, 7):
        u = torch.randn(b, cfg.n_steps, cfg.channels, generator=gen)
        tau, c = torch.rand(b, generator=gen), torch.randn(b, 2, generator=gen)
        with torch.no_grad():
            ref = net(u, tau, c).numpy()
        got = sess.run(None, {"u": u.numpy(), "tau": tau.numpy(), "cond": c.numpy()})[0]
        err = max(err, float(np.abs(got - ref).max()))
    if err > PARITY_TOL:
        raise PolicyError(f"ONNX parity failed: max |ONNX − PyTorch| = {err:.2e} > {PARITY_TOL:g}")
    return {"onnx": str(path), "sampler": str(out / SAMPLER_FILE), "opset": ONNX_OPSET,
            "velocity_max_abs_err": err, "bytes": path.stat().st_size}


class OnnxSampler:
    """Samples force sequences from an exported velocity network (ONNX Runtime; no checkpoint needed).

    Args:
        export_dir: A folder written by :func:`export_onnx`.
    """

    def __init__(self, export_dir: str | Path) -> None:
        _, ort = _onnx_modules()
        d = Path(export_dir)
        try:
            meta = json.loads((d / SAMPLER_FILE).read_text())
            self.norm = Normalizer.from_dict(meta["normalizer"])
            self.n_steps, self.channels = int(meta["n_steps"]), int(meta["channels"])
        except (OSError, ValueError, KeyError) as e:
            raise PolicyError(f"{d}: not an ONNX policy export ({type(e).__name__})") from None
        self.session = ort.InferenceSession(str(d / ONNX_FILE), providers=["CPUExecutionProvider"])

    def sample(
        self, targets: np.ndarray, steps: int = 30, seed: int = 0, noise: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Forces (M, N, 2) [N] and durations (M,) [s] for targets (M, 2) [m].

        ``noise`` (M, N, C) sets U0 (e.g. the PyTorch sampler's, for a parity check); otherwise it
        is drawn from numpy with ``seed`` (so not the same draws as :meth:`Policy.sample`).
        """
        o = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
        if noise is None:
            noise = np.random.default_rng(seed).standard_normal((len(o), self.n_steps, self.channels))
        u0 = np.asarray(noise, dtype=np.float32)
        cond = self.norm.targets(o).astype(np.float32)  # (M, 2)
        taus = euler_grid(steps).numpy()

        def velocity(u: np.ndarray, k: int) -> np.ndarray:
            tau = np.full(len(u), taus[k], dtype=np.float32)
            return self.session.run(None, {"u": u.astype(np.float32), "tau": tau, "cond": cond})[0]

        return self.norm.unactions(euler_sample(velocity, u0, steps))


def sampler_parity(policy: Policy, export_dir: str | Path, targets: np.ndarray, steps: int = 30,
                   seed: int = 0) -> dict[str, float]:
    """Max |ONNX sampler − Policy.sample| over forces [N] and durations [s], from the same noise."""
    cfg = policy.dit.cfg
    o = np.asarray(targets, dtype=float).reshape(-1, 2)
    noise = torch.randn((len(o), cfg.n_steps, cfg.channels), generator=torch.Generator().manual_seed(int(seed)))
    ref = policy.sample(o, steps=steps, seed=seed)  # draws exactly this noise
    f, d = OnnxSampler(export_dir).sample(o, steps=steps, noise=noise.numpy())
    return {"forces_max_abs_err_n": float(np.abs(f - ref.forces).max()),
            "durations_max_abs_err_s": float(np.abs(d - ref.durations).max())}
