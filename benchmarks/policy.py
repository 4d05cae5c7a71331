"""Policy speed: sampling latency (1 and 100 sequences; 30, 4 and 1 Euler steps; both sizes and patch
variants), achieved GFLOP/s beside a plain matmul in the same run, and training time to the best
validation score.

    .venv/bin/python -m benchmarks.policy [--threads 2] [--train-iters 0]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from data import dataset
from policy.actions import Normalizer
from policy.dit import SIZES, VelocityDiT
from policy.policy import Policy
from policy.train import TrainConfig, Trainer
from sim import SimConfig


def matmul_gflops(n: int = 1024, repeats: int = 5) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        ts.append(time.perf_counter() - t0)
    return 2 * n**3 / statistics.median(ts) / 1e9


def untrained_policy(size: str, patch: int) -> Policy:
    cfg = replace(SIZES[size], patch=patch)
    torch.manual_seed(0)
    net = VelocityDiT(cfg)
    for p in net.parameters():  # non-zero weights so the work is real
        p.data.normal_(0, 0.02)
    norm = Normalizer((0, 0, 1), (15, 15, 4), (-0.25, -0.1), (0.25, 0.35), 15.0)
    return Policy("flow", net, cfg.to_dict(), norm, SimConfig())


def flops_per_step(pol: Policy, batch: int) -> float:
    cond = torch.zeros(batch, 2)
    prep = pol.net.prepare(cond, torch.zeros(1))
    u = torch.zeros(batch, pol.net.cfg.n_steps, pol.net.cfg.channels)
    with FlopCounterMode(display=False) as fc:
        pol.net.velocity_at(u, 0, prep)
    return float(fc.get_total_flops())


def latency(pol: Policy, batch: int, steps: int, repeats: int) -> float:
    targets = np.repeat([[-0.15, 0.25]], batch, axis=0)
    pol.sample(targets, steps=1, seed=0)  # warm-up (one step: allocations and kernels, not the full cost)
    ts = []
    for r in range(repeats):
        t0 = time.perf_counter()
        pol.sample(targets, steps=steps, seed=r)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--train-iters", type=int, default=0, help="also time light training for this many iterations")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    peak = matmul_gflops()
    print(f"plain 1024² fp32 matmul on {a.threads} threads: {peak:.1f} GFLOP/s\n")
    print("| model | params | patch | tokens | sequences | Euler steps | latency [s] | GFLOP/s | share of matmul |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for size, patch in (("paper", 1), ("paper", 4), ("light", 1), ("light", 4), ("light", 8)):
        pol = untrained_policy(size, patch)
        for batch in (1, 100):
            f = flops_per_step(pol, batch)
            for steps in (30, 4, 1):
                # 100 paper-size sequences at 30 steps take minutes on a CPU: time those once.
                lat = latency(pol, batch, steps, a.repeats if batch == 1 or steps < 30 else 1)
                gf = f * steps / lat / 1e9
                print(f"| {size} | {pol.num_params() / 1e6:.2f} M | {patch} | {pol.net.cfg.tokens} | {batch} | {steps} "
                      f"| {lat:.4f} | {gf:.1f} | {gf / peak:.2f} |")
    if a.train_iters:
        print()
        print("| training | iterations | wall [s] | best validation MSE | at step | time to best [s] |")
        print("| --- | --- | --- | --- | --- | --- |")
        for patch in (1, 4):
            with tempfile.TemporaryDirectory() as tmp:
                cfg = TrainConfig(model="light", iters=a.train_iters, patch=patch)
                tr = Trainer(dataset.DEFAULT_DATASET, cfg, tmp)
                st = tr.run()
                per_it = st.wall_s / max(1, st.step)
                print(f"| light, patch {patch} | {st.step} | {st.wall_s:.0f} | {st.best_val:.4f} | {st.best_step} "
                      f"| {per_it * st.best_step:.0f} |")


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_policy", 'Policy speed: sampling latency and training throughput')
