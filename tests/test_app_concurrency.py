"""Many clients at once: the controls holder, training jobs and dataset edits stay consistent.

viser runs each browser's handlers on its own thread and uvicorn answers HTTP requests on a
thread pool, beside the physics thread and the job thread: every piece of shared state is read
and written from several threads, which these tests do on purpose, with 2 and with 10 clients.
"""

import threading
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from app.checks import Controls
from data import dataset


def _at_once(n: int, fn):
    """Call fn(i) from n threads released together; returns the results in order."""
    gate = threading.Barrier(n)

    def run(i):
        gate.wait()
        return fn(i)

    with ThreadPoolExecutor(n) as pool:
        return list(pool.map(run, range(n)))


@pytest.mark.parametrize("clients", [2, 10])
def test_only_one_browser_holds_the_controls_at_a_time(clients):
    controls = Controls()
    violations = []

    def browser(i):
        for _ in range(300):
            if controls.claim(i):
                if controls.holder != i:  # someone took them while we held them
                    violations.append(i)
                controls.release(i)

    _at_once(clients, browser)
    assert not violations and controls.holder is None


@pytest.mark.parametrize("clients", [2, 10])
def test_simultaneous_training_requests_start_one_job(app, clients):
    def post(_):
        with httpx.Client(base_url=app.url, timeout=60) as c:
            return c.post("/api/train", json={"model": "light", "iters": 5000})

    replies = _at_once(clients, post)
    codes = sorted(r.status_code for r in replies)
    assert codes == [202] + [409] * (clients - 1), codes
    job = next(r.json() for r in replies if r.status_code == 202)

    def poll(_):
        with httpx.Client(base_url=app.url, timeout=60) as c:
            seen = [c.get(f"/api/train/{job['id']}").json() for _ in range(20)]
        return seen

    for seen in _at_once(clients, poll):  # every snapshot is one consistent progress report
        for s in seen:
            assert s["state"] in ("running", "cancelling", "cancelled", "done") and 0 <= s["step"] <= s["total"]
            assert len(s["history"]) <= s["step"] + 1 and s["progress"] == pytest.approx(s["step"] / s["total"])
    app.state.jobs.cancel(job["id"])
    assert app.state.jobs.wait(job["id"], timeout=120).state == "cancelled"


@pytest.mark.parametrize("clients", [2, 10])
def test_simultaneous_edits_keep_a_valid_dataset(app, clients):
    before = app.state.data.num_demos()
    victim = app.state.data.demo_summaries()[-1]["name"]

    def edit(i):
        with httpx.Client(base_url=app.url, timeout=120) as c:
            if i % 2 == 0:
                return "delete", c.delete(f"/api/demos/{victim}").status_code
            return "download", c.get("/api/dataset.h5").status_code

    replies = _at_once(clients, edit)
    deletes = sorted(code for kind, code in replies if kind == "delete")
    assert deletes == [200] + [404] * (len(deletes) - 1)
    assert all(code == 200 for kind, code in replies if kind == "download")
    ds = dataset.validate(app.state.dataset_path)
    assert len(ds) == before - 1 == app.state.data.num_demos() and victim not in ds.names
