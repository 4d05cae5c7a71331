"""A study's Markdown table and its figure."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from experiments.conditions import METHOD_LABELS, METHODS
from experiments.reporting import pct, plt


def markdown(r: dict[str, Any]) -> str:
    """The study's table with its 95 % intervals, the hardware and the wall time."""
    hw = r["hardware"]
    lines = [f"## Study `{r['study']}`", ""]
    if r["study"] == "distribution":
        row = r["rows"][0]
        tx, tz = r["target"]
        lines += [
            f"{r['n_samples']} samples of the {r['policy']['kind']} policy at ({tx:.3f}, {tz:.3f}) m: "
            f"**{row['policy']['successes']}/{row['policy']['n']} grasp** ({pct(row['policy'])}); "
            f"force spread (std across samples, averaged over time and tendons) {r['force_std_n']:.2f} N; "
            f"durations {r['durations_s']['min']:.2f}–{r['durations_s']['max']:.2f} s.",
            f"Nearest demo at that target: {'grasps' if row['nearest']['successes'] else 'fails'}; "
            f"expert: {'grasps' if row['expert']['successes'] else 'fails'}.", "",
        ]
    else:
        where = "R_val" if r["region"] == "all" else f"the training region '{r['region']}'"
        lines += [f"{r['n_targets']} uniform targets in {where}, one execution per planner and condition; "
                  "success = enclosed, with the 95 % Wilson interval.", "",
                  "| condition | " + " | ".join(METHOD_LABELS[m] for m in METHODS) + " | caged (policy) |",
                  "| --- | " + " | ".join("---" for _ in METHODS) + " | --- |"]
        for row in r["rows"]:
            skip = f" ({row['skipped_targets']} targets skipped: obstacle on the arm)" if row["skipped_targets"] else ""
            cg = row["policy"]["caged_rate"]
            lines.append(f"| {row['condition']}{skip} | " + " | ".join(pct(row[m]) for m in METHODS)
                         + f" | {'not tested (--cage)' if cg is None else f'{100 * cg:.1f} %'} |")
        lines += ["", f"Expert plans: `{r['expert_plans']}` ({r['expert_s']:.0f} s to load or search)."]
    lines += ["", f"{r['rollouts']} rollouts in {r['wall_s']:.0f} s on {hw['cores']} cores ({hw['cpu']}), "
              f"backend {r['config']['backend']}.", ""]
    return "\n".join(lines)


def study_plot(name: str, rows: list[dict[str, Any]], out: Path, n: int, region_name: str) -> Path:
    """Success rate per condition with 95 % intervals, one line per planner."""
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    x = np.arange(len(rows))
    colors = {"policy": "#2166ac", "nearest": "#e08214", "expert": "#1a9850"}
    for j, m in enumerate(METHODS):
        p = np.array([np.nan if r[m]["success_rate"] is None else r[m]["success_rate"] for r in rows])
        lo = np.array([r[m]["ci95"][0] for r in rows])
        hi = np.array([r[m]["ci95"][1] for r in rows])
        xs = x + (j - 1) * 0.08
        ax.errorbar(xs, 100 * p, yerr=[100 * np.clip(p - lo, 0, 1), 100 * np.clip(hi - p, 0, 1)], fmt="o-", capsize=3, color=colors[m],
                    label=METHOD_LABELS[m])
    ax.set_xticks(x, [r["condition"] for r in rows], rotation=15)
    ax.set_ylim(-3, 103)
    ax.set_ylabel("grasp success [%]")
    ax.set_title(f"study '{name}': {n} targets in region '{region_name}' (95 % intervals)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
