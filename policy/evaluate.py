"""Open-loop evaluation of a policy through the batched rollouts, and the force-distribution plot."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from data.plots import target_map  # noqa: E402
from data.region import TRAINING_BAND, WHOLE, Region  # noqa: E402
from data.stats import wilson_interval  # noqa: E402
from policy.policy import Policy, Samples  # noqa: E402
from policy.verify import verify  # noqa: E402
from sim.config import ObjectSpec  # noqa: E402
from sim.rollout import BatchRunner  # noqa: E402


def rate(flags: np.ndarray) -> dict[str, Any]:
    """Success count, rate and Wilson 95 % interval of boolean flags."""
    k, n = int(np.sum(flags)), int(len(flags))
    lo, hi = wilson_interval(k, n)
    return {"n": n, "successes": k, "success_rate": k / n if n else None, "ci95": [lo, hi]}


def evaluate(
    policy: Policy,
    n: int = 1000,
    seed: int = 0,
    steps: int = 30,
    region: Region = WHOLE,
    obj: ObjectSpec = ObjectSpec(),
    time_scale: float = 1.0,
    n_threads: int = 2,
    out_dir: str | Path | None = None,
    progress: Callable[[int], None] | None = None,
    noise_scale: float = 1.0,
    check_cage: bool = False,
    verify_n: int = 1,
) -> dict[str, Any]:
    """Success over ``n`` i.i.d. uniform targets of ``region`` (default R_val), one sample each
    (the paper's protocol) or, with ``verify_n`` = N > 1, the best of N checked in simulation.

    Targets and sampling noise come from ``seed``. ``out_dir``: where ``eval.json`` and ``eval.png``
    go. ``check_cage`` adds the caging pull test to the enclosed trials (several times their physics);
    without it the summary's ``caged`` is None.

    Returns:
        The summary: ``success_rate``, ``ci95``, ``n``, caged rate, the training-region subset, and
        ``timing``: wall seconds per phase and the rollout threads' busy seconds.
    """
    targets = region.sample(n, seed=seed, spread=False)
    t0 = time.perf_counter()
    reps = np.repeat(targets, verify_n, axis=0)  # (n·N, 2)
    samples = policy.sample(reps, steps=steps, seed=seed, noise_scale=noise_scale)
    t_sample = time.perf_counter() - t0
    t0 = time.perf_counter()
    runner = BatchRunner(policy.sim_config, n_threads=n_threads)
    checked = verify(policy, targets, verify_n, obj=obj, time_scale=time_scale, runner=runner,
                     check_cage=check_cage, progress=progress, samples=samples)
    t_sim = time.perf_counter() - t0
    samples, results = checked.samples, checked.results
    ok = np.array([r.enclosed for r in results])
    caged = np.array([r.caged for r in results])
    in_train = TRAINING_BAND.contains(targets[:, 0], targets[:, 1])
    trials = [
        {"target": targets[i].tolist(), "duration_s": float(samples.durations[i]), "success": bool(ok[i]),
         "in_training_region": bool(in_train[i]), **results[i].to_dict(),
         **({"verify_grasped": int(checked.grasped[i])} if verify_n > 1 else {})}
        for i in range(n)
    ]
    summary = {
        **rate(ok), "caged": rate(caged) if check_cage else None, "training_region": rate(ok[in_train]),
        "policy": policy.kind, "params": policy.num_params(), "training": policy.training(), "steps": samples.steps, "seed": seed, "noise_scale": noise_scale,
        "region": region.name, "object": obj.to_dict(), "time_scale": time_scale, "verify": verify_n,
        "candidates_grasped": rate(np.concatenate([[r.enclosed for r in g] for g in checked.candidates])),
        "sample_s": round(t_sample, 2), "simulate_s": round(t_sim, 2),
        "timing": {"sample_s": round(t_sample, 3), "controls_s": round(checked.controls_s, 3),
                   "rollouts_s": round(t_sim - checked.controls_s, 3), "threads": n_threads,
                   **{f"thread_{k}": round(v, 3) for k, v in runner.busy().items()}},
    }
    if out_dir is not None:
        _write(Path(out_dir), summary, trials, targets, ok, policy)
    summary["trials"] = trials
    return summary


def _write(out: Path, summary: dict[str, Any], trials: list[dict[str, Any]], targets: np.ndarray, ok: np.ndarray,
           policy: Policy) -> None:
    """``eval.json`` (summary and per-trial records) and ``eval.png`` (the map with the training region)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.json").write_text(json.dumps({**summary, "trials": trials}, indent=1))
    lo, hi = summary["ci95"]
    verify_n = summary["verify"]
    how = f"{summary['steps']} Euler steps" + (f", best of {verify_n} verified" if verify_n > 1 else "")
    title = (f"{policy.kind} policy ({how}): {100 * summary['success_rate']:.1f} % grasped "
             f"(95 % CI {100 * lo:.1f}–{100 * hi:.1f} %), n = {summary['n']}")
    target_map(targets, ok, out / "eval.png", title, TRAINING_BAND, policy.sim_config.workspace)


def force_band_plot(samples: Samples, out: str | Path, title: str, grasped: np.ndarray | None = None) -> Path:
    """Both tendons' sampled forces over normalised time: every sample thin, mean and 5–95 % band bold."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    f = samples.forces  # (M, N, 2)
    s = np.linspace(0, 1, f.shape[1])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ch, (ax, name, color) in enumerate(zip(axes, ("F_left (tL)", "F_right (tR)"), ("#b2182b", "#2166ac"), strict=True)):
        for i in range(len(f)):
            ok = grasped is None or bool(grasped[i])
            ax.plot(s, f[i, :, ch], color=color if ok else "#999999", alpha=0.12, lw=0.8)
        lo, hi = np.percentile(f[:, :, ch], [5, 95], axis=0)
        ax.fill_between(s, lo, hi, color=color, alpha=0.2, label="5–95 % band")
        ax.plot(s, f[:, :, ch].mean(axis=0), color=color, lw=2.5, label="mean")
        ax.set_title(name)
        ax.set_xlabel("t / T")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("tension [N]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
