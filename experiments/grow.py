"""Success against the number of demos: rounds of demos added where the policy fails, one fixed
training budget.

Round 0 trains on the starting dataset (the shipped 30 band demos); each next round asks the expert
for as many new demos as the dataset has, at uniform targets where the previous round's policy
fails (``experiments.extend``), so 30 → 60 → 120 → 240, and trains a new policy on the result with
the same budget. Every policy is measured on the same seeded uniform R_val targets with one
open-loop sample (the paper's protocol) and verified (best of N). Each phase is a step of
``experiments.steps``: run it again after an interruption and it goes on where it stopped.

    spiroflow grow [--rounds 2] [--iters 6000] [--n-eval 1000] [--n-verify-eval 200] -o runs/grow
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from data import dataset
from data.expert import ExpertConfig, ExpertResult
from data.region import WHOLE
from experiments.extend import extend
from experiments.reporting import Log, PhaseProgress, file_identity, pct, phase_counter, plt
from experiments.steps import Steps
from policy.evaluate import evaluate
from policy.policy import load
from policy.train import TrainConfig, train_to
from sim.errors import SpiroflowError


class GrowError(SpiroflowError):
    """A growth run that cannot start (bad settings)."""


@dataclass(frozen=True)
class GrowConfig:
    """One growth curve. Defaults: the measured curve (docs/grasping.md, "Success against demos")."""

    rounds: int = 2
    iters: int = 6000
    lr: float = 1e-3
    patch: int = 4
    n_eval: int = 1000
    n_verify_eval: int = 200
    verify: int = 32
    robust_mm: float = 0.0
    """The expert's robust scoring of the added demos [mm]; 0 is about 5× cheaper than the demos' 6 mm."""
    seed: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        if not (0 <= self.rounds <= 6 and self.iters >= 0 and self.n_eval >= 1 and self.n_verify_eval >= 1
                and 1 <= self.verify <= 100 and 0 <= self.robust_mm <= 50):
            raise GrowError("grow needs rounds 0..6, iters >= 0, n_eval and n_verify_eval >= 1, verify 1..100, "
                            "robust_mm 0..50")


Progress = PhaseProgress
"""``(phase, done, total)``: the current phase's rollouts or training steps."""


def _train_step(data: Path, run: Path, cfg: GrowConfig, progress: Progress | None) -> dict[str, Any]:
    tc = TrainConfig(model="light", patch=cfg.patch, lr=cfg.lr, iters=cfg.iters, seed=cfg.seed)
    tick = None if progress is None else (lambda p: progress(f"train {run.name}", p.step, p.total))
    st = train_to(data, tc, run, progress=tick).state
    return {"step": st.step, "best_step": st.best_step, "best_val": st.best_val, "wall_s": round(st.wall_s, 1)}


def _eval_step(policy_path: Path, n: int, verify: int, cfg: GrowConfig, phase: str,
               progress: Progress | None) -> dict[str, Any]:
    s = evaluate(load(policy_path), n, cfg.seed, n_threads=cfg.threads, verify_n=verify,
                 progress=phase_counter(phase, n * verify, progress))
    return {"n": s["n"], "success_rate": s["success_rate"], "ci95": s["ci95"], "training_region": s["training_region"]}


def _extend_step(policy_path: Path, data: Path, nxt: Path, n: int, cfg: GrowConfig,
                 progress: Progress | None) -> dict[str, Any]:
    ecfg = ExpertConfig(restarts=0, stop_when_caged=False, robust_m=cfg.robust_mm / 1000.0, seed=cfg.seed)
    made = [0]

    def on_target(res: ExpertResult) -> None:
        made[0] += int(res.success)
        if progress is not None:
            progress(f"extend to {nxt.stem}: expert demos", made[0], n)

    s = extend(load(policy_path), data, nxt, n, WHOLE, cfg.seed, expert_cfg=ecfg, n_threads=cfg.threads,
               on_target=on_target)
    return {"num_added": len(s.names), "attempts": s.attempts, "rollouts": s.rollouts, "wall_s": round(s.wall_s, 1),
            "expert_failed": len(s.failed_targets), "resumed_with": s.resumed}


