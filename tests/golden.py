"""Reference results that every speed-up of the evaluation path must reproduce exactly.

``python -m tests.golden`` runs a seeded evaluation, a small study (every condition of ``friction``
and ``obstacles``) and two expert searches (coverage-style and robust demo-style) and writes every
per-trial result to ``tests/golden_results.json``, with the machine it ran on. The file in the
repository was made by the code before the evaluation speed-ups (commit d2458ba's execution path):
``tests/test_golden.py`` compares today's code with it, value for value.

MuJoCo's results are exact on one CPU but not promised across CPUs (libm may take other code
paths), so the test compares with the file only on the machine kind that made it, and otherwise
against the single-``Env`` reference path computed in the same run.
"""

from __future__ import annotations

import json
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from data.expert import Expert, ExpertConfig
from data.region import TRAINING_BAND, WHOLE
from experiments.conditions import StudyConfig
from experiments.running import run_study
from policy.evaluate import evaluate
from policy.train import TrainConfig, Trainer
from sim import SimConfig

GOLDEN = Path(__file__).with_name("golden_results.json")
GOLDEN_DEMOS = Path(__file__).with_name("golden_demos.h5")
"""The dataset the reference results were made with: the 30 band demos the 8-parameter expert made,
shipped as ``data/assets/default_demos.h5`` until the tightening family replaced them (a later
shipped dataset must not change what these results mean)."""
EVAL = {"n": 40, "seed": 5}
STUDY = StudyConfig(n=3, seed=1, friction_factors=(0.5, 1.0), obstacle_gaps_m=(0.02,), placements=("none", "behind"),
                    cage=True)
STUDIES = ("friction", "obstacles")
EXPERT_TARGETS = {"coverage": ((-0.144, 0.317), (0.21, 0.12)), "robust": ((-0.16, 0.265),)}
EXPERT_CFGS = {
    # tighten=False: the references were made with the 8-parameter family (before it was the default).
    "coverage": ExpertConfig(iterations=2, population=12, elites=3, restarts=1, seed=3, tighten=False),
    "robust": ExpertConfig(iterations=2, population=8, elites=2, restarts=0, robust_m=0.006, stop_when_caged=False,
                           seed=4, tighten=False),
}


def machine() -> dict[str, str]:
    """What the exact numbers depend on: the CPU, MuJoCo and NumPy."""
    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "mujoco": mujoco.__version__, "numpy": np.__version__}


def nearest_policy(work: Path) -> Any:
    """Nearest-demo replay on the golden dataset (deterministic: no training noise)."""
    trainer = Trainer(GOLDEN_DEMOS, TrainConfig(model="nearest"), work / "nearest")
    trainer.run()
    return trainer.policy()


def golden_eval(pol: Any, check_cage: bool = True) -> list[dict]:
    """A seeded evaluation over uniform R_val targets: one record per trial."""
    return evaluate(pol, EVAL["n"], EVAL["seed"], region=WHOLE, check_cage=check_cage)["trials"]


def golden_study(pol: Any, work: Path, expert_file: Path) -> dict[str, list[dict]]:
    """Every condition of the studies in STUDIES at STUDY.n targets, nearest demo as the policy."""
    out = {}
    for name in STUDIES:
        r = run_study(name, pol, pol, work / name, STUDY, expert_file=expert_file, log=lambda _m: None)
        out[name] = r["trials"]
    return out


def golden_expert() -> dict[str, list[dict]]:
    """Expert searches at a few targets: parameters, verdicts, budget and score history."""
    out: dict[str, list[dict]] = {}
    for kind, targets in EXPERT_TARGETS.items():
        ex = Expert(SimConfig(), EXPERT_CFGS[kind])
        rows = []
        for t in targets:
            r = ex.solve(t)
            rows.append({"target": list(r.target), "params": r.params.tolist(), "result": r.result.to_dict(),
                         "rollouts": r.rollouts, "best_scores": list(r.best_scores)})
        out[kind] = rows
    return out


def study_expert_file(work: Path) -> Path:
    """The expert's plans for the study targets (a small search; the same every run)."""
    from experiments.coverage import expert_coverage

    ecfg = ExpertConfig(iterations=1, population=8, elites=2, restarts=0, tighten=False)
    expert_coverage(work / "expert", STUDY.n, STUDY.seed, expert_cfg=ecfg, region=TRAINING_BAND)
    return work / "expert" / "coverage.json"


def compute(work: Path) -> dict[str, Any]:
    pol = nearest_policy(work)
    expert_file = study_expert_file(work)
    return {"eval": golden_eval(pol), "study": golden_study(pol, work, expert_file), "expert": golden_expert(),
            "study_expert": json.loads(expert_file.read_text())["trials"]}


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        results = compute(Path(tmp))
    GOLDEN.write_text(json.dumps({"machine": machine(), **results}, indent=1, default=float) + "\n")
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size // 1024} KiB) on {machine()['cpu']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
