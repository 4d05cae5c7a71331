"""Success against the number of demos: extension rounds where the policy fails, one fixed training budget.

Round 0 trains on the shipped 30 band demos; each next round runs ``spiroflow demos extend`` with the
previous round's policy (as many new demos as the dataset has, so 30 → 60 → 120 → 240) and trains
a new policy on the result with the same budget. Every policy is evaluated on the same seeded
uniform R_val targets with one open-loop sample (the paper's protocol) and verified (best of N).
Every step is a CLI call whose output stays in ``--out``: run it again after an interruption and it
goes on where it stopped. Prints a table and writes ``grow.json`` and ``grow.md``.

    .venv/bin/python -m benchmarks.grow [--rounds 2] [--iters 6000] [--n-eval 1000] [--n-verify-eval 200]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from data.dataset import DEFAULT_DATASET
from experiments.reporting import file_identity


def sh(args: list[str], log: Path) -> None:
    """Run one spiroflow command, its output appended to ``log``; stop the benchmark if it fails."""
    print("$ spiroflow " + " ".join(args), flush=True)
    with open(log, "a") as f:
        rc = subprocess.call([sys.executable, "-m", "app.cli", *args], stdout=f, stderr=subprocess.STDOUT)
    if rc != 0:
        raise SystemExit(f"spiroflow {args[0]} failed (exit {rc}); see {log}")


def last_json(path: Path) -> dict:
    return json.loads(path.read_text())


def extend_summary(log: Path, made: Path) -> dict | None:
    """What ``demos extend --json`` reported for ``made`` (its line in ``log``), without the name lists."""
    found = None
    for line in log.read_text(errors="replace").splitlines():
        if line.startswith('{"path": '):
            s = json.loads(line)
            if s.get("path") == str(made):
                found = s  # the last one wins: a resumed run reports again
    if found is None:
        return None
    return {"num_added": found["num_added"], "attempts": found["attempts"], "rollouts": found["rollouts"],
            "wall_s": found["wall_s"], "expert_failed": len(found["failed_targets"]),
            "resumed_with": found.get("resumed_with", 0), "candidates": found["candidates"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/grow", help="working folder (default runs/grow)")
    ap.add_argument("--rounds", type=int, default=2, help="extension rounds after the 30 band demos (default 2)")
    ap.add_argument("--iters", type=int, default=6000, help="training steps of every policy (default 6000)")
    ap.add_argument("--lr", default="1e-3")
    ap.add_argument("--patch", default="4")
    ap.add_argument("--n-eval", type=int, default=1000, help="uniform R_val targets, one sample each (default 1000)")
    ap.add_argument("--n-verify-eval", type=int, default=200, help="uniform R_val targets for the verified rate")
    ap.add_argument("--verify", type=int, default=32, help="candidates of the verified rate (default 32)")
    ap.add_argument("--robust-mm", default="0", help="the expert's robust scoring for added demos (default 0: 5× cheaper)")
    ap.add_argument("--seed", default="0")
    ap.add_argument("--figure", default="", help="also plot success against demos to this PNG")
    ap.add_argument("--ceiling", type=float, default=None,
                    help="the expert's coverage [%%] of the verified rate's targets, drawn as a line (optional)")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "grow.log"
    data = DEFAULT_DATASET
    rows = []
    for r in range(a.rounds + 1):
        n_demos = 30 * 2**r
        if r > 0:
            nxt = out / f"demos{n_demos}.h5"
            if not nxt.exists():
                sh(["demos", "extend", "--policy", str(out / f"train{n_demos // 2}" / "best.pt"), "--data", str(data),
                    "--n", str(n_demos // 2), "--robust-mm", a.robust_mm, "--seed", a.seed, "-o", str(nxt), "--json"], log)
            data = nxt
        run = out / f"train{n_demos}"
        if not (run / "best.pt").exists() or last_json(run / "log.json").get("step", 0) < a.iters:
            resume = ["--resume", str(run / "last.pt")] if (run / "last.pt").exists() else []
            sh(["train", "--data", str(data), "--model", "light", "--patch", a.patch, "--lr", a.lr, "--iters",
                str(a.iters), "--seed", a.seed, "-o", str(run), "--json", *resume], log)
        trained = last_json(run / "log.json")
        row = {"demos": n_demos, "data": file_identity(data), "policy": str(run / "best.pt"),
               "training": {k: trained.get(k) for k in ("step", "best_step", "best_val", "wall_s")}}
        if r > 0:
            row["extend"] = extend_summary(log, data)
        for name, extra, n in (("open_loop", [], a.n_eval), (f"verify{a.verify}", ["--verify", str(a.verify)], a.n_verify_eval)):
            ev = run / f"eval_{name}"
            if not (ev / "eval.json").exists():
                sh(["eval", "--policy", str(run / "best.pt"), "--n", str(n), "--seed", a.seed, "-o", str(ev),
                    "--json", *extra], log)
            s = last_json(ev / "eval.json")
            row[name] = {"n": s["n"], "success_rate": s["success_rate"], "ci95": s["ci95"],
                         "training_region": s["training_region"]}
        rows.append(row)
    vkey = f"verify{a.verify}"
    lines = [f"| demos | R_val, one sample (n = {a.n_eval}) | R_val, best of {a.verify} (n = {a.n_verify_eval}) |",
             "| --- | --- | --- |"]
    for row in rows:
        cells = [f"{100 * row[k]['success_rate']:.1f} % ({100 * row[k]['ci95'][0]:.1f}–{100 * row[k]['ci95'][1]:.1f})"
                 for k in ("open_loop", vkey)]
        lines.append(f"| {row['demos']} | {cells[0]} | {cells[1]} |")
    text = "\n".join(lines)
    print(text)
    (out / "grow.md").write_text(text + "\n")
    (out / "grow.json").write_text(json.dumps({"settings": vars(a), "rows": rows}, indent=1))
    if a.figure:
        plot(rows, Path(a.figure), vkey, a.n_eval, a.n_verify_eval, a.ceiling)
        print(f"wrote {a.figure}")


def plot(rows: list[dict], path: Path, vkey: str, n_eval: int, n_verify: int, ceiling: float | None = None) -> None:
    """Success [%] against the number of demos (log axis), one line per protocol with its 95 % band,
    and the expert's coverage [%] of the verified targets as a dashed line when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    demos = [row["demos"] for row in rows]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    for key, label in (("open_loop", f"one open-loop sample (n = {n_eval})"),
                       (vkey, f"best of {vkey.removeprefix('verify')} verified (n = {n_verify})")):
        y = [100 * row[key]["success_rate"] for row in rows]
        lo = [100 * row[key]["ci95"][0] for row in rows]
        hi = [100 * row[key]["ci95"][1] for row in rows]
        ax.plot(demos, y, marker="o", label=label)
        ax.fill_between(demos, lo, hi, alpha=0.2)
    if ceiling is not None:
        ax.axhline(ceiling, color="grey", linestyle="--", label=f"expert, one search per target (n = {n_verify})")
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


if __name__ == "__main__":
    main()
