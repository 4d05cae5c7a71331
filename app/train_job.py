"""What a page training job needs beyond the job machinery: its settings, its time per step on this
machine, and the check that follows it (:mod:`policy.check`), against the policy in use.
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pathlib import Path

    from app.jobs import JobStatus
    from policy.check import CheckSet

StepKey = tuple[str, int, str]
"""(model, patch, device) of a run: what its time per step depends on."""
PROBE_STEPS = 3


@dataclass(frozen=True)
class CheckSpec:
    """The check a training job makes when its run ends.

    Attributes:
        cset: The targets and draws.
        ref_id: The policy in use when the job started (None: there was none).
        ref_policy: That policy.
        ref_check: Its check on ``cset`` if already known (else the job makes it).
    """

    cset: CheckSet
    ref_id: str | None = None
    ref_policy: Any = None
    ref_check: dict[str, Any] | None = None

    @property
    def rollouts(self) -> int:
        """Rollouts the job's check runs: the new policy's, and the reference's when not yet known."""
        ref = self.ref_policy is not None and self.ref_check is None
        return self.cset.rollouts * (2 if ref else 1)


def train_config(model: str, iters: int, seed: int, lr: float, patch: int, exclude_bad: bool,
                 val_every: int, init: Any = None) -> Any:
    """The run's :class:`policy.train.TrainConfig`; a fine-tune (``init``) keeps the model and patch
    of the policy it starts from, as it must."""
    from policy.train import TrainConfig

    if init is not None:
        tc = init.meta.get("train_config", {})
        model, patch = str(tc.get("model", init.kind)), int(tc.get("patch", patch))
    return TrainConfig(model=model, iters=int(iters), seed=int(seed), lr=lr, patch=patch, val_every=val_every,
                       exclude_quality=("bad",) if exclude_bad else ())


