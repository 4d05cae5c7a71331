"""The REST API against a running server (uvicorn + viser in this process), bad input included."""

import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch

from app import working_data as app_state
from app.server import ServeError, start
from data import dataset
from tests.hostile import HOSTILE, craft


def wait_job(http, job_id, timeout=300):
    t0 = time.time()
    while time.time() - t0 < timeout:
        j = http.get(f"/api/jobs/{job_id}").json()
        if j["state"] not in ("running", "cancelling"):
            return j
        time.sleep(0.3)
    raise AssertionError(f"job {job_id} did not finish in {timeout} s")


def test_health_pages_and_docs(http, app):
    h = http.get("/api/health").json()
    assert h["status"] == "ok" and h["demos"] == 30 and h["policy"] is False
    assert http.get("/").status_code == 200 and "viewer" in http.get("/").text
    assert http.get("/viewer").status_code == 200
    assert http.get("/docs").status_code == 200
    paths = http.get("/openapi.json").json()["paths"]
    assert {"/api/health", "/api/sample", "/api/grasp", "/api/dataset.h5", "/api/train"} <= set(paths)
    assert app.host == "127.0.0.1"


def test_the_lerobot_download_imports_back_to_the_dataset(http, tmp_path):
    import zipfile

    from data.lerobot import import_lerobot

    r = http.get("/api/dataset.lerobot.zip")
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    (tmp_path / "d.zip").write_bytes(r.content)
    with zipfile.ZipFile(tmp_path / "d.zip") as z:
        z.extractall(tmp_path / "x")
    (root,) = list((tmp_path / "x").iterdir())
    assert (root / "meta" / "info.json").is_file()
    assert len(import_lerobot(root, tmp_path / "back.h5")) == http.get("/api/demos").json()["num_demos"]


def test_download_is_a_valid_dataset(http, tmp_path):
    r = http.get("/api/dataset.h5")
    assert r.status_code == 200 and r.headers["content-type"] == "application/x-hdf5"
    assert "attachment" in r.headers["content-disposition"]
    p = tmp_path / "d.h5"
    p.write_bytes(r.content)
    assert len(dataset.validate(p)) == 30


def test_bad_uploads_are_refused_and_the_dataset_is_untouched(http, app, monkeypatch):
    before = app.state.dataset_path.read_bytes()
    path_before = app.state.dataset_path
    r = http.post("/api/dataset", content=b"\x89HDF\r\n garbage")
    assert r.status_code == 422 and "not a valid spiroflow dataset" in r.json()["detail"]
    r = http.post("/api/dataset", content=b"")
    assert r.status_code == 400 and "empty" in r.json()["detail"]
    monkeypatch.setattr(app_state, "MAX_UPLOAD_BYTES", 1000)
    monkeypatch.setattr("app.api.MAX_UPLOAD_BYTES", 1000)
    r = http.post("/api/dataset", content=b"x" * 5000)
    assert r.status_code == 413 and "limit" in r.json()["detail"]
    assert app.state.dataset_path == path_before and path_before.read_bytes() == before


def test_uploads_with_links_or_mapped_storage_are_refused_and_nothing_is_written(http, app, tmp_path):
    before = app.state.dataset_path.read_bytes()
    workdir_before = sorted(p.name for p in app.state.workdir.rglob("*"))
    for kind in sorted(HOSTILE):
        member = craft(dataset.DEFAULT_DATASET, tmp_path / "hostile.h5", kind)
        r = http.post("/api/dataset", content=(tmp_path / "hostile.h5").read_bytes())
        assert r.status_code == 422, kind
        assert member in r.json()["detail"] and str(app.state.workdir) not in r.json()["detail"]
    assert app.state.dataset_path.read_bytes() == before
    assert sorted(p.name for p in app.state.workdir.rglob("*")) == workdir_before  # no partial, no backup


