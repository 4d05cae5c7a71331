"""The expert's CEM at a fixed budget: wall time per target, coverage-style and demo-style.

Coverage runs (``spiroflow coverage``) search each uniform R_val target with the default
ExpertConfig (stop at the first caged grasp, one restart); demo generation (``spiroflow demos
generate``) scores every candidate at the target and four neighbours 6 mm away and spends the
whole budget. The last line is a digest of every search's parameters and verdicts, so two
versions of the code can be compared for identical results as well as for speed.

    .venv/bin/python -m benchmarks.expert [--targets 6] [--threads 2]
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import time

import numpy as np

from data.expert import Expert, ExpertConfig
from data.region import TRAINING_BAND, WHOLE
from sim import BatchRunner, SimConfig

MODES = {
    "coverage (R_val targets, stop when caged, 1 restart)": (ExpertConfig(), WHOLE),
    "demos (band targets, robust 6 mm, full budget)": (ExpertConfig(stop_when_caged=False, restarts=0,
                                                                    robust_m=0.006), TRAINING_BAND),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=6, help="targets per mode (default 6)")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    cfg = SimConfig()
    digest = hashlib.sha256()
    print("| mode | targets | grasped | rollouts | wall [s] | s per target | rollouts/s |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, (ecfg, where) in MODES.items():
        expert = Expert(cfg, ecfg, BatchRunner(cfg, n_threads=a.threads))
        walls, rollouts, ok = [], 0, 0
        for i, t in enumerate(where.sample(a.targets, seed=7, spread=False)):
            t0 = time.perf_counter()
            r = expert.solve((float(t[0]), float(t[1])), seed=i)
            walls.append(time.perf_counter() - t0)
            rollouts += r.rollouts
            ok += r.success
            digest.update(np.asarray(r.params).tobytes() + repr(r.result.to_dict()).encode())
        wall = sum(walls)
        print(f"| {name} | {a.targets} | {ok} | {rollouts} | {wall:.1f} | {statistics.median(walls):.1f} (median) "
              f"| {rollouts / wall:.1f} |")
    print(f"\nresults digest: {digest.hexdigest()[:16]}")


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_expert", "The expert's CEM at a fixed budget: wall time per target")
