"""The Train tab's presets in real headless Chromium, and their check against the policy in use.

One server with the shipped flow in use (``serve --policy flow``: the fine-tune presets train a flow) and a small check set (2 band + 2 R_val targets, best of
2: the product's is 50 + 50, best of 8, which costs minutes); the tests run in file order.
"""

import json
import re
from dataclasses import asdict

import httpx
import pytest

from app.cli_args import flow_policy_path
from app.server import start
from policy.check import CheckSet, paired_p, worse_than
from tests.conftest import BROWSER_TEST_LIGHTING
from tests.test_app_api import wait_job
from tests.test_app_browser import CHROMIUM, close_webgl_notice, holding_page, until

pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists() and not __import__("os").environ.get("CI"),
                                reason="needs Debian's chromium (apt-get install chromium)")
SMALL = CheckSet(n_band=2, n_rval=2, best_of=2)


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    running = start(port=0, workdir=tmp_path_factory.mktemp("train"), shipped_policy=flow_policy_path(),
                    check_set=SMALL, lighting=BROWSER_TEST_LIGHTING)
    yield running
    running.stop()


@pytest.fixture(scope="module")
def page(app, pw):
    yield from holding_page(app, pw)


def test_the_quick_preset_fine_tunes_and_lists_its_check_beside_the_policy_in_use(app, page):
    ui = app.ui.learn
    page.get_by_role("tab", name="Train").click()
    # With a trained policy in use the tab opens on the quick fine-tune, its fields filled and locked,
    # and says what it costs on this machine once its steps are timed.
    assert ui.preset.value.startswith("Quick fine-tune") and ui.iters.value == 400 and ui.iters.disabled
    page.get_by_text(re.compile(r"about \d+(\.\d)? (s|min) on this machine \(400 steps")).first.wait_for(timeout=60_000)
    page.get_by_text("Starts from the policy in use's weights").first.wait_for(timeout=5_000)
    page.get_by_role("button", name="Train", exact=True).click()
    until(lambda: app.state.jobs.list() != [], timeout=60, what="the job")
    job = app.state.jobs.list()[-1]
    assert job.settings["preset"] == "quick" and job.settings["fine_tune_of"] == "default"
    assert job.settings["checkpoint"] == "last" and job.settings["lr"] == 1e-4
    app.state.jobs.wait(job.id, timeout=600)
    assert job.state == "done" and job.error is None
    # The new run and the policy in use were checked on the same targets.
    assert job.check["one_sample"]["n"] == 4 and job.reference["id"] == "default"
    assert job.check["set"] == job.reference["check"]["set"]
    assert (job.warning is not None) == (worse_than(job.check, job.reference["check"]) is not None)
    page.get_by_text(re.compile(r"Checked on 4 fixed targets: one sample \d+ %, best of 2 \d+ %; the policy in use "
                                r"\(default\)")).first.wait_for(timeout=20_000)

    # The Grasp tab lists both with their checks; the run is listed, never put in use by itself.
    page.get_by_role("tab", name="Grasp").click()
    label = next(lab for lab in ui.policy_pick.options if lab.startswith(job.id))
    assert re.search(r"one sample \d+ %, best of 2 \d+ % checked", label)
    assert app.state.policies.in_use == "default"
    page.get_by_text(re.compile(r"Checked on the same 4 fixed targets")).first.wait_for(timeout=20_000)
    page.locator("td", has_text="default (in use)").first.wait_for(timeout=10_000)
    page.locator("td", has_text=re.compile(rf"^{job.id}")).first.wait_for(timeout=10_000)
    close_webgl_notice(page)


def test_the_policy_in_use_is_checked_once_and_presets_refuse_bad_input(app, tmp_path):
    with httpx.Client(base_url=app.url, timeout=120) as http:
        assert http.post("/api/train", json={"preset": "fastest"}).status_code == 422
        # A custom run: only the new policy is checked, as the policy in use's check is known...
        j = http.post("/api/train", json={"preset": "custom", "model": "light", "iters": 3}).json()
        done = wait_job(http, j["id"], timeout=300)
        # The check ran its rollouts, and the status shows the training's steps again at the end.
        assert done["state"] == "done" and done["phase"] == "checking" and done["step"] == done["total"] == 3
        assert done["settings"]["check_rollouts"] == SMALL.rollouts
        assert done["reference"]["check"] == app.state.policies.get("default").check
        listed = {e["id"]: e for e in http.get("/api/policies").json()["policies"]}
        assert listed[j["id"]]["check"]["set"] == json.loads(json.dumps(done["check"]))["set"]
        # ...and kept on disk by the checkpoint's contents, for the next start on this machine.
        cached = list((app.state.workdir / "checks").glob("*.json"))
        assert len(cached) == 3 and all(json.loads(p.read_text())["set"]["best_of"] == 2 for p in cached)
        # A fine-tune needs weights to start from: a nearest-demo policy in use has none.
        n = http.post("/api/train", json={"preset": "custom", "model": "nearest", "iters": 1, "check": False}).json()
        wait_job(http, n["id"])
        assert http.post("/api/policies/select", json={"id": n["id"]}).status_code == 200
        r = http.post("/api/train", json={"preset": "quick"})
        assert r.status_code == 409 and "needs a policy in use with weights" in r.json()["detail"]
        r = http.post("/api/improve", json={})
        assert r.status_code == 409 and "needs a flow or basin policy in use" in r.json()["detail"]
        assert http.post("/api/policies/select", json={"id": "default"}).status_code == 200


