"""The app in real headless Chromium (Playwright, Debian's /usr/bin/chromium), against a running server.

One server and one browser serve the whole module (each start costs seconds); the tests run in
file order and build on each other's state where noted. Screenshots go to runs/screenshots/.
"""

import json
import math
import os
import re
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from app.plots import SAMPLE_N
from app.scene import CAMERA_FOV_RAD, CAMERA_LOOK_AT, CAMERA_POSITION
from data import dataset

pytest.importorskip("playwright.sync_api")
CHROMIUM = Path("/usr/bin/chromium")
# CI installs chromium (.ci/run), so there a missing browser is a failure, not a skip.
pytestmark = pytest.mark.skipif(not CHROMIUM.exists() and not os.environ.get("CI"),
                                reason="needs Debian's chromium (apt-get install chromium)")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SHOTS = Path("runs/screenshots")
VIEWPORT = {"width": 1100, "height": 760}  # software WebGL: fewer pixels, quicker frames


def launch(pw, viewport=VIEWPORT):
    return pw.chromium.launch_persistent_context(
        tempfile.mkdtemp(prefix="udd_"), executable_path=str(CHROMIUM), headless=True, args=ARGS,
        viewport=viewport, accept_downloads=True)


def open_viewer(ctx, url):
    page = ctx.pages[0]
    page.goto(url + "viewer")
    page.locator("label", has_text="Left tendon").wait_for(timeout=60_000)  # server-sent GUI has arrived
    return page


def close_webgl_notice(page):
    for b in page.locator(".mantine-Notification-root button").all():
        try:
            b.click(timeout=1000)
        except Exception:
            pass


def set_number(page, label, value):
    row = page.locator("label", has_text=label).locator("xpath=ancestor::div[contains(@class,'Flex-root')][1]")
    box = row.locator("input:not([type='hidden'])").last
    # force: skip Playwright's "stable" wait, which needs animation frames that software WebGL
    # renders slowly on 2 cores; the input is there and enabled once the label is.
    box.fill(str(value), force=True)
    box.press("Enter")


def until(pred, timeout=30.0, what="condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def holding_page(app, pw):
    """A page that has taken the controls of ``app`` (a generator for a fixture to ``yield from``)."""
    ctx = launch(pw)
    page = open_viewer(ctx, app.url)
    until(lambda: app.state.controls.holder is not None, what="the first browser to hold the controls")
    yield page
    ctx.close()  # before server.stop(): otherwise viser's stop waits 6 s


@pytest.fixture(scope="module")
def page(app, pw):
    yield from holding_page(app, pw)


def test_a_slider_moves_the_arm(app, page):
    sim = app.state.sim
    rest = sim.frame().geom_xpos.copy()
    set_number(page, "Left tendon", 6)
    until(lambda: sim.forces[0] == 6.0, what="the left force to reach the sim")
    until(lambda: np.abs(sim.frame().geom_xpos - rest).max() > 0.02, what="the arm to curl")
    assert sim.forces[1] == 0.0
    # The server lights the scene simply (tests/conftest.py): no light casts a shadow and there is no
    # environment map, which a CPU-rendered WebGL page spent most of a frame on.
    until(lambda: page.evaluate("""() => { const s = window.__viserMutable.scene; let shadows = 0, lights = 0;
        s.traverse((o) => { if (o.isLight) { lights += 1; shadows += o.castShadow ? 1 : 0; } });
        return s.environment === null && lights > 0 && shadows === 0; }"""), what="lights without shadows, no environment map")
    close_webgl_notice(page)
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "teleop.png"))


def test_record_save_writes_one_more_demo_with_the_target(app, page):
    path = app.state.dataset_path
    n0 = len(dataset.read(path))
    target = app.state.sim.target
    page.get_by_role("button", name="Record", exact=True).click()
    until(lambda: app.state.sim.recording, what="recording to start")
    set_number(page, "Right tendon", 4)
    until(lambda: app.state.sim.forces[1] == 4.0, what="the right force")
    time.sleep(1.0)
    page.get_by_role("button", name="Stop", exact=True).click()
    until(lambda: app.state.data.pending is not None, what="the stopped recording")
    page.get_by_role("button", name="Save", exact=True).click()
    page.get_by_text(f"the dataset now has {n0 + 1} demos").first.wait_for(timeout=20_000)
    ds = dataset.read(path)
    assert len(ds) == n0 + 1
    new = ds.demos[-1]
    assert new.source == "teleop" and new.target == pytest.approx(target)
    # Record starts from rest at 0 N: the left tendon's 6 N of the test before is not carried over.
    assert new.duration_s > 0.8 and new.forces[0].tolist() == [0.0, 0.0] and new.forces[-1].tolist() == [0.0, 4.0]


