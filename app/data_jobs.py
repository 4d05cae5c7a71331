"""The page's dataset jobs' work: *Add demos where it fails* (``experiments.extend``) and *Refine this
demo* (``data.refine``), each on a snapshot of the dataset in a job thread (:mod:`app.jobs`).

Both report progress through the job's status and stop at the next rollout once cancelled; each
returns the demos it made (a cancelled extend job keeps those it had finished), the final state and
the error, for the job manager to hand over.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.jobs import JobStatus

Update = Callable[["JobStatus"], None] | None


class Cancelled(Exception):
    """Raised from a progress callback once the job is cancelled; its work stops there."""


def _advance(status: JobStatus, k: int, t0: float, cancel: threading.Event, on_update: Update) -> None:
    """``k`` more units of the job done: its step, elapsed time and ETA; raises Cancelled when cancelled."""
    with status.lock:
        status.step = min(status.total, status.step + k)
        status.elapsed_s = time.perf_counter() - t0
        status.eta_s = (status.total - status.step) * status.elapsed_s / status.step if status.step else None
    if on_update is not None:
        on_update(status)
    if cancel.is_set():
        raise Cancelled


def refine_job(status: JobStatus, snap: Path, rc: Any, cancel: threading.Event,
               on_update: Update) -> tuple[list[Any], str, str | None]:
    """Refine the demo ``status.settings["demo"]`` of ``snap`` with ``rc`` (a RefineConfig); a grasp
    found is the one demo returned."""
    from data import dataset
    from data.refine import Refiner

    t0 = time.perf_counter()
    try:
        ds = dataset.read(snap)
        demo = next(d for d in ds.demos if d.name == status.settings["demo"])
        res = Refiner(ds.cfg, rc).refine(demo, progress=lambda k: _advance(status, k, t0, cancel, on_update))
        with status.lock:
            status.settings["rescued"] = res.demo is not None
            status.settings["rms_change_n"] = round(res.rms_change_n, 3)
            status.settings["time_scale"] = round(res.time_scale, 3)
        return ([res.demo] if res.demo is not None else []), "done", None
    except Cancelled:
        return [], "cancelled", None
    except Exception as e:  # reported, never lost in the thread
        traceback.print_exc()
        return [], "failed", f"{type(e).__name__}: {e}"


def extend_job(status: JobStatus, policy: Any, snap: Path, out: Path, cancel: threading.Event,
               on_update: Update) -> tuple[list[Any], str, str | None]:
    """Add ``status.total`` expert demos where ``policy`` fails, on ``snap``; returns the demos made."""
    from data import dataset
    from data.expert import ExpertConfig
    from experiments.extend import extend

    t0 = time.perf_counter()
    n_source = len(dataset.read(snap))
    grown = out / "grown.h5"

    def on_rollout(_: int) -> None:
        if cancel.is_set():
            raise Cancelled

    try:
        seed = int(status.settings["seed"])
        # Target-only scoring (robust_m = 0): 5x fewer rollouts than the shipped demos' robust
        # search, so a page job adds a demo in ~10-15 s instead of about a minute.
        ecfg = ExpertConfig(seed=seed, stop_when_caged=False, restarts=0, robust_m=0.0)
        extend(policy, snap, grown, status.total, seed=seed, n_candidates=status.settings["candidates"],
               expert_cfg=ecfg, on_target=lambda res: _advance(status, int(res.success), t0, cancel, on_update),
               progress=on_rollout)
        return list(dataset.read(grown).demos[n_source:]), "done", None
    except Cancelled:
        partial = grown.with_name(grown.name + ".partial")
        return (list(dataset.read(partial).demos[n_source:]) if partial.exists() else []), "cancelled", None
    except Exception as e:  # reported, never lost in the thread
        traceback.print_exc()
        return [], "failed", f"{type(e).__name__}: {e}"
