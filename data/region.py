"""Named target regions: the whole workspace R_val and the narrow training band inside it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from sim.errors import SpiroflowError
from sim.workspace import Workspace, area_of, sample_where


class RegionError(SpiroflowError):
    """An unknown region name or a bad sample request."""


@dataclass(frozen=True)
class Region:
    """R_val ∩ {r_min ≤ |(x, z)| ≤ r_max} ∩ {|angle from +z| ≤ max_angle_deg}.

    Attributes:
        name: How the CLI and datasets refer to it.
        r_min: Inner radius [m].
        r_max: Outer radius [m].
        max_angle_deg: Largest angle between the target direction and the arm's rest axis (+z) [deg].
        workspace: The enclosing R_val.
    """

    name: str
    r_min: float = 0.0
    r_max: float = math.inf
    max_angle_deg: float = 180.0
    workspace: Workspace = field(default_factory=Workspace)

    def contains(self, x: npt.ArrayLike, z: npt.ArrayLike) -> np.ndarray:
        """Boolean mask of points (x, z) [m] inside the region."""
        x = np.asarray(x, dtype=float)
        z = np.asarray(z, dtype=float)
        r = np.hypot(x, z)
        ang = np.degrees(np.abs(np.arctan2(x, z)))
        return self.workspace.contains(x, z) & (r >= self.r_min) & (r <= self.r_max) & (ang <= self.max_angle_deg)

    def area(self, n_grid: int = 2001) -> float:
        """Area [m²] by midpoint quadrature over R_val's bounding box."""
        return area_of(self.contains, self.workspace.box(), n_grid)

    def share(self) -> float:
        """Area share of R_val, computed (not asserted)."""
        return self.area() / self.workspace.area()

    def sample(self, n: int, seed: int = 0, spread: bool = True) -> np.ndarray:
        """n targets in the region, shape (n, 2) [m], uniform by area.

        Args:
            n: Number of targets.
            seed: Seeds the draw; the same seed gives the same targets.
            spread: Scrambled Halton points (low discrepancy: demos cover the region evenly, as the
                paper's sampling "designed to ensure coverage") rather than i.i.d. uniform ones.
        """
        if n < 1:
            raise RegionError(f"need at least one target, got {n}")
        rng = np.random.default_rng(seed)
        if spread:
            from scipy.stats import qmc  # here, not at import: scipy.stats takes a third of a second to load

            halton = qmc.Halton(d=2, scramble=True, seed=rng)
            return sample_where(self.contains, self.workspace.box(), n, lambda shape: halton.random(shape[0]))
        return sample_where(self.contains, self.workspace.box(), n, rng.random)


TRAINING_BAND = Region("train", r_min=0.30, r_max=0.325, max_angle_deg=42.0)
"""The training region: a 25 mm band near R_val's outer rim on both sides of the base, within 42°
of the rest axis. The arm reaches it nearly straight, and the expert's hook wraps succeed there
reliably (like the paper's green band: narrow, well inside the feasible grasping workspace).
Its share of R_val is computed by :meth:`Region.share` (about 7 %)."""

WHOLE = Region("all")
"""R_val itself."""

REGIONS: dict[str, Region] = {r.name: r for r in (TRAINING_BAND, WHOLE)}


def region(name: str) -> Region:
    """Look up a named region ('train' or 'all')."""
    try:
        return REGIONS[name]
    except KeyError:
        raise RegionError(f"unknown region {name!r}; choose one of {', '.join(REGIONS)}") from None
