"""Grasp metrics: enclosure of the fixed object and the caging pull test, as pure functions of MjData."""

from __future__ import annotations

import math
from collections.abc import Collection, Iterator
from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np

MIN_LINKS = 4
"""Links that must touch the object for ``enclosed``: 2–3-link pinches (mid-body against the tip
spiral) score ≤ 3 in every open-loop variant the prototypes tried, real wraps 4–12."""
MIN_COVERAGE_DEG = 180.0
"""Angular coverage of the contact points about the object axis for ``enclosed``: with less than a
half circle the object can leave through the gap; pinches reach 100–175°, wraps 200–290°."""
MIN_WINDING_DEG = 300.0
"""Alternative to the coverage rule: the chain winds this far around the object centre (with
``MIN_LINKS`` contacts) — it surrounds the object even where few contacts fall on its far side."""
PULL_FORCE_N = 0.5
"""Caging pull on the released object: 10× the 50 g object's table friction, enough to drag an
un-caged object centimetres within a second, small next to the 0–15 N tendon tensions."""
PULL_DURATION_S = 1.0
"""How long each of the 8 caging pulls lasts."""
PULL_DIRECTIONS = 8
"""Number of pull directions, evenly spaced in the table plane."""
CAGE_MAX_SLIP_M = 0.04
"""Largest slip of the object relative to the link that held it (the most distal link in contact)
for ``caged``: good wraps slip 10–30 mm as the compliant arm gives; an object that escapes is
dragged 0.2 m or more in the pull second."""


@dataclass(frozen=True)
class GraspResult:
    """Outcome of one open-loop grasp.

    Attributes:
        enclosed: ≥ MIN_LINKS links touch the object and their contacts cover ≥ MIN_COVERAGE_DEG
            (or the chain winds ≥ MIN_WINDING_DEG) at the end of the hold.
        caged: The enclosed object, released as a free body and pulled with PULL_FORCE_N in
            PULL_DIRECTIONS directions, slips at most CAGE_MAX_SLIP_M relative to the arm.
        links_in_contact: Distinct links touching the object.
        coverage_deg: 360° minus the largest angular gap between contact points about the object.
        winding_deg: Signed unwrapped angle swept by the chain about the object, base to tip
            (positive counter-clockwise seen with x right and z up).
        min_distance_m: Smallest object–link distance (0 when touching).
        max_slip_m: Largest slip over the caging pulls (NaN when not tested).
        stable: Every state stayed finite.
    """

    enclosed: bool
    caged: bool
    links_in_contact: int
    coverage_deg: float
    winding_deg: float
    min_distance_m: float
    max_slip_m: float = math.nan
    stable: bool = True

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes None)."""
        d = asdict(self)
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}

    def __eq__(self, other: object) -> bool:
        # NaN-aware equality so batched results compare equal to single-Env results.
        if not isinstance(other, GraspResult):
            return NotImplemented
        a, b = asdict(self), asdict(other)
        return all(
            (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])) or a[k] == b[k] for k in a
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class ModelIndex:
    """Ids needed to read contacts and the chain from MjData, looked up once per model."""

    unit_bodies: np.ndarray
    object_body: int
    tip_site: int
    n_units: int
    object_geoms: frozenset[int] = frozenset()

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ModelIndex:
        """Look up the unit bodies ``u0..`` , the ``object`` body and the ``tip`` site."""
        units: list[int] = []
        while True:
            try:
                units.append(model.body(f"u{len(units)}").id)
            except KeyError:
                break
        try:
            obj = model.body("object").id
        except KeyError:
            obj = -1
        geoms = frozenset(int(g) for g in np.flatnonzero(model.geom_bodyid == obj)) if obj >= 0 else frozenset()
        return cls(np.array(units), obj, model.site("tip").id, len(units), geoms)


def touching(model: mujoco.MjModel, data: mujoco.MjData, geoms: Collection[int], dist_m: float = 1e-4
             ) -> Iterator[tuple[int, Any]]:
    """The contacts between one of ``geoms`` and a geom that is not, closer than ``dist_m`` [m]:
    (the other geom's id, the MjContact). The one contact filter of the package."""
    for c in data.contact[: data.ncon]:
        a, b = c.geom1 in geoms, c.geom2 in geoms
        if a != b and c.dist <= dist_m:
            yield (int(c.geom2) if a else int(c.geom1)), c


def object_contacts(model: mujoco.MjModel, data: mujoco.MjData, idx: ModelIndex) -> tuple[np.ndarray, np.ndarray]:
    """Robot–object contacts: (link index per contact (k,), contact point (k, 3) [m])."""
    links, points = [], []
    first = int(idx.unit_bodies[0]) if idx.n_units else 0
    for other, c in touching(model, data, idx.object_geoms, dist_m=1e-4):
        link = int(model.geom_bodyid[other]) - first
        if 0 <= link < idx.n_units:
            links.append(link)
            points.append(np.array(c.pos))
    return np.array(links, dtype=int), np.array(points).reshape(-1, 3)


def coverage_deg(points_xz: np.ndarray, center_xz: np.ndarray) -> float:
    """360° minus the largest angular gap between contact points about the centre; 0 for < 2 points."""
    if len(points_xz) < 2:
        return 0.0
    d = points_xz - center_xz
    ang = np.sort(np.degrees(np.arctan2(d[:, 1], d[:, 0])))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 360.0]))
    return float(360.0 - gaps.max())


