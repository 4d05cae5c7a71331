"""Click latency of a verified grasp: sample N sequences at one target and run them all in simulation.

What the page does between a click on Grasp and the start of the live execution (sampling plus the
batched rollouts and their judgement), for N = 1, 8, 32 and 100, as medians over a few clicks at
different targets of the training band and of R_val. Goal: N = 32 in ≤ 5 s on 2 cores.

    .venv/bin/python -m benchmarks.verify [--policy CKPT|default] [--repeats 5] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from app.cli_args import POLICY_HELP, policy_arg
from data.region import TRAINING_BAND, WHOLE
from policy.policy import load
from policy.verify import verify
from sim.rollout import BatchRunner

NS = (1, 8, 32, 100)
GOAL_S = 5.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=policy_arg, default="default", help=POLICY_HELP)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=30, help="Euler steps (default 30, the paper's)")
    a = ap.parse_args()
    pol = load(a.policy)
    runner = BatchRunner(pol.sim_config, n_threads=a.threads)
    targets = np.vstack([TRAINING_BAND.sample(a.repeats, seed=1, spread=False), WHOLE.sample(a.repeats, seed=1, spread=False)])
    verify(pol, targets[:1], 2, steps=a.steps, runner=runner)  # warm-up: model compile, torch kernels
    print(f"policy {a.policy.name} ({pol.kind}, {pol.num_params():,} parameters), {a.steps} Euler steps, "
          f"{a.threads} rollout threads, {len(targets)} clicks per N (band and R_val targets)\n")
    print("| N | sampling [s] | rollouts + judging [s] | click total [s] | grasping candidates (mean) |")
    print("| --- | --- | --- | --- | --- |")
    for n in NS:
        samp, roll, found = [], [], []
        for i, tgt in enumerate(targets):
            t0 = time.perf_counter()
            s = pol.sample(np.repeat(tgt[None], n, axis=0), steps=a.steps, seed=i)
            t1 = time.perf_counter()
            v = verify(pol, tgt[None], n, runner=runner, samples=s)
            t2 = time.perf_counter()
            samp.append(t1 - t0)
            roll.append(t2 - t1)
            found.append(int(v.grasped[0]))
        total = [x + y for x, y in zip(samp, roll, strict=True)]
        print(f"| {n} | {statistics.median(samp):.2f} | {statistics.median(roll):.2f} | "
              f"**{statistics.median(total):.2f}** | {np.mean(found):.1f} of {n} |")
    print(f"\ngoal: N = 32 in ≤ {GOAL_S:.0f} s (medians; the live execution of the chosen sequence follows in real time)")


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_verify", 'Click latency of a verified grasp: N samples checked in simulation')
