"""The basin of the expert's plans against the goals of "Grasps that adapt".

Runs ``spiroflow basin`` (K plans spread over the band, each played unchanged under every
perturbation) and prints the share enclosed per perturbation beside its goal: ≥ 90 % within
±20 mm, ≥ 70 % for 20/40/60 mm cylinders and each prism, ≥ 80 % at 0.5·T and 2·T, ≥ 90 % at 1.5·T,
≥ 90 % under 0.3 N of hand noise and ≥ 70 % under 1 N.

    .venv/bin/python -m benchmarks.basin [--plans COVERAGE.json] [--n-plans 10] [-o runs/basin]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
from tqdm import tqdm

from data.schedule_family import N_PARAMS, TIGHTEN_PARAMS, with_tightening
from experiments.basin import PERTURBATIONS, BasinConfig, basin, load_plans, write
from experiments.plans import SHIPPED_EXPERT_PLANS

GOALS = {"shift_10mm": None, "shift_20mm": 0.90, "size_20mm": 0.70, "size_40mm": 0.70, "size_60mm": 0.70,
         "triangle": 0.70, "square": 0.70, "hexagon": 0.70, "star": 0.70, "time_0.5": 0.80, "time_0.8": None,
         "time_1.5": 0.90, "time_2": 0.80, "force_noise_0.3N": 0.90, "force_noise_1N": 0.70}
"""The issue's goal per perturbation (share enclosed, mean over plans); None: reported only."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", default=str(SHIPPED_EXPERT_PLANS))
    ap.add_argument("--n-plans", type=int, default=10)
    ap.add_argument("--tighten", action="store_true",
                    help="append the default tightening (wrapping tendon to F_max over 0.6 s) to 8-parameter plans")
    ap.add_argument("-o", "--output", default="runs/basin")
    a = ap.parse_args()
    assert tuple(GOALS) == PERTURBATIONS, "a goal per perturbation"
    with tqdm(desc="basin", unit="rollout") as bar:
        plans, cfg = load_plans(a.plans)
        if a.tighten:
            plans = [replace(p, params=tuple(with_tightening(np.array(p.params), N_PARAMS + TIGHTEN_PARAMS)[0]))
                     for p in plans]
        r = basin(plans, cfg, bcfg=BasinConfig(n_plans=a.n_plans), progress=bar.update)
    write(r, a.output)
    print(f"\n## Basin of {len(r['plans'])} expert plans ({a.plans}; {r['rollouts']} rollouts, {r['wall_s']:.0f} s)\n")
    print("| perturbation | enclosed | 95 % CI (plans as n) | goal | met |\n| --- | --- | --- | --- | --- |")
    for row in r["table"]:
        p, goal = row["perturbation"], GOALS[row["perturbation"]]
        share = "–" if row["share"] is None else f"{100 * row['share']:.1f} %"
        ci = "–" if row["share"] is None else f"{100 * row['ci95'][0]:.0f}–{100 * row['ci95'][1]:.0f} %"
        met = "" if goal is None or row["share"] is None else ("yes" if row["share"] >= goal else "no")
        print(f"| {p} | {share} | {ci} | {'' if goal is None else f'≥ {100 * goal:.0f} %'} | {met} |")


if __name__ == "__main__":
    main()
