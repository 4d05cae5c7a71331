"""Evaluation against its physics: ``spiroflow eval`` vs the bare rollouts of the same trials.

Runs ``spiroflow eval --n N`` as a user would (a new process: start, imports, loading, sampling,
controls, rollouts, judging, writing) and then, in this process, only the ``mujoco.rollout`` calls
of the very same trials on the same number of threads. Prints where the wall time goes and the
ratio of the two (goal ≤ 1.3×; ≤ 60 s for 1000 targets with nearest-demo replay on 2 cores).

    .venv/bin/python -m benchmarks.eval [--n 1000] [--seed 0] [--policy CKPT] [--cage]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import mujoco
from mujoco import rollout as mj_rollout

from data.dataset import DEFAULT_DATASET
from data.region import WHOLE
from policy.policy import load
from policy.train import TrainConfig, Trainer
from policy.verify import trials_of
from sim.rollout import CONTROL_SPEC, BatchRunner


def bare_rollouts(inputs: list, n_threads: int) -> float:
    """Wall seconds of only the ``mujoco.rollout`` calls of the trials, on ``n_threads`` threads."""
    datas: dict[tuple[int, int], mujoco.MjData] = {}

    def one(item: tuple) -> None:
        model, init, ctrl = item
        key = (threading.get_ident(), id(model))
        if key not in datas:
            datas[key] = mujoco.MjData(model)
        mj_rollout.rollout(model, datas[key], init[None], ctrl[None], control_spec=CONTROL_SPEC, nstep=len(ctrl))

    t0 = time.perf_counter()
    with ThreadPoolExecutor(n_threads) as pool:
        list(pool.map(one, inputs))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", help="checkpoint (default: nearest-demo replay on the shipped dataset)")
    ap.add_argument("--cage", action="store_true", help="pass --cage to the evaluation (the bare rollouts stay bare)")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        ckpt = a.policy
        if ckpt is None:
            Trainer(DEFAULT_DATASET, TrainConfig(model="nearest"), Path(tmp) / "nearest").run()
            ckpt = str(Path(tmp) / "nearest" / "best.pt")
        argv = [sys.executable, "-m", "app.cli", "eval", "--policy", ckpt, "--n", str(a.n), "--seed", str(a.seed),
                "-o", str(Path(tmp) / "eval"), "--json", *(["--cage"] if a.cage else [])]
        t0 = time.perf_counter()
        p = subprocess.run(argv, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        s = json.loads(p.stdout.strip().splitlines()[-1])

        pol = load(ckpt)
        targets = WHOLE.sample(a.n, seed=a.seed, spread=False)
        samples = pol.sample(targets, seed=a.seed)
        inputs = BatchRunner(pol.sim_config).rollout_inputs(trials_of(pol, targets, samples))
        bare = bare_rollouts(inputs, a.threads)

    t = s["timing"]
    steps = sum(len(c) for _, _, c in inputs)
    outside = wall - t["sample_s"] - t["controls_s"] - t["rollouts_s"]
    print(f"\n## `spiroflow eval --n {a.n}` ({s['policy']}{', --cage' if a.cage else ''}) vs its bare rollouts\n")
    print(f"{a.n} trials, {steps:,} physics steps; {100 * s['success_rate']:.1f} % grasped\n")
    print("| phase | wall [s] | share |")
    print("| --- | --- | --- |")
    rows = [("process start, imports, loading the policy, writing eval.json/png", outside),
            ("sampling the policy", t["sample_s"]), ("building the controls (I(Û1) at every step)", t["controls_s"]),
            ("rollouts + judging + caging on the worker threads", t["rollouts_s"])]
    for name, v in rows:
        print(f"| {name} | {v:.2f} | {100 * v / wall:.0f} % |")
    print(f"| **total, `spiroflow eval`** | **{wall:.2f}** | 100 % |")
    busy = {k[len('thread_'):]: v for k, v in t.items() if k.startswith("thread_")}
    print(f"\nWorker threads ({t['threads']}), busy seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in busy.items()))
    print(f"\n| measurement | wall [s] | ratio |\n| --- | --- | --- |\n| bare `mujoco.rollout` of the same trials, "
          f"{a.threads} threads | {bare:.2f} | 1.00× |\n| `spiroflow eval` | {wall:.2f} | **{wall / bare:.2f}×** |")
    print(f"\nGoals: ≤ 1.3× the bare rollouts; ≤ 60 s for 1000 nearest-demo targets on 2 cores. "
          f"Steps/s in the bare run: {steps / bare:,.0f}.")


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_eval", 'spiroflow eval against the bare rollouts of the same trials')
