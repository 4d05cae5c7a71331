"""The policies one app knows: the shipped default, those trained in the page, one given at start.

Exactly one (or none) is in use. A training run adds its policy to the list and never takes over
the one in use by itself; the user picks (page or ``POST /api/policies/select``). Each entry says how
good it is as far as it is known: the shipped policy carries its measured success rates (written
by ``make policy``), a trained one its validation loss.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SHIPPED_ID = "default"


@dataclass
class PolicyEntry:
    """One selectable policy.

    Attributes:
        id: Stable name in the list ("default", a training job's id, "loaded").
        label: What the page shows.
        source: "shipped" | "trained" | "loaded".
        policy: The loaded ``policy.policy.Policy``.
        checkpoint: Where it was loaded from or saved to.
        val: Best validation MSE of its training run, if known.
        measured: Measured success rates (``make policy``'s record), if any.
        settings: Training settings (model, iterations, ...), if known.
        check: Its check on the page's fixed target set (:mod:`policy.check`), once made.
        warning: Why it checked worse than the policy in use when it was trained, if it did.
    """

    id: str
    label: str
    source: str
    policy: Any = field(repr=False)
    checkpoint: str | None = None
    val: float | None = None
    measured: dict[str, Any] | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    check: dict[str, Any] | None = None
    warning: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "label": self.label, "source": self.source, "kind": self.policy.kind,
                "model": self.settings.get("model", self.policy.kind), "params": self.policy.num_params(),
                "checkpoint": self.checkpoint, "val": self.val, "measured": self.measured,
                "check": self.check, "warning": self.warning, "summary": summary(self), **{k: v for k, v in self.settings.items() if k not in ("model",)}}


def summary(e: PolicyEntry) -> str:
    """One line on how good the policy is, in words."""
    parts = []
    m = e.measured or {}
    for key, where in (("r_val_verify", "of uniform R_val targets, best of {verify} verified"),
                       ("r_val", "of uniform R_val targets, one open-loop sample"),
                       ("band", "of training-band targets, one open-loop sample")):
        if key in m:
            r = m[key]
            parts.append(f"{100 * r['success_rate']:.1f} % {where.format(**r)} (n = {r['n']})")
    if e.check is not None:
        c = e.check
        parts.append(f"checked on {c['one_sample']['n']} fixed targets: one sample {100 * c['one_sample']['success_rate']:.0f} %, "
                     f"best of {c['set']['best_of']} {100 * c['best_of']['success_rate']:.0f} %")
    if e.val is not None:
        parts.append(f"validation MSE {e.val:.4f}")
    return "; ".join(parts) or "not measured yet"


def validation_score(policy: Any) -> float | None:
    """The validation MSE of the checkpoint's weights (older checkpoints: the best its run recorded),
    if it is a finite number."""
    val = policy.meta.get("val", policy.meta.get("best_val"))
    return float(val) if isinstance(val, (int, float)) and math.isfinite(val) else None


def measured_record(checkpoint: Path) -> dict[str, Any] | None:
    """The success rates stored beside a checkpoint (``<name>.json``'s ``measured``), if any."""
    side = checkpoint.with_suffix(".json")
    if not side.is_file():
        return None
    try:
        return json.loads(side.read_text()).get("measured")
    except (OSError, ValueError, AttributeError):
        return None


class PolicyRegistry:
    """The list of policies and which one is in use; thread-safe (the API and every browser call it)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._entries: dict[str, PolicyEntry] = {}
        self._in_use: str | None = None

    def add(self, entry: PolicyEntry, use: bool = False) -> PolicyEntry:
        """List ``entry`` (replacing one of the same id); ``use`` also puts it in use."""
        with self._lock:
            self._entries[entry.id] = entry
            if use:
                self._in_use = entry.id
            return entry

    def use(self, entry_id: str) -> PolicyEntry | None:
        """Put the listed policy ``entry_id`` in use; None if there is no such entry."""
        with self._lock:
            if entry_id not in self._entries:
                return None
            self._in_use = entry_id
            return self._entries[entry_id]

    def get(self, entry_id: str) -> PolicyEntry | None:
        with self._lock:
            return self._entries.get(entry_id)

    @property
    def current(self) -> PolicyEntry | None:
        with self._lock:
            return self._entries.get(self._in_use) if self._in_use is not None else None

    @property
    def in_use(self) -> str | None:
        with self._lock:
            return self._in_use

    def entries(self) -> list[PolicyEntry]:
        with self._lock:
            return list(self._entries.values())


def run_config_markdown(e: PolicyEntry) -> str:
    """A policy's training config for the page: its run's config.json (beside the checkpoint), or,
    for a checkpoint from before runs wrote one, the training settings the checkpoint carries."""
    cfg_path = Path(e.checkpoint).parent / "config.json" if e.checkpoint else None
    if cfg_path is not None and cfg_path.is_file():
        body, where = json.loads(cfg_path.read_text()), f"`{cfg_path.name}` of the run (repeat it with "\
            "`spiroflow train --config` on that file)"
    else:
        meta = getattr(e.policy, "meta", {}) or {}
        body = {"train": meta.get("train_config"), "dataset": Path(str(meta.get("dataset", ""))).name or None,
                "step": meta.get("step"), "n_train_demos": meta.get("n_train_demos")}
        where = "the checkpoint's own record (it was trained before runs wrote a config.json)"
    return f"**{e.label}**: from {where}.\n\n```json\n{json.dumps(body, indent=1, sort_keys=True)}\n```"
