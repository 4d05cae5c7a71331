"""The app's policy list, verified grasps and the dataset job, through the REST API of a running server."""

import time

import numpy as np
import pytest

from app.server import start
from data import dataset
from sim import Env
from tests import golden as G
from tests.test_app_api import wait_job

BAND_TARGET = [-0.144, 0.317]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    work = tmp_path_factory.mktemp("app")
    shipped = G.nearest_policy(work).save(work / "shipped" / "default.pt")
    (work / "shipped" / "default.json").write_text(
        '{"measured": {"r_val_verify": {"n": 200, "success_rate": 0.5, "ci95": [0.43, 0.57], "verify": 32}}}')
    running = start(port=0, workdir=work / "run", shipped_policy=shipped)
    yield running
    running.stop()


def test_the_shipped_policy_is_in_use_with_its_measured_rate(http):
    listed = http.get("/api/policies").json()
    assert listed["in_use"] == "default"
    (e,) = listed["policies"]
    assert e["source"] == "shipped" and e["measured"]["r_val_verify"]["success_rate"] == 0.5
    assert "50.0 % of uniform R_val targets, best of 32 verified (n = 200)" in e["summary"]
    assert http.get("/api/policy").json()["id"] == "default"


def test_a_finished_run_is_listed_but_does_not_replace_the_policy_in_use(http):
    job = http.post("/api/train", json={"model": "nearest", "iters": 1}).json()
    done = wait_job(http, job["id"])
    assert done["state"] == "done"
    listed = http.get("/api/policies").json()
    assert listed["in_use"] == "default" and {p["id"] for p in listed["policies"]} == {"default", job["id"]}
    r = http.post("/api/policies/select", json={"id": job["id"]})
    assert r.status_code == 200 and r.json()["id"] == job["id"]
    assert http.get("/api/policies").json()["in_use"] == job["id"]
    r = http.post("/api/policies/select", json={"id": "nope"})
    assert r.status_code == 404 and "no policy 'nope'" in r.json()["detail"]
    assert http.post("/api/policies/select", json={"id": "default"}).json()["id"] == "default"


def test_verified_grasp_returns_the_best_of_n(http, app):
    for bad in (0, 101, 2.5):
        r = http.post("/api/grasp", json={"target": BAND_TARGET, "verify": bad})
        assert r.status_code == 422 and "verify" in r.json()["detail"]
    g = http.post("/api/grasp", json={"target": BAND_TARGET, "verify": 3}).json()
    assert g["verify"] == 3 and g["candidates_grasped"] == [3] and g["chosen"] == [0]  # replay: 3 equal candidates
    # The reported verdict is what a plain Env gives for the chosen sequence.
    pol = app.state.policies.policy
    s = pol.sample([BAND_TARGET])
    env = Env(pol.sim_config)
    env.reset(target=tuple(BAND_TARGET))
    ref = env.execute(s.curve(0, pol.f_max_n), float(s.durations[0]), check_cage=False)
    assert {k: g[k] for k in ref.to_dict()} == ref.to_dict()


def test_dataset_job_adds_expert_demos_where_the_policy_fails(http, app):
    before = len(dataset.read(app.state.dataset_path))
    assert http.post("/api/demos/extend", json={"n": 0}).status_code == 422
    job = http.post("/api/demos/extend", json={"n": 1, "seed": 0, "candidates": 40})
    assert job.status_code == 202, job.text
    j = job.json()
    assert j["kind"] == "extend" and j["total"] == 1
    busy = http.post("/api/train", json={"model": "nearest", "iters": 1})
    assert busy.status_code == 409 and "already running" in busy.json()["detail"]
    done = wait_job(http, j["id"], timeout=600)
    assert done["state"] == "done" and done["step"] == 1, done
    after = dataset.validate(app.state.dataset_path)
    assert len(after) == before + 1
    new = after.demos[-1]
    assert new.source == "expert" and new.success
    assert http.get("/api/demos").json()["num_demos"] == before + 1


def test_cancel_reads_cancelling_until_the_job_stops(http):
    j = http.post("/api/demos/extend", json={"n": 50, "candidates": 2000}).json()
    time.sleep(1.0)  # cancelled while the policy is still being tried at the candidates
    r = http.post(f"/api/jobs/{j['id']}/cancel").json()
    assert r["state"] in ("cancelling", "cancelled")
    done = wait_job(http, j["id"], timeout=600)
    assert done["state"] == "cancelled" and done["step"] < 50
    assert http.post("/api/jobs/extend-99/cancel").status_code == 404


