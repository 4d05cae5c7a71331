"""Make the shipped default policy: train on the app's dataset, measure it, write it into ``policy/assets``.

``make policy`` runs this. It trains the light DiT with the budget below, evaluates the chosen
checkpoint (the last one by default; see ``CHECKPOINT``) the way the README reports it (one open-loop sample over 1000 uniform R_val targets and
200 training-band targets; the best of 32 verified over 200 R_val targets), and writes
``policy/assets/default.pt`` with ``default.json`` beside it (the settings, the training time and the
measured rates, which the app shows next to the policy). Every phase is a step of
``experiments.steps`` in ``--work`` (training resumes from its last checkpoint), so an interrupted
run goes on where it stopped.

    .venv/bin/python -m experiments.ship [--data FILE] [--iters 20000] [--checkpoint last] [--work runs/ship]
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any, NamedTuple

from data.region import REGIONS
from experiments.steps import Steps
from policy.evaluate import evaluate
from policy.policy import load as load_policy
from policy.recipe import SHIPPED_CHECKPOINT, SHIPPED_RECIPE
from policy.train import TrainConfig, train_to

ASSETS = Path(__file__).resolve().parent.parent / "policy" / "assets"
SHIPPED = ASSETS / "default.pt"
TRAIN = SHIPPED_RECIPE
CHECKPOINT = SHIPPED_CHECKPOINT
EVALS = {  # name -> (targets, region, verified candidates)
    "r_val": (1000, "all", 1),
    "band": (200, "train", 1),
    "r_val_verify": (200, "all", 32),
}


def _train(data: str, iters: int, run: Path) -> dict[str, Any]:
    cfg = TrainConfig(model=TRAIN["model"], patch=int(TRAIN["patch"]), lr=float(TRAIN["lr"]), iters=iters,
                      seed=int(TRAIN["seed"]))
    st = train_to(data, cfg, run).state
    return {"step": st.step, "best_val": st.best_val, "best_step": st.best_step, "wall_s": round(st.wall_s, 1)}


def _measure(policy: Path, n: int, where: str, verify: int) -> dict[str, Any]:
    s = evaluate(load_policy(policy), n, 0, region=REGIONS[where], verify_n=verify)
    return {"n": s["n"], "success_rate": s["success_rate"], "ci95": s["ci95"], "region": where,
            "verify": s.get("verify", 1), "steps": s["steps"], "seed": s["seed"]}


class Exported(NamedTuple):
    path: Path
    step: int
    val: float
    """These weights' own validation MSE (what the page shows as the policy's validation score)."""


def export(run: Path, checkpoint: str, work: Path) -> Exported:
    """The training run's ``best`` or ``last`` weights as a policy-only file in ``work``, named by
    its step (``last_12000.pt``): the optimiser state of ``last.pt`` is dropped (a third of its size)
    and an earlier export of other weights is never reused."""
    train_log = json.loads((run / "log.json").read_text())
    step = int(train_log["best_step"] if checkpoint == "best" else train_log["step"])
    val = float(next(h["val"] for h in train_log["history"] if h["step"] == step))
    out = work / f"{checkpoint}_{step}.pt"
    if not out.exists():
        pol = load_policy(run / f"{checkpoint}.pt")
        # checkpoints written before the trainer recorded meta["val"] carry only the run's best
        pol.meta["val"] = val
        pol.save(out)
    return Exported(out, step, val)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ASSETS.parent.parent / "data" / "assets" / "grown_demos.h5"),
                    help="training dataset (default: the shipped grown dataset, data/assets/grown_demos.h5)")
    ap.add_argument("--iters", default=TRAIN["iters"])
    ap.add_argument("--checkpoint", choices=("best", "last"), default=CHECKPOINT,
                    help="ship the weights with the lowest validation MSE or the last ones (default: %(default)s)")
    ap.add_argument("--work", default="runs/ship", help="training run and evaluations (default runs/ship)")
    ap.add_argument("--out", default=str(SHIPPED), help="where the policy goes (default policy/assets/default.pt)")
    a = ap.parse_args(argv)
    work = Path(a.work)
    run = work / "train"
    steps = Steps(work)
    steps.run(f"train_{a.iters}", _train, a.data, int(a.iters), run)
    train_log = json.loads((run / "log.json").read_text())
    chosen, step, val = export(run, a.checkpoint, work)
    measured = {name: steps.run(f"eval_{name}_{a.checkpoint}_{step}", _measure, chosen, n, where, k)  # named by the
                for name, (n, where, k) in EVALS.items()}  # weights, so a longer run never reuses them
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(chosen, out)
    record = {"recipe": {**TRAIN, "iters": a.iters, "checkpoint": a.checkpoint, "shipped_step": step,
                         "data": Path(a.data).name},
              "training": {**{k: train_log.get(k) for k in ("step", "best_val", "best_step", "wall_s", "n_train_demos",
                                                            "n_valid_demos", "params")},
                           "shipped_val": val},
              "measured": measured}
    out.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(record["measured"]))


if __name__ == "__main__":
    main()
