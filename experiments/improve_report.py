"""The tables and the figure of an improvement run (``improve.json``): what the CLI writes beside
it and what docs/ renders from its record."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments.improve import CURVE_BAND_N, other_seed


def markdown(s: dict[str, Any]) -> str:
    """The rounds as a table: what each found and kept, the demos it trained on, its one sample (and,
    when measured, the share of its own grasps that survive the perturbations)."""
    def one(x: dict[str, Any] | None) -> str:
        return "–" if x is None else f"{100 * x['success_rate']:.1f} % ({100 * x['ci95'][0]:.1f}–{100 * x['ci95'][1]:.1f})"

    def basin(x: dict[str, Any] | None) -> str:
        return "–" if x is None or x["share"] is None else f"{100 * x['share']:.1f} % of {x['grasps']}"

    cfg = s["config"]
    # (header, the row's key, the key inside it or None, the cell's format); the start's key is "start_" + it
    cols: list[tuple[str, str, str | None, Callable[[Any], str]]] = [(f"one sample, {cfg['eval_n']} R_val", "one_sample", None, one)]
    if cfg.get("curve"):
        cols += [(f"the same, seed {other_seed(cfg.get('eval_seed', 0))}", "curve", "other_seed", one),
                 (f"one sample, {min(CURVE_BAND_N, cfg['eval_n'])} band", "curve", "band", one)]
    if cfg.get("confirm_seed") is not None:
        cols.append((f"the same, seed {cfg['confirm_seed']} (confirmation)", "curve", "confirm", one))
    if cfg.get("basin_n", 0) > 0:
        cols.append((f"own grasps surviving, of {cfg['basin_n']}", "basin", None, basin))

    def cells(r: dict[str, Any], start: bool) -> str:
        got = [r.get(("start_" if start else "") + key) for _, key, _, _ in cols]
        return " | ".join(f(g if sub is None else (g or {}).get(sub)) for g, (_, _, sub, f) in zip(got, cols, strict=True))

    # A basin policy learns every try into its basins and keeps its demos (experiments.improve)
    # (an adopting one also keeps grasps as demos: those are counted instead)
    is_basin, adopting = s.get("kind") == "basin", bool(cfg.get("adopt", False))
    kept = "grasps adopted as demos" if adopting else "tries learnt" if is_basin else "grasps kept"
    demos = "demos in its dataset" if is_basin else "demos trained on"
    lines = [f"| round | targets grasped by one of {cfg['verify']} | {kept} | {demos} | rollouts | "
             + " | ".join(c[0] for c in cols) + " |", "| --- " * (5 + len(cols)) + "|",
             f"| start ({s['start_policy']}) | | | | | {cells(s, True)} |"]
    learnt = (lambda r: r["rollouts"]) if is_basin and not adopting else (lambda r: r["kept"])
    lines += [f"| {r['round'] + 1} | {r['grasped_targets']} of {r['targets']} | {learnt(r)} | {r['demos']} "
              f"| {r['rollouts'] + r.get('robust_rollouts', 0) + r.get('basin_rollouts', 0)} | {cells(r, False)} |"
              for r in s["rounds"]]
    return "\n".join(lines)


def plot(runs: dict[str, dict[str, Any]], path: str | Path) -> Path:
    """The curves: one open-loop sample over R_val after each round (round 0 = the start), with the
    95 % band, one line per run (label -> ``improve.json``); the demos each round trained on on top."""
    from experiments.reporting import plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=120)
    for label, s in runs.items():
        pts: list[dict[str, Any] | None] = [s.get("start_one_sample")] + [r["one_sample"] for r in s["rounds"]]
        known = [(i, p) for i, p in enumerate(pts) if p is not None]
        xs = [i for i, _ in known]
        ax.plot(xs, [100 * p["success_rate"] for _, p in known], marker="o", label=label)
        ax.fill_between(xs, [100 * p["ci95"][0] for _, p in known], [100 * p["ci95"][1] for _, p in known], alpha=0.2)
        for r in s["rounds"]:
            if r["one_sample"] is not None:
                ax.annotate(f"{r['demos']}", (r["round"] + 1, 100 * r["one_sample"]["success_rate"]),
                            textcoords="offset points", xytext=(0, 6), ha="center", fontsize=7)
    ax.set_xticks(range(1 + max((len(s["rounds"]) for s in runs.values()), default=0)))
    ax.set_xlabel("round (0 = the starting policy; numbers: demos trained on)")
    ax.set_ylabel("one sample, uniform R_val [%]")
    ax.set_title("Learning from its own verified grasps")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
