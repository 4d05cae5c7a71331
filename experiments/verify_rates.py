"""Success against the number of verified candidates N, from one draw of up to 100 candidates per target.

For each seeded target (the same 1000 uniform R_val and 200 training-band targets as ``spiroflow
eval``) the policy samples ``max_n`` sequences and all of them are run in one batch. The best of the
first N grasps exactly when any of the first N enclosed the object (the choice ranks enclosed
first), so one run gives the rate for every N ≤ ``max_n``: the first N of ``max_n`` i.i.d. samples
are a draw of N. The single-sample column is therefore a second draw of the paper's protocol,
beside ``spiroflow eval``'s. Each slice of targets is a step of ``experiments.steps``, so an
interrupted run goes on where it stopped.

    spiroflow verify-rates [--policy default] [--n-rval 1000] [--n-band 200] [--max-n 100] -o DIR
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from data.region import TRAINING_BAND, WHOLE, Region
from experiments.reporting import Log, pct, plt
from experiments.steps import Steps
from policy.evaluate import rate
from policy.policy import REPLAYS, Policy
from policy.verify import verify
from sim.errors import SpiroflowError
from sim.limits import MAX_VERIFY, VERIFY_RATE_NS
from sim.rollout import BatchRunner

NS = VERIFY_RATE_NS
LABELS = {"all": "uniform R_val targets", "train": "training-band targets"}
SLICE = 20
"""Targets per saved step: 2000 rollouts at 100 candidates, about 1.5 min on 2 cores."""
TOP_UP_SEED = 70_001
"""Offset of a top-up draw's slice seeds, so its candidates are independent of the first draw's."""


class VerifyRatesError(SpiroflowError):
    """Settings that cannot make a curve."""


@dataclass(frozen=True)
class VerifyRatesConfig:
    """The curve's targets and draw. ``top_up_from`` = K extends a finished draw of K candidates to ``max_n``."""

    n_rval: int = 1000
    n_band: int = 200
    seed: int = 0
    steps: int = 30
    max_n: int = MAX_VERIFY
    top_up_from: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        if self.max_n not in NS or self.max_n < 8:
            raise VerifyRatesError(f"max_n must be one of {', '.join(str(k) for k in NS if k >= 8)}, got {self.max_n}")
        if self.top_up_from and not (self.top_up_from in NS and self.top_up_from < self.max_n):
            raise VerifyRatesError(f"top_up_from {self.top_up_from} must be one of N below max_n {self.max_n}")
        if self.n_rval < 0 or self.n_band < 0 or self.n_rval + self.n_band == 0:
            raise VerifyRatesError("n_rval and n_band are >= 0 and not both 0")


def _draw(pol: Policy, region: Region, n: int, cfg: VerifyRatesConfig, steps: Steps, runner: BatchRunner,
          n_cand: int, tag: str, seed_offset: int, need: np.ndarray | None = None) -> np.ndarray:
    """(n, n_cand) bool of one seeded draw, run slice by slice as steps named by ``tag``; with ``need``
    (n,) bool only those targets are run (the other rows stay False)."""
    targets = region.sample(n, seed=cfg.seed, spread=False)  # (n, 2)
    need = np.ones(n, dtype=bool) if need is None else need

    def one_slice(k: int, i0: int) -> list[list[bool]]:
        chunk = targets[i0 : i0 + SLICE]  # (≤ SLICE, 2)
        rows = np.flatnonzero(need[i0 : i0 + SLICE])
        hits = np.zeros((len(chunk), n_cand), dtype=bool)
        if len(rows):
            v = verify(pol, chunk[rows], n_cand, steps=cfg.steps, seed=cfg.seed * 100_003 + seed_offset + k, runner=runner)
            hits[rows] = [[r.enclosed for r in g] for g in v.candidates]
        return hits.tolist()

    parts = [np.array(steps.run(f"{region.name}_{cfg.seed}{tag}_{k:03d}", one_slice, k, i0), dtype=bool).reshape(-1, n_cand)
             for k, i0 in enumerate(range(0, n, SLICE))]
    return np.concatenate(parts)[:n]