def _pixel(page, point_xz):
    """Where a table point (x, z) appears on the canvas, from the app's initial camera (pinhole model)."""
    c, look, fov = np.array(CAMERA_POSITION), np.array(CAMERA_LOOK_AT), CAMERA_FOV_RAD  # the view is not moved
    f = (look - c) / np.linalg.norm(look - c)
    r = np.cross(f, [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    v = np.array([point_xz[0], 0.0, point_xz[1]]) - c
    box = page.locator("canvas").first.bounding_box()
    aspect = box["width"] / box["height"]
    t = math.tan(fov / 2)
    xn, yn = (v @ r) / ((v @ f) * t * aspect), (v @ u) / ((v @ f) * t)
    return box["x"] + (xn + 1) / 2 * box["width"], box["y"] + (1 - yn) / 2 * box["height"]


def test_a_click_on_the_table_places_the_target(app, page):
    goal = (0.16, 0.22)
    x, y = _pixel(page, goal)
    page.mouse.click(x, y)
    until(lambda: app.state.sim.target != (-0.15, 0.25) and abs(app.state.sim.target[0] - goal[0]) < 0.02,
          what="the target to move to the click")
    assert app.state.sim.target == pytest.approx(goal, abs=0.02)
    page.get_by_text("Target placed").first.wait_for(timeout=10_000)
    # A click in the band in front of the base (outside R_val) is refused and changes nothing.
    before = app.state.sim.target
    x, y = _pixel(page, (0.0, 0.25))
    page.mouse.click(x, y)
    page.get_by_text("Target refused").first.wait_for(timeout=10_000)
    assert app.state.sim.target == before


def test_download_gives_a_valid_dataset(app, page, tmp_path):
    page.get_by_role("tab", name="Demos").click()
    with page.expect_download(timeout=30_000) as d:
        page.get_by_role("button", name="Download dataset", exact=True).click()
    out = tmp_path / "download.h5"
    d.value.save_as(out)
    assert out.read_bytes() == app.state.dataset_path.read_bytes()
    assert len(dataset.validate(out)) == app.state.data.num_demos()
    with page.expect_download(timeout=60_000) as d:  # the same demos as a LeRobot v3 folder, zipped
        page.get_by_role("button", name="Download as LeRobot v3", exact=True).click()
    d.value.save_as(tmp_path / "lerobot.zip")
    with zipfile.ZipFile(tmp_path / "lerobot.zip") as z:
        info = json.loads(z.read(next(n for n in z.namelist() if n.endswith("meta/info.json"))))
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == app.state.data.num_demos()


def test_a_demo_is_labelled_in_the_demos_tab(app, page):
    page.get_by_role("tab", name="Demos").click()
    name = "demo_1"  # on the table's first page
    app.ui.demos.demo_pick.value = name  # what choosing it in the Demo list does
    page.get_by_text("Label the demo", exact=True).click()  # the folder opens
    page.locator("label", has_text="Tags").wait_for(timeout=20_000)
    app.ui.demos.quality.value = "bad"  # what choosing the option does; the page's dropdown follows
    set_number(page, "Tags", "slow, missed")
    set_number(page, "Note", "swung past")
    until(lambda: app.ui.demos.tags.value == "slow, missed" and app.ui.demos.note.value == "swung past",
          what="the typed label to reach the server")
    page.get_by_role("button", name="Save label", exact=True).click()
    page.get_by_text("Label saved").first.wait_for(timeout=20_000)
    d = app.state.data.demo(name)
    assert (d.quality, d.tags, d.note) == ("bad", ("slow", "missed"), "swung past")
    until(lambda: f"| {name} |" in app.ui.demos.demos_md.content and "bad #slow #missed" in app.ui.demos.demos_md.content,
          what="the table to show the label")


def test_delete_asks_first_and_upload_is_validated(app, page, tmp_path):
    page.get_by_role("tab", name="Demos").click()
    n0 = app.state.data.num_demos()
    last = app.ui.demos.demo_pick.value  # the demo selected in the dropdown
    assert last in {d["name"] for d in app.state.data.demo_summaries()}
    page.get_by_role("button", name="Delete", exact=True).first.click()
    page.get_by_text(f"Delete {last}?").first.wait_for(timeout=20_000)
    assert app.state.data.num_demos() == n0  # nothing happens before the confirmation
    page.get_by_role("dialog").get_by_role("button", name="Delete", exact=True).click()
    page.get_by_text(f"{last} deleted").first.wait_for(timeout=20_000)
    assert app.state.data.num_demos() == n0 - 1 and last not in dataset.read(app.state.dataset_path).names
    # A file that is not a dataset is refused with a notification; the current dataset stays.
    bad = tmp_path / "notes.h5"
    bad.write_bytes(b"not hdf5")
    before = app.state.dataset_path
    page.locator('input[type="file"]').set_input_files(str(bad))
    page.get_by_text("not a valid spiroflow dataset").first.wait_for(timeout=20_000)
    assert app.state.dataset_path == before and app.state.data.num_demos() == n0 - 1


def test_tiny_training_run_then_sample_100_shows_200_force_series(app, page):
    page.get_by_role("tab", name="Train").click()
    set_number(page, "Iterations", 30)
    page.get_by_role("button", name="Train", exact=True).click()
    until(lambda: app.state.jobs.running() is not None or app.state.policies.policy is not None, what="the job to start")
    until(lambda: app.state.policies.policy is not None, timeout=240, what="training to finish")
    page.get_by_text(re.compile(r"train-\d+ done")).first.wait_for(timeout=20_000)
    loss_uuid = app.ui.learn.loss_plot._impl.uuid
    until(lambda: page.evaluate(f"() => window.__viserTestpoints?.uplots?.['{loss_uuid}']?.chart?.data?.[0]?.length ?? 0")
          > 1, what="the loss plot")

    page.get_by_role("tab", name="Grasp").click()
    set_number(page, "Euler steps", 4)
    until(lambda: app.ui.learn.steps.value == 4, what="the step count")
    page.get_by_role("button", name=f"Sample {SAMPLE_N}", exact=True).click()
    page.get_by_text(re.compile(rf"\d+/{SAMPLE_N} grasp")).first.wait_for(timeout=240_000)
    uuid = app.ui.learn.sample_plot._impl.uuid
    js = f"""() => {{
        const c = window.__viserTestpoints?.uplots?.['{uuid}']?.chart;
        if (!c) return null;
        return c.series.map(s => s.label);
    }}"""
    until(lambda: (page.evaluate(js) or []).__len__() > 200, timeout=30, what="the sample plot")
    labels = page.evaluate(js)
    force_series = [lab for lab in labels if re.fullmatch(r"[LR] \d+", str(lab))]
    assert len(force_series) == 2 * SAMPLE_N
    close_webgl_notice(page)
    page.screenshot(path=str(SHOTS / "policy.png"))

    # Noise scale 0: the 100 sequences the page then plots are one and the same.
    spread_js = f"""() => {{
        const c = window.__viserTestpoints?.uplots?.['{uuid}']?.chart;
        if (!c) return null;
        const rows = c.series.map((s, i) => [s.label, c.data[i]]).filter(([l]) => /^L \\d+$/.test(l)).map(([, d]) => d);
        let m = 0;
        for (const r of rows) for (let k = 0; k < r.length; k++) m = Math.max(m, Math.abs(r[k] - rows[0][k]));
        return m;
    }}"""
    assert page.evaluate(spread_js) > 1e-3  # noise 1: the samples differ
    set_number(page, "Noise scale", 0)
    until(lambda: app.ui.learn.noise.value == 0, what="the noise scale")
    page.get_by_role("button", name=f"Sample {SAMPLE_N}", exact=True).click()
    def identical() -> bool:
        m = page.evaluate(spread_js)
        return m is not None and m < 1e-4  # N; batched float32 maths may differ in the last bits

    until(identical, timeout=120, what="identical noise-free samples")


def test_pick_a_policy_and_grasp_with_verification(app, page):
    """A run listed in the Grasp tab's dropdown is put in use from there; Grasp with verification on
    checks N samples in simulation, says how many grasped and executes the best live, with the
    verdict the verification found."""
    in_use = app.state.policies.in_use
    job = app.state.jobs.start_training(app.state.dataset_path, "nearest", 1)
    app.state.jobs.wait(job.id, timeout=60)
    until(lambda: job.id in {e.id for e in app.state.policies.entries()}, what="the run to be listed")
    assert app.state.policies.in_use == (in_use or job.id)  # listed; in use only if none was
    page.get_by_role("tab", name="Grasp").click()
    label = next(lab for lab in app.ui.learn.policy_pick.options if lab.startswith(job.id))
    app.ui.learn.policy_pick.value = label  # what choosing the option does; the page's dropdown follows
    until(lambda: app.state.policies.in_use == job.id, what="the picked policy to be in use")
    page.get_by_text(re.compile(rf"In use: {job.id}")).first.wait_for(timeout=20_000)
    # Its training config, on demand: the run's config.json, with the data's SHA-256.
    page.get_by_role("button", name="Show its training config", exact=True).click()
    dialog = page.get_by_role("dialog")
    dialog.get_by_text(re.compile(r"config\.json of the run")).first.wait_for(timeout=20_000)
    shown = dialog.inner_text()
    cfg = json.loads((app.state.jobs.workdir / job.id / "config.json").read_text())
    assert cfg["data"]["sha256"] in shown and '"model": "nearest"' in shown
    dialog.get_by_role("button", name="Close", exact=True).click()
    dialog.wait_for(state="hidden", timeout=20_000)
    demo = dataset.read(app.state.dataset_path).demos[0]
    page.get_by_role("tab", name="Teleop").click()
    set_number(page, "Target x [m]", round(demo.target[0], 4))
    set_number(page, "Target z [m]", round(demo.target[1], 4))
    page.get_by_role("button", name="Place target", exact=True).click()
    until(lambda: np.allclose(app.state.sim.target, demo.target, atol=1e-3), what="the target to move")
    page.get_by_role("tab", name="Grasp").click()
    assert app.ui.learn.verify_on.value is True and app.ui.learn.verify_n.value == 32  # on by default
    set_number(page, "Candidates N", 4)
    until(lambda: app.ui.learn.verify_n.value == 4, what="N")
    page.get_by_role("button", name="Grasp", exact=True).click()
    page.get_by_text(re.compile(r"4 of 4 grasp in simulation; executing the first that did")).first.wait_for(timeout=120_000)
    page.get_by_text(re.compile(r"Grasp \d+ at \(.*\) m: grasped")).first.wait_for(timeout=60_000)
    close_webgl_notice(page)
    page.screenshot(path=str(SHOTS / "grasp_verified.png"))


def test_ten_grasps_in_a_row_each_get_their_verdict(app, page):
    """Every live grasp's verdict reaches the page: the physics thread hands it to the UI thread,
    which alone talks to viser (a verdict pushed from the physics thread was once lost with the
    thread itself). One sample each, the live arm at 4x real time to keep the test short. Run alone,
    it trains its own policy (one step of the nearest-demo model, which is in use when none is)."""
    if app.state.policies.policy is None:
        job = app.state.jobs.start_training(app.state.dataset_path, "nearest", 1)
        app.state.jobs.wait(job.id, timeout=60)
        until(lambda: app.state.policies.policy is not None, what="the trained policy to be in use")
    page.get_by_role("tab", name="Grasp").click()
    set_number(page, "Candidates N", 1)
    until(lambda: app.ui.learn.verify_n.value == 1, what="N = 1")
    speed, app.state.sim.speed = app.state.sim.speed, 4.0
    errors = app.state.sim.listener_errors
    try:
        first = app.ui.learn._grasps + 1
        for k in range(first, first + 10):
            page.get_by_role("button", name="Grasp", exact=True).click()
            page.get_by_text(re.compile(rf"Grasp {k} at \(.*\) m: (grasped|did not grasp)")).first.wait_for(
                timeout=60_000)
    finally:
        app.state.sim.speed = speed
    assert app.state.sim.listener_errors == errors
    assert app.state.sim.mode == "teleop"


def test_a_second_browser_cannot_take_the_controls(app, page, pw):
    holder = app.state.controls.holder
    forces = app.state.sim.forces
    # A second software-WebGL page on 2 cores starves both renderers: a smaller viewport keeps its
    # frames short, and the click goes in as one DOM event (a trusted mouse click waits for the
    # starved renderer to hit-test and acknowledge it, which once took over 30 s in CI).
    ctx2 = launch(pw, viewport={"width": 800, "height": 600})
    try:
        page2 = open_viewer(ctx2, app.url)
        page2.get_by_text("Watching").first.wait_for(timeout=20_000)
        # The notice lives 5 s; a click the starved page lost (seen once in CI after 45 min of tests)
        # is sent again, so the test waits on the refusal, not on one websocket message.
        take = page2.get_by_role("button", name="Take controls", exact=True)
        refused = page2.get_by_text("Controls are taken").first
        for attempt in range(3):
            take.dispatch_event("click")
            try:
                refused.wait_for(timeout=20_000)
                break
            except Exception:
                if attempt == 2:
                    raise
        set_number(page2, "Left tendon", 1)
        time.sleep(1.5)
        assert app.state.controls.holder == holder
        assert app.state.sim.forces.tolist() == forces.tolist()
        # The watcher's slider snaps back to the holder's value.
        row = page2.locator("label", has_text="Left tendon").locator("xpath=ancestor::div[contains(@class,'Flex-root')][1]")
        until(lambda: float(row.locator("input:not([type='hidden'])").last.input_value()) == forces[0],
              timeout=10, what="the watcher's slider to snap back")
        assert page2.get_by_text(f"held by {app.ui._holder_name()}").first.is_visible()
    finally:
        ctx2.close()
