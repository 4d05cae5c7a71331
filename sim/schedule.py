"""Piecewise force schedules: smooth ramps between tendon-tension set points, and the scripted grasp."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim.errors import SimError


def smoothstep(u: np.ndarray) -> np.ndarray:
    """C¹ ramp 3u² − 2u³ on [0, 1], clamped outside."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class RampSchedule:
    """Tendon tensions that ramp smoothly from one set point to the next.

    Attributes:
        durations: Length of each ramp phase, shape (k,) [s].
        forces: Tension reached at the end of each phase, shape (k, 2) [N] (left, right);
            the schedule starts at zero tension.
    """

    durations: tuple[float, ...]
    forces: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        if len(self.durations) != len(self.forces) or not self.durations:
            raise SimError("a schedule needs as many set points as phase durations (at least one)")
        if any(not (d > 0 and np.isfinite(d)) for d in self.durations):
            raise SimError(f"phase durations must be positive seconds, got {self.durations}")
        if any(len(f) != 2 for f in self.forces):
            raise SimError("each set point is a (left, right) pair of tensions in N")

    @classmethod
    def of(cls, phases: npt.ArrayLike) -> RampSchedule:
        """From rows (duration_s, F_left_N, F_right_N)."""
        arr = np.asarray(phases, dtype=float).reshape(-1, 3)
        return cls(tuple(arr[:, 0].tolist()), tuple(map(tuple, arr[:, 1:].tolist())))

    @property
    def duration(self) -> float:
        """Total duration T [s]."""
        return float(sum(self.durations))

    def __call__(self, t: npt.ArrayLike) -> np.ndarray:
        """Tensions at times t (n,) [s] → (n, 2) [N]; constant after the last phase."""
        t = np.asarray(t, dtype=float).reshape(-1)
        ends = np.cumsum(self.durations)
        starts = ends - np.asarray(self.durations)
        points = np.vstack([np.zeros((1, 2)), np.asarray(self.forces, dtype=float)])  # (k+1, 2)
        out = np.repeat(points[:1], len(t), axis=0)
        for j in range(len(self.durations)):
            w = smoothstep((t - starts[j]) / self.durations[j])[:, None]
            active = (t >= starts[j])[:, None]
            out = np.where(active, points[j] + w * (points[j + 1] - points[j]), out)
        return out


DEFAULT_TARGET = (-0.144, 0.317)
"""Target (x, z) [m] the scripted grasp was tuned for: the outer band of R_val, left of the base."""

SCRIPTED_PHASES = (
    # (duration s, F_near N, F_far N)
    (0.75, 0.33, 0.0),  # pack: a light near-side curl so the tip spiral starts to coil
    (0.70, 9.6, 9.4),  # approach: co-contract hard; the small near bias swings the arm past the object
    (1.20, 1.0, 6.0),  # wrap: release the near tendon, the far tendon hooks the tip around the object
    (0.75, 1.0, 6.0),  # settle before the hold
)


def scripted_grasp(target: tuple[float, float] = DEFAULT_TARGET) -> RampSchedule:
    """The hand-written schedule (pack, approach, wrap) that grasps the 30 mm cylinder at DEFAULT_TARGET.

    For a target right of the base (x > 0) the tendons are swapped, which mirrors the motion.
    Tuned for DEFAULT_TARGET (it also encloses targets within ±5 mm of it); elsewhere it is only
    a starting point — the expert demonstrator optimises a schedule per target.
    """
    rows = np.array(SCRIPTED_PHASES)
    if target[0] > 0:
        rows = rows[:, [0, 2, 1]]
    return RampSchedule.of(rows)