def enclosed_matrix(pol: Policy, region: Region, n: int, cfg: VerifyRatesConfig, steps: Steps, runner: BatchRunner,
                    max_n: int | None = None, top_up_from: int | None = None) -> np.ndarray:
    """(n, max_n) bool: which of each target's candidates enclosed the object.

    With ``top_up_from`` = K < max_n the first K columns are the finished draw of K and the other
    max_n − K come from a second, independently seeded draw: the union of two i.i.d. draws is a
    draw of max_n. The second draw is run only at the targets none of the first K grasped: elsewhere
    the best of any N ≥ K grasps already, so those rows' extra columns stay False and only the first
    K columns count candidates."""
    max_n = cfg.max_n if max_n is None else max_n
    top_up = cfg.top_up_from if top_up_from is None else top_up_from
    if top_up:
        first = enclosed_matrix(pol, region, n, cfg, steps, runner, top_up, 0)  # (n, K)
        rest = _draw(pol, region, n, cfg, steps, runner, max_n - top_up, f"_of{top_up}plus{max_n - top_up}",
                     TOP_UP_SEED, need=np.asarray(~first.any(axis=1)))
        return np.concatenate([first, rest], axis=1)
    return _draw(pol, region, n, cfg, steps, runner, max_n, "" if max_n == MAX_VERIFY else f"_of{max_n}", 0)


def verify_rates(pol: Policy, out_dir: str | Path, cfg: VerifyRatesConfig = VerifyRatesConfig(),
                 log: Log = print) -> dict[str, Any]:
    """The rate of the best of N for every N ≤ ``max_n``, per region, with the single-candidate rate."""
    if cfg.top_up_from and pol.kind in REPLAYS:  # a second draw would rank the same demos again
        raise VerifyRatesError(f"a {pol.kind} policy's candidates are ranked, not drawn: --top-up-from needs a flow")
    steps = Steps(out_dir, log)
    ns = tuple(k for k in NS if k <= cfg.max_n)
    runner = BatchRunner(pol.sim_config, n_threads=cfg.threads)
    table: dict[str, dict[str, Any]] = {}
    for region, n in ((WHOLE, cfg.n_rval), (TRAINING_BAND, cfg.n_band)):
        if n > 0:
            hits = enclosed_matrix(pol, region, n, cfg, steps, runner)  # (n, max_n)
            table[region.name] = {str(k): rate(np.asarray(hits[:, :k].any(axis=1))) for k in ns}
            table[region.name]["candidates"] = rate(hits[:, : cfg.top_up_from or cfg.max_n].ravel())
    return {"settings": asdict(cfg), "steps": cfg.steps, "seed": cfg.seed, "max_n": cfg.max_n,
            "top_up_from": cfg.top_up_from, "rates": table}


def markdown(r: dict[str, Any]) -> str:
    """Success of the best of the first N candidates per region (95 % Wilson interval)."""
    table = r["rates"]
    ns = [k for k in NS if k <= r["max_n"]]
    lines = ["| N | " + " | ".join(f"{LABELS.get(name, name)} (n = {v['1']['n']})" for name, v in table.items()) + " |",
             "| --- |" + " --- |" * len(table)]
    lines += [f"| {k} | " + " | ".join(pct(v[str(k)]) for v in table.values()) + " |" for k in ns]
    lines.append("| one candidate (all) | " + " | ".join(f"{100 * v['candidates']['success_rate']:.1f} %"
                                                      for v in table.values()) + " |")
    return "\n".join(lines)


def plot(r: dict[str, Any], path: Path, title: str = "Success against N") -> None:
    """Success against N with the 95 % band, one line per region."""
    ns = [k for k in NS if k <= r["max_n"]]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    for name, v in r["rates"].items():
        ax.plot(ns, [100 * v[str(k)]["success_rate"] for k in ns], marker="o", label=f"{LABELS.get(name, name)} "
                f"(n = {v['1']['n']})")
        ax.fill_between(ns, [100 * v[str(k)]["ci95"][0] for k in ns], [100 * v[str(k)]["ci95"][1] for k in ns], alpha=0.2)
    ax.set_xscale("log")
    ax.set_xticks(ns, [str(k) for k in ns])
    ax.set_xlabel("verified candidates N (best of N executed)")
    ax.set_ylabel("targets grasped [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    k = r["top_up_from"]
    draw = f"{k} + {ns[-1] - k} candidates" if k else f"one draw of {ns[-1]}"
    ax.set_title(f"{title} ({draw} per target)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
