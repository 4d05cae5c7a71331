"""Make the shipped basin policy: replay with measured basins of the shipped policy's own training
data, taught its own tries, measured, written into ``policy/assets``.

``make basin-policy`` runs this: ``spiroflow train --model basin`` on ``data/assets/improved_demos.h5``
(every training demo played at the 25 offsets around its target), then the rounds of ``ROUNDS``
(``experiments.improve``: at fresh targets its 16 best candidates are tried and every try is learnt
into the basins), then the README's evaluations (one open-loop sequence over 1000 uniform R_val and
200 training-band targets; the best of 32 verified over 200 R_val). Writes ``policy/assets/basin.pt``
and ``basin.json`` beside it (the recipe, the rounds' costs and the measured rates, which the page
shows beside the policy). Each phase keeps its files in ``--work``, so a killed run goes on. About
45 min on 2 cores.

    .venv/bin/python -m experiments.ship_basin [--data FILE] [--work runs/ship_basin] [--out basin.pt]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

from experiments.improve import ImproveConfig, improve
from experiments.ship import ASSETS, EVALS, IMPROVED_DATA, measured_copy
from experiments.steps import Steps
from policy.train import TrainConfig, train_to

SHIPPED_BASIN = ASSETS / "basin.pt"
ROUNDS = ImproveConfig(rounds=3, targets=400, verify=16, eval_n=0)
"""The rounds of learning its own tries (``eval_n`` 0: the result is measured once, below)."""


def main(argv: list[str] | None = None, rounds: ImproveConfig = ROUNDS,
         evals: dict[str, tuple[int, str, int]] = EVALS) -> None:
    """``make basin-policy`` (``rounds`` and ``evals``: smaller budgets, for tests)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(IMPROVED_DATA), help="its demos (default data/assets/improved_demos.h5)")
    ap.add_argument("--work", default="runs/ship_basin", help="the basins, the rounds and the evaluations")
    ap.add_argument("--out", default=str(SHIPPED_BASIN), help="where the policy goes (default policy/assets/basin.pt)")
    a = ap.parse_args(argv)
    work = Path(a.work)
    steps = Steps(work)
    base = train_to(a.data, TrainConfig(model="basin"), work / "base").out / "last.pt"
    summary = improve(base, a.data, work / "improve", rounds)
    chosen = work / "improve" / summary["rounds"][-1]["policy"] if summary["rounds"] else base
    out = Path(a.out)
    measured = measured_copy(steps, chosen, evals, out)
    record = {"recipe": {"model": "basin", "data": Path(a.data).name, "rounds": asdict(rounds)},
              "improve": [{k: r[k] for k in ("round", "grasped_targets", "rollouts", "phase_s")} for r in summary["rounds"]],
              "trained_on": Path(a.data).name, "measured": measured}
    out.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(measured))


if __name__ == "__main__":
    main()