def winding_deg(chain_xz: np.ndarray, center_xz: np.ndarray) -> float:
    """Signed unwrapped angle swept by the chain points (base to tip) about the centre [deg].

    Angles are measured with atan2(z, x), i.e. counter-clockwise with x right and z up.
    """
    d = chain_xz - center_xz
    ang = np.arctan2(d[:, 1], d[:, 0])
    step = np.angle(np.exp(1j * np.diff(ang)))  # wrapped increments in (-π, π]
    return float(np.degrees(step.sum()))


def chain_points(data: mujoco.MjData, idx: ModelIndex) -> np.ndarray:
    """Unit origins (hinges) base to tip plus the tip point, projected on the table: (n+1, 2) in (x, z)."""
    pts = np.vstack([data.xpos[idx.unit_bodies], data.site_xpos[idx.tip_site][None, :]])
    return pts[:, [0, 2]]


def min_object_distance(model: mujoco.MjModel, data: mujoco.MjData, idx: ModelIndex, cutoff: float = 0.5) -> float:
    """Smallest signed distance between any link geom and any object geom [m], clipped at 0 below."""
    obj_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == idx.object_body and model.geom_contype[g]]
    unit_set = set(idx.unit_bodies.tolist())
    link_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in unit_set]
    best = cutoff
    for g1 in link_geoms:
        for g2 in obj_geoms:
            best = min(best, mujoco.mj_geomDistance(model, data, g1, g2, cutoff, None))
    return max(0.0, float(best))


def enclosure(
    model: mujoco.MjModel, data: mujoco.MjData, idx: ModelIndex, center_xz: np.ndarray
) -> tuple[int, float, float, float, int]:
    """Enclosure measures of the current state (MjData after mj_forward).

    Returns:
        (links_in_contact, coverage_deg, winding_deg, min_distance_m, most distal link in
        contact or -1).
    """
    links, points = object_contacts(model, data, idx)
    n_links = len(set(links.tolist()))
    cov = coverage_deg(points[:, [0, 2]], center_xz)
    wind = winding_deg(chain_points(data, idx), center_xz)
    dist = 0.0 if n_links else min_object_distance(model, data, idx)
    return n_links, cov, wind, dist, int(links.max()) if n_links else -1


def is_enclosed(links_in_contact: int, coverage: float, winding: float) -> bool:
    """The ``enclosed`` rule: ≥ MIN_LINKS links and (coverage ≥ MIN_COVERAGE_DEG or |winding| ≥ MIN_WINDING_DEG)."""
    return links_in_contact >= MIN_LINKS and (coverage >= MIN_COVERAGE_DEG or abs(winding) >= MIN_WINDING_DEG)


def pull_directions() -> np.ndarray:
    """Unit pull directions in the table plane, shape (PULL_DIRECTIONS, 2) in (x, z)."""
    a = 2 * np.pi * np.arange(PULL_DIRECTIONS) / PULL_DIRECTIONS
    return np.column_stack([np.cos(a), np.sin(a)])


def object_in_link_frame(data: mujoco.MjData, link_body: int, object_body: int) -> np.ndarray:
    """Object origin expressed in the frame of ``link_body`` [m], shape (3,)."""
    rot = data.xmat[link_body].reshape(3, 3)
    return rot.T @ (data.xpos[object_body] - data.xpos[link_body])


def judge(
    model: mujoco.MjModel, data: mujoco.MjData, idx: ModelIndex, target: tuple[float, float]
) -> tuple[GraspResult, int]:
    """Enclosure verdict of the state in ``data`` (the end of a hold), without the caging test.

    Restores the object's mocap position from ``target`` (rollout states do not carry it) and runs
    ``mj_forward``. Returns (the result with ``caged`` False, the most distal link in contact or -1).
    """
    # MuJoCo resets the data itself when it diverges, so finiteness alone can hide a blow-up.
    diverged = data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
    stable = bool(np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))) and not diverged
    if not stable:
        return GraspResult(False, False, 0, 0.0, 0.0, math.inf, stable=False), -1
    data.mocap_pos[0] = (target[0], 0.0, target[1])
    mujoco.mj_forward(model, data)
    links, cov, wind, dist, ref = enclosure(model, data, idx, np.array(target))
    return GraspResult(is_enclosed(links, cov, wind), False, links, cov, wind, dist, math.nan, True), ref
