"""Make the shipped basin policy: replay with measured basins of the shipped policy's own training
data, taught its own tries, measured, written into ``policy/assets``.

``make policy`` runs this (the default policy): ``spiroflow train --model basin`` on ``data/assets/improved_demos.h5``
(every training demo played at the 25 offsets around its target), then the rounds of ``STAGES``
(``experiments.improve``: at fresh targets its best candidates are tried and every try is learnt
into the basins; in the adopting stages the grasps its search finds where its open-loop choice
missed become new demos), then those of ``CLICK_STAGES`` with its draws as a click makes them,
then the README's evaluations (one open-loop sequence over 1000 uniform R_val and 200
training-band targets; the best of 32 verified over 200 R_val). Writes ``policy/assets/basin.pt``
and ``basin.json`` beside it (the recipe, the rounds' costs and the measured rates, which the page
shows beside the policy). Each phase keeps its files in ``--work``, so a killed run goes on. About
2 h 20 min on 2 cores.

    .venv/bin/python -m experiments.ship_basin [--data FILE] [--work runs/ship_basin] [--out basin.pt]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

from experiments import records
from experiments.improve import WHAT as IMPROVE_WHAT
from experiments.improve import ImproveConfig, ImproveError, improve
from experiments.ship import ASSETS, EVALS, IMPROVED_DATA, SHIPPED, measured_copy, weights_tag
from experiments.steps import Steps
from policy.policy import load
from policy.train import TrainConfig, train_to

SHIPPED_BASIN = ASSETS / "basin.pt"
STAGES = (ImproveConfig(rounds=3, targets=400, verify=16, eval_n=0),
          ImproveConfig(rounds=4, targets=800, verify=8, seed=1, eval_n=1000, curve=True),
          ImproveConfig(rounds=4, targets=600, verify=32, seed=2, eval_n=1000, curve=True, adopt=True),
          ImproveConfig(rounds=1, targets=400, verify=32, region="train", seed=3, eval_n=1000, curve=True, adopt=True))
"""The rounds of learning its own tries, stage after stage (each from the last policy of the one
before; each stage's own round targets come from its ``seed``). The first stage tries the 16
best at 400 targets, measured once, below. The second tries only the 8 nearest demos, which is all
that one open-loop choice picks from (``BasinConfig.k``), at twice as many targets for the same
rollouts, and draws the curve (one sequence over R_val seeds 0 and 1 and the band, after each round).
The last two adopt (``experiments.basin_round``), with the flow beside the basins: where the
open-loop choice misses, the best grasp of its other 31 candidates (15 demos, 16 draws of the flow)
becomes a new demo there; the third stage over R_val, the fourth in the training band. The shipped
policy then draws from the flow from rank ``CLICK_FLOW_FROM`` on."""


CLICK_FLOW_FROM = 12
"""The shipped policy's ``BasinConfig.flow_from``: a click tries its 12 best demos, then 20 draws of
the flow. Its searching stages keep 16 (``BasinConfig``'s default). Chosen on the click's success
against N over 1000 R_val targets (docs/grasping.md, "The click"): up to N = 32 the 13th to 16th best
demos grasp fewer new targets than as many more draws."""


CLICK_STAGES: tuple[ImproveConfig, ...] = ()
"""Rounds after ``STAGES`` with the policy as it clicks (its draws of the flow from rank
``CLICK_FLOW_FROM`` on), each stage from the last one's policy and its dataset (the first from the
shipped demos), as ``spiroflow improve --policy P --data D`` goes on from a shipped policy. None
yet: the shipped policy is the last of ``STAGES``."""


def _beside_path(chosen: Path, flow: Path, work: Path, flow_from: int | None = None) -> Path:
    """Where ``chosen`` with ``flow`` beside it is kept in ``work``: named by both files (and
    ``flow_from``), so other rounds or another flow never reuse it."""
    from_tag = "" if flow_from is None else f"-from{flow_from}"
    return work / f"{weights_tag(chosen)}-with-{weights_tag(flow)}{from_tag}.pt"


def _with_flow(chosen: Path, flow: str, work: Path, flow_from: int | None = None) -> Path:
    """``chosen`` with the flow at ``flow`` beside it (``none``: as it is; a policy that has one keeps
    its own), its draws from rank ``flow_from`` on (None: as it is); kept in ``work`` (``_beside_path``)."""
    pol = load(chosen)
    as_it_is = pol.fallback is not None and flow_from in (None, (pol.model_config or {}).get("flow_from"))
    if flow == "none" or as_it_is:
        return chosen
    beside = _beside_path(chosen, Path(flow), work, flow_from)
    if not beside.is_file():
        pol.with_flow(pol.fallback or load(flow), flow_from).save(beside)
    return beside


def flow_beside(basin: Path, flow: Path, work: Path) -> Path:
    """The basin policy at ``basin`` with the flow at ``flow`` beside it, in place of any flow it had
    (``spiroflow improve --flow``); kept in ``work`` (``_beside_path``), where a resumed run finds it.
    ImproveError when either is the wrong kind."""
    pol, draws = load(basin), load(flow)
    if pol.kind != "basin":
        raise ImproveError(f"--flow goes beside a basin policy; {basin} is a {pol.kind} policy")
    if draws.kind != "flow":
        raise ImproveError(f"--flow names a flow policy; {flow} is a {draws.kind} policy")
    beside = _beside_path(basin, flow, work)
    if not beside.is_file():
        work.mkdir(parents=True, exist_ok=True)
        pol.with_flow(draws).save(beside)
    return beside


def _stage(i: int, stage: ImproveConfig, chosen: Path, data: Path, folder: Path, rows: list[dict]) -> tuple[Path, Path]:
    """Stage ``i`` (from 0) of the recipe: ``stage``'s rounds from ``chosen`` on ``data`` in ``folder``,
    its rows added to ``rows``. Returns its last policy and that round's dataset (the inputs where it
    ran no round)."""
    summary = improve(chosen, data, folder, stage)
    if stage.curve:  # its curve is a result: a record, with this command and its inputs
        records.stamp_file(folder / "improve.json", "improve", IMPROVE_WHAT, [chosen, data])
    rows += [{"stage": i + 1, **{k: r[k] for k in ("round", "grasped_targets", "rollouts", "phase_s")},
              "adopted": r["kept"] if stage.adopt else 0, "basin_rollouts": r.get("basin_rollouts", 0)}
             for r in summary["rounds"]]
    if not summary["rounds"]:
        return chosen, data
    last = summary["rounds"][-1]
    return folder / last["policy"], folder / f"round_{last['round']}" / "demos.h5"


def main(argv: list[str] | None = None, stages: tuple[ImproveConfig, ...] = STAGES,
         evals: dict[str, tuple[int, str, int]] = EVALS, click_stages: tuple[ImproveConfig, ...] = CLICK_STAGES) -> None:
    """``make policy`` (``stages``, ``click_stages`` and ``evals``: smaller budgets, for tests)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(IMPROVED_DATA), help="its demos (default data/assets/improved_demos.h5)")
    ap.add_argument("--work", default="runs/ship_basin", help="the basins, the rounds and the evaluations")
    ap.add_argument("--out", default=str(SHIPPED_BASIN), help="where the policy goes (default policy/assets/basin.pt)")
    ap.add_argument("--flow", default=str(SHIPPED), help="the flow beside it, whose draws are a target's candidates "
                    f"past its best demos (16 while it searches, {CLICK_FLOW_FROM} when shipped; default "
                    "policy/assets/default.pt; none: no flow)")
    a = ap.parse_args(argv)
    work = Path(a.work)
    steps = Steps(work)
    chosen = train_to(a.data, TrainConfig(model="basin"), work / "base").out / "last.pt"
    rows: list[dict] = []
    for i, stage in enumerate(stages):
        if stage.adopt:  # its search needs the flow's draws: attach it first
            chosen = _with_flow(chosen, a.flow, work)
        # stage 1 keeps its first folder name; every searching stage starts from the shipped demos
        chosen, _ = _stage(i, stage, chosen, Path(a.data), work / ("improve" if i == 0 else f"improve{i + 1}"), rows)
    chosen = _with_flow(chosen, a.flow, work, CLICK_FLOW_FROM)
    data = Path(a.data)
    for i, stage in enumerate(click_stages, start=len(stages)):  # as it clicks, each from the last one's data
        chosen, data = _stage(i, stage, chosen, data, work / f"improve{i + 1}", rows)
    out = Path(a.out)
    measured = measured_copy(steps, chosen, evals, out)
    record = {"recipe": {"model": "basin", "data": Path(a.data).name, "stages": [asdict(s) for s in stages],
                         "click_stages": [asdict(s) for s in click_stages],
                         "flow": None if a.flow == "none" else Path(a.flow).name,
                         "flow_from": None if a.flow == "none" else CLICK_FLOW_FROM},
              "improve": rows, "trained_on": Path(a.data).name, "measured": measured}
    out.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(measured))


if __name__ == "__main__":
    main()
