"""Make the shipped default policy: train on the app's dataset, let it learn from its own grasps,
measure it, write it into ``policy/assets``.

``make flow-policy`` runs this. It trains the light DiT with the budget below, exports the chosen
checkpoint (the last one by default; see ``CHECKPOINT``), runs the rounds of ``SHIPPED_IMPROVE``
from it (``experiments.improve``: the best verified of 32 candidates at fresh targets, fine-tuned
on), evaluates the result the way the README reports it (one open-loop sample over 1000 uniform
R_val targets and 200 training-band targets; the best of 32 verified over 200 R_val targets), and
writes ``policy/assets/default.pt`` with ``default.json`` beside it (the settings, the training and
round costs, the name of the data it was trained on and the measured rates, which the app shows next
to the policy), and the last round's dataset as ``data/assets/improved_demos.h5``. Every phase is a step
of ``experiments.steps`` in ``--work`` (training and the rounds resume from their own files), so an
interrupted run goes on where it stopped. ``--base CKPT`` starts the rounds from weights trained
before (their ``.json`` beside them, if any, gives the training record) instead of training.

    .venv/bin/python -m experiments.ship [--data FILE] [--iters 20000] [--checkpoint last]
        [--rounds N] [--base CKPT] [--work runs/ship] [--out default.pt] [--data-out improved_demos.h5]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, NamedTuple

from data.region import REGIONS
from experiments.improve import ImproveConfig, improve
from experiments.steps import Steps
from policy.evaluate import evaluate
from policy.policy import load as load_policy
from policy.recipe import SHIPPED_CHECKPOINT, SHIPPED_IMPROVE, SHIPPED_RECIPE
from policy.train import TrainConfig, train_to

ASSETS = Path(__file__).resolve().parent.parent / "policy" / "assets"
SHIPPED = ASSETS / "default.pt"
IMPROVED_DATA = ASSETS.parent.parent / "data" / "assets" / "improved_demos.h5"
"""The shipped weights' training data when rounds made it (the grown demos and the policy's own)."""
TRAIN = SHIPPED_RECIPE
CHECKPOINT = SHIPPED_CHECKPOINT
IMPROVE = ImproveConfig(rounds=1, targets=int(SHIPPED_IMPROVE["targets"]),  # how many: --rounds
                        verify=int(SHIPPED_IMPROVE["verify"]), keep=int(SHIPPED_IMPROVE["keep"]),
                        iters=int(SHIPPED_IMPROVE["iters"]), lr=float(SHIPPED_IMPROVE["lr"]),
                        seed=int(SHIPPED_IMPROVE["seed"]), eval_n=0)
"""One round after training (``eval_n`` = 0: the shipped weights are measured once, below)."""
ROUNDS = int(SHIPPED_IMPROVE["rounds"])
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


def measured_copy(steps: Steps, chosen: Path, evals: dict[str, tuple[int, str, int]], out: Path) -> dict[str, Any]:
    """Measure ``chosen`` as ``evals`` name (each a resumable step), copy it to ``out``; the rates."""
    # each measurement is named by the weights it measures, so other weights never reuse it
    tag = weights_tag(chosen)
    measured = {name: steps.run(f"eval_{name}_{tag}", _measure, chosen, n, where, k)
                for name, (n, where, k) in evals.items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(chosen, out)
    return measured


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


def weights_tag(weights: Path) -> str:
    """``weights``' name with the start of its SHA-256: what the folders and steps made from it are named by."""
    return f"{weights.stem}_{hashlib.sha256(weights.read_bytes()).hexdigest()[:8]}"


class Improved(NamedTuple):
    weights: Path
    data: Path | None
    """The dataset the last round trained on (the start's demos and the grasps the rounds kept)."""
    record: dict[str, Any] | None


def _improved(base: Path, data: str, rounds: int, work: Path, cfg: ImproveConfig) -> Improved:
    """The weights after ``rounds`` rounds from ``base`` (``base`` itself for 0), their training
    data and what the rounds cost.

    The rounds' folder is named by the base weights' content, so other weights never resume them."""
    if rounds == 0:
        return Improved(base, None, None)
    tag = weights_tag(base)
    s = improve(base, data, work / f"improve_{tag}", replace(cfg, rounds=rounds), log=print)
    out = work / f"{tag}_improved_{rounds}.pt"
    if not out.exists():  # policy-only: the optimiser state of last.pt is dropped
        load_policy(work / f"improve_{tag}" / s["rounds"][-1]["policy"]).save(out)
    rows = [{k: r[k] for k in ("round", "grasped_targets", "kept", "demos", "rollouts", "phase_s")} for r in s["rounds"]]
    return Improved(out, work / f"improve_{tag}" / f"round_{rounds - 1}" / "demos.h5",
                    {"config": {**asdict(cfg), "rounds": rounds}, "start": base.name, "rounds": rows})


