"""`spiroflow serve`: start the web app and keep it running until Ctrl-C."""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from app.cli_args import DEFAULT_POLICY_NAME, FLOW_POLICY_NAME, default_policy_path, int_in, policy_arg
from sim.errors import UsageError

NO_POLICY = "none"
APP_MODULES = ("viser", "fastapi", "fastapi_offline", "uvicorn", "contourpy", "trimesh", "websockets")
"""What serving imports beyond the core package: the ``[app]`` extra (pyproject.toml)."""


def require_app_extra() -> None:
    """Refuse to serve, in one line, when the ``[app]`` extra is not installed."""
    missing = []
    for name in APP_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise UsageError(f"serving needs the web app's packages ({', '.join(missing)} missing): "
                         "pip install -c constraints.txt 'spiroflow[app]', or `make serve`")


SHIPPED_NAMES = (DEFAULT_POLICY_NAME, FLOW_POLICY_NAME)


def _serve_policy(text: str) -> str:
    """``default``, ``flow``, ``none`` or an existing checkpoint file (checked while parsing)."""
    return text if text in (*SHIPPED_NAMES, NO_POLICY) else str(policy_arg(text))


def _cmd_serve(a: argparse.Namespace) -> None:
    require_app_extra()
    from app.server import DEFAULT_WORKDIR, start
    from policy.check import CheckSet

    shipped = default_policy_path()
    running = start(port=a.port, host=a.host, token=a.token, dataset=a.dataset,
                    workdir=a.workdir or DEFAULT_WORKDIR,
                    policy=None if a.policy in (*SHIPPED_NAMES, NO_POLICY) else Path(a.policy),
                    shipped_policy=shipped if a.policy != NO_POLICY and shipped.is_file() else None,
                    check_set=CheckSet(), in_use=FLOW_POLICY_NAME if a.policy == FLOW_POLICY_NAME else None)
    url = running.url + (f"?token={a.token}" if a.token else "")
    st = running.state
    print(f"spiroflow is running: {url}", flush=True)
    print(f"  viewer   {running.url}viewer", flush=True)
    print(f"  API docs {running.url}docs", flush=True)
    info = st.policies.policy_info
    print(f"  dataset  {st.dataset_path} ({st.data.num_demos()} demos); policy: "
          + (f"{info['label']} — {info['summary']}" if info else "none until one is trained"), flush=True)
    if a.policy in SHIPPED_NAMES and not shipped.is_file():
        print(f"note: the shipped default policy is missing ({shipped}; `make policy` makes it)", file=sys.stderr,
              flush=True)
    print(f"PORT={running.port}", flush=True)  # for scripts and tests that start it on port 0
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait()
    print("stopping…", file=sys.stderr, flush=True)
    running.stop()


def register(sub: Any) -> None:
    s = sub.add_parser("serve", help="start the web app (teleoperate, record, train, sample, download)",
                       description="Start the live simulation, the viser UI and the REST API on one URL. Binds "
                                   "127.0.0.1 unless --host says otherwise; a non-loopback host needs --token.")
    s.add_argument("--port", type=int_in(0, 65_535), default=8000, help="HTTP port (default 8000; 0 = any free port)")
    s.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    s.add_argument("--token", default=None, help="shared secret for every API call and the viewer (required "
                                                 "with a non-loopback --host)")
    s.add_argument("--dataset", type=Path, default=None,
                   help="dataset to work on (created on the first save); default: a working copy of the shipped "
                        "30-demo dataset in the work folder")
    s.add_argument("--workdir", type=Path, default=None, help="working files (default runs/app)")
    s.add_argument("--policy", default=DEFAULT_POLICY_NAME, type=_serve_policy, metavar="CKPT|default|flow|none",
                   help="policy in use at start: a checkpoint (best.pt), default (the shipped basin replay; the "
                        "default), flow (the shipped flow) or none; the shipped ones stay in the page's list unless none")
    s.set_defaults(func=_cmd_serve)


