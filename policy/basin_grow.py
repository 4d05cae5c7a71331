"""Adding demos to a basin policy: what it has learnt is kept, and only the new demos are measured.

A basin policy's basins hold more than the ring of offsets it was measured at: every verified try
of ``spiroflow improve`` is a measurement too (``policy.basins.add_tries``). Measuring the whole
memory again after one new demo would cost every demo's 25 rollouts and drop what the tries taught.
So the Train tab's quick preset, on a basin policy in use, grows it instead: the demos it already
holds keep their rows, and each new demo's basin is measured at the ring offsets. This is the
basin kind's warm start.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from policy.actions import demo_actions, replay_memory
from policy.basins import padded
from policy.policy import Policy
from policy.split import load_demos


def _key(target: np.ndarray, actions: np.ndarray) -> tuple[bytes, bytes]:
    return np.asarray(target, dtype=float).tobytes(), np.asarray(actions, dtype=float).tobytes()


SAMPLING_KEYS = ("flow_from",)
"""Model-config keys that say how a policy samples, not what was trained or measured: a warm start
keeps its parent's and never compares them (``flow_from``: where the flow beside a basin policy
takes over from its demos)."""


def trained_config(model_config: dict | None) -> dict | None:
    """``model_config`` without its :data:`SAMPLING_KEYS`."""
    return None if model_config is None else {k: v for k, v in model_config.items() if k not in SAMPLING_KEYS}


def kept_config(parent: Policy | None, model_config: dict | None) -> dict | None:
    """The config of a warm start from ``parent``: ``model_config`` with the parent's sampling settings."""
    if parent is None or model_config is None or parent.model_config is None:
        return model_config
    return {**model_config, **{k: parent.model_config[k] for k in SAMPLING_KEYS if k in parent.model_config}}


def parent_demos(parent: Policy) -> int:
    """How many of the parent's memory rows are its demos (the rest, in a mirrored memory, are their
    mirror images in the same order)."""
    assert parent.memory is not None
    return len(parent.memory[0]) // 2 if parent_mirrored(parent) else len(parent.memory[0])


def parent_mirrored(parent: Policy) -> bool:
    return bool(parent.meta.get("train_config", {}).get("mirror", True))


def new_demos(parent: Policy, targets: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(m,) bool: which demos (targets (m, 2) [m], physical actions (m, N, 3)) the parent's memory
    does not hold already, exactly (the same target and the same actions)."""
    assert parent.memory is not None
    n = parent_demos(parent)
    held = {_key(t, a) for t, a in zip(parent.memory[0][:n], parent.memory[1][:n], strict=True)}
    return np.array([_key(t, a) not in held for t, a in zip(targets, actions, strict=True)], dtype=bool)


def grown_memory(parent: Policy, targets: np.ndarray, actions: np.ndarray,
                 mirrored_memory: bool) -> tuple[np.ndarray, np.ndarray]:
    """The parent's memory with the new demos (targets (n, 2), actions (n, N, 3)) added, laid out as
    a trained memory is: the demos (the parent's, then the new), then their mirror images in the
    same order when ``mirrored_memory``. (targets (M, 2), actions (M, N, 3))."""
    assert parent.memory is not None
    if parent_mirrored(parent) != mirrored_memory:
        raise ValueError("the parent's memory and this run differ in mirroring")
    pt, pa = parent.memory
    nt, na = replay_memory(targets, actions, mirrored_memory)
    h, n = parent_demos(parent), len(targets)
    return (np.concatenate([pt[:h], nt[:n], pt[h:], nt[n:]]), np.concatenate([pa[:h], na[:n], pa[h:], na[n:]]))


def _rows(offs: np.ndarray, outs: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    keep = ~np.isnan(outs)
    return [(o[k], s[k]) for o, s, k in zip(offs, outs, keep, strict=True)]


def joined(parent: Policy, new: tuple[np.ndarray, np.ndarray], n_new: int) -> tuple[np.ndarray, np.ndarray]:
    """The basins of :func:`grown_memory`'s memory: the parent's rows (its measurements and learnt
    tries) and the new demos' measured basins ``new`` ((R, P, 2) offsets [m], (R, P) outcomes; R is
    ``n_new``, or ``2·n_new`` with their mirrors after them), in the grown memory's row order, each
    row padded with NaN (not measured) to the longest. (offsets (M, P', 2), outcomes (M, P'))."""
    assert parent.basins is not None
    old, fresh = _rows(*parent.basins), _rows(*new)
    if parent_mirrored(parent):
        h = len(old) // 2
        rows = old[:h] + fresh[:n_new] + old[h:] + fresh[n_new:]
    else:
        rows = old + fresh
    return padded(rows)


def added(parent: Policy, demos: list, f_max_n: float) -> tuple[np.ndarray, np.ndarray]:
    """The demos a warm start from ``parent`` adds: targets (n, 2) [m] and physical actions (n, N, 3)
    of those of ``demos`` that its memory lacks."""
    if not demos:
        return np.zeros((0, 2)), np.zeros((0, 0, 3))
    targets, acts = np.array([d.target for d in demos]), demo_actions(demos, f_max_n)
    new = new_demos(parent, targets, acts)
    return targets[new], acts[new]


def missing(parent: Policy, data: str | Path) -> int:
    """How many training demos of the dataset at ``data`` (``policy.split``: its held-out demos stay
    out) a warm start from ``parent`` would add (and measure)."""
    return len(added(parent, load_demos(data)[1], parent.f_max_n)[0])