def test_upload_a_valid_dataset_becomes_current(http, app, tmp_path):
    src = dataset.read(app.state.dataset_path)
    full = Path(src.path).read_bytes()
    small = tmp_path / "small.h5"
    dataset.create(small, src.cfg, src.demos[:5])
    r = http.post("/api/dataset", content=small.read_bytes())
    assert r.status_code == 200 and r.json()["demos"] == 5
    assert http.get("/api/demos").json()["num_demos"] == 5
    # The upload replaced the working file itself (a restart opens it), and the old one was kept.
    assert app.state.dataset_path == Path(src.path) and len(dataset.read(src.path)) == 5
    kept = sorted((app.state.workdir / "uploads").glob("replaced-*.h5"))
    assert kept and kept[-1].read_bytes() == full
    # Put the full dataset back for the other tests.
    r = http.post("/api/dataset", content=full)
    assert r.json()["demos"] == 30


def test_demo_list_and_delete(http, app):
    d = http.get("/api/demos").json()
    assert d["num_demos"] == 30 and d["demos"][0]["name"] == "demo_0"
    assert set(d["demos"][0]) >= {"target", "duration_s", "source", "success"}
    r = http.delete("/api/demos/demo_999")
    assert r.status_code == 404 and "demo_999" in r.json()["detail"]
    r = http.delete("/api/demos/..%2F..%2Fetc")
    assert r.status_code == 404
    r = http.delete("/api/demos/demo_29")
    assert r.status_code == 200 and r.json()["num_demos"] == 29
    names = dataset.read(app.state.dataset_path).names
    assert "demo_29" not in names and len(names) == 29


