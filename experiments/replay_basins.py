"""Replay with measured basins against nearest-demo replay, one open-loop sequence per target.

Measures every training demo's basin (``policy.basins``: the demo replayed at offsets around its own
target), then replays at uniform R_val targets (per seed) and training-band targets either the
nearest demo or the one among its k nearest whose basin best covers the target. The basins are kept
in ``DIR/basins.npz``, so a killed run measures them once. Writes the record ``DIR/replay_basins.json``.

    python -m experiments.replay_basins --data data/assets/improved_demos.h5 [--seeds 0 1] [--n 1000]
        [--band 200] [--k 8] [--bandwidth 0.006] -o DIR
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from data.region import TRAINING_BAND, WHOLE, Region
from experiments import records
from policy.basin_measure import inside, measured
from policy.basins import BasinConfig, mirrored, offsets, ranked
from policy.evaluate import rate
from policy.policy import Policy, replayed
from policy.train import TrainConfig, Trainer
from policy.verify import verify
from sim.errors import SpiroflowError, UsageError
from sim.rollout import BatchRunner

WHAT = "Replay with measured basins against nearest-demo replay: one open-loop sequence per target"


def _basins(pol: Policy, tg: np.ndarray, acts: np.ndarray, offs: np.ndarray, out: Path,
            runner: BatchRunner) -> tuple[np.ndarray, float]:
    """Each demo's outcomes at the offsets, measured once and kept in ``out/basins.npz``."""
    with tqdm(total=int(inside(pol, tg, offs).sum()), desc="basins", unit="rollout") as bar:
        return measured(pol, tg, acts, offs, out / "basins.npz", runner, progress=bar.update)


def _replayed(pol: Policy, acts: np.ndarray, queries: np.ndarray, runner: BatchRunner) -> np.ndarray:
    checked = verify(pol, queries, 1, runner=runner, samples=replayed(acts, pol.f_max_n))
    return np.array([r.enclosed for r in checked.results])


def run(data: str | Path, out: str | Path, seeds: tuple[int, ...] = (0, 1), n: int = 1000, band: int = 200,
        cfg: BasinConfig | None = None, threads: int = 2) -> dict[str, Any]:
    """Measure the basins of ``data``'s training demos and both replays; returns the result."""
    cfg = cfg or BasinConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pol = Trainer(data, TrainConfig(model="nearest"), out).policy()
    assert pol.memory is not None
    demos = pol.memory  # mirrored already: the first half are the demos themselves
    m = len(demos[0]) // 2
    tg, acts = demos[0][:m], demos[1][:m]
    offs = offsets(cfg)
    runner = BatchRunner(pol.sim_config, n_threads=threads)
    ok, secs = _basins(pol, tg, acts, offs, out, runner)
    t_all, o_all, s_all = mirrored(tg, offs, ok)  # in the memory's order: the demos, then their mirrors
    a_all = demos[1]
    sets: list[tuple[str, Region, int, int]] = [("r_val", WHOLE, n, s) for s in seeds]
    if band:
        sets.append(("band", TRAINING_BAND, band, 0))
    rows = []
    for name, region, count, seed in sets:
        q = region.sample(count, seed=seed, spread=False)
        nearest = ranked(q, t_all, o_all, s_all, BasinConfig(k=1))[0][:, 0]
        chosen = ranked(q, t_all, o_all, s_all, cfg)[0][:, 0]
        rows.append({"targets": name, "n": count, "seed": seed,
                     "nearest": rate(_replayed(pol, a_all[nearest], q, runner)),
                     "basin": rate(_replayed(pol, a_all[chosen], q, runner)),
                     "same_demo": float(np.mean(nearest == chosen))})
    measured = ~np.isnan(ok)
    return {"config": {"rings_m": list(cfg.rings_m), "per_ring": list(cfg.per_ring), "k": cfg.k,
                       "bandwidth_m": cfg.bandwidth_m, "prior_weight": cfg.prior_weight},
            "demos": m, "offsets": len(offs), "basin_rollouts": int(measured.sum()), "basin_s": round(secs, 1),
            "own_target": rate(ok[:, 0][measured[:, 0]] > 0.5),
            "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.replay_basins", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="dataset .h5 (its training demos are replayed)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="R_val target seeds (default 0 1)")
    ap.add_argument("--n", type=int, default=1000, help="R_val targets per seed (default 1000)")
    ap.add_argument("--band", type=int, default=200, help="training-band targets, seed 0 (default 200; 0 skips)")
    ap.add_argument("--k", type=int, default=BasinConfig.k, help="nearest demos considered (default 8)")
    ap.add_argument("--bandwidth", type=float, default=BasinConfig.bandwidth_m, help="kernel std [m] (default 0.006)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("-o", "--output", required=True, metavar="DIR")
    a = ap.parse_args(argv)
    try:
        if not (1 <= a.n <= 100_000 and 0 <= a.band <= 100_000 and 1 <= a.k <= 64 and 0 < a.bandwidth < 0.1):
            raise UsageError("need 1 <= --n <= 100000, 0 <= --band <= 100000, 1 <= --k <= 64, 0 < --bandwidth < 0.1")
        code = records.commit()
        res = run(a.data, a.output, tuple(a.seeds), a.n, a.band, BasinConfig(k=a.k, bandwidth_m=a.bandwidth), a.threads)
    except (SpiroflowError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    path = records.write(Path(a.output) / "replay_basins.json", res, "replay_basins", WHAT, [a.data],
                         argv=None if argv is None else [__file__, *argv], code=code)
    for r in res["rows"]:
        print(f"{r['targets']} seed {r['seed']}: nearest {100 * r['nearest']['success_rate']:.1f} %, "
              f"basin {100 * r['basin']['success_rate']:.1f} % of {r['n']}")
    print(f"record: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
