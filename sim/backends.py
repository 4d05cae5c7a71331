"""Where batched rollouts run: this process's threads (default) or a Ray cluster.

Both runners answer ``run(trials, check_cage, progress) -> list[GraspResult]`` exactly as
:class:`sim.rollout.BatchRunner` does, so a study runs unchanged on either. A trial's result does
not depend on which other trials share its rollout call (each is integrated on its own from its
own reset state), so Ray's chunks give the same results as the local runner, bit for bit.

Ray is an optional extra (``pip install 'spiroflow[ray]'``) and is imported only when asked for.
On a cluster every node needs spiroflow installed (as for any Ray job that imports a package).
Ray (2.61 on) protects every cluster with a token: a client gives it through Ray's own settings,
``RAY_AUTH_TOKEN`` or a file named by ``RAY_AUTH_TOKEN_PATH`` (default ``~/.ray/auth_token``).
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from sim.config import Obstacle, SimConfig
from sim.errors import SimError
from sim.limits import BACKENDS
from sim.metrics import GraspResult
from sim.rollout import BatchRunner, Trial

RAY_CHUNK = 32
"""Trials per Ray task: enough that a task outweighs Ray's per-task overhead (~ms)."""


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


AUTH_HELP = (
    "a token-protected Ray cluster needs its token here: set RAY_AUTH_TOKEN=<token>, or "
    "RAY_AUTH_TOKEN_PATH=<file> (or copy the head's token to ~/.ray/auth_token); the head prints it "
    "with `ray get-auth-token`"
)
"""How the token reaches Ray (its own documented settings; spiroflow never stores it)."""


def token_source(env: Mapping[str, str] | None = None) -> str | None:
    """Where Ray will read its auth token from (RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH, ~/.ray/auth_token).

    Ray's own precedence; ``None`` when token authentication is on and no usable token exists, or
    the string ``"disabled"`` when RAY_AUTH_MODE=disabled.
    """
    env = os.environ if env is None else env
    if env.get("RAY_AUTH_MODE", "").strip().lower() == "disabled":
        return "disabled"
    if env.get("RAY_AUTH_TOKEN", "").strip():
        return "RAY_AUTH_TOKEN"
    path = env.get("RAY_AUTH_TOKEN_PATH")
    if path is not None:  # Ray treats an unreadable or empty file as fatal: so do we, in words
        return "RAY_AUTH_TOKEN_PATH" if _has_text(Path(path).expanduser()) else None
    return "~/.ray/auth_token" if _has_text(Path.home() / ".ray" / "auth_token") else None


def _has_text(path: Path) -> bool:
    try:
        return bool(path.read_text().strip())
    except OSError:
        return False


@contextlib.contextmanager
def _stderr_held() -> Iterator[io.StringIO]:
    """Hold what native code writes to fd 2 (Ray's C++ client logs a warning per refused call)."""
    held = io.StringIO()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile("w+") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield held
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            held.write(tmp.read())


def connect(address: str | None = None, num_cpus: int | None = None) -> Any:
    """Join the Ray cluster at ``address`` (``None``: $RAY_ADDRESS, else start a local instance).

    Returns the ``ray`` module. Reuses an existing connection in this process. A cluster that
    asks for a token it is not given, or refuses the one given, is a SimError in one line.
    """
    ray = _ray()
    if ray.is_initialized():
        return ray
    address = address or os.environ.get("RAY_ADDRESS") or None
    where = address or "a new local instance"
    if address is not None and token_source() is None:
        raise SimError(f"cannot join the Ray cluster at {address}: no auth token; {AUTH_HELP}")
    # A Ray instance started here listens on loopback only, like every spiroflow server.
    extra = {"_node_ip_address": "127.0.0.1"} if address is None else {}
    with _stderr_held() as held:
        try:
            ray.init(address=address, num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                     configure_logging=False, **extra)
            failure = None
        except ray.exceptions.AuthenticationError:
            failure = f"cannot join the Ray cluster at {where}: it refused the auth token; {AUTH_HELP}"
        except (ConnectionError, ValueError, RuntimeError) as e:
            failure = (f"cannot reach a Ray cluster at {where}: "
                       f"{str(e).splitlines()[0] if str(e) else type(e).__name__}")
    if failure is not None:
        raise SimError(failure)
    sys.stderr.write(held.getvalue())  # a good connection's messages are the user's to see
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
        chunk: int = RAY_CHUNK,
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
