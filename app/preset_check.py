"""What the Train tab's preset does for a person, measured on the page's own path (``spiroflow preset-check``).

The app's state as ``spiroflow serve`` opens it (the shipped 30 demos, the shipped policy in use,
the product's check set), a person's step before training (*Add demos where it fails*, one demo by
default), then the preset exactly as the Train button starts it: its time estimate before the run,
the run, and the check of the result against the policy in use on the same targets.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from app.cli_args import default_policy_path
from app.policies import SHIPPED_ID
from app.server import list_shipped
from app.state import AppState
from app.train_presets import PRESETS, grows_basin
from policy.basin_grow import missing
from policy.check import CheckSet


def _wait(st: AppState, job_id: str, log: Any) -> Any:
    last = 0.0
    while True:
        job = st.jobs.wait(job_id, timeout=5.0)
        if job.state not in ("running", "cancelling"):
            return job
        if time.perf_counter() - last > 30:
            last = time.perf_counter()
            log(f"  {job.id} {job.phase or job.kind}: {job.step}/{job.total}")


def preset_check(out_dir: Path, preset: str = "quick", new_demos: int = 1, seed: int = 0,
                 cset: CheckSet | None = None, log: Any = print, in_use: str = "default") -> dict[str, Any]:
    """Run the preset as the page does and return what it cost and how it checked (``cset``: the
    product's check set by default; ``in_use``: ``default``, the shipped basin replay the page starts
    with, or ``flow``, the shipped flow picked from the list as a person picks it)."""
    st = AppState(None, Path(out_dir) / "app", check_set=cset or CheckSet())
    list_shipped(st.policies, default_policy_path())
    if in_use != SHIPPED_ID:
        st.policies.select_policy(in_use)
    n0 = st.data.num_demos()
    if new_demos:
        log(f"adding {new_demos} demo(s) where the policy in use fails (the Demos tab's job)")
        ext = _wait(st, st.start_extend(n=new_demos, seed=seed).id, log)
        if ext.state != "done":
            raise RuntimeError(f"the dataset job ended {ext.state}: {ext.error}")
    p = PRESETS[preset]
    pol = st.policies.policy
    tc = pol.meta.get("train_config", {})
    key = (str(tc.get("model", pol.kind)) if p.warm else str(p.model or "light"),
           int(tc.get("patch", p.patch)) if p.warm else p.patch, "cpu")
    grows = grows_basin(p, pol)  # no optimiser: its cost is the new demos' rollouts
    estimate = None if grows else st.jobs.step_times.probe(st.dataset_path, key)
    to_measure = missing(pol, st.dataset_path) if grows else None
    log(f"training: preset {preset}, " + (f"{to_measure} new demos to measure" if estimate is None
                                          else f"estimated {estimate.seconds(p.iters or 0):.0f} s before the run"))
    t0 = time.perf_counter()
    job = _wait(st, st.start_training(preset).id, log)
    if job.state != "done" or job.check is None:
        raise RuntimeError(f"the training job ended {job.state}: {job.error}")
    iters, measured = int(job.settings["iters"]), st.jobs.step_times.get(key)
    return {"preset": asdict(p), "in_use": in_use, "demos_before": n0, "demos_trained": st.data.num_demos(),
            "new_demos": new_demos, "demos_measured": to_measure, "rollouts": job.total if grows else None,
            "estimated_train_s": None if estimate is None else estimate.seconds(iters),
            "train_s": measured.step_s * iters if measured and not grows else None,
            "job_s": time.perf_counter() - t0, "settings": job.settings, "check": job.check,
            "reference": job.reference, "warning": job.warning, "no_worse": job.warning is None}