def _ship_data(improved: Path | None, data_out: Path, base_data: str) -> str:
    """The name of the dataset the shipped weights were trained on, copied to ``data_out`` when the
    rounds made it (else ``base_data``, the base's): a fine-tune from the page replays it beside the
    working dataset, so the policy keeps what it learnt (``experiments.plans.own_dataset``)."""
    if improved is None:  # the base ships as it is
        return base_data
    data_out.parent.mkdir(parents=True, exist_ok=True)
    tmp = data_out.with_name(data_out.name + ".partial")
    shutil.copyfile(improved, tmp)
    tmp.replace(data_out)  # a kill leaves the old file or the new one
    return data_out.name


def _prior(base: Path) -> dict[str, Any]:
    """The record beside weights trained before (``<name>.json``), if any."""
    side = base.with_suffix(".json")
    return json.loads(side.read_text()) if side.is_file() else {}


def _base(a: argparse.Namespace, work: Path, steps: Steps) -> tuple[Path, dict[str, Any], dict[str, Any]]:
    """The trained weights the rounds start from, the recipe's training part and its training record."""
    recipe = {**TRAIN, "iters": a.iters, "checkpoint": a.checkpoint, "data": Path(a.data).name}
    if a.base:  # trained before: its own record says how
        base = Path(a.base)
        prior = _prior(base)
        return base, {**recipe, **prior.get("recipe", {}), "base": base.name}, prior.get("training", {})
    run = work / "train"
    steps.run(f"train_{a.iters}", _train, a.data, int(a.iters), run)
    train_log = json.loads((run / "log.json").read_text())
    chosen, step, val = export(run, a.checkpoint, work)
    training = {**{k: train_log.get(k) for k in ("step", "best_val", "best_step", "wall_s", "n_train_demos",
                                                 "n_valid_demos", "params")}, "shipped_val": val}
    return chosen, {**recipe, "shipped_step": step}, training


def main(argv: list[str] | None = None, improve_cfg: ImproveConfig = IMPROVE,
         evals: dict[str, tuple[int, str, int]] = EVALS) -> None:
    """``make flow-policy`` (``improve_cfg`` and ``evals``: smaller budgets, for tests)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ASSETS.parent.parent / "data" / "assets" / "grown_demos.h5"),
                    help="training dataset (default: the shipped grown dataset, data/assets/grown_demos.h5)")
    ap.add_argument("--iters", default=TRAIN["iters"])
    ap.add_argument("--checkpoint", choices=("best", "last"), default=CHECKPOINT,
                    help="ship the weights with the lowest validation MSE or the last ones (default: %(default)s)")
    ap.add_argument("--rounds", type=int, default=ROUNDS,
                    help="rounds of learning from its own grasps after training (default %(default)s; 0: none)")
    ap.add_argument("--base", help="start the rounds from these trained weights instead of training")
    ap.add_argument("--work", default="runs/ship", help="training run, rounds and evaluations (default runs/ship)")
    ap.add_argument("--out", default=str(SHIPPED), help="where the policy goes (default policy/assets/default.pt)")
    ap.add_argument("--data-out", default=str(IMPROVED_DATA),
                    help="where the rounds' dataset goes, the one the shipped weights were trained on "
                         "(default data/assets/improved_demos.h5)")
    a = ap.parse_args(argv)
    if a.rounds < 0:
        ap.error("--rounds must be 0 or more")
    work = Path(a.work)
    steps = Steps(work)
    base, recipe, training = _base(a, work, steps)
    chosen, improved_data, rounds = _improved(base, a.data, a.rounds, work, improve_cfg)
    out = Path(a.out)
    measured = measured_copy(steps, chosen, evals, out)
    # weights trained here have no record beside them: their data is the recipe's
    trained_on = _ship_data(improved_data, Path(a.data_out), str(_prior(base).get("trained_on") or recipe["data"]))
    record = {"recipe": recipe, "training": training, "improve": rounds, "trained_on": trained_on,
              "measured": measured}
    out.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(record["measured"]))


if __name__ == "__main__":
    main()
