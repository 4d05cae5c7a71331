"""The task workspace R_val of the paper: where a target o = (x, z) may lie."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim.errors import SimError


@dataclass(frozen=True)
class Workspace:
    """R_val = annulus ∩ x-band ∩ {z ≥ z_min} minus the band in front of the base (paper, eq. 6).

    All fields are in metres; the defaults are the paper's numbers. The base sits at the origin
    and the arm points along +z at rest.
    """

    r_in: float = 0.15
    r_out: float = 0.35
    x_min: float = -0.25
    x_max: float = 0.25
    z_min: float = -0.10
    x_exc_min: float = -0.05
    x_exc_max: float = 0.05

    def __post_init__(self) -> None:
        if not (0 <= self.r_in < self.r_out):
            raise SimError(f"workspace needs 0 <= r_in < r_out, got {self.r_in}, {self.r_out}")
        if not (self.x_min < self.x_max and self.x_exc_min <= self.x_exc_max):
            raise SimError("workspace needs x_min < x_max and x_exc_min <= x_exc_max")

    def contains(self, x: npt.ArrayLike, z: npt.ArrayLike) -> np.ndarray:
        """Boolean mask of points inside R_val; x, z broadcast together [m]."""
        x = np.asarray(x, dtype=float)
        z = np.asarray(z, dtype=float)
        with np.errstate(over="ignore"):  # |(x, z)| of a huge number is inf: outside, not a warning
            r = np.hypot(x, z)
        inside = (r >= self.r_in) & (r <= self.r_out)
        inside &= (x >= self.x_min) & (x <= self.x_max) & (z >= self.z_min)
        inside &= ~((x >= self.x_exc_min) & (x <= self.x_exc_max))
        return inside & np.isfinite(x) & np.isfinite(z)

    def describe(self) -> str:
        """One-line human description, used in error messages."""
        return (
            f"R_val: {self.r_in} <= |(x, z)| <= {self.r_out} m, {self.x_min} <= x <= {self.x_max} m, "
            f"z >= {self.z_min} m, excluding {self.x_exc_min} <= x <= {self.x_exc_max} m"
        )

    def in_words(self) -> str:
        """R_val for a person: what the page says when a target is refused."""
        cm = lambda v: f"{100 * v:g}"  # noqa: E731
        return (f"{cm(self.r_in)}–{cm(self.r_out)} cm from the base, x between {cm(self.x_min)} and {cm(self.x_max)} cm, "
                f"no lower than {cm(self.z_min)} cm (z), and not in the {cm(self.x_exc_max - self.x_exc_min)} cm wide "
                f"lane straight in front of the base (|x| < {cm(self.x_exc_max)} cm)")

    def validate(self, target: npt.ArrayLike) -> tuple[float, float]:
        """Return ``(x, z)`` as floats, or raise :class:`SimError` naming R_val's bounds."""
        arr = np.asarray(target, dtype=float).reshape(-1)
        if arr.shape != (2,):
            raise SimError(f"target must be two numbers (x, z) in m, got shape {arr.shape}")
        x, z = float(arr[0]), float(arr[1])
        if not (math.isfinite(x) and math.isfinite(z)):
            raise SimError(f"target must be finite, got ({x}, {z})")
        if not bool(self.contains(x, z)):
            raise SimError(f"target ({x:.4f}, {z:.4f}) m is outside the workspace; {self.describe()}")
        return x, z

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """R_val's bounding box: lower (x, z) and upper (x, z) corners [m]."""
        return np.array([self.x_min, self.z_min]), np.array([self.x_max, self.r_out])

    def area(self, n_grid: int = 2001) -> float:
        """Area of R_val [m²] by midpoint quadrature on an n_grid² lattice (error < 1e-5 m²)."""
        return area_of(self.contains, self.box(), n_grid)

    def sample_uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n targets uniform by area over R_val, shape (n, 2) [m], by rejection from the bounding box."""
        return sample_where(self.contains, self.box(), n, rng.random)


Mask = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""contains(x, z) -> bool mask, for arrays of points [m]."""


def area_of(contains: Mask, box: tuple[np.ndarray, np.ndarray], n_grid: int = 2001) -> float:
    """Area [m²] of the set ``contains`` marks inside ``box``, by midpoint quadrature on an n_grid² lattice."""
    (x0, z0), (x1, z1) = box
    xs, zs = np.linspace(x0, x1, n_grid + 1), np.linspace(z0, z1, n_grid + 1)
    xc, zc = 0.5 * (xs[1:] + xs[:-1]), 0.5 * (zs[1:] + zs[:-1])
    cell = (xs[1] - xs[0]) * (zs[1] - zs[0])
    return float(contains(xc[None, :], zc[:, None]).sum() * cell)


def sample_where(contains: Mask, box: tuple[np.ndarray, np.ndarray], n: int,
                 draw: Callable[[tuple[int, int]], np.ndarray]) -> np.ndarray:
    """n points of the set ``contains`` marks, shape (n, 2) [m], by rejection from ``box``.

    ``draw((m, 2))`` gives m points of the unit square: i.i.d. uniform for a uniform draw, or a
    low-discrepancy sequence; batches of 8·max(n, 16) are drawn until n are inside.
    """
    lo, hi = box
    out = np.empty((0, 2))
    while len(out) < n:
        cand = lo + draw((8 * max(n, 16), 2)) * (hi - lo)
        out = np.vstack([out, cand[contains(cand[:, 0], cand[:, 1])]])
    return out[:n]
