"""The app's shared state and its operations: the one place both the REST API and the viser UI call.

It owns the live simulation, the working dataset (``self.data``, :mod:`app.working_data`), the
policy list and the policy in use, the background jobs and who holds the controls. Every request
value is validated here or in the dataset service (targets against R_val, counts, step numbers,
uploads), so the two front ends cannot disagree on what is allowed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from app.checks import (
    MAX_EXTEND,
    MAX_SAMPLES,
    MAX_STEPS,
    Controls,
    RequestError,
    check_float,
    check_int,
    check_target,
)
from app.jobs import BATCH_NICE, JobManager, JobStatus
from app.live import LiveSim
from app.policies import SHIPPED_ID, PolicyEntry, PolicyRegistry, measured_record, validation_score
from app.working_data import WorkingDataset
from sim.config import ObjectSpec, SimConfig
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
        self.data = WorkingDataset(dataset_path, self.workdir, lambda: self._emit("on_dataset"),
                                   lambda: self.sim.obj, cfg)
        self.cfg = self.data.cfg
        self.sim = LiveSim(self.cfg)
        self.controls = Controls()
        self.policies = PolicyRegistry()
        self.listeners: list[Any] = []  # objects with on_job(status), on_policy(), on_dataset()
        self.jobs = JobManager(self.workdir / "jobs", on_update=self._job_update, on_done=self._job_done)

    @property
    def dataset_path(self) -> Path:
        """The working dataset's file."""
        return self.data.dataset_path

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
                self.data.append(list(result))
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
        return check_target(self.cfg, value)

    def object_spec(self, shape: Any, size_m: Any) -> ObjectSpec:
        try:
            return ObjectSpec(shape=str(shape), size_m=float(size_m))  # type: ignore[arg-type]
        except (SimError, TypeError, ValueError) as e:
            raise RequestError(str(e), 422) from None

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
