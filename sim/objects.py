"""Object shapes as MJCF fragments: a cylinder or convex pieces of a prism, standing on the table."""

from __future__ import annotations

import math

import numpy as np

from sim.config import ObjectSpec

STAR_INNER_RATIO = 0.5
"""Inner/outer radius of the five-point star: fat enough that each spike is a convex kite."""

_SIDES = {"triangle": 3, "square": 4, "hexagon": 6}


def polygon_pieces(obj: ObjectSpec) -> list[np.ndarray]:
    """Convex pieces of the object's cross-section in the table plane, each (n_vertices, 2) in (x, z) [m].

    Regular prisms are one piece whose circumscribed circle has diameter ``obj.size_m``; the star
    is five convex kites (centre, inner vertex, spike, inner vertex) whose union is the star.
    A cylinder returns an empty list (it is a primitive geom).
    """
    radius = obj.size_m / 2.0
    if obj.shape == "cylinder":
        return []
    if obj.shape in _SIDES:
        n = _SIDES[obj.shape]
        # One vertex points toward -z (toward the base) so the shapes have a fixed, stated pose.
        ang = -math.pi / 2 + 2 * math.pi * np.arange(n) / n
        return [np.column_stack([radius * np.cos(ang), radius * np.sin(ang)])]
    pieces = []
    inner = STAR_INNER_RATIO * radius
    for j in range(5):
        a = -math.pi / 2 + 2 * math.pi * j / 5
        da = math.pi / 5
        pieces.append(
            np.array(
                [
                    [0.0, 0.0],
                    [inner * math.cos(a - da), inner * math.sin(a - da)],
                    [radius * math.cos(a), radius * math.sin(a)],
                    [inner * math.cos(a + da), inner * math.sin(a + da)],
                ]
            )
        )
    return pieces


def object_assets(obj: ObjectSpec, height_m: float) -> str:
    """MJCF ``<mesh>`` assets for the object's prism pieces (none for a cylinder)."""
    out = []
    for j, poly in enumerate(polygon_pieces(obj)):
        verts = []
        for y in (0.0, height_m):
            for x, z in poly:
                verts.append(f"{x:.6g} {y:.6g} {z:.6g}")
        out.append(f'<mesh name="obj_mesh{j}" vertex="{" ".join(verts)}"/>')
    return "\n    ".join(out)


def object_geoms(obj: ObjectSpec, height_m: float, rgba: str) -> str:
    """MJCF geoms of the object in its body frame (body origin on the table at the object's axis).

    A cylinder collides as a capsule of the same radius whose straight part spans the table to
    ``height_m``: identical in the table plane where the arm touches it, and 15–30 % cheaper than
    a cylinder geom (measured in the prototype; docs/design.md, "Objects"); a visual-only cylinder is drawn over it.
    """
    r = obj.size_m / 2.0
    h2 = height_m / 2.0
    if obj.shape == "cylinder":
        return (
            f'<geom name="obj0" type="capsule" size="{r:.6g} {h2:.6g}" pos="0 {h2:.6g} 0" '
            f'zaxis="0 1 0" group="3" rgba="{rgba}"/>\n'
            f'      <geom name="obj_vis" type="cylinder" size="{r:.6g} {h2:.6g}" pos="0 {h2:.6g} 0" '
            f'zaxis="0 1 0" contype="0" conaffinity="0" mass="0" rgba="{rgba}"/>'
        )
    return "\n      ".join(
        f'<geom name="obj{j}" type="mesh" mesh="obj_mesh{j}" rgba="{rgba}"/>'
        for j in range(len(polygon_pieces(obj)))
    )