def grow(data: str | Path, out_dir: str | Path, cfg: GrowConfig = GrowConfig(), log: Log = print,
         progress: Progress | None = None) -> dict[str, Any]:
    """The growth curve from ``data`` into ``out_dir`` (every phase resumable); returns the result
    (rows of demos, training and both rates per round), also written as ``grow.json`` and ``grow.md``."""
    out = Path(out_dir)
    steps = Steps(out, log)
    data = start = Path(data)
    base = len(dataset.validate(data))
    rows = []
    for r in range(cfg.rounds + 1):
        n_demos = base * 2**r
        row: dict[str, Any] = {"demos": n_demos}
        if r > 0:
            nxt = out / f"demos{n_demos}.h5"
            prev = out / f"train{n_demos // 2}" / "best.pt"
            row["extend"] = steps.run(f"extend_{n_demos}", _extend_step, prev, data, nxt, n_demos // 2, cfg, progress)
            data = nxt
        run = out / f"train{n_demos}"
        row["data"] = file_identity(data)
        row["training"] = steps.run(f"train_{n_demos}", _train_step, data, run, cfg, progress)
        for name, n, k in (("open_loop", cfg.n_eval, 1), (f"verify{cfg.verify}", cfg.n_verify_eval, cfg.verify)):
            row[name] = steps.run(f"eval_{n_demos}_{name}", _eval_step, run / "best.pt", n, k, cfg,
                                  f"eval {n_demos} demos, {name}", progress)
        rows.append(row)
    result = {"settings": asdict(cfg), "start": file_identity(start), "rows": rows}
    (out / "grow.md").write_text(markdown(result) + "\n")
    return result


def markdown(result: dict[str, Any]) -> str:
    """The curve as a table: demos, one sample over R_val, the best of N verified."""
    cfg = result["settings"]
    vkey = f"verify{cfg['verify']}"
    lines = [f"| demos | R_val, one sample (n = {cfg['n_eval']}) | R_val, best of {cfg['verify']} "
             f"(n = {cfg['n_verify_eval']}) |", "| --- | --- | --- |"]
    lines += [f"| {row['demos']} | {pct(row['open_loop'])} | {pct(row[vkey])} |" for row in result["rows"]]
    return "\n".join(lines)


def plot(result: dict[str, Any], path: Path, ceiling: float | None = None) -> None:
    """Success [%] against the number of demos (log axis), one line per protocol with its 95 % band,
    and the expert's coverage [%] of the verified targets as a dashed line when given."""
    cfg, rows = result["settings"], result["rows"]
    vkey = f"verify{cfg['verify']}"
    demos = [row["demos"] for row in rows]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    for key, label in (("open_loop", f"one open-loop sample (n = {cfg['n_eval']})"),
                       (vkey, f"best of {cfg['verify']} verified (n = {cfg['n_verify_eval']})")):
        ax.plot(demos, [100 * row[key]["success_rate"] for row in rows], marker="o", label=label)
        ax.fill_between(demos, [100 * row[key]["ci95"][0] for row in rows], [100 * row[key]["ci95"][1] for row in rows],
                        alpha=0.2)
    if ceiling is not None:
        ax.axhline(ceiling, color="grey", linestyle="--", label=f"expert, one search per target (n = {cfg['n_verify_eval']})")
    ax.set_xscale("log")
    ax.minorticks_off()
    ax.set_xticks(demos, [str(d) for d in demos])
    ax.set_xlabel("demos in the dataset (extension rounds where the policy failed)")
    ax.set_ylabel("uniform R_val targets grasped [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="center right", fontsize=8)
    ax.set_title("Success against demos at one training budget", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
