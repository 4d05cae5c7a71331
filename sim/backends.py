"""Where batched rollouts run: this process's threads (default) or a Ray cluster.

Both runners answer ``run(trials, check_cage, progress) -> list[GraspResult]`` exactly as
:class:`sim.rollout.BatchRunner` does, so a study runs unchanged on either. A trial's result does
not depend on which other trials share its rollout call (each is integrated on its own from its
own reset state), so Ray's chunks give the same results as the local runner, bit for bit.

Ray is an optional extra (``pip install 'spiroflow[ray]'``) and is imported only when asked for.
On a cluster every node needs spiroflow installed (as for any Ray job that imports a package).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from sim.config import Obstacle, SimConfig
from sim.errors import SimError
from sim.metrics import GraspResult
from sim.rollout import DEFAULT_CHUNK, BatchRunner, Trial

BACKENDS = ("local", "ray")


class Runner(Protocol):
    """Anything that executes Trials like :meth:`sim.rollout.BatchRunner.run`."""

    def run(
        self, trials: Sequence[Trial], check_cage: bool = True, progress: Callable[[int], None] | None = None
    ) -> list[GraspResult]: ...


def _run_chunk(
    cfg: SimConfig, obstacles: tuple[Obstacle, ...], trials: list[Trial], check_cage: bool, n_threads: int
) -> list[GraspResult]:
    """One Ray task: a local BatchRunner over one chunk of trials (runs on a worker)."""
    return BatchRunner(cfg, obstacles, n_threads=n_threads).run(trials, check_cage=check_cage)


@functools.cache
def _remote_chunk() -> Any:
    """``_run_chunk`` as a Ray remote function (made once per process)."""
    return _ray().remote(num_cpus=1)(_run_chunk)


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SimError("the ray backend needs Ray: pip install 'spiroflow[ray]' (or pip install ray)") from None
    return ray


def connect(address: str | None = None, num_cpus: int | None = None) -> Any:
    """Join the Ray cluster at ``address`` (``None``: $RAY_ADDRESS, else start a local instance).

    Returns the ``ray`` module. Reuses an existing connection in this process.
    """
    ray = _ray()
    if not ray.is_initialized():
        local = address is None and not os.environ.get("RAY_ADDRESS")
        # A Ray instance started here listens on loopback only, like every spiroflow server.
        extra = {"_node_ip_address": "127.0.0.1"} if local else {}
        try:
            ray.init(address=address, num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                     configure_logging=False, **extra)
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise SimError(f"cannot reach a Ray cluster at {address or '$RAY_ADDRESS / a new local instance'}: "
                           f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    return ray


class RayRunner:
    """Runs Trials as Ray tasks of ``chunk`` trials each; results come back in trial order.

    Args:
        cfg: Simulator configuration (sent to the workers).
        obstacles: Fixed obstacles, shared by all trials.
        address: Ray cluster address (``None``: $RAY_ADDRESS, else a local instance).
        chunk: Trials per task: large enough that a task outweighs Ray's per-task overhead (~ms).
        n_threads: Rollout threads inside each task (Ray schedules one CPU per task by default).
    """

    def __init__(
        self,
        cfg: SimConfig | None = None,
        obstacles: tuple[Obstacle, ...] = (),
        address: str | None = None,
        chunk: int = DEFAULT_CHUNK,
        n_threads: int = 1,
    ) -> None:
        self.cfg = cfg or SimConfig()
        self.obstacles = tuple(obstacles)
        self.chunk = max(1, int(chunk))
        self.n_threads = max(1, int(n_threads))
        self.ray = connect(address)
        self._remote = _remote_chunk()

    def run(
        self, trials: Sequence[Trial], check_cage: bool = True, progress: Callable[[int], None] | None = None
    ) -> list[GraspResult]:
        """Execute all trials on the cluster; one GraspResult per trial, in order."""
        trials = list(trials)
        chunks = [trials[c0 : c0 + self.chunk] for c0 in range(0, len(trials), self.chunk)]
        refs = [self._remote.remote(self.cfg, self.obstacles, ch, check_cage, self.n_threads) for ch in chunks]
        size = {ref: len(ch) for ref, ch in zip(refs, chunks, strict=True)}
        pending = list(refs)
        while pending:  # report progress as tasks finish, in whatever order they do
            done, pending = self.ray.wait(pending, num_returns=1)
            if progress is not None:
                progress(size[done[0]])
        return [r for part in self.ray.get(refs) for r in part]


def make_runner(
    backend: str = "local",
    cfg: SimConfig | None = None,
    obstacles: tuple[Obstacle, ...] = (),
    n_threads: int = 2,
    address: str | None = None,
) -> Runner:
    """A runner for ``backend`` ('local' threads or 'ray'); ``address`` only applies to Ray."""
    if backend == "local":
        if address:
            raise SimError("--address is for the ray backend; add --backend ray")
        return BatchRunner(cfg, obstacles, n_threads=n_threads)
    if backend == "ray":
        return RayRunner(cfg, obstacles, address=address)
    raise SimError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
