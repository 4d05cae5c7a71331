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
    Controls,
    RequestError,
    check_int,
    check_target,
)
from app.jobs import JobManager, JobStatus
from app.live import LiveSim
from app.policy_service import PolicyService
from app.working_data import WorkingDataset
from sim.config import ObjectSpec, SimConfig
from sim.errors import SimError


class AppState:
    """Everything one running app holds.

    Args:
        dataset_path: The dataset to work on; ``None`` copies the shipped default into ``workdir``
            first (the package's own file is never written).
        workdir: Where the working dataset, uploads and training runs go.
        cfg: Simulator configuration for new datasets.
        check_set: The fixed targets every trained policy is checked on (``policy.check.CheckSet``);
            None: no check.
    """

    def __init__(self, dataset_path: Path | None, workdir: Path, cfg: SimConfig | None = None,
                 check_set: Any = None) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.data = WorkingDataset(dataset_path, self.workdir, lambda: self._emit("on_dataset"),
                                   lambda: self.sim.obj, cfg)
        self.cfg = self.data.cfg
        self.sim = LiveSim(self.cfg)
        self.controls = Controls()
        self.policies = PolicyService(self.cfg, lambda: self.sim.obj, lambda: self._emit("on_policy"),
                                      self.workdir / "checks")
        self.listeners: list[Any] = []  # objects with on_job(status), on_policy(), on_dataset()
        self.check_set = check_set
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
        if result is not None and final == "done":  # a training or an improve job
            self.policies.add_trained(status.id, status.settings, result, status.checkpoint, status.check,
                                      status.warning, status.reference)

    # -- training ------------------------------------------------------------------------------
    def train_preset(self, name: Any) -> Any:
        """The Train tab's preset ``name`` (:mod:`app.train_presets`), or RequestError."""
        from app.train_presets import PRESETS

        if name not in PRESETS:
            raise RequestError(f"preset must be one of {', '.join(PRESETS)}, got {str(name)[:40]!r}", 422)
        return PRESETS[name]

    def start_training(self, preset: str = "custom", model: str = "light", iters: int | None = None, seed: int = 0,
                       lr: float | None = None, exclude_bad: bool = False, device: str = "cpu",
                       check: bool = True) -> JobStatus:
        """Background job: train by ``preset`` (``custom`` takes ``model`` and ``iters``), then, with
        ``check`` and a check set, check the result against the policy in use on the same targets."""
        from app.train_job import CheckSpec
        from experiments.plans import own_dataset
        from sim.limits import APP_ITERS

        p = self.train_preset(preset)
        init = self.policies.policy if p.warm else None
        if p.warm and (init is None or (init.net is None and init.kind != "basin")):
            raise RequestError("a fine-tune needs a policy in use with weights or measured basins: pick one or train "
                               "from scratch", 409)
        entry = self.policies.current
        # A basin policy's warm start adds the working dataset's new demos to its memory, which holds its own.
        replay = (own_dataset(init, entry.checkpoint if entry is not None else None)
                  if init is not None and init.kind != "basin" else None)
        ref_id = self.policies.in_use
        spec = None
        if check and self.check_set is not None:
            spec = CheckSpec(self.check_set, ref_id, self.policies.policy,
                             self.policies.check_of(ref_id, self.check_set))
        return self.jobs.start_training(
            self.dataset_path, p.model or model, p.iters or iters or APP_ITERS, seed,
            lr if lr is not None and p.name == "custom" else p.lr, exclude_bad, device, p.patch, init,
            p.checkpoint, ref_id if p.warm else None, spec, p.name, replay)

    # -- validation ----------------------------------------------------------------------------
    def target(self, value: Any) -> tuple[float, float]:
        """A target (x, z) [m] inside R_val, or RequestError."""
        return check_target(self.cfg, value)

    def object_spec(self, shape: Any, size_m: Any) -> ObjectSpec:
        try:
            return ObjectSpec(shape=str(shape), size_m=float(size_m))  # type: ignore[arg-type]
        except (SimError, TypeError, ValueError) as e:
            raise RequestError(str(e), 422) from None

    def start_improve(self, targets: Any = 50, verify: Any = 8, rounds: Any = 1, iters: Any = 400, seed: Any = 0,
                      check: bool = True, adopt: bool | None = None) -> JobStatus:
        """Background job: *Improve from its own grasps* from the policy in use (``experiments.improve``):
        ``rounds`` of ``verify`` candidates at ``targets`` fresh R_val targets, the verified grasps kept
        as demos beside the working dataset and the policy's own, a fine-tune of ``iters`` steps at the
        quick preset's rate; then the check against the policy in use. A basin policy ``adopt``s (by
        default): its other candidates play only where its open-loop choice missed, and the best grasp
        found there joins its memory as a demo, as ``make policy`` grew the shipped one."""
        from app.train_job import CheckSpec
        from app.train_presets import PRESETS
        from experiments.improve import ImproveConfig, ImproveError
        from experiments.plans import own_dataset

        entry = self.policies.current
        if entry is None or entry.policy.kind not in ("flow", "basin") or not entry.checkpoint:
            raise RequestError("improving needs a flow or basin policy in use that was loaded or saved as a checkpoint",
                               409)
        if adopt is None:  # a basin policy adopts by default, where it has other candidates to search
            adopt = entry.policy.kind == "basin" and verify != 1
        elif adopt and entry.policy.kind != "basin":
            raise RequestError(f"adopting grows a basin policy's memory; the policy in use is a {entry.policy.kind} "
                               "policy", 409)
        try:
            cfg = ImproveConfig(rounds=check_int(rounds, "rounds", 1, 5), targets=check_int(targets, "targets", 1, 500),
                                verify=check_int(verify, "verify", 1, 32), iters=check_int(iters, "iters", 1, 20_000),
                                lr=PRESETS["quick"].lr, seed=check_int(seed, "seed", 0, 2**31 - 1), eval_n=0,
                                adopt=bool(adopt))
        except ImproveError as e:
            raise RequestError(str(e), 422) from None
        spec = None
        if check and self.check_set is not None:
            spec = CheckSpec(self.check_set, entry.id, entry.policy, self.policies.check_of(entry.id, self.check_set))
        own = own_dataset(entry.policy, entry.checkpoint) if entry.policy.kind == "flow" else None  # basins: in memory
        return self.jobs.start_improve(self.dataset_path, Path(entry.checkpoint), cfg, own, spec, entry.id)

    def start_extend(self, n: Any = 10, seed: Any = 0, candidates: Any = None) -> JobStatus:
        """Background job: add ``n`` expert demos where the policy in use fails (see ``experiments.extend``)."""
        n = check_int(n, "n", 1, MAX_EXTEND)
        seed = check_int(seed, "seed", 0, 2**31 - 1)
        cand = None if candidates is None else check_int(candidates, "candidates", 10, 10_000)
        pol = self.policies.need()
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
