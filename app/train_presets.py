"""The Train tab's presets: runs that say what they cost before they start.

A new user's first training run should not be a guess. Two presets cover what a person at the page
wants: a quick fine-tune of the policy in use on the working dataset (a warm start: the new demos
are learnt in a minute or two without forgetting the rest), and the shipped policy's recipe from
scratch (light DiT, patch 4, 20 000 steps; :mod:`policy.recipe`). *Custom* takes the model and
the iterations from the tab's fields, as before. Each preset's time is estimated from this
machine's own seconds per optimiser step (measured by a short probe, then by every finished run).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from policy.recipe import SHIPPED_CHECKPOINT
from policy.recipe import SHIPPED_RECIPE as SHIPPED_TRAIN
from sim.limits import APP_LR, APP_PATCH


@dataclass(frozen=True)
class TrainPreset:
    """One way to train from the page.

    Attributes:
        name: Its key (``quick`` | ``shipped`` | ``custom``).
        label: What the dropdown shows.
        model: The network (None: the policy in use's, which a warm start must keep).
        iters: Optimiser steps (None: the tab's field).
        lr: Adam learning rate.
        warm: Start from the policy in use's weights and normalisation (a fine-tune).
        patch: Temporal patch of the DiT (ignored with ``warm``: the policy in use's).
        checkpoint: Which weights join the list: ``best`` (lowest validation MSE) or ``last``.
    """

    name: str
    label: str
    model: str | None
    iters: int | None
    lr: float
    warm: bool
    patch: int = APP_PATCH
    checkpoint: str = "best"


PRESETS: dict[str, TrainPreset] = {p.name: p for p in (
    # A fine-tune at a tenth of the recipe's rate: 400 steps move the weights toward the new demos
    # without undoing 20 000 steps of training (the preset's check is measured in docs/app.md).
    TrainPreset("quick", "Quick fine-tune of the policy in use", None, 400, 1e-4, True, checkpoint="last"),
    TrainPreset("shipped", "The shipped recipe, from scratch", SHIPPED_TRAIN["model"], int(SHIPPED_TRAIN["iters"]),
                float(SHIPPED_TRAIN["lr"]), False, int(SHIPPED_TRAIN["patch"]), SHIPPED_CHECKPOINT),
    TrainPreset("custom", "Custom (model and iterations below)", None, None, APP_LR, False),
)}
DEFAULT_PRESET = "quick"


def duration_text(seconds: float) -> str:
    """A time as a person reads it: ``40 s``, ``3.5 min``, ``1.2 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def eta_text(iters: int, seconds: float | None, source: str) -> str:
    """The preset's cost line: the run's estimated time on this machine, and where it comes from."""
    if seconds is None:
        return f"{iters} optimiser steps; timing this machine…"
    return f"about **{duration_text(seconds)}** on this machine ({iters} steps, {source})"


def basin_eta_text(n: int, per: int, s_per_rollout: float | None, grows: bool) -> str:
    """A basin run's cost line: ``n`` demos each played at ``per`` targets around its own (``grows``:
    the new demos a warm start adds to the policy in use, which keeps the rest and what it learnt)."""
    head = (f"adds the working dataset's {n} demos that the policy in use lacks to its memory, keeping its basins "
            "and what it learnt; each new demo is played" if grows else
            f"replay with measured basins: no training; each of about {n} demos is played")
    cost = f"{per * n} rollouts" + (f", about {duration_text(s_per_rollout * per * n)}" if s_per_rollout else "")
    return f"{head} at {per} targets around its own ({cost})."


def grows_basin(preset: TrainPreset, policy: Any) -> bool:
    """Whether ``preset`` started with ``policy`` in use adds demos to a basin policy (its warm start)
    rather than training weights."""
    return preset.warm and policy is not None and policy.kind == "basin"
