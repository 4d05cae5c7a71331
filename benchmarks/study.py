"""One robustness study as a user runs it, and where its wall time goes.

Runs ``spiroflow study NAME --policy CKPT`` at its default size (200 training-region targets) in a
new process and prints the phases from the study's own timing: process start and imports, the
expert's plans, sampling the policy and nearest demo, building the trials (controls, obstacle
checks), the rollouts on the worker threads (with their busy seconds per phase), the figure and
the rest (writing, reporting). Goal: every study ≤ 5 minutes on 2 cores.

    .venv/bin/python -m benchmarks.study NAME --policy CKPT [--n 200] [--cage]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name", choices=("size", "shape", "timescale", "friction", "obstacles"))
    ap.add_argument("--policy", required=True)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--cage", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        argv = [sys.executable, "-m", "app.cli", "study", a.name, "--policy", a.policy, "--n", str(a.n),
                "-o", str(Path(tmp) / a.name), "--json", *(["--cage"] if a.cage else [])]
        t0 = time.perf_counter()
        subprocess.run(argv, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        r = json.loads((Path(tmp) / a.name / "study.json").read_text())
    t = r["timing"]
    phases = [("expert plans (load the shipped file, or search)", t["expert_plans_s"]),
              ("sampling the policy and the nearest demo", t["sampling_s"]),
              ("building the trials (controls, obstacle checks)", t["trials_s"]),
              ("rollouts + judging + caging on the worker threads", t["rollouts_s"]),
              ("the figure", t["figure_s"])]
    inside = sum(v for _, v in phases)
    print(f"\n## `spiroflow study {a.name}` ({r['rollouts']} rollouts, {a.n} targets{', --cage' if a.cage else ''})\n")
    print("| phase | wall [s] | share |\n| --- | --- | --- |")
    print(f"| process start, imports, loading, writing study.json/md | {wall - inside:.1f} | "
          f"{100 * (wall - inside) / wall:.0f} % |")
    for name, v in phases:
        print(f"| {name} | {v:.1f} | {100 * v / wall:.0f} % |")
    print(f"| **total** | **{wall:.1f}** ({wall / 60:.1f} min) | 100 % |")
    busy = ", ".join(f"{k[len('thread_'):]} {v:.1f}" for k, v in t.items() if k.startswith("thread_"))
    print(f"\nWorker threads' busy seconds: {busy}. Goal: ≤ 5 min.")


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_study", 'One robustness study as a user runs it, and where its wall time goes')