def test_improve_from_its_own_grasps_is_a_job_whose_policy_joins_the_list_checked(app):
    from data import dataset

    before = dataset.read(app.state.dataset_path)
    with httpx.Client(base_url=app.url, timeout=120) as http:
        for bad in ({"targets": 0}, {"verify": 33}, {"rounds": 6}, {"iters": 0}):
            r = http.post("/api/improve", json=bad)
            assert r.status_code == 422, bad
        r = http.post("/api/improve", json={"adopt": True})  # adopting grows a basin policy's memory, not a flow
        assert r.status_code == 409 and "basin" in r.json()["detail"]
        j = http.post("/api/improve", json={"targets": 3, "verify": 2, "iters": 5, "seed": 1})
        assert j.status_code == 202, j.text
        done = wait_job(http, j.json()["id"], timeout=600)
        assert done["state"] == "done" and done["kind"] == "improve", done
        (rnd,) = done["settings"]["rounds"]
        assert rnd["rollouts"] == 6 and rnd["kept"] <= rnd["grasped_targets"] <= 3
        assert done["settings"]["improve_of"] == "default" and done["settings"]["replayed"] == "improved_demos.h5"
        # The Train tab (and the job's notification) say what it kept, not the count of its last phase.
        until(lambda: f"1 round, kept {rnd['kept']} verified grasps, {rnd['demos']} demos" in app.ui.learn.train_md.content,
              what="the Train tab to sum the job up")
        # Its policy is listed with its check (never put in use by itself); the working dataset is untouched.
        listed = {e["id"]: e for e in http.get("/api/policies").json()["policies"]}
        assert listed[done["id"]]["check"]["one_sample"]["n"] == 4 and "improved" in listed[done["id"]]["label"]
        assert http.get("/api/policies").json()["in_use"] == "default"
        assert len(dataset.read(app.state.dataset_path)) == len(before)
        # The grasps it kept are demos of the job's dataset, recorded as the policy's own.
        grown = dataset.validate(app.state.workdir / "jobs" / done["id"] / "improve" / "round_0" / "demos.h5")
        new = grown.demos[len(grown) - rnd["kept"]:]
        assert len(grown) - rnd["kept"] > len(before) and all(d.source == "policy" for d in new)


def test_a_check_says_worse_only_when_it_loses_significantly_more_targets_than_it_wins():
    def chk(one, best, cs=None):  # per-target hits of the one-sample and best-of rates
        def r(h):
            return {"n": len(h), "successes": sum(h), "success_rate": sum(h) / len(h), "ci95": [0, 1]}

        return {"set": asdict(cs or CheckSet()), "one_sample": r(one), "best_of": r(best),
                "hits": {"one_sample": one, "best_of": best}}

    ref = [True] * 60 + [False] * 40
    assert worse_than(chk(ref, ref), chk(ref, ref)) is None
    # One target fewer, or 8 lost against 4 won: lower, but within what 100 targets can tell.
    assert worse_than(chk([False] + ref[1:], ref), chk(ref, ref)) is None
    some = [False] * 8 + ref[8:60] + [True] * 4 + ref[64:]
    assert worse_than(chk(some, ref), chk(ref, ref)) is None
    # 12 lost and none won is worse, and the message says by how much and why.
    many = [False] * 12 + ref[12:]
    said = worse_than(chk(many, ref), chk(ref, ref))
    assert said.startswith("one sample 48 % against 60 % (it lost 12") and "best of" not in said
    assert paired_p(12, 0) < 0.001 and paired_p(0, 0) == 1.0 and abs(paired_p(1, 1) - 0.75) < 1e-12
    with pytest.raises(Exception, match="different target sets"):
        worse_than(chk(ref, ref), chk(ref, ref, cs=SMALL))
    with pytest.raises(Exception, match="best_of must be an integer"):
        CheckSet(best_of=0)
