"""The app's policies and what the policy in use does: the list, sampling and verified grasps.

A :class:`~app.policies.PolicyRegistry` (the list, which one is in use) with the operations the page
and the API run on the policy in use: sample sequences at a target, run them in batch, and the
verified grasp (``policy.verify.choose``, the best of N checked in simulation). Every request
value is validated here against ``sim/limits.py``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from app.checks import MAX_SAMPLES, MAX_STEPS, RequestError, check_float, check_int, check_target
from app.jobs import BATCH_NICE
from app.policies import SHIPPED_ID, PolicyEntry, PolicyRegistry, measured_record, validation_score
from sim.config import ObjectSpec, SimConfig
from sim.limits import MAX_NOISE_SCALE, MAX_VERIFY
from sim.metrics import GraspResult
from sim.rollout import BatchRunner


class PolicyService(PolicyRegistry):
    """The policy list of one app and the policy in use's operations.

    Args:
        cfg: The app's simulator configuration (targets are validated against its R_val).
        obj: The live object (sequences are run against it).
        on_change: Called when the list or the policy in use changes (the page refreshes).
    """

    def __init__(self, cfg: SimConfig, obj: Callable[[], ObjectSpec], on_change: Callable[[], None],
                 check_cache: Path | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self._obj = obj
        self._changed = on_change
        self._check_cache = check_cache  # checks by checkpoint hash: the shipped policy's is made once per machine

    def add_trained(self, job_id: str, settings: dict[str, Any], policy: Any, checkpoint: str | None,
                    check: dict[str, Any] | None = None, warning: str | None = None,
                    reference: dict[str, Any] | None = None) -> None:
        """A finished training run joins the list; it is put in use only when none is (never replaces one).
        ``check`` is its check, ``reference`` ``{"id", "check"}`` the policy in use's on the same set."""
        what = settings.get("what") or ("fine-tune" if settings.get("fine_tune_of") else f"{settings.get('model', policy.kind)}")
        entry = PolicyEntry(job_id, f"{job_id}: {what}, {settings.get('iters', '?')} iterations", "trained", policy,
                            checkpoint, validation_score(policy), settings={"job": job_id, **settings},
                            check=check, warning=warning)
        if reference is not None:
            ref = self.get(reference["id"])
            if ref is not None and ref.check is None:
                ref.check = reference["check"]
                self._store_check(ref)
        if check is not None:
            self._store_check(entry)
        self.add(entry, use=self.current is None)
        self._changed()

    def _cache_file(self, e: PolicyEntry) -> Path | None:
        if self._check_cache is None or not e.checkpoint or not Path(e.checkpoint).is_file():
            return None
        digest = hashlib.sha256(Path(e.checkpoint).read_bytes()).hexdigest()[:20]
        return self._check_cache / f"{digest}.json"

    def _store_check(self, e: PolicyEntry) -> None:
        path = self._cache_file(e)
        if path is not None and e.check is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(e.check))
            tmp.replace(path)  # never half a file, whatever stops the app

    def check_of(self, entry_id: str | None, cset: Any) -> dict[str, Any] | None:
        """A listed policy's check on ``cset`` (``policy.check.CheckSet``), if it was made (in this
        app, or earlier on this machine for the same checkpoint file contents)."""
        e = None if entry_id is None else self.get(entry_id)
        if e is None:
            return None
        want = asdict(cset)
        if e.check is None or e.check.get("set") != want:
            path = self._cache_file(e)
            try:
                stored = json.loads(path.read_text()) if path is not None and path.is_file() else None
            except (OSError, ValueError):
                stored = None  # a damaged cache entry is made again
            if isinstance(stored, dict) and stored.get("set") == want and "hits" in stored:
                e.check = stored
        return e.check if e.check is not None and e.check.get("set") == want else None

    @property
    def policy(self) -> Any:
        """The policy in use (``policy.policy.Policy``), or None."""
        e = self.current
        return None if e is None else e.policy

    @property
    def policy_info(self) -> dict[str, Any]:
        """The entry of the policy in use as a dict ({} when none is)."""
        e = self.current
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
        self.add(entry, use=use)
        self._changed()
        return entry

    def load_shipped_policy(self, path: Path) -> PolicyEntry:
        """The package's default policy, listed as "default" and put in use."""
        return self.load_policy(path, SHIPPED_ID, "shipped default", "shipped")

    def select_policy(self, entry_id: Any) -> dict[str, Any]:
        """Put a listed policy in use; returns its entry."""
        if not isinstance(entry_id, str) or self.use(entry_id) is None:
            known = ", ".join(e.id for e in self.entries()) or "none yet"
            raise RequestError(f"no policy {str(entry_id)[:40]!r} in the list (known: {known})", 404)
        self._changed()
        return self.policy_info

    def policy_list(self) -> dict[str, Any]:
        return {"in_use": self.in_use, "policies": [e.to_dict() for e in self.entries()]}

    def need(self) -> Any:
        if self.policy is None:
            raise RequestError("no policy in use: train one (Train tab or POST /api/train) or pick one from the list", 409)
        return self.policy

    def sample(self, target: Any, n: Any = 100, steps: Any = 30, seed: Any = 0,
               noise_scale: Any = 1.0) -> tuple[tuple[float, float], Any]:
        """Validated sampling: (target, Samples with forces (n, 80, 2) [N] and durations (n,) [s]).

        ``noise_scale`` is the std of the flow's starting noise (0 = one deterministic sequence).
        """
        o = check_target(self.cfg, target)
        n = check_int(n, "n", 1, MAX_SAMPLES)
        steps = check_int(steps, "steps", 1, MAX_STEPS)
        seed = check_int(seed, "seed", 0, 2**31 - 1)
        noise_scale = check_float(noise_scale, "noise_scale", 0.0, MAX_NOISE_SCALE)
        pol = self.need()
        return o, pol.sample(np.tile(np.asarray(o), (n, 1)), steps=steps, seed=seed, noise_scale=noise_scale)

    def execute(self, target: tuple[float, float], samples: Any, obj: ObjectSpec | None = None,
                check_cage: bool = True, on_result: Any = None) -> list[GraspResult]:
        """Run sampled sequences in batch (not in the live view) and judge each (success = enclosed;
        ``check_cage`` adds the caging pull test to enclosed ones; ``on_result(i, result)`` as each ends)."""
        from policy.verify import execute

        targets = np.tile(np.asarray(target), (len(samples.durations), 1))
        runner = BatchRunner(self.policy.sim_config, nice=BATCH_NICE)  # the live simulation keeps real time
        return execute(self.policy, targets, samples, obj=obj or self._obj(), runner=runner, check_cage=check_cage,
                       on_result=on_result)

    def verified(self, target: Any, n: Any = 1, verify: Any = 1, steps: Any = 30, seed: Any = 0,
                 noise_scale: Any = 1.0, cage: bool = False) -> tuple[tuple[float, float], Any]:
        """``n`` sequences at ``target``, each the best of ``verify`` candidates run in batch (not in the
        live view); returns (target, ``policy.verify.Verified``). ``verify`` = 1 runs the samples unchecked."""
        from policy.verify import choose

        o = check_target(self.cfg, target)
        n = check_int(n, "n", 1, MAX_SAMPLES)
        k = check_int(verify, "verify", 1, MAX_VERIFY)
        if n * k > MAX_SAMPLES * 10:
            raise RequestError(f"n × verify is at most {MAX_SAMPLES * 10} rollouts, got {n * k}", 422)
        steps = check_int(steps, "steps", 1, MAX_STEPS)
        seed = check_int(seed, "seed", 0, 2**31 - 1)
        noise_scale = check_float(noise_scale, "noise_scale", 0.0, MAX_NOISE_SCALE)
        pol = self.need()
        runner = BatchRunner(pol.sim_config, nice=BATCH_NICE)  # the live simulation keeps real time
        _, checked = choose(pol, np.tile(np.asarray(o), (n, 1)), k, steps=steps, seed=seed, noise_scale=noise_scale,
                            obj=self._obj(), runner=runner, check_cage=bool(cage))
        assert checked is not None  # run_single: every candidate is run
        return o, checked
