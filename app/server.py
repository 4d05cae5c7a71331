"""`spiroflow serve`: one process with the live simulation, the viser UI and FastAPI on one URL."""

from __future__ import annotations

import contextlib
import io
import ipaddress
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import uvicorn
import viser

from app.api import create_app
from app.scene import LIGHTING
from app.state import AppState
from app.ui import AppUI
from sim.errors import SpiroflowError

DEFAULT_PORT = 8000
DEFAULT_WORKDIR = Path("runs") / "app"
SHIPPED_BESIDE = {"basin.pt": ("default.pt", "flow", "shipped flow"),
                  "default.pt": ("basin.pt", "basin", "shipped basin replay")}
"""The other shipped policy listed beside the default one, by the default's file name: (file, id, label).
The package's default is the basin replay (``basin.pt``), with the flow (``default.pt``) beside it; a
flow passed as the default lists the basin replay beside it."""


def list_shipped(policies: Any, shipped: Path) -> None:
    """List ``shipped`` as "default" (in use) and the other shipped policy beside it (not in use)."""
    policies.load_shipped_policy(shipped)
    beside = SHIPPED_BESIDE.get(shipped.name)
    if beside is not None and shipped.with_name(beside[0]).is_file():
        policies.load_policy(shipped.with_name(beside[0]), beside[1], beside[2], "shipped", use=False)


class ServeError(SpiroflowError):
    """A bad serve option (non-loopback host without a token, ...)."""


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class Running:
    """A started app: its state, UI, viser server and the uvicorn server thread."""

    state: AppState
    ui: AppUI
    viser: viser.ViserServer
    http: uvicorn.Server
    thread: threading.Thread
    host: str

    @property
    def port(self) -> int:
        servers = getattr(self.http, "servers", [])
        for s in servers:
            for sock in s.sockets:
                return int(sock.getsockname()[1])
        return int(self.http.config.port)

    @property
    def url(self) -> str:
        host = self.host if ":" not in self.host else f"[{self.host}]"
        return f"http://{host}:{self.port}/"

    def stop(self) -> None:
        self.http.should_exit = True
        self.thread.join(timeout=10)
        self.state.sim.stop()
        self.viser.stop()


APP_TORCH_THREADS = 1
"""torch's intra-op threads in the app process (process-wide): a training job then runs entirely on its
own niced thread and leaves the other core to the live simulation; sampling 32 candidates costs
~0.14 s either way, the rollouts (MuJoCo threads, not torch) are what a click waits for."""


def _one_torch_thread() -> None:
    import torch

    torch.set_num_threads(APP_TORCH_THREADS)


def start(port: int = DEFAULT_PORT, host: str = "127.0.0.1", token: str | None = None,
          dataset: Path | None = None, workdir: Path = DEFAULT_WORKDIR, policy: Path | None = None,
          shipped_policy: Path | None = None, check_set: Any = None, in_use: str | None = None,
          lighting: str = "full") -> Running:
    """Start the app in background threads and return once it accepts connections.

    Args:
        port: HTTP port (0 = any free port).
        host: Interface to bind; anything but loopback requires ``token``.
        token: Shared secret every API call and the viewer must present.
        dataset: The dataset to work on (created on the first save if missing); None = a working
            copy of the shipped default in ``workdir``.
        workdir: Working files (dataset copy, uploads, training runs).
        policy: A checkpoint to load at start and put in use (optional).
        shipped_policy: The package's default policy, listed as "default" (in use unless ``policy`` or
            ``in_use`` is given); the other shipped policy beside it is listed too (``SHIPPED_BESIDE``).
        check_set: The fixed targets each policy trained in the page is checked on, against the policy
            in use (``policy.check.CheckSet``; ``spiroflow serve`` uses the default one). None: no check.
        in_use: The id of a listed shipped policy to put in use at start (e.g. "flow").
        lighting: The 3D view's lighting, "full" or "simple" (``app.scene.LIGHTING``).
    """
    if not is_loopback(host) and not token:
        raise ServeError(f"--host {host} exposes the app beyond this machine; it needs --token as well")
    if token is not None and len(token) < 8:
        raise ServeError("--token must be at least 8 characters")
    if lighting not in LIGHTING:
        raise ServeError(f"lighting must be one of {', '.join(LIGHTING)}, got {lighting!r}")
    _one_torch_thread()
    state = AppState(dataset, workdir, check_set=check_set)
    if shipped_policy is not None:
        list_shipped(state.policies, shipped_policy)
    if in_use is not None:
        state.policies.select_policy(in_use)
    if policy is not None:
        state.policies.load_policy(policy)
    if check_set is not None:  # a check made on this machine before is shown from the start
        state.policies.check_of(state.policies.in_use, check_set)
    # viser listens on loopback only and is reached through the proxy; its banner (printed even with
    # verbose=False) would advertise that internal port, so it is swallowed.
    with contextlib.redirect_stdout(io.StringIO()):
        vs = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    ui = AppUI(vs, state, lighting)
    app = create_app(state, vs.get_port(), token)
    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="spiroflow-http", daemon=True)
    thread.start()
    while not server.started:
        if not thread.is_alive():
            vs.stop()
            raise ServeError(f"could not listen on {host}:{port} (in use?)")
        thread.join(0.05)
    state.sim.start()
    return Running(state, ui, vs, server, thread, host)
