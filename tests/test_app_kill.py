"""SIGKILL the server while it saves demos, trains or takes an upload; restart it and check the data.

After every kill the working dataset must open and validate, and hold every demo whose save the
server confirmed (and the content of every confirmed upload). The default suite kills the server
a few times per activity; ``pytest -m slow`` runs the full 20 each.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from data import dataset

FORCES = [[0.0, 0.0]] * 5 + [[4.0, 1.0]] * 20 + [[1.0, 6.0]] * 25  # 1 s of teleop at 50 Hz


def _serve(workdir: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", "0", "--workdir", str(workdir)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.stdout is not None
    t0 = time.time()
    while time.time() - t0 < 120:
        line = proc.stdout.readline()
        if line.startswith("PORT="):
            return proc, f"http://127.0.0.1:{int(line.split('=')[1])}"
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError("the server did not start")


def _saves(url: str, confirmed: list[str], stop: threading.Event) -> None:
    with httpx.Client(base_url=url, timeout=60) as c:
        while not stop.is_set():
            r = c.post("/api/demos", json={"target": [-0.144, 0.317], "forces": FORCES})
            assert r.status_code == 201, r.text
            confirmed.append(r.json()["name"])


def _training(url: str, confirmed: list[str], stop: threading.Event) -> None:
    with httpx.Client(base_url=url, timeout=60) as c:
        assert c.post("/api/train", json={"model": "light", "iters": 100000}).status_code == 202
        while not stop.is_set():
            c.get("/api/train")
            time.sleep(0.05)


def _uploads(url: str, confirmed: list[str], stop: threading.Event, payloads: list[bytes]) -> None:
    with httpx.Client(base_url=url, timeout=60) as c:
        k = 0
        while not stop.is_set():
            body = payloads[k % len(payloads)]
            r = c.post("/api/dataset", content=body)
            assert r.status_code == 200, r.text
            confirmed.append(str(k % len(payloads)))
            k += 1


def _kill_cycles(tmp_path: Path, activity: str, kills: int) -> None:
    workdir = tmp_path / activity
    rng = np.random.default_rng(len(activity))
    saved: set[str] = set()
    payloads: list[bytes] = []
    for _ in range(kills):
        proc, url = _serve(workdir)
        data = workdir / "demos.h5"
        if activity == "upload" and not payloads:  # three valid datasets to upload in turn
            src = dataset.read(data)
            for k in (7, 12, 18):
                p = tmp_path / f"up{k}.h5"
                dataset.create(p, src.cfg, src.demos[:k])
                payloads.append(p.read_bytes())
        confirmed: list[str] = []
        stop = threading.Event()
        errors: list[BaseException] = []

        def run(confirmed=confirmed, stop=stop, errors=errors, url=url):
            try:
                {"save": _saves, "train": _training, "upload": lambda *a: _uploads(*a, payloads)}[activity](
                    url, confirmed, stop)
            except (httpx.TransportError, httpx.RemoteProtocolError):
                pass  # the server died under the request: that is the point
            except BaseException as e:  # noqa: BLE001 — reported below, on the test's thread
                errors.append(e)

        th = threading.Thread(target=run)
        th.start()
        time.sleep(rng.uniform(0.5, 3.0))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        stop.set()
        th.join(timeout=120)
        assert not errors, errors
        ds = dataset.validate(data)  # opens, every field of every demo checks out
        if activity == "save":
            saved |= set(confirmed)
            assert saved <= set(ds.names), sorted(saved - set(ds.names))
        if activity == "upload" and confirmed:
            # The last confirmed upload, or the next one if it landed just before the kill.
            k = int(confirmed[-1])
            assert data.read_bytes() in (payloads[k], payloads[(k + 1) % len(payloads)])
    proc, url = _serve(workdir)  # and it starts again on what is there
    try:
        assert httpx.get(url + "/api/health", timeout=30).json()["status"] == "ok"
    finally:
        proc.kill()
        proc.wait(timeout=60)


@pytest.mark.parametrize("activity", ["save", "train", "upload"])
def test_a_killed_server_loses_no_confirmed_data(tmp_path, activity):
    _kill_cycles(tmp_path, activity, kills=3)


@pytest.mark.slow
@pytest.mark.parametrize("activity", ["save", "train", "upload"])
def test_a_killed_server_loses_no_confirmed_data_20_times(tmp_path, activity):
    _kill_cycles(tmp_path, activity, kills=20)