@dataclass(frozen=True)
class Estimate:
    """What a run costs on this machine.

    Attributes:
        step_s: Seconds per optimiser step.
        val_s: Seconds per validation (made every ``val_every`` steps and at the end); 0 when
            ``step_s`` is a whole run's mean, which already holds them.
        source: Where the numbers come from, in words.
    """

    step_s: float
    val_s: float
    source: str

    def seconds(self, iters: int) -> float:
        """The run's time [s] at the page's validation interval."""
        return iters * self.step_s + (iters // val_every(iters) + 1) * self.val_s


def val_every(iters: int) -> int:
    """The page's validation interval for a run of ``iters`` steps (four validations, at most 250 steps apart)."""
    return max(1, min(250, int(iters) // 4 or 1))


class StepTimes:
    """This machine's cost of training per (model, patch, device): a short probe until a run has
    finished, then that run's own mean."""

    def __init__(self) -> None:
        self._s: dict[StepKey, Estimate] = {}
        self._lock = threading.Lock()

    def get(self, key: StepKey) -> Estimate | None:
        with self._lock:
            return self._s.get(key)

    def record(self, key: StepKey, seconds: float, steps: int) -> None:
        """A finished run's mean time per step, validations included."""
        if steps > 0:
            with self._lock:
                self._s[key] = Estimate(seconds / steps, 0.0, f"measured by this app's last {key[0]} run")

    def probe(self, data_path: Path, key: StepKey) -> Estimate:
        """Time a few optimiser steps and one validation of a fresh run on ``data_path``, in a thread at
        the training jobs' lower priority, as they run (a known estimate is returned as is)."""
        known = self.get(key)
        if known is not None:
            return known
        box: list[Estimate | BaseException] = []
        th = threading.Thread(target=self._time, args=(data_path, key, box), name="train-probe", daemon=True)
        th.start()
        th.join()
        if isinstance(box[0], BaseException):
            raise box[0]
        with self._lock:
            return self._s.setdefault(key, box[0])

    @staticmethod
    def _time(data_path: Path, key: StepKey, box: list[Estimate | BaseException]) -> None:
        from app.jobs import BATCH_NICE
        from policy.train import Trainer
        from sim.rollout import lower_thread_priority

        try:
            lower_thread_priority(BATCH_NICE)
            model, patch, device = key
            cfg = train_config(model, PROBE_STEPS + 1, 0, 1e-3, patch, False, 1000)
            with tempfile.TemporaryDirectory() as tmp:
                tr = Trainer(data_path, cfg, tmp, device=device)
                tr.step()  # the first step allocates; it is not what the others cost
                t0 = time.perf_counter()
                for _ in range(PROBE_STEPS):
                    tr.step()
                t1 = time.perf_counter()
                tr.validate()
                t2 = time.perf_counter()
            box.append(Estimate((t1 - t0) / PROBE_STEPS, t2 - t1, f"timed over {PROBE_STEPS} steps here"))
        except BaseException as e:  # handed to the caller's thread
            box.append(e)


def run_check(status: JobStatus, policy: Any, spec: CheckSpec, cancel: threading.Event,
              on_update: Callable[[JobStatus], None] | None) -> float | None:
    """Check the new policy (and the reference when its check is not known) on ``spec.cset`` and fill
    the status's ``check``, ``reference`` and ``warning``. A cancel stops the check, not the run.
    Returns the seconds per rollout the check took (None when cancelled)."""
    from app.jobs import BATCH_NICE
    from policy.check import check_policy, worse_than
    from sim.rollout import BatchRunner

    class Cancelled(Exception):
        pass

    def tick(k: int) -> None:
        with status.lock:
            status.step = min(status.total, status.step + k)
        if on_update is not None:
            on_update(status)
        if cancel.is_set():
            raise Cancelled

    with status.lock:
        trained = status.step, status.total  # shown again once the check is over
        status.phase, status.step, status.total = "checking", 0, spec.rollouts
        status.settings["check_rollouts"] = spec.rollouts
    runner = BatchRunner(policy.sim_config, nice=BATCH_NICE)
    t0 = time.perf_counter()
    try:
        new = check_policy(policy, spec.cset, runner, tick)
        ref = spec.ref_check
        if ref is None and spec.ref_policy is not None:
            ref = check_policy(spec.ref_policy, spec.cset, BatchRunner(spec.ref_policy.sim_config, nice=BATCH_NICE),
                               tick)
    except Cancelled:
        with status.lock:
            status.settings["check"] = "cancelled"
        return None
    finally:
        with status.lock:
            status.step, status.total = trained
    with status.lock:
        status.check = new
        if spec.ref_id is not None and ref is not None:
            status.reference = {"id": spec.ref_id, "check": ref}
            status.warning = worse_than(new, ref)
    return (time.perf_counter() - t0) / max(1, spec.rollouts)


def improve_job(status: JobStatus, checkpoint: Path, snap: Path, out: Path, cfg: Any, check: CheckSpec | None,
                cancel: threading.Event, on_update: Callable[[JobStatus], None] | None) -> tuple[Any, str, str | None]:
    """The page's *Improve from its own grasps* job: ``experiments.improve`` from the policy in use on
    the snapshot, then the check of its last policy. Returns (that policy or None, the final state, the error)."""
    from experiments.improve import improve
    from policy.policy import load

    class Cancelled(Exception):
        pass

    def progress(phase: str, done: int, total: int) -> None:
        with status.lock:
            status.phase, status.step, status.total = phase, done, total
        if on_update is not None:
            on_update(status)
        if cancel.is_set():
            raise Cancelled

    try:
        summary = improve(checkpoint, snap, out, cfg, log=lambda _m: None, progress=progress)
        rows = summary["rounds"]
        last = out / rows[-1]["policy"]
        policy = load(last)
        with status.lock:
            status.checkpoint = str(last)
            status.settings["rounds"] = [{k: r[k] for k in ("round", "grasped_targets", "kept", "demos", "rollouts")}
                                         for r in rows]
        if check is not None:
            run_check(status, policy, check, cancel, on_update)
        return policy, "done", None
    except Cancelled:
        return None, "cancelled", None
    except Exception as e:  # reported, never lost in the thread
        import traceback

        traceback.print_exc()
        return None, "failed", f"{type(e).__name__}: {e}"
