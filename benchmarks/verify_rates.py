"""Success against the number of verified candidates N, from one draw of 100 candidates per target.

For each seeded target (the same 1000 uniform R_val and 200 training-band targets as ``spiroflow
eval``) the policy samples 100 sequences and all of them are run in one batch. The best of the first
N grasps exactly when any of the first N enclosed the object (the choice ranks enclosed first), so
one run gives the rate for every N ≤ 100 (or ``--max-n``): the first N of 100 i.i.d. samples are a draw of N. The
single-sample column is therefore a second draw of the paper's protocol, beside ``spiroflow eval``'s.

Work is kept per slice of targets in ``--out``: run it again after an interruption and it goes on.
Prints a table, writes ``verify_rates.json`` and a figure of success against N.

    .venv/bin/python -m benchmarks.verify_rates [--policy default] [--n-rval 1000] [--n-band 200] [--max-n 100]
        [--top-up-from 32]   # reuse a finished --max-n 32 run: 68 more candidates per target, not 100
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from app.cli_args import policy_arg
from data.region import TRAINING_BAND, WHOLE, Region
from policy.evaluate import rate
from policy.policy import Policy, load
from policy.verify import verify
from sim.limits import MAX_VERIFY
from sim.rollout import BatchRunner

NS = (1, 2, 4, 8, 16, 32, 64, 100)
LABELS = {"all": "uniform R_val targets", "train": "training-band targets"}
SLICE = 20
"""Targets per saved slice: 2000 rollouts, about 1.5 min on 2 cores."""


TOP_UP_SEED = 70_001
"""Offset of a top-up draw's slice seeds, so its candidates are independent of the first draw's."""


def enclosed_matrix(pol: Policy, region: Region, n: int, seed: int, steps: int, out: Path, runner: BatchRunner,
                    max_n: int = MAX_VERIFY, top_up_from: int = 0) -> np.ndarray:
    """(n, max_n) bool: which of each target's candidates enclosed the object; slices cached in ``out``
    (a draw of fewer than 100 candidates is cached under its own name: it is not a prefix of the 100).

    With ``top_up_from`` = K < max_n the first K columns are the cached draw of K and the other
    max_n − K come from a second, independently seeded draw: the union of two i.i.d. draws is a
    draw of max_n, so a finished N ≤ K run is extended instead of repeated. The second draw is run
    only at the targets none of the first K grasped: elsewhere the best of any N ≥ K grasps already,
    so those rows' extra columns are left False and only the first K columns count candidates."""
    if top_up_from:
        first = enclosed_matrix(pol, region, n, seed, steps, out, runner, top_up_from)  # (n, K)
        rest = _draw(pol, region, n, seed, steps, out, runner, max_n - top_up_from,
                     f"_of{top_up_from}+{max_n - top_up_from}", TOP_UP_SEED, need=np.asarray(~first.any(axis=1)))
        return np.concatenate([first, rest], axis=1)
    return _draw(pol, region, n, seed, steps, out, runner, max_n, "" if max_n == MAX_VERIFY else f"_of{max_n}", 0)


