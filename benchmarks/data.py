"""Demonstration pipeline speed: curve fit + resample, dataset save/append/read, expert time per demo.

Prints Markdown tables (medians over repeats).

    .venv/bin/python -m benchmarks.data [--recordings 1000] [--demos 100] [--expert-targets 4]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from data import dataset
from data.curves import fit, sample
from data.demo import record_demo
from data.expert import Expert, ExpertConfig, SolutionLibrary
from data.region import TRAINING_BAND
from sim import BatchRunner, RampSchedule, SimConfig


def recordings(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """n jittered recordings (t, forces, T): random ramp schedules sampled at 30–500 Hz with noise."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        sched = RampSchedule.of(np.column_stack([rng.uniform(0.3, 1.2, 3), rng.uniform(0, 15, (3, 2))]))
        rate = rng.uniform(30, 500)
        t = np.sort(rng.uniform(0, sched.duration, int(rate * sched.duration)))
        f = np.clip(sched(t) + rng.normal(0, 0.05, (len(t), 2)), 0, 15)
        out.append((t, f, sched.duration))
    return out


def bench_curves(n: int) -> list[str]:
    recs = recordings(n, 0)
    samples = sum(len(t) for t, _, _ in recs)
    t0 = time.perf_counter()
    fitted = [fit(t, f, T) for t, f, T in recs]
    t_fit = time.perf_counter() - t0
    t0 = time.perf_counter()
    for c, (_, _, T) in zip(fitted, recs, strict=True):
        sample(c, T)
    t_sample = time.perf_counter() - t0
    return [
        f"| {n} recordings ({samples / n:.0f} samples each on average) | total [s] | per recording [ms] |",
        "| --- | --- | --- |",
        f"| fit I (least-squares cubic spline) | {t_fit:.3f} | {1e3 * t_fit / n:.3f} |",
        f"| resample I^-1 (80 steps) | {t_sample:.3f} | {1e3 * t_sample / n:.3f} |",
        f"| fit + resample | {t_fit + t_sample:.3f} | {1e3 * (t_fit + t_sample) / n:.3f} |",
    ]


def bench_dataset(n: int, repeats: int = 5) -> list[str]:
    sched = RampSchedule.of([(1.0, 3.0, 1.0), (1.0, 1.0, 6.0), (0.5, 1.0, 6.0)])
    demo, _ = record_demo(sched, sched.duration, (-0.144, 0.317))
    demos = [demo] * n
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "bench.h5"
        create, append, read = [], [], []
        for _ in range(repeats):
            p.unlink(missing_ok=True)
            t0 = time.perf_counter()
            dataset.create(p, SimConfig(), demos)
            create.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            dataset.append(p, [demo])
            append.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            dataset.read(p)
            read.append(time.perf_counter() - t0)
        size = p.stat().st_size
    med = statistics.median
    return [
        f"| {n}-demo file ({demo.num_samples} samples × {demo.states.shape[1]} state values each, {size / 1e6:.1f} MB) "
        f"| median [s] ({repeats} repeats) |",
        "| --- | --- |",
        f"| write all {n} demos (new file, fsync, rename) | {med(create):.3f} |",
        f"| append 1 demo (copy {n} + 1 into a new file, rename) | {med(append):.3f} |",
        f"| read + validate every field | {med(read):.3f} |",
    ]


def bench_expert(k: int, threads: int) -> list[str]:
    cfg = SimConfig()
    expert = Expert(cfg, ExpertConfig(stop_when_caged=False), BatchRunner(cfg, n_threads=threads))
    lib = SolutionLibrary()
    rows, walls, rates = [], [], []
    for i, tgt in enumerate(TRAINING_BAND.sample(k, seed=0)):
        target = (float(tgt[0]), float(tgt[1]))
        t0 = time.perf_counter()
        res = expert.solve(target, warm=lib.nearest(target), seed=i)
        wall = time.perf_counter() - t0
        if res.success:
            lib.add(target, res.params)
        walls.append(wall)
        rates.append(res.rollouts / wall)
        rows.append(f"| ({target[0]:.3f}, {target[1]:.3f}) | {res.success} | {res.result.caged} | {res.rollouts} "
                    f"| {wall:.1f} | {res.rollouts / wall:.1f} |")
    return [
        f"| expert, {threads} threads, target | grasped | caged | rollouts | wall [s] | rollouts/s |",
        "| --- | --- | --- | --- | --- | --- |",
        *rows,
        f"| **median per demo** | | | | **{statistics.median(walls):.1f}** | {statistics.median(rates):.1f} |",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=1000)
    ap.add_argument("--demos", type=int, default=100)
    ap.add_argument("--expert-targets", type=int, default=4, help="training-region targets for the expert timing")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    for table in (bench_curves(a.recordings), bench_dataset(a.demos), bench_expert(a.expert_targets, a.threads)):
        print("\n".join(table))
        print()


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_data", "The demonstration pipeline's speed: fit and resample, dataset save, append and read, the expert per demo")