def test_sampling_before_training_and_bad_sample_requests(http):
    r = http.post("/api/sample", json={"target": [0.1, 0.3], "n": 3})
    assert r.status_code == 409 and "no policy in use" in r.json()["detail"]
    assert http.post("/api/grasp", json={"target": [0.1, 0.3]}).status_code == 409
    bad = [
        {"target": [0.0, 0.2]},                   # inside the excluded band
        {"target": [0.5, 0.5]},                   # beyond the workspace
        {"target": [0.1]},                        # one number
        {"target": ["a", "b"]},                   # not numbers
        {"target": [0.1, 0.3], "n": 0},
        {"target": [0.1, 0.3], "n": 10_000},
        {"target": [0.1, 0.3], "steps": 0},
        {"target": [0.1, 0.3], "seed": -1},
        {"target": [0.1, 0.3], "n": "many"},
        {"target": [0.1, 0.3], "noise_scale": -0.5},
        {"target": [0.1, 0.3], "noise_scale": 3},
        {},
    ]
    for body in bad:
        r = http.post("/api/sample", json=body)
        assert r.status_code == 422, body
        assert "detail" in r.json()
    r = http.post("/api/sample", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


@pytest.mark.parametrize("path, body", [
    ("/api/sample", b'{"target": [0.1, 0.3], "noise_scale": NaN}'),
    ("/api/sample", b'{"target": [0.1, 0.3], "noise_scale": 1e999}'),
    ("/api/sample", b'{"target": [NaN, 0.3]}'),
    ("/api/grasp", b'{"target": [0.1, Infinity]}'),
    ("/api/train", b'{"model": "light", "lr": NaN}'),
    ("/api/train", b'{"model": "light", "iters": -Infinity}'),
])
def test_non_finite_numbers_get_a_422_with_a_plain_detail(http, path, body):
    """Python's JSON parser accepts NaN and ±inf: the reply names the field, never echoes the number,
    and the connection stays usable."""
    r = http.post(path, content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, str) and ("noise_scale" in detail or "target" in detail or "lr" in detail
                                        or "iters" in detail), detail
    assert http.get("/api/health").status_code == 200  # same client, same connection


def test_training_job_then_sample_and_grasp(http, app):
    r = http.post("/api/train", json={"model": "resnet"})
    assert r.status_code == 422 and "unknown model" in r.json()["detail"]
    assert http.post("/api/train", json={"iters": 0}).status_code == 422
    r = http.post("/api/train", json={"device": "gpu"})
    assert r.status_code == 422 and "device" in r.json()["detail"]
    if not torch.cuda.is_available():  # asked for a GPU that is not there: refused in words, nothing started
        r = http.post("/api/train", json={"device": "cuda", "iters": 5})
        assert r.status_code == 422 and "no CUDA device" in r.json()["detail"] and not app.state.jobs.running()
    r = http.post("/api/train", json={"model": "light", "iters": 60, "seed": 0, "device": "auto"})
    assert r.status_code == 202
    job = r.json()
    assert job["state"] == "running" and job["total"] == 60
    r2 = http.post("/api/train", json={"model": "light", "iters": 10})
    assert r2.status_code == 409 and "already running" in r2.json()["detail"]
    assert http.get("/api/train/train-99").status_code == 404
    done = wait_job(http, job["id"])
    assert done["state"] == "done" and done["step"] == 60 and done["progress"] == 1.0
    assert done["history"] and Path(done["checkpoint"]).exists()
    assert http.get("/api/policy").json()["trained"] is True

    r = http.post("/api/sample", json={"target": [0.12, 0.28], "n": 100, "steps": 4, "seed": 3})
    assert r.status_code == 200
    s = r.json()
    f = np.asarray(s["forces"])
    assert f.shape == (100, 80, 2) and len(s["durations"]) == 100
    assert f.min() >= 0 and f.max() <= 15
    again = http.post("/api/sample", json={"target": [0.12, 0.28], "n": 100, "steps": 4, "seed": 3}).json()
    assert again["forces"] == s["forces"]  # seeded
    flat = http.post("/api/sample", json={"target": [0.12, 0.28], "n": 3, "steps": 4, "noise_scale": 0}).json()
    assert flat["noise_scale"] == 0 and flat["forces"][0] == flat["forces"][2]  # no noise: one sequence
    g = http.post("/api/grasp", json={"target": [0.12, 0.28], "n": 2, "steps": 4}).json()
    assert g["n"] == 2 and len(g["results"]) == 2
    assert {"enclosed", "caged", "links_in_contact"} <= set(g)
    assert g["successes"] == sum(x["enclosed"] for x in g["results"])


def test_cancel_a_training_job(http):
    job = http.post("/api/train", json={"model": "light", "iters": 100000}).json()
    time.sleep(1.0)
    r = http.post(f"/api/train/{job['id']}/cancel")
    assert r.status_code == 200
    done = wait_job(http, job["id"], timeout=60)
    assert done["state"] == "cancelled" and done["step"] < 100000
    assert http.post("/api/train/train-99/cancel").status_code == 404


def test_token_is_required_when_set_and_for_other_hosts(tmp_path):
    with pytest.raises(ServeError, match="--token"):
        start(port=0, host="0.0.0.0", workdir=tmp_path)
    with pytest.raises(ServeError, match="8 characters"):
        start(port=0, host="127.0.0.1", token="short", workdir=tmp_path)
    with pytest.raises(ServeError, match="lighting"):
        start(port=0, workdir=tmp_path, lighting="dim")
    running = start(port=0, token="s3cret-token", workdir=tmp_path)
    try:
        assert running.ui.scene_view.lighting == "full"  # the app's own; the browser tests ask for simple
        with httpx.Client(base_url=running.url, timeout=30) as c:
            assert c.get("/api/health").status_code == 401
            assert c.get("/api/health", headers={"Authorization": "Bearer wrong-token"}).status_code == 401
            assert c.get("/api/dataset.h5").status_code == 401
            assert c.get("/viewer").status_code == 401
            assert c.get("/api/health", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
            assert c.get("/api/health", params={"token": "s3cret-token"}).status_code == 200
            # One good query token sets a cookie the viewer's websocket then presents.
            assert c.get("/", params={"token": "s3cret-token"}).status_code == 200
            assert c.get("/api/health").status_code == 200
        import websockets.sync.client as wsc

        url = running.url.replace("http", "ws") + "viewer"
        with pytest.raises(Exception):  # noqa: B017 - closed by the server before any data
            with wsc.connect(url, subprotocols=["viser-v1.1.1"]) as ws:
                ws.recv(timeout=5)
        with wsc.connect(url + "?token=s3cret-token", subprotocols=["viser-v1.1.1"]) as ws:
            assert isinstance(ws.recv(timeout=10), bytes)  # viser's first frame came through the proxy
    finally:
        running.stop()


def test_post_a_demo_records_and_saves_it(http, app):
    before = http.get("/api/demos").json()["num_demos"]
    forces = [[0.0, 0.0]] * 10 + [[4.0, 1.0]] * 40 + [[1.0, 6.0]] * 50  # 2 s at 50 Hz
    r = http.post("/api/demos", json={"target": [-0.144, 0.317], "forces": forces})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["num_demos"] == before + 1 and "enclosed" in body and "links_in_contact" in body
    demo = app.state.data.demo(body["name"])
    assert demo.source == "teleop" and demo.target == (-0.144, 0.317)
    assert demo.quality == ("unlabelled" if body["enclosed"] else "bad")  # a miss is kept, labelled bad
    assert abs(demo.duration_s - 99 / 50) < 1e-9
    bad = [
        {"target": [0.0, 0.2], "forces": forces},                 # excluded band
        {"target": [-0.144, 0.317], "forces": [[1.0, 1.0]] * 3},  # too short
        {"target": [-0.144, 0.317], "forces": [[1.0, 99.0]] * 10},  # over F_max
        {"target": [-0.144, 0.317], "forces": [[1.0, -1.0]] * 10},  # tendons only pull
        {"target": [-0.144, 0.317], "forces": [[1.0, 1.0, 1.0]] * 10},
        {"target": [-0.144, 0.317], "forces": [[1.0, 1.0]] * 200, "rate_hz": 1.0},  # 199 s
    ]
    for b in bad:
        r = http.post("/api/demos", json=b)
        assert r.status_code == 422 and isinstance(r.json()["detail"], str), (b, r.text)
    assert http.get("/api/demos").json()["num_demos"] == before + 1


def test_a_demo_is_labelled_and_the_label_survives_download_and_upload(http, app):
    r = http.post("/api/demos/demo_1/label", json={"quality": "good", "tags": ["clean", "fast"], "note": "nice"})
    assert r.status_code == 200 and r.json() == {"name": "demo_1", "quality": "good", "tags": ["clean", "fast"],
                                                 "note": "nice"}
    row = next(d for d in http.get("/api/demos").json()["demos"] if d["name"] == "demo_1")
    assert (row["quality"], row["tags"], row["note"]) == ("good", ["clean", "fast"], "nice")
    assert http.post("/api/demos/demo_1/label", json={"tags": []}).json()["tags"] == []
    body = http.get("/api/dataset.h5").content
    assert http.post("/api/dataset", content=body).status_code == 200  # through the upload's validation
    assert app.state.data.demo("demo_1").quality == "good"
    for req, code, word in (({"quality": "meh"}, 422, "quality"), ({"tags": ["x" * 41]}, 422, "tags"),
                            ({"note": "n" * 2001}, 422, "note")):
        r = http.post("/api/demos/demo_1/label", json=req)
        assert r.status_code == code and word in str(r.json()["detail"]), r.text
    r = http.post("/api/demos/demo_999/label", json={"quality": "bad"})
    assert r.status_code == 404 and "demo_999" in r.json()["detail"]
    assert app.state.data.demo("demo_1").quality == "good"


def test_slow_motion_is_set_and_reported_and_out_of_range_speeds_are_refused(http, app):
    try:
        assert http.post("/api/speed", json={"speed": 0.25}).json() == {"speed": 0.25}
        assert http.get("/api/health").json()["speed"] == 0.25 and app.state.sim.speed == 0.25
        for bad in (0.05, 2.0, "fast"):
            r = http.post("/api/speed", json={"speed": bad})
            assert r.status_code == 422 and "speed" in str(r.json()["detail"])
        assert app.state.sim.speed == 0.25
    finally:
        http.post("/api/speed", json={"speed": 1.0})
    with pytest.raises(Exception, match="speed must be 0.1..1"):
        app.state.sim.set_speed(float("nan"))
