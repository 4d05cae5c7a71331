"""Workspace maps of per-target outcomes (expert coverage, policy evaluation)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from data.region import Region  # noqa: E402
from sim.geometry import SpiralParams, unit_geometry  # noqa: E402
from sim.render import draw_workspace  # noqa: E402
from sim.workspace import Workspace  # noqa: E402


def draw_region(ax: plt.Axes, region: Region, color: str = "#1a9850") -> None:
    """Outline and hatch a target region."""
    ws = region.workspace
    xs = np.linspace(ws.x_min - 0.02, ws.x_max + 0.02, 500)
    zs = np.linspace(ws.z_min - 0.02, ws.r_out + 0.02, 500)
    mask = region.contains(xs[None, :], zs[:, None]).astype(float)
    ax.contourf(xs, zs, mask, levels=[0.5, 1.5], colors=[color], alpha=0.45)
    ax.contour(xs, zs, mask, levels=[0.5], colors=[color], linewidths=1.2)


def target_map(
    targets: np.ndarray,
    success: Sequence[bool] | np.ndarray,
    out: str | Path,
    title: str,
    region: Region | None = None,
    workspace: Workspace | None = None,
    arm_length_m: float | None = None,
) -> Path:
    """Scatter successes (filled) and failures (crosses) over R_val, with the training region drawn.

    Args:
        targets: (n, 2) [m]. success: n flags. out: PNG path. title: Figure title.
        region: Training region to draw. workspace: R_val (default: the paper's).
        arm_length_m: Draws the straight rest pose for scale.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ws = workspace or (region.workspace if region else Workspace())
    ok = np.asarray(success, dtype=bool)
    pts = np.asarray(targets, dtype=float).reshape(-1, 2)
    fig, ax = plt.subplots(figsize=(7, 5.6))
    draw_workspace(ax, ws, color="#bdbdbd")
    if region is not None:
        draw_region(ax, region)
        ax.plot([], [], color="#1a9850", lw=6, alpha=0.5, label=f"training region '{region.name}' ({100 * region.share():.1f} %)")
    ax.scatter(pts[ok, 0], pts[ok, 1], s=22, c="#2166ac", label=f"grasped ({ok.sum()})", zorder=4)
    ax.scatter(pts[~ok, 0], pts[~ok, 1], s=30, c="#d73027", marker="x", label=f"failed ({(~ok).sum()})", zorder=4)
    length = arm_length_m if arm_length_m is not None else unit_geometry(SpiralParams()).total_length
    ax.plot([0, 0], [0, length], color="k", lw=2.5, alpha=0.35, label="arm at rest")
    ax.plot([0], [0], "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlim(ws.x_min - 0.05, ws.x_max + 0.05)
    ax.set_ylim(ws.z_min - 0.04, max(ws.r_out, length) + 0.03)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