def test_a_basin_run_is_a_job_whose_verified_grasp_tries_different_demos(http, app, tmp_path):
    # last in the module: it swaps the working dataset for six demos, so the basins measure in seconds
    small = tmp_path / "six.h5"
    dataset.create(small, demos=dataset.read(dataset.DEFAULT_DATASET).demos[:6])
    assert http.post("/api/dataset", content=small.read_bytes()).status_code == 200
    job = http.post("/api/train", json={"preset": "custom", "model": "basin", "iters": 1, "check": False}).json()
    done = wait_job(http, job["id"], timeout=900)
    assert done["state"] == "done", done
    assert http.post("/api/policies/select", json={"id": job["id"]}).json()["id"] == job["id"]
    try:
        pol = app.state.policies.policy
        assert pol.kind == "basin" and pol.basins is not None
        g = http.post("/api/grasp", json={"target": BAND_TARGET, "verify": 3}).json()
        ranked = pol.sample([BAND_TARGET] * 3).forces
        assert len({f.tobytes() for f in ranked}) == 3  # three demos, not one replayed three times
        s = http.post("/api/sample", json={"target": BAND_TARGET, "n": 3}).json()
        assert s["forces"] == ranked.tolist() and 0 <= g["chosen"][0] < 3
        # Its learnt tries go on from the page: Improve teaches it, nothing trained, no demo added...
        imp = http.post("/api/improve", json={"targets": 2, "verify": 2, "check": False, "adopt": False}).json()
        done = wait_job(http, imp["id"], timeout=900)
        assert done["state"] == "done", done
        assert http.post("/api/policies/select", json={"id": imp["id"]}).status_code == 200
        taught = app.state.policies.policy
        assert taught.kind == "basin" and taught.meta["basin_tries"] == 4
        # ...and the quick preset on a dataset with one more demo adds it (and the one held out before), measuring
        # only those two and keeping every row the policy had, its learnt tries too.
        seven = tmp_path / "seven.h5"
        dataset.create(seven, demos=dataset.read(dataset.DEFAULT_DATASET).demos[:7])
        assert http.post("/api/dataset", content=seven.read_bytes()).status_code == 200
        quick = http.post("/api/train", json={"preset": "quick", "check": False}).json()
        done = wait_job(http, quick["id"], timeout=900)
        assert done["state"] == "done" and done["settings"]["fine_tune_of"] == imp["id"], done
        assert 0 < done["total"] <= 2 * 25 and done["step"] == done["total"]  # rollouts, not optimiser steps
        assert http.post("/api/policies/select", json={"id": quick["id"]}).status_code == 200
        grown, m = app.state.policies.policy, len(taught.memory[0]) // 2
        assert grown.meta["added_demos"] == 2 and len(grown.memory[0]) == 2 * (m + 2)
        np.testing.assert_array_equal(grown.basins[1][:m, : taught.basins[1].shape[1]], taught.basins[1][:m])
        # By default a basin policy's Improve adopts: its second candidate plays only where its open-loop choice
        # missed, and a grasp found there joins the memory (with its mirror image) as a demo.
        adopt = http.post("/api/improve", json={"targets": 2, "verify": 2, "check": False}).json()
        assert adopt["settings"]["improve"]["adopt"] is True
        done = wait_job(http, adopt["id"], timeout=900)
        assert done["state"] == "done", done
        (rnd,) = done["settings"]["rounds"]
        assert 2 <= rnd["rollouts"] <= 4 and rnd["kept"] <= rnd["rollouts"] - 2
        assert http.post("/api/policies/select", json={"id": adopt["id"]}).status_code == 200
        assert len(app.state.policies.policy.memory[0]) == len(grown.memory[0]) + 2 * rnd["kept"]
    finally:
        http.post("/api/policies/select", json={"id": "default"})


def test_the_shipped_basin_is_the_default_in_use_with_the_flow_listed_beside_it(tmp_path):
    import json
    import shutil

    import httpx

    from policy.train import TrainConfig, Trainer

    flow = G.nearest_policy(tmp_path).save(tmp_path / "shipped" / "default.pt")  # stands in for the shipped flow
    small = tmp_path / "six.h5"
    dataset.create(small, demos=dataset.read(dataset.DEFAULT_DATASET).demos[:6])
    Trainer(small, TrainConfig(model="basin"), tmp_path / "b").run()
    shutil.copyfile(tmp_path / "b" / "last.pt", flow.with_name("basin.pt"))
    flow.with_name("basin.json").write_text(json.dumps(
        {"measured": {"r_val": {"n": 1000, "success_rate": 0.7, "ci95": [0.67, 0.73], "verify": 1}}}))
    # As `spiroflow serve` starts: the basin replay is the default, in use, with the flow beside it.
    running = start(port=0, workdir=tmp_path / "run", shipped_policy=flow.with_name("basin.pt"))
    try:
        with httpx.Client(base_url=running.url, timeout=120) as c:
            listed = c.get("/api/policies").json()
            assert listed["in_use"] == "default" and running.state.policies.policy.kind == "basin"
            default = next(p for p in listed["policies"] if p["id"] == "default")
            assert default["source"] == "shipped" and default["measured"]["r_val"]["success_rate"] == 0.7
            beside = next(p for p in listed["policies"] if p["id"] == "flow")
            assert beside["source"] == "shipped" and beside["label"] == "shipped flow"
            assert c.post("/api/policies/select", json={"id": "flow"}).json()["id"] == "flow"
            assert running.state.policies.policy.kind == "nearest"
    finally:
        running.stop()
    # `serve --policy flow` puts the flow in use at start; the basin replay stays listed as the default.
    running = start(port=0, workdir=tmp_path / "run2", shipped_policy=flow.with_name("basin.pt"), in_use="flow")
    try:
        listed = running.state.policies.policy_list()
        assert listed["in_use"] == "flow" and running.state.policies.policy.kind == "nearest"
        assert next(p for p in listed["policies"] if p["id"] == "default")["kind"] == "basin"
    finally:
        running.stop()
    # A flow passed as the default (as the tests' servers do) lists the basin replay beside it, not in use.
    running = start(port=0, workdir=tmp_path / "run3", shipped_policy=flow)
    try:
        listed = running.state.policies.policy_list()
        assert listed["in_use"] == "default" and {p["id"] for p in listed["policies"]} == {"default", "basin"}
    finally:
        running.stop()