def _draw(pol: Policy, region: Region, n: int, seed: int, steps: int, out: Path, runner: BatchRunner,
          n_cand: int, tag: str, seed_offset: int, need: np.ndarray | None = None) -> np.ndarray:
    """(n, n_cand) bool of one seeded draw, run and cached slice by slice under ``tag``; with ``need``
    (n,) bool only those targets are run (the other rows stay False)."""
    targets = region.sample(n, seed=seed, spread=False)
    need = np.ones(n, dtype=bool) if need is None else need
    parts = []
    t0 = time.perf_counter()
    for k, i0 in enumerate(range(0, n, SLICE)):
        f = out / f"{region.name}_{seed}{tag}_{k:03d}.npy"
        if not f.exists():
            chunk = targets[i0 : i0 + SLICE]  # (≤ SLICE, 2)
            rows = np.flatnonzero(need[i0 : i0 + SLICE])
            hits = np.zeros((len(chunk), n_cand), dtype=bool)
            if len(rows):
                v = verify(pol, chunk[rows], n_cand, steps=steps,
                           seed=seed * 100_003 + seed_offset + k, runner=runner)
                hits[rows] = [[r.enclosed for r in g] for g in v.candidates]
            np.save(f.with_suffix(".tmp.npy"), hits)
            f.with_suffix(".tmp.npy").replace(f)
            done = min(i0 + SLICE, n)
            print(f"  {region.name}: {done}/{n} targets ({time.perf_counter() - t0:.0f} s this run)", flush=True)
        parts.append(np.load(f))
    return np.concatenate(parts)[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=policy_arg, default="default", help="checkpoint or default (the shipped policy)")
    ap.add_argument("--n-rval", type=int, default=1000)
    ap.add_argument("--n-band", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=30, help="Euler steps (default 30, the paper's)")
    ap.add_argument("--max-n", type=int, default=MAX_VERIFY, choices=[k for k in NS if k >= 8],
                    help=f"candidates drawn per target; the table stops there (default {MAX_VERIFY}; 32 costs a third)")
    ap.add_argument("--top-up-from", type=int, default=0, choices=[0, 8, 16, 32, 64],
                    help="extend the cached draw of this many candidates to --max-n with a second, independent draw")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="runs/verify_rates")
    ap.add_argument("--figure", default="docs/img/verify_rates.png")
    a = ap.parse_args()
    if a.top_up_from and a.top_up_from >= a.max_n:
        ap.error(f"--top-up-from {a.top_up_from} must be below --max-n {a.max_n}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    ns = tuple(k for k in NS if k <= a.max_n)
    pol = load(a.policy)
    runner = BatchRunner(pol.sim_config, n_threads=a.threads)
    table: dict[str, dict[str, dict]] = {}
    for region, n in ((WHOLE, a.n_rval), (TRAINING_BAND, a.n_band)):
        if n <= 0:
            continue
        hits = enclosed_matrix(pol, region, n, a.seed, a.steps, out, runner, a.max_n, a.top_up_from)  # (n, max_n)
        table[region.name] = {str(k): rate(np.asarray(hits[:, :k].any(axis=1))) for k in ns}
        table[region.name]["candidates"] = rate(hits[:, : a.top_up_from or a.max_n].ravel())
    print(f"\npolicy {a.policy.name}, {a.steps} Euler steps, seed {a.seed}; success of the best of the first N of {a.max_n} "
          "candidates (95 % Wilson interval)\n")
    print("| N | " + " | ".join(f"{LABELS.get(name, name)} (n = {v['1']['n']})" for name, v in table.items()) + " |")
    print("| --- |" + " --- |" * len(table))
    for k in ns:
        cells = [f"{100 * v[str(k)]['success_rate']:.1f} % ({100 * v[str(k)]['ci95'][0]:.1f}–"
                 f"{100 * v[str(k)]['ci95'][1]:.1f})" for v in table.values()]
        print(f"| {k} | " + " | ".join(cells) + " |")
    print("| one candidate (all) | " + " | ".join(f"{100 * v['candidates']['success_rate']:.1f} %"
                                              for v in table.values()) + " |")
    (out / "verify_rates.json").write_text(json.dumps({"policy": str(a.policy), "steps": a.steps, "seed": a.seed,
                                                       "max_n": a.max_n, "top_up_from": a.top_up_from,
                                                       "rates": table}, indent=1))
    plot(table, Path(a.figure), ns, a.top_up_from)
    print(f"\nwrote {out / 'verify_rates.json'} and {a.figure}")


def plot(table: dict[str, dict[str, dict]], path: Path, ns: tuple[int, ...] = NS, top_up_from: int = 0) -> None:
    """Success against N with the 95 % band, one line per region."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    for name, v in table.items():
        y = np.array([100 * v[str(k)]["success_rate"] for k in ns])
        lo = np.array([100 * v[str(k)]["ci95"][0] for k in ns])
        hi = np.array([100 * v[str(k)]["ci95"][1] for k in ns])
        ax.plot(ns, y, marker="o", label=f"{LABELS.get(name, name)} (n = {v['1']['n']})")
        ax.fill_between(ns, lo, hi, alpha=0.2)
    ax.set_xscale("log")
    ax.set_xticks(ns, [str(k) for k in ns])
    ax.set_xlabel("verified candidates N (best of N executed)")
    ax.set_ylabel("targets grasped [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    draw = f"{top_up_from} + {ns[-1] - top_up_from} candidates" if top_up_from else f"one draw of {ns[-1]}"
    ax.set_title(f"Shipped policy: success against N ({draw} per target)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    main()
