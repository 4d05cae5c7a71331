"""`spiroflow serve`: start the web app and keep it running until Ctrl-C."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from app.cli_args import int_in
from data.dataset import DatasetError


def _cmd_serve(a: argparse.Namespace) -> None:
    from app.server import DEFAULT_WORKDIR, start

    running = start(port=a.port, host=a.host, token=a.token, dataset=a.dataset,
                    workdir=a.workdir or DEFAULT_WORKDIR, policy=a.policy)
    url = running.url + (f"?token={a.token}" if a.token else "")
    st = running.state
    print(f"spiroflow is running: {url}", flush=True)
    print(f"  viewer   {running.url}viewer", flush=True)
    print(f"  API docs {running.url}docs", flush=True)
    print(f"  dataset  {st.dataset_path} ({st.num_demos()} demos); policy: "
          f"{'loaded' if st.policy is not None else 'none until one is trained'}", flush=True)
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
    s.add_argument("--policy", type=Path, default=None, help="a checkpoint (best.pt) to load at start")
    s.set_defaults(func=_cmd_serve)


ERRORS: tuple[type[Exception], ...] = (DatasetError,)


def errors() -> tuple[type[Exception], ...]:
    from app.server import ServeError
    from app.state import RequestError

    return (ServeError, RequestError)
