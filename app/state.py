"""The app's shared state and its operations: the one place both the REST API and the viser UI call.

It owns the live simulation, the current dataset file, the trained policy (if any), the
training jobs and who holds the controls. Every request value is validated here (targets against
R_val, counts, step numbers, uploads), so the two front ends cannot disagree on what is allowed.
"""

from __future__ import annotations

import os
import shutil
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from app.checks import (
    MAX_DEMO_SAMPLES,
    MAX_EXTEND,
    MAX_SAMPLES,
    MAX_STEPS,
    MAX_UPLOAD_BYTES,
    Controls,
    RequestError,
    check_float,
    check_int,
)
from app.jobs import BATCH_NICE, JobManager, JobStatus
from app.live import LiveSim
from app.policies import SHIPPED_ID, PolicyEntry, PolicyRegistry, measured_record, validation_score
from data import dataset
from data.dataset import DEFAULT_DATASET, DatasetError
from data.demo import RECORD_RATE_HZ, Demo
from sim.config import ObjectSpec, SimConfig
from sim.controls import validate_forces
from sim.errors import SimError
from sim.limits import MAX_NOISE_SCALE, MAX_VERIFY
from sim.metrics import GraspResult
from sim.rollout import BatchRunner


class AppState:
    """Everything one running app holds.

    Args:
        dataset_path: The dataset to work on; ``None`` copies the shipped default into ``workdir``
            first (the package's own file is never written).
        workdir: Where the working dataset, uploads and training runs go.
        cfg: Simulator configuration for new datasets.
    """

    def __init__(self, dataset_path: Path | None, workdir: Path, cfg: SimConfig | None = None) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        if dataset_path is None:
            dataset_path = self.workdir / "demos.h5"
            if not dataset_path.exists():
                shutil.copyfile(DEFAULT_DATASET, dataset_path)
        self.dataset_path = Path(dataset_path)
        if self.dataset_path.exists():
            ds = dataset.validate(self.dataset_path)  # refuse to start on a broken file
            cfg = cfg or ds.cfg
        self.cfg = cfg or SimConfig()
        self.sim = LiveSim(self.cfg)
        self.controls = Controls()
        self.policies = PolicyRegistry()
        self._pending: tuple[Demo, GraspResult] | None = None  # the stopped recording, under _lock
        self._lock = threading.RLock()
        self._uploads = 0
        self._summary: list[dict[str, Any]] | None = None
        self.listeners: list[Any] = []  # objects with on_job(status), on_policy(), on_dataset()
        self.jobs = JobManager(self.workdir / "jobs", on_update=self._job_update, on_done=self._job_done)

    # -- notifications to the UI ---------------------------------------------------------------
    def _emit(self, name: str, *args: Any) -> None:
        for listener in list(self.listeners):
            fn = getattr(listener, name, None)
            if fn is not None:
                fn(*args)

    def _job_update(self, status: JobStatus) -> None:
        self._emit("on_job", status)

    def _job_done(self, status: JobStatus, result: Any, final: str) -> None:
        """A finished training run joins the list (put in use only when none is: it never replaces
        one); the demos of a dataset job, finished or cancelled, are appended to the working dataset."""
        if status.kind in ("extend", "refine"):
            if result:
                with self._lock:
                    dataset.append(self.dataset_path, list(result), cfg=self.cfg)
                    self._summary = None
                self._emit("on_dataset")
            return
        policy = result
        if policy is not None and final == "done":
            entry = PolicyEntry(status.id, f"{status.id}: {status.settings.get('model', policy.kind)}, "
                                f"{status.settings.get('iters', '?')} iterations", "trained", policy,
                                status.checkpoint, validation_score(policy), settings={"job": status.id, **status.settings})
            self.policies.add(entry, use=self.policies.current is None)
            self._emit("on_policy")

    # -- validation ----------------------------------------------------------------------------
    def target(self, value: Any) -> tuple[float, float]:
        """A target (x, z) [m] inside R_val, or RequestError."""
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise RequestError(f"target must be two numbers [x, z] in m, got {value!r}", 422) from None
        try:
            return self.cfg.workspace.validate(arr)
        except SimError as e:
            raise RequestError(str(e), 422) from None

    def object_spec(self, shape: Any, size_m: Any) -> ObjectSpec:
        try:
            return ObjectSpec(shape=str(shape), size_m=float(size_m))  # type: ignore[arg-type]
        except (SimError, TypeError, ValueError) as e:
            raise RequestError(str(e), 422) from None

    # -- dataset -------------------------------------------------------------------------------
    def demo_summaries(self) -> list[dict[str, Any]]:
        """One row per demo of the current dataset (cached until the file changes through the app)."""
        with self._lock:
            if self._summary is None:
                if not self.dataset_path.exists():
                    self._summary = []
                else:
                    ds = dataset.read(self.dataset_path)
                    valid = set(ds.masks.get("valid", ()))
                    self._summary = [
                        {"name": d.name, "source": d.source, "target": list(d.target), "duration_s": d.duration_s,
                         "object": d.obj.to_dict(), "success": d.success, "num_samples": d.num_samples,
                         "mask": "valid" if d.name in valid else "train", "created_at": d.created_at,
                         "quality": d.quality, "tags": list(d.tags), "note": d.note}
                        for d in ds.demos
                    ]
            return list(self._summary)

    def num_demos(self) -> int:
        return len(self.demo_summaries())

    def demo(self, name: str) -> Demo:
        with self._lock:
            names = [d["name"] for d in self.demo_summaries()]
            if name not in names:
                raise RequestError(f"no demo {name!r} in the dataset", 404)
            return next(d for d in dataset.read(self.dataset_path).demos if d.name == name)

    @property
    def pending(self) -> tuple[Demo, GraspResult] | None:
        """The stopped recording waiting for Save or Discard (None when there is none)."""
        with self._lock:
            return self._pending

    def set_pending(self, recording: tuple[Demo, GraspResult] | None) -> None:
        """Keep a stopped recording for Save (None discards it)."""
        with self._lock:
            self._pending = recording

    def save_pending(self) -> tuple[str, int]:
        """Write the stopped recording to the dataset; returns (its name, the new demo count)."""
        with self._lock:
            if self._pending is None:
                raise RequestError("nothing to save: record a demonstration and stop it first", 409)
            demo, _ = self._pending
            try:
                (name,) = dataset.append(self.dataset_path, [demo], cfg=self.cfg)
            except DatasetError as e:
                raise RequestError(f"could not save the demo: {e}", 409) from None
            self._pending = None
            self._summary = None
            count = self.num_demos()
        self._emit("on_dataset")
        return name, count

    def delete_demo(self, name: str) -> int:
        """Remove one demo; returns the new count."""
        with self._lock:
            if not isinstance(name, str) or name not in {d["name"] for d in self.demo_summaries()}:
                raise RequestError(f"no demo {name!r} in the dataset", 404)
            dataset.delete(self.dataset_path, [name])
            self._summary = None
            count = self.num_demos()
        self._emit("on_dataset")
        return count

    def label_demo(self, name: str, quality: str | None = None, tags: list[str] | None = None,
                   note: str | None = None) -> Demo:
        """Set one demo's quality, replace its tags (None: unchanged) or its note; returns it."""
        with self._lock:
            old = self.demo(name)  # 404 for an unknown demo
            try:
                demo = dataset.label(self.dataset_path, name, quality, tags or (), old.tags if tags is not None else (), note)
            except DatasetError as e:
                raise RequestError(str(e), 422) from None
            self._summary = None
        self._emit("on_dataset")
        return demo

    def dataset_bytes(self) -> bytes:
        with self._lock:
            if not self.dataset_path.exists():
                raise RequestError("the dataset is empty: save a demo first", 404)
            return self.dataset_path.read_bytes()

    def dataset_lerobot_zip(self) -> bytes:
        """The dataset as a zipped LeRobotDataset v3.0 folder (data/lerobot.py)."""
        from data.lerobot import export_zip

        with self._lock:
            if not self.dataset_path.exists():
                raise RequestError("the dataset is empty: save a demo first", 404)
            return export_zip(self.dataset_path, self.dataset_path.stem + "_lerobot")

    def upload(self, content: bytes, filename: str = "upload.h5") -> int:
        """Validate an uploaded dataset and make it the working one.

        The validated file is renamed over the working dataset in one step (so a restart opens it
        too, and a crash leaves the old or the new file, never a mix); the file it replaces is kept
        as ``uploads/replaced-<n>.h5``.
        """
        if len(content) > MAX_UPLOAD_BYTES:
            raise RequestError(f"upload is {len(content)} bytes; the limit is {MAX_UPLOAD_BYTES}", 413)
        if not content:
            raise RequestError("upload is empty", 400)
        with self._lock:
            self._uploads += 1
            up = self.workdir / "uploads"
            up.mkdir(exist_ok=True)
            # Our own names, in the working dataset's folder so the rename is atomic: the client's
            # file name is never a path.
            tmp = self.dataset_path.with_name(f".{self.dataset_path.name}.upload-{self._uploads}.partial")
            with open(tmp, "wb") as f:
                f.write(content)
                f.flush()
                os.fsync(f.fileno())
            try:
                ds = dataset.validate(tmp)
            except (DatasetError, OSError) as e:
                tmp.unlink(missing_ok=True)
                why = str(e).replace(f"{tmp}: ", "").replace(str(tmp), "the file")  # no server path in the reply
                raise RequestError(f"{Path(str(filename)).name or 'upload'} arrived but is not a valid spiroflow dataset "
                                   f"({why}); the current dataset is unchanged", 422) from None
            if self.dataset_path.exists():
                shutil.copyfile(self.dataset_path, up / f"replaced-{self._uploads}.h5")
            tmp.replace(self.dataset_path)
            self._summary = None
            count = len(ds)
        self._emit("on_dataset")
        return count

    def record_demo(self, target: Any, forces: Any, rate_hz: Any = RECORD_RATE_HZ) -> tuple[str, int, GraspResult]:
        """Execute forces sampled at ``rate_hz`` from rest at ``target`` (the live object), record the
        demonstration as teleoperation does and append it. Returns (its name, the new count, verdict).

        The reply comes only once the demo is on disk (the dataset's atomic, fsynced append).
        """
        from data.curves import fit
        from data.demo import record_demo

        o = self.target(target)
        rate = check_float(rate_hz, "rate_hz", 1.0, 1000.0)
        try:
            f = validate_forces(np.asarray(forces, dtype=float), self.cfg)
        except (SimError, TypeError, ValueError) as e:
            raise RequestError(f"forces: {e}", 422) from None
        if f.ndim != 2 or not 4 <= len(f) <= MAX_DEMO_SAMPLES:
            raise RequestError(f"forces must be 4..{MAX_DEMO_SAMPLES} rows of (left, right) tensions in N", 422)
        t = np.arange(len(f)) / rate
        if t[-1] > MAX_DEMO_SAMPLES / RECORD_RATE_HZ:
            raise RequestError(f"a demonstration lasts at most {MAX_DEMO_SAMPLES / RECORD_RATE_HZ:.0f} s; "
                               f"{len(f)} samples at {rate:g} Hz are {t[-1]:.1f} s", 422)
        curve = fit(t, f, float(t[-1]), self.cfg.f_max_n)
        demo, result = record_demo(curve, float(t[-1]), o, self.cfg, self.sim.obj, source="teleop")
        if not demo.success:  # a teleop demo that did not grasp is kept, labelled bad (relabel to train on it)
            demo = replace(demo, quality="bad")
        with self._lock:
            try:
                (name,) = dataset.append(self.dataset_path, [demo], cfg=self.cfg)
            except DatasetError as e:
                raise RequestError(f"could not save the demo: {e}", 409) from None
            self._summary = None
            count = self.num_demos()
        self._emit("on_dataset")
        return name, count, result

    # -- policy --------------------------------------------------------------------------------
    @property
    def policy(self) -> Any:
        """The policy in use (``policy.policy.Policy``), or None."""
        e = self.policies.current
        return None if e is None else e.policy

    @property
    def policy_info(self) -> dict[str, Any]:
        """The entry of the policy in use as a dict ({} when none is)."""
        e = self.policies.current
        return {} if e is None else e.to_dict()

    def load_policy(self, path: Path, entry_id: str = "loaded", label: str | None = None,
                    source: str = "loaded", use: bool = True) -> PolicyEntry:
        """Load a checkpoint into the list (and into use, by default)."""
        from policy.policy import load

        path = Path(path)
        pol = load(path)
        entry = PolicyEntry(entry_id, label or f"{path.name} ({pol.kind})", source, pol, str(path),
                            validation_score(pol), measured_record(path),
                            settings={"model": pol.meta.get("train_config", {}).get("model", pol.kind)})
        self.policies.add(entry, use=use)
        self._emit("on_policy")
        return entry

    def load_shipped_policy(self, path: Path) -> PolicyEntry:
        """The package's default policy, listed as "default" and put in use."""
        return self.load_policy(path, SHIPPED_ID, "shipped default", "shipped")

    def select_policy(self, entry_id: Any) -> dict[str, Any]:
        """Put a listed policy in use; returns its entry."""
        if not isinstance(entry_id, str) or self.policies.use(entry_id) is None:
            known = ", ".join(e.id for e in self.policies.entries()) or "none yet"
            raise RequestError(f"no policy {str(entry_id)[:40]!r} in the list (known: {known})", 404)
        self._emit("on_policy")
        return self.policy_info

    def policy_list(self) -> dict[str, Any]:
        return {"in_use": self.policies.in_use, "policies": [e.to_dict() for e in self.policies.entries()]}

    def _need_policy(self) -> Any:
        if self.policy is None:
            raise RequestError("no policy in use: train one (Train tab or POST /api/train) or pick one from the list", 409)
        return self.policy

    def sample(self, target: Any, n: Any = 100, steps: Any = 30, seed: Any = 0,
               noise_scale: Any = 1.0) -> tuple[tuple[float, float], Any]:
        """Validated sampling: (target, Samples with forces (n, 80, 2) [N] and durations (n,) [s]).

        ``noise_scale`` is the std of the flow's starting noise (0 = one deterministic sequence).
        """
        o = self.target(target)
        n = check_int(n, "n", 1, MAX_SAMPLES)
        steps = check_int(steps, "steps", 1, MAX_STEPS)
        seed = check_int(seed, "seed", 0, 2**31 - 1)
        noise_scale = check_float(noise_scale, "noise_scale", 0.0, MAX_NOISE_SCALE)
        pol = self._need_policy()
        return o, pol.sample(np.tile(np.asarray(o), (n, 1)), steps=steps, seed=seed, noise_scale=noise_scale)

    def execute(self, target: tuple[float, float], samples: Any, obj: ObjectSpec | None = None,
                check_cage: bool = True, on_result: Any = None) -> list[GraspResult]:
        """Run sampled sequences in batch (not in the live view) and judge each (success = enclosed;
        ``check_cage`` adds the caging pull test to enclosed ones; ``on_result(i, result)`` as each ends)."""
        from policy.verify import execute

        targets = np.tile(np.asarray(target), (len(samples.durations), 1))
        runner = BatchRunner(self.policy.sim_config, nice=BATCH_NICE)  # the live simulation keeps real time
        return execute(self.policy, targets, samples, obj=obj or self.sim.obj, runner=runner, check_cage=check_cage,
                       on_result=on_result)

    def verified(self, target: Any, n: Any = 1, verify: Any = 1, steps: Any = 30, seed: Any = 0,
                 noise_scale: Any = 1.0, cage: bool = False) -> tuple[tuple[float, float], Any]:
        """``n`` sequences at ``target``, each the best of ``verify`` candidates run in batch (not in the
        live view); returns (target, ``policy.verify.Verified``). ``verify`` = 1 runs the samples unchecked."""
        from policy.verify import choose

        o = self.target(target)
        n = check_int(n, "n", 1, MAX_SAMPLES)
        k = check_int(verify, "verify", 1, MAX_VERIFY)
        if n * k > MAX_SAMPLES * 10:
            raise RequestError(f"n × verify is at most {MAX_SAMPLES * 10} rollouts, got {n * k}", 422)
        steps = check_int(steps, "steps", 1, MAX_STEPS)
        seed = check_int(seed, "seed", 0, 2**31 - 1)
        noise_scale = check_float(noise_scale, "noise_scale", 0.0, MAX_NOISE_SCALE)
        pol = self._need_policy()
        runner = BatchRunner(pol.sim_config, nice=BATCH_NICE)  # the live simulation keeps real time
        _, checked = choose(pol, np.tile(np.asarray(o), (n, 1)), k, steps=steps, seed=seed, noise_scale=noise_scale,
                            obj=self.sim.obj, runner=runner, check_cage=bool(cage))
        assert checked is not None  # run_single: every candidate is run
        return o, checked

    def start_extend(self, n: Any = 10, seed: Any = 0, candidates: Any = None) -> JobStatus:
        """Background job: add ``n`` expert demos where the policy in use fails (see ``experiments.extend``)."""
        n = check_int(n, "n", 1, MAX_EXTEND)
        seed = check_int(seed, "seed", 0, 2**31 - 1)
        cand = None if candidates is None else check_int(candidates, "candidates", 10, 10_000)
        pol = self._need_policy()
        if pol.sim_config != self.cfg:
            raise RequestError("the policy in use was trained under another simulator configuration than the "
                               "dataset; pick or train another one", 409)
        return self.jobs.start_extend(self.dataset_path, pol, n, seed, cand)

    def set_forces(self, forces: Any) -> np.ndarray:
        """Teleop: the live arm's tendon tensions (2,) [N], 0..F_max (as the sliders set them)."""
        try:
            arr = np.asarray(forces, dtype=float).reshape(2)
            self.sim.set_forces(arr)
        except (SimError, TypeError, ValueError) as e:
            raise RequestError(f"forces: {e}", 422) from None
        return arr
