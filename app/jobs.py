"""Background jobs of the app (training a policy, growing the dataset), one at a time, with progress and cancel.

A job runs in its own thread and never on the UI or physics thread. Torch is limited to one
thread inside a job so the live simulation keeps a core of its own on a 2-core machine.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from app.data_jobs import extend_job, refine_job
from app.train_job import CheckSpec, StepTimes, improve_job, run_check, train_config, val_every
from sim.errors import SpiroflowError
from sim.limits import APP_LR, APP_PATCH
from sim.rollout import lower_thread_priority

STATES = ("running", "cancelling", "done", "cancelled", "failed")
ACTIVE = ("running", "cancelling")
"""A job in these states still holds the one job slot (a cancel takes effect at its next step)."""
BATCH_NICE = 10
"""Nice value added to the app's background threads (a training job, batch rollouts; Linux): the
live simulation thread then keeps real time while they use the rest of the CPU."""


class JobError(SpiroflowError):
    """A job request that cannot run now (another job is running, or bad settings)."""


@dataclass
class JobStatus:
    """What a client sees of a job.

    Attributes:
        id: Job id (``train-<n>`` or ``extend-<n>``).
        kind: 'train' or 'extend'.
        state: One of STATES.
        step / total: Progress in optimiser steps (train) or demos added (extend).
        loss: Latest smoothed training loss; val: latest validation score (lower is better).
        history: (step, loss) points for the live loss plot, at most ``HISTORY_POINTS``.
        val_history: (step, validation score) at every validation.
        elapsed_s / eta_s: Wall time so far and the estimated time left [s].
        settings: The request (model, iterations, seed, ...).
        checkpoint: Path of the checkpoint that joins the list once done.
        error: The failure message.
        phase: What a training job is doing: ``training``, then ``checking`` (step / total then count
            the check's rollouts).
        check: The trained policy's check (:func:`policy.check.check_policy`), once made.
        reference: The policy in use when the job started, ``{"id", "check"}``, with its check on the
            same set (made by this job when it was not known yet).
        warning: Why the new policy is worse than the reference on that set, if it is.
    """

    id: str
    kind: str
    state: str = "running"
    step: int = 0
    total: int = 0
    loss: float | None = None
    val: float | None = None
    history: list[tuple[int, float]] = field(default_factory=list)
    val_history: list[tuple[int, float]] = field(default_factory=list)
    elapsed_s: float = 0.0
    eta_s: float | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    checkpoint: str | None = None
    error: str | None = None
    phase: str = ""
    check: dict[str, Any] | None = None
    reference: dict[str, Any] | None = None
    warning: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)
    """Held by the job thread while it updates the status and by readers while they copy it."""

    @property
    def progress(self) -> float:
        return self.step / self.total if self.total else (1.0 if self.state == "done" else 0.0)

    def to_dict(self) -> dict[str, Any]:
        """A consistent copy (never half of one progress report), JSON-ready."""
        with self.lock:
            d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "lock"}
            d["history"] = [list(p) for p in self.history]
            d["val_history"] = [list(p) for p in self.val_history]
            d["settings"] = dict(self.settings)
            d["progress"] = self.progress
        return d


HISTORY_POINTS = 400


class JobManager:
    """Runs at most one training job at a time.

    Args:
        workdir: Jobs write their checkpoints under ``workdir/train-<n>``.
        on_update: Called (from the job thread) with the status after every progress report.
        on_done: Called with the status, the loaded policy (or None) and the final state when a job
            ends, before the status shows that state.
    """

    def __init__(self, workdir: Path, on_update: Callable[[JobStatus], None] | None = None,
                 on_done: Callable[[JobStatus, Any, str], None] | None = None) -> None:
        self.workdir = Path(workdir)
        self.on_update = on_update
        self.on_done = on_done
        self._lock = threading.Lock()
        self._jobs: dict[str, JobStatus] = {}
        self._cancel: dict[str, threading.Event] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._n = 0
        self.step_times = StepTimes()
        """Seconds per optimiser step on this machine (the Train tab's estimates)."""
        self.check_s_per_rollout: float | None = None
        """Seconds per rollout of the last check a training job made here."""

    def running(self) -> JobStatus | None:
        """The job that holds the slot (running or cancelling), if any."""
        with self._lock:
            return next((j for j in self._jobs.values() if j.state in ACTIVE), None)

    def _check_free(self) -> None:
        """Under ``_lock``: JobError if a job holds the slot."""
        busy = next((j for j in self._jobs.values() if j.state in ACTIVE), None)
        if busy is not None:
            what = "a training job" if busy.kind == "train" else "a dataset job"
            raise JobError(f"{what} is already running ({busy.id}); cancel it or wait for it to finish", status=409)

    def get(self, job_id: str) -> JobStatus | None:
        with self._lock:
            return self._jobs.get(job_id)

    def list(self) -> list[JobStatus]:
        with self._lock:
            return list(self._jobs.values())

    def start_training(self, data_path: Path, model: str = "light", iters: int = 300, seed: int = 0,
                       lr: float | None = None, exclude_bad: bool = False, device: str = "cpu",
                       patch: int = APP_PATCH, init: Any = None, checkpoint: str = "best",
                       init_id: str | None = None, check: CheckSpec | None = None,
                       preset: str = "custom", replay: Path | None = None) -> JobStatus:
        """Start training on a copy of the dataset as it is now (without the demos labelled bad when
        ``exclude_bad``), on ``device`` (auto|cpu|cuda); raises JobError if a job is running.

        ``init``: fine-tune this policy (its model and patch; ``init_id`` names it), with ``replay``
        (its own training dataset) trained on beside the working one, so the fine-tune learns the new
        demos without forgetting what it was trained on. ``checkpoint``: which weights join the
        list (``best`` by validation MSE, or ``last``). ``check``: check the result (and the policy in
        use) on a fixed target set when training ends (:mod:`app.train_job`).
        """
        from policy.train import Trainer, TrainError  # torch loads lazily

        if checkpoint not in ("best", "last"):
            raise JobError(f"checkpoint must be best or last, got {checkpoint!r}")
        with self._lock:
            self._check_free()
            try:
                cfg = train_config(model, iters, seed, lr or APP_LR, patch, exclude_bad, val_every(iters), init)
            except TrainError as e:
                raise JobError(str(e)) from None
            try:
                job_id, out, snap = self._new_job("train", data_path, replay)
                trainer = Trainer(snap, cfg, out, init=init, device=device)
            except (SpiroflowError, ValueError) as e:  # TrainError, or a replay dataset that cannot merge
                raise JobError(str(e)) from None
            status = JobStatus(job_id, "train", total=cfg.iters, phase="training", settings={
                "model": cfg.model, "patch": cfg.patch, "iters": cfg.iters, "seed": cfg.seed, "lr": cfg.lr,
                "dataset": str(data_path), "exclude_quality": list(cfg.exclude_quality),
                "n_train_demos": trainer.n_train, "device": str(trainer.device), "preset": preset,
                "fine_tune_of": init_id if init is not None else None,
                "checkpoint": checkpoint, "replayed": Path(replay).name if replay is not None else None})
            self._launch(status, self._run, trainer, out, checkpoint, check)
        return status

    def start_improve(self, data_path: Path, checkpoint: Path, cfg: Any, replay: Path | None = None,
                      check: CheckSpec | None = None, policy_id: str | None = None) -> JobStatus:
        """Start *Improve from its own grasps* (``experiments.improve`` with ``cfg``) from the policy at
        ``checkpoint`` on a copy of the dataset (with ``replay``, the policy's own data, beside it)."""
        from dataclasses import asdict

        with self._lock:
            self._check_free()
            try:
                job_id, out, snap = self._new_job("improve", data_path, replay)
            except (SpiroflowError, ValueError) as e:
                raise JobError(str(e)) from None
            status = JobStatus(job_id, "improve", total=cfg.targets * cfg.verify, phase="round 0: verify", settings={
                "what": "improved from its own grasps", "model": "light", "iters": cfg.iters, "improve_of": policy_id,
                "dataset": str(data_path), "replayed": Path(replay).name if replay is not None else None,
                "improve": asdict(cfg)})
            self._launch(status, self._run_improve, checkpoint, snap, out / "improve", cfg, check)
        return status

    def _run_improve(self, status: JobStatus, checkpoint: Path, snap: Path, out: Path, cfg: Any,
                     check: CheckSpec | None, cancel: threading.Event) -> None:
        lower_thread_priority(BATCH_NICE)  # its rollout threads inherit this
        t0 = time.perf_counter()
        policy, final, error = improve_job(status, checkpoint, snap, out, cfg, check, cancel, self.on_update)
        self._finish(status, policy, final, error, t0)

    def cancel(self, job_id: str) -> JobStatus:
        """Ask a job to stop; it reads ``cancelling`` until it has, then ``cancelled``."""
        with self._lock:
            job = self._jobs.get(job_id)
            if job is None:
                raise KeyError(job_id)
            self._cancel[job_id].set()
            with job.lock:
                if job.state == "running":
                    job.state = "cancelling"
        if self.on_update is not None:
            self.on_update(job)
        return job

    def start_extend(self, data_path: Path, policy: Any, n: int, seed: int = 0,
                     candidates: int | None = None) -> JobStatus:
        """Add ``n`` expert demos where ``policy`` fails (``experiments.extend``), computed on a snapshot of
        the dataset; when the job ends (done or cancelled) the demos made so far are handed to ``on_done``."""
        with self._lock:
            self._check_free()
            job_id, out, snap = self._new_job("extend", data_path)
            status = JobStatus(job_id, "extend", total=int(n), settings={"n": int(n), "seed": int(seed),
                                                                         "candidates": candidates,
                                                                         "dataset": str(data_path)})
            self._launch(status, self._run_extend, policy, snap, out)
        return status

    def start_refine(self, data_path: Path, name: str, seed: int = 0) -> JobStatus:
        """Refine demo ``name`` (``data.refine``) on a snapshot of the dataset; a grasp found is handed to
        ``on_done`` as a one-demo list (an empty one when none is), to be appended beside the original."""
        from data.refine import RefineConfig

        rc = RefineConfig(seed=int(seed))
        with self._lock:
            self._check_free()
            job_id, out, snap = self._new_job("refine", data_path)
            status = JobStatus(job_id, "refine", total=rc.iterations * rc.population,
                               settings={"demo": name, "seed": int(seed), "dataset": str(data_path)})
            self._launch(status, self._run_refine, snap, rc)
        return status

    def _run_refine(self, status: JobStatus, snap: Path, rc: Any, cancel: threading.Event) -> None:
        lower_thread_priority(BATCH_NICE)
        t0 = time.perf_counter()
        found, final, error = refine_job(status, snap, rc, cancel, self.on_update)
        self._finish(status, found, final, error, t0)

    def _new_job(self, kind: str, data_path: Path, replay: Path | None = None) -> tuple[str, Path, Path]:
        """Under ``_lock``: the next id, its folder and a snapshot of the dataset in it (demos saved
        meanwhile must not change the data under the job); with ``replay``, that dataset's demos are
        added to the snapshot (each demo once)."""
        from data import dataset

        self._n += 1
        job_id = f"{kind}-{self._n}"
        out = self.workdir / job_id
        out.mkdir(parents=True, exist_ok=True)
        snap = out / "dataset.h5"
        if replay is not None and Path(replay).resolve() != Path(data_path).resolve():
            dataset.merge([data_path, replay], snap, unique=True)
        else:
            snap.write_bytes(Path(data_path).read_bytes())
        return job_id, out, snap

    def _launch(self, status: JobStatus, target: Callable[..., None], *args: Any) -> None:
        """Under ``_lock``: list the job and start its thread ``target(status, *args, cancel_event)``."""
        cancel = threading.Event()
        self._jobs[status.id], self._cancel[status.id] = status, cancel
        th = threading.Thread(target=target, args=(status, *args, cancel), name=status.id, daemon=True)
        self._threads[status.id] = th
        th.start()  # under the lock: wait() never sees a listed thread that has not started

    def _run_extend(self, status: JobStatus, policy: Any, snap: Path, out: Path, cancel: threading.Event) -> None:
        lower_thread_priority(BATCH_NICE)  # the rollout threads it starts inherit this
        t0 = time.perf_counter()
        added, final, error = extend_job(status, policy, snap, out, cancel, self.on_update)
        self._finish(status, added, final, error, t0)

    def wait(self, job_id: str, timeout: float | None = None) -> JobStatus:
        with self._lock:
            th = self._threads.get(job_id)
        if th is not None:
            th.join(timeout)
        return self._jobs[job_id]

    def _run(self, status: JobStatus, trainer: Any, out: Path, checkpoint: str, check: CheckSpec | None,
             cancel: threading.Event) -> None:
        from policy.policy import load

        # torch runs on one intra-op thread in the app (set once at start, app.server.start): this thread,
        # niced, does all the training work and so leaves the live simulation its core.
        lower_thread_priority(BATCH_NICE)
        t0 = time.perf_counter()
        every = max(1, status.total // HISTORY_POINTS)

        def report(p: Any) -> None:
            with status.lock:
                # a basin run counts rollouts, not the optimiser steps the job was started with
                status.step, status.total, status.loss, status.elapsed_s = p.step, p.total, p.loss, p.elapsed_s
                if p.val is not None:
                    status.val = p.val
                    status.val_history.append((p.step, float(p.val)))
                if p.step % every == 0 or p.step == p.total:
                    status.history.append((p.step, float(p.loss)))
                rate = p.step / max(p.elapsed_s, 1e-9)
                status.eta_s = (p.total - p.step) / rate if rate > 0 else None
            if self.on_update is not None:
                self.on_update(status)

        policy, final, error, path = None, "done", None, None
        try:
            trainer.run(progress=report, cancel=cancel.is_set)
            final = "cancelled" if cancel.is_set() else "done"
            s = status.settings
            self.step_times.record((s["model"], s["patch"], s["device"]), time.perf_counter() - t0, trainer.state.step)
            chosen = out / f"{checkpoint}.pt"
            if chosen.exists():
                path = str(chosen)
                policy = load(chosen)
            if policy is not None and final == "done" and check is not None:
                per = run_check(status, policy, check, cancel, self.on_update)
                self.check_s_per_rollout = per or self.check_s_per_rollout
        except Exception as e:  # a job must report its failure, not die silently in its thread
            final, error = "failed", f"{type(e).__name__}: {e}"
            traceback.print_exc()
        with status.lock:
            status.checkpoint = path
        self._finish(status, policy, final, error, t0)

    def _finish(self, status: JobStatus, result: Any, final: str, error: str | None, t0: float) -> None:
        """Record the end, hand the result over, then show the final state: the result is handed over
        before the job reads as finished, so a client that sees "done" can use it."""
        with status.lock:
            status.elapsed_s, status.eta_s, status.error = time.perf_counter() - t0, 0.0, error
        if self.on_done is not None:
            self.on_done(status, result, final)
        with status.lock:
            status.state = final
        if self.on_update is not None:
            self.on_update(status)
