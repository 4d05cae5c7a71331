"""Top-view drawings of the arm (matplotlib, no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: the CLI and CI have no screen
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from sim.env import Env  # noqa: E402
from sim.geometry import unit_geometry  # noqa: E402
from sim.workspace import Workspace  # noqa: E402


def geom_outlines(model: mujoco.MjModel, data: mujoco.MjData, bodies: Sequence[int]) -> list[np.ndarray]:
    """Box geoms of ``bodies`` as closed polygons in the table plane, each (4, 2) in (x, z) [m]."""
    out = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] not in bodies or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
            continue
        hx, _, hz = model.geom_size[g]
        local = np.array([[-hx, 0, -hz], [hx, 0, -hz], [hx, 0, hz], [-hx, 0, hz]])
        world = data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T
        out.append(world[:, [0, 2]])
    return out


def draw_workspace(ax: plt.Axes, ws: Workspace, color: str = "#9bd29b") -> None:
    """Shade R_val on the axes."""
    xs = np.linspace(ws.x_min - 0.02, ws.x_max + 0.02, 400)
    zs = np.linspace(ws.z_min - 0.02, ws.r_out + 0.02, 400)
    mask = ws.contains(xs[None, :], zs[:, None]).astype(float)
    ax.contourf(xs, zs, mask, levels=[0.5, 1.5], colors=[color], alpha=0.35)
    ax.contour(xs, zs, mask, levels=[0.5], colors=[color], linewidths=0.8)


def draw_arm(ax: plt.Axes, env: Env, color: str, label: str, alpha: float = 1.0) -> None:
    """Draw the arm's units in its current state."""
    polys = geom_outlines(env.model, env.data, env.index.unit_bodies.tolist())
    for k, p in enumerate(polys):
        ax.add_patch(Polygon(p, closed=True, fc=color, ec="k", lw=0.3, alpha=alpha, label=label if k == 0 else None))


def render_grasp(
    env: Env,
    snapshots: Sequence[tuple[str, np.ndarray]],
    forces_t: np.ndarray,
    forces: np.ndarray,
    out: str | Path,
    title: str,
) -> Path:
    """Save a figure: snapshots of the arm over R_val (left) and the tendon forces (right).

    Args:
        env: Env at the task's target (used for the model and to set snapshot states).
        snapshots: (label, integration state) pairs to draw, earliest first.
        forces_t: Times (n,) [s]; forces: tensions (n, 2) [N].
        out: PNG path.
        title: Figure title.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax, axf) = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1.25, 1]})
    draw_workspace(ax, env.cfg.workspace)
    colors = ["#bbbbbb", "#f2b36b", "#e07b39", "#b8431c", "#7a2410"]
    for (label, state), color in zip(snapshots, colors, strict=False):
        env.set_state(state)
        draw_arm(ax, env, color, label, alpha=0.9)
    x, z = env.target
    r = env.obj.size_m / 2
    ax.add_patch(plt.Circle((x, z), r, color="#2f6fb0", zorder=5, label=f"{env.obj.shape} {env.obj.size_m * 1000:.0f} mm"))
    ax.plot([0], [0], "ks", ms=6, label="base")
    ax.set_aspect("equal")
    ws = env.cfg.workspace
    ax.set_xlim(ws.x_min - 0.08, ws.x_max + 0.08)
    ax.set_ylim(ws.z_min - 0.06, max(ws.r_out, unit_geometry(env.cfg.spiral).total_length) + 0.03)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title("top view (green: workspace R_val)")
    ax.legend(loc="lower right", fontsize=8)
    axf.plot(forces_t, forces[:, 0], label="F_left (tL, −x side)")
    axf.plot(forces_t, forces[:, 1], label="F_right (tR, +x side)")
    axf.set_xlabel("t [s]")
    axf.set_ylabel("tendon tension [N]")
    axf.set_title("open-loop force schedule U*(t) and hold")
    axf.legend(fontsize=8)
    axf.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
