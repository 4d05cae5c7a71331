"""From demos to training tensors, and the normalisation that travels in every checkpoint.

An action sequence is U = I^-1(I(recording)) with a third channel holding the duration T, so the
policy generates T together with the forces (a (N, 3) sequence; T is read back as the channel mean).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from data.curves import N_SAMPLES
from data.demo import Demo
from sim.workspace import Workspace

CHANNELS = 3
"""F_left, F_right [N] and the duration T [s] repeated over the sequence."""
RANGE_EPS = 1e-4
"""Smallest range used for min–max scaling (a constant channel would otherwise divide by zero)."""
MIN_DURATION_S = 0.2


@dataclass(frozen=True)
class Normalizer:
    """Affine maps to [-1, 1]: forces and duration from the training demos' range (min–max), the
    target from R_val's bounding box — the task's range, not the demos', so targets far outside
    the narrow training region still map into [-1, 1] instead of to ±10.

    Attributes:
        lo, hi: Per-channel range of the action sequence (3,) — F_left, F_right [N], T [s].
        target_lo, target_hi: Range of (x, z) [m].
        f_max_n: Forces are clipped to [0, f_max_n] after unnormalising.
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    target_lo: tuple[float, float]
    target_hi: tuple[float, float]
    f_max_n: float

    @classmethod
    def fit(cls, actions: np.ndarray, workspace: Workspace, f_max_n: float) -> Normalizer:
        """From training actions (n, N, 3) and the workspace."""
        lo = actions.reshape(-1, CHANNELS).min(axis=0)
        hi = actions.reshape(-1, CHANNELS).max(axis=0)
        hi = np.maximum(hi, lo + RANGE_EPS)
        return cls(tuple(lo.tolist()), tuple(hi.tolist()), (workspace.x_min, workspace.z_min),
                   (workspace.x_max, workspace.r_out), float(f_max_n))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        return cls(tuple(d["lo"]), tuple(d["hi"]), tuple(d["target_lo"]), tuple(d["target_hi"]), float(d["f_max_n"]))

    def actions(self, u: np.ndarray) -> np.ndarray:
        """Physical (…, 3) → [-1, 1]."""
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return 2.0 * (u - lo) / (hi - lo) - 1.0

    def unactions(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[-1, 1] (…, N, 3) → forces (…, N, 2) [N] clipped to [0, F_max], durations (…,) [s]."""
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        u = (np.asarray(a) + 1.0) * 0.5 * (hi - lo) + lo
        forces = np.clip(u[..., :2], 0.0, self.f_max_n)
        durations = np.maximum(u[..., 2].mean(axis=-1), MIN_DURATION_S)
        return forces, durations

    def targets(self, o: np.ndarray) -> np.ndarray:
        """(…, 2) [m] → [-1, 1] over R_val's bounding box."""
        lo, hi = np.asarray(self.target_lo), np.asarray(self.target_hi)
        return 2.0 * (np.asarray(o) - lo) / (hi - lo) - 1.0


def demo_actions(demos: Sequence[Demo], f_max_n: float, n: int = N_SAMPLES) -> np.ndarray:
    """Physical action sequences (k, n, 3): I^-1(I(recording)) and the duration channel."""
    out = np.empty((len(demos), n, CHANNELS))
    for i, d in enumerate(demos):
        out[i, :, :2] = d.resampled(f_max_n, n)
        out[i, :, 2] = d.duration_s
    return out


def mirror(actions: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mirror images: (x, z) → (−x, z) with the two tendons swapped.

    The arm, its tendons and the table are symmetric about the x = 0 plane, so a demo mirrored this
    way is an exact demo of the mirrored target (a mirrored rollout ends within one link of the mirror
    image of the original: docs/policy.md, "Mirror augmentation").
    """
    m_actions = actions[..., [1, 0, 2]]
    m_targets = targets * np.array([-1.0, 1.0])
    return m_actions, m_targets


def replay_memory(targets: np.ndarray, actions: np.ndarray, with_mirror: bool) -> tuple[np.ndarray, np.ndarray]:
    """A replay policy's memory: the demos (targets (m, 2) [m], actions (m, N, 3)), then, with
    ``with_mirror``, their mirror images in the same order (as the training set is laid out)."""
    if not with_mirror:
        return targets, actions
    m_actions, m_targets = mirror(actions, targets)
    return np.concatenate([targets, m_targets]), np.concatenate([actions, m_actions])


@dataclass(frozen=True)
class TrainingSet:
    """Normalised tensors: actions (k, N, 3) and targets (k, 2), float32."""

    actions: torch.Tensor
    targets: torch.Tensor

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def build_set(actions: np.ndarray, targets: np.ndarray, norm: Normalizer, augment_mirror: bool) -> TrainingSet:
    """Normalise (and optionally add the mirror images of) physical actions (k, N, 3) and targets (k, 2)."""
    if augment_mirror:
        ma, mt = mirror(actions, targets)
        actions, targets = np.concatenate([actions, ma]), np.concatenate([targets, mt])
    return TrainingSet(
        torch.as_tensor(norm.actions(actions), dtype=torch.float32),
        torch.as_tensor(norm.targets(targets), dtype=torch.float32),
    )
