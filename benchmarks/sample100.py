"""The page's *Sample 100*: sample 100 sequences at one target and run them all in batch.

Times exactly what the Grasp tab does (``AppState.sample`` then ``AppState.execute`` without the
caging test) with the live simulation running at real time beside it, at three targets, and the
bare ``mujoco.rollout`` calls of the same 100 trials for the ratio. Goal: ≤ 5 s on 2 cores.

    .venv/bin/python -m benchmarks.sample100 [--policy CKPT] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from app.state import AppState
from benchmarks.eval import bare_rollouts
from data.dataset import DEFAULT_DATASET
from policy.policy import load
from policy.train import TrainConfig, Trainer
from policy.verify import trials_of
from sim.rollout import BatchRunner

TARGETS = ((-0.16, 0.265), (0.12, 0.28), (-0.2, 0.15))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", help="checkpoint (default: a light patch-4 flow policy trained here for 300 steps)")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = a.policy
        if ckpt is None:
            cfg = TrainConfig(model="light", patch=4, iters=300, lr=1e-3, val_every=300)
            Trainer(DEFAULT_DATASET, cfg, Path(tmp) / "light").run()
            ckpt = str(Path(tmp) / "light" / "best.pt")
        state = AppState(None, Path(tmp) / "app")
        state.policies.load_policy(Path(ckpt))
        state.sim.start()
        try:
            print("| target | sampling [s] | 100 rollouts [s] | total [s] | bare rollouts [s] | grasped |")
            print("| --- | --- | --- | --- | --- | --- |")
            totals = []
            for target in TARGETS:
                ts, te = [], []
                for rep in range(a.repeats):
                    t0 = time.perf_counter()
                    o, s = state.policies.sample(list(target), 100, 30, rep)
                    t1 = time.perf_counter()
                    results = state.policies.execute(o, s, check_cage=False)
                    te.append(time.perf_counter() - t1)
                    ts.append(t1 - t0)
                pol = load(ckpt)
                inputs = BatchRunner(pol.sim_config).rollout_inputs(trials_of(pol, np.tile(o, (100, 1)), s))
                bare = bare_rollouts(inputs, 2)
                med_s, med_e = statistics.median(ts), statistics.median(te)
                totals.append(med_s + med_e)
                print(f"| ({target[0]:.3f}, {target[1]:.3f}) | {med_s:.2f} | {med_e:.2f} | **{med_s + med_e:.2f}** "
                      f"| {bare:.2f} | {sum(r.enclosed for r in results)}/100 |")
            print(f"\nmedian of {a.repeats} per target, live simulation running (real-time factor "
                  f"{state.sim.rtf:.2f}). Goal: ≤ 5 s; worst target here {max(totals):.2f} s.")
        finally:
            state.sim.stop()


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_sample100", "The page's Sample 100: sample 100 sequences at one target and run them in batch")
