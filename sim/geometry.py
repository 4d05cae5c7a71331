"""Logarithmic-spiral geometry of a SpiRob: unit lengths, widths, joint and tendon-hole positions.

Everything here is a pure function of :class:`SpiralParams`. Units are SI (m, rad). Unit index ``i``
counts from the base (``i = 0``, hinged to the fixed mount) to the tip (``i = n_units - 1``); the
spiral's own angle index ``k = n_units - 1 - i`` counts from the tip, as in the SpiRobs design
equations:

- inner spiral ρ(θ) = a·e^{bθ}; central spiral (the elastic layer, where the joints sit)
  ρc(θ) = a·(1 + e^{2πb})/2 · e^{bθ};
- width d(θ) = a·e^{bθ}·(e^{2πb} − 1);
- unit k spans θ ∈ [kΔθ, (k+1)Δθ]; its axial length is the chord of the central spiral,
  l_k = ρc(kΔθ)·|γ·e^{iΔθ} − 1| with the unit-to-unit scale γ = e^{bΔθ}.

The default (a = 4.95 mm, b = 0.1764, Δθ = 30°, 24 units) is the official SpiRob design tool's
default: a 0.464 m arm, 10 mm wide at the tip and 92 mm at the base, which reaches the paper's
targets at r ≤ 0.35 m with its distal third free to wrap (see docs/design.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.errors import SimError


@dataclass(frozen=True)
class SpiralParams:
    """Parameters of the discretised logarithmic spiral.

    Attributes:
        a_m: Inner-spiral scale a [m].
        b: Spiral growth rate b [1/rad].
        dtheta_rad: Angle Δθ spanned by one unit [rad]; also the largest bend per joint.
        n_units: Number of units (= revolute DOF; the base unit is hinged to the mount).
        hole_tip_frac: Tendon-hole offset at the tip as a fraction of the tip half-width.
        hole_base_frac: Tendon-hole offset at the base as a fraction of the base half-width.
        face_angle_rad: Tilt α of the unit end faces that carry the holes [rad]; the hole sits
            e = offset·tan(α) from the joint so that the tendon span closes near the Δθ stop
            (α slightly above Δθ/2 lets the arm curl fully: with the holes on faces at Δθ/2 the span
            would close only at the stop itself; docs/design.md, "The arm").
        depth_frac: Out-of-plane thickness of a unit as a fraction of its width.
    """

    a_m: float = 4.95e-3
    b: float = 0.1764
    dtheta_rad: float = math.radians(30.0)
    n_units: int = 24
    hole_tip_frac: float = 0.5
    hole_base_frac: float = 0.9
    face_angle_rad: float = math.radians(20.0)
    depth_frac: float = 0.6

    def __post_init__(self) -> None:
        if not (self.a_m > 0 and math.isfinite(self.a_m)):
            raise SimError(f"spiral a_m must be a positive length in m, got {self.a_m!r}")
        if not (0.01 <= self.b <= 1.0):
            raise SimError(f"spiral b must be in [0.01, 1.0] 1/rad, got {self.b!r}")
        if not (math.radians(5) <= self.dtheta_rad <= math.radians(60)):
            raise SimError(f"dtheta_rad must be in [5°, 60°] (in rad), got {self.dtheta_rad!r}")
        if not (2 <= self.n_units <= 64):
            raise SimError(f"n_units must be an integer in [2, 64], got {self.n_units!r}")
        if not (0 < self.hole_tip_frac < 1 and 0 < self.hole_base_frac < 1):
            raise SimError("hole_tip_frac and hole_base_frac must be in (0, 1)")
        if not (0 < self.face_angle_rad < math.pi / 2):
            raise SimError("face_angle_rad must be in (0, π/2) rad")
        if not (0 < self.depth_frac <= 2):
            raise SimError("depth_frac must be in (0, 2]")

    @property
    def gamma(self) -> float:
        """Scale ratio γ = e^{bΔθ} between neighbouring units (base side larger)."""
        return math.exp(self.b * self.dtheta_rad)


@dataclass(frozen=True)
class UnitGeometry:
    """Per-unit geometry, base to tip. All arrays have shape (n_units,) and are in metres.

    Attributes:
        length: Axial length l_i of unit i along its central axis.
        width_prox: Width d at the unit's proximal (base-side) end face.
        width_dist: Width d at the unit's distal (tip-side) end face.
        depth: Out-of-plane thickness (the table-normal extent).
        joint_s: Arclength of unit i's proximal joint from the base joint (0 for the base unit).
        hole_prox: Lateral tendon-hole offset at the proximal end face.
        hole_dist: Lateral tendon-hole offset at the distal end face.
        inset_prox: Axial distance of the proximal hole from unit i's proximal joint.
        inset_dist: Axial distance of the distal hole from unit i's distal end.
    """

    length: np.ndarray
    width_prox: np.ndarray
    width_dist: np.ndarray
    depth: np.ndarray
    joint_s: np.ndarray
    hole_prox: np.ndarray
    hole_dist: np.ndarray
    inset_prox: np.ndarray
    inset_dist: np.ndarray

    @property
    def total_length(self) -> float:
        """Arm length L along the central axis [m]."""
        return float(self.length.sum())

    @property
    def width_mean(self) -> np.ndarray:
        """Mean of the two end widths per unit [m], shape (n_units,)."""
        return 0.5 * (self.width_prox + self.width_dist)


def central_radius(p: SpiralParams, theta: np.ndarray | float) -> np.ndarray:
    """Central-spiral radius ρc(θ) = a(1 + e^{2πb})/2 · e^{bθ} [m]."""
    return p.a_m * (1.0 + math.exp(2 * math.pi * p.b)) / 2.0 * np.exp(p.b * np.asarray(theta))


def width(p: SpiralParams, theta: np.ndarray | float) -> np.ndarray:
    """Full unit width d(θ) = a·e^{bθ}·(e^{2πb} − 1) [m]."""
    return p.a_m * np.exp(p.b * np.asarray(theta)) * (math.exp(2 * math.pi * p.b) - 1.0)


def taper_angle(p: SpiralParams) -> float:
    """Taper angle φ = 2·atan[b(e^{2πb}−1) / (√(1+b²)(e^{2πb}+1))] [rad]."""
    e = math.exp(2 * math.pi * p.b)
    return 2.0 * math.atan(p.b * (e - 1.0) / (math.sqrt(1.0 + p.b**2) * (e + 1.0)))


def unit_geometry(p: SpiralParams) -> UnitGeometry:
    """Discretise the spiral into ``p.n_units`` units, ordered base to tip.

    The tendon holes lie, in the straight pose, on a line from ``hole_tip_frac`` of the tip
    half-width to ``hole_base_frac`` of the base half-width (the official design tool's rule),
    each on a unit end face tilted by ``face_angle_rad``.
    """
    n = p.n_units
    k = np.arange(n)[::-1].astype(float)  # spiral index of unit i (tip k = 0), shape (n,)
    chord = abs(p.gamma * complex(math.cos(p.dtheta_rad), math.sin(p.dtheta_rad)) - 1.0)
    length = central_radius(p, k * p.dtheta_rad) * chord
    width_prox = width(p, (k + 1) * p.dtheta_rad)
    width_dist = width(p, k * p.dtheta_rad)
    joint_s = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    total = float(length.sum())
    tip_off = p.hole_tip_frac * width_dist[-1] / 2.0
    base_off = p.hole_base_frac * width_prox[0] / 2.0

    def offset(s: np.ndarray) -> np.ndarray:
        # Linear in arclength from the base joint (s = 0) to the tip end (s = L).
        return base_off + (tip_off - base_off) * (s / total)

    tan_a = math.tan(p.face_angle_rad)
    # Insets are solved on the straight line of holes; capped so the two holes of a short unit
    # never cross (a hole deeper than 45 % of the unit would leave no span between them).
    hole_prox = offset(joint_s)
    inset_prox = np.minimum(hole_prox * tan_a, 0.45 * length)
    hole_prox = offset(joint_s + inset_prox)
    hole_dist = offset(joint_s + length)
    inset_dist = np.minimum(hole_dist * tan_a, 0.45 * length)
    hole_dist = offset(joint_s + length - inset_dist)
    depth = p.depth_frac * 0.5 * (width_prox + width_dist)
    return UnitGeometry(
        length=length,
        width_prox=width_prox,
        width_dist=width_dist,
        depth=depth,
        joint_s=joint_s,
        hole_prox=hole_prox,
        hole_dist=hole_dist,
        inset_prox=inset_prox,
        inset_dist=inset_dist,
    )
