"""The panel as a person uses it, in headless Chromium: it stays in step with the arm, explains
itself, and the API docs work offline. Each test sets up what it needs (no order between them)."""

import re
import time

import numpy as np
import pytest

from app.plots import SAMPLE_N
from app.replay import sample_at
from data import dataset
from tests.test_app_browser import CHROMIUM, SHOTS, close_webgl_notice, launch, open_viewer, set_number, until
from tests.test_app_replay import recorded_pose

pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists() and not __import__("os").environ.get("CI"),
                                reason="needs Debian's chromium (apt-get install chromium)")


@pytest.fixture(scope="module")
def ctx(app, pw):
    c = launch(pw)
    yield c
    c.close()


@pytest.fixture()
def page(app, ctx):
    page = open_viewer(ctx, app.url)
    until(lambda: app.state.controls.holder is not None, what="a browser to hold the controls")
    close_webgl_notice(page)
    return page


def box_value(page, label) -> float:
    row = page.locator("label", has_text=label).locator("xpath=ancestor::div[contains(@class,'Flex-root')][1]")
    return float(row.locator("input:not([type='hidden'])").last.input_value())


def notifications(page) -> list[str]:
    return [t for t in page.locator(".mantine-Notification-root").all_inner_texts()]


def test_the_howto_shows_once_per_browser_and_can_be_dismissed(app, page):
    page.get_by_text("How to use this page").first.wait_for(timeout=20_000)
    assert page.get_by_text("Record → Stop → Save").first.is_visible()
    assert page.get_by_text("R_val, the workspace where a target may lie").first.is_visible()
    assert page.get_by_text(re.compile(r"You are browser #[1-9]")).first.is_visible()  # counted from 1
    assert page.get_by_role("button", name="Take controls", exact=True).is_visible()  # the folder is open
    page.get_by_role("button", name="Got it, hide this", exact=True).click()
    page.get_by_text("How to use this page").first.wait_for(state="hidden", timeout=20_000)


def test_an_out_of_range_force_is_clamped_and_said(app, page):
    app.state.sim.reset()
    set_number(page, "Left tendon", 99)
    fmax = app.state.cfg.f_max_n
    until(lambda: app.state.sim.forces[0] == fmax, what="the clamped force to reach the arm")
    until(lambda: box_value(page, "Left tendon") == fmax, what="the box to show what applies")
    page.get_by_text("Force limited").first.wait_for(timeout=10_000)
    set_number(page, "Left tendon", -3)
    until(lambda: app.state.sim.forces[0] == 0.0 and box_value(page, "Left tendon") == 0.0, what="the clamp at 0")


def test_a_refused_typed_target_reverts_the_boxes_and_says_why(app, page):
    before = app.state.sim.target
    set_number(page, "Target x [m]", 0.5)
    set_number(page, "Target z [m]", 0.5)
    page.get_by_role("button", name="Place target", exact=True).click()
    page.get_by_text(re.compile(r"outside the workspace: 15–35 cm from the base")).first.wait_for(timeout=10_000)
    assert app.state.sim.target == before
    until(lambda: (box_value(page, "Target x [m]"), box_value(page, "Target z [m]"))
          == (round(before[0], 4), round(before[1], 4)), what="the boxes to show the object's position again")


def test_notifications_show_plain_text_not_markdown(app, page):
    app.state.sim.reset()
    page.get_by_role("button", name="Record", exact=True).click()
    until(lambda: app.state.sim.recording, what="recording")
    time.sleep(0.3)
    page.get_by_role("button", name="Stop", exact=True).click()
    until(lambda: app.state.data.pending is not None, what="the stopped recording")
    n0 = app.state.data.num_demos()
    page.get_by_role("button", name="Save", exact=True).click()
    # The save's notification (the Stop line above the buttons says "does not enclose" too).
    page.get_by_text(re.compile(r"saved; the dataset now has .* does not enclose the object")).first.wait_for(
        timeout=20_000)
    assert app.state.data.num_demos() == n0 + 1
    texts = notifications(page)
    assert texts and not any("**" in t for t in texts), texts
    # The demo just saved is the one selected for Replay and Delete (the dataset's own refresh may
    # show the previous selection for a moment first).
    newest = dataset.read(app.state.dataset_path).names[-1]
    until(lambda: app.ui.demos.demo_pick.value == newest, what="the new demo to be selected")
    # Deleting another demo keeps that selection.
    app.state.data.delete_demo("demo_0")
    until(lambda: app.ui.demos.demo_pick.value == newest and "demo_0" not in app.ui.demos.demo_pick.options, what="the selection")


def test_discard_is_told_to_this_browser_only(app, page):
    page.get_by_role("button", name="Record", exact=True).click()
    until(lambda: app.state.sim.recording, what="recording")
    time.sleep(0.3)
    page.get_by_role("button", name="Stop", exact=True).click()
    until(lambda: app.state.data.pending is not None, what="the stopped recording")
    page.get_by_role("button", name="Discard", exact=True).click()
    page.get_by_text("Recording discarded").first.wait_for(timeout=10_000)
    assert app.ui.record_md.content == ""  # nothing left in the shared panel for later browsers


def test_every_demo_can_be_reached(app, page):
    rows = app.state.data.demo_summaries()
    assert len(rows) > 12
    assert set(app.ui.demos.demo_pick.options) == {r["name"] for r in rows}
    page.get_by_role("tab", name="Demos").click()
    set_number(page, "Table page", 2)
    second = rows[12]["name"]
    until(lambda: f"| {second} |" in app.ui.demos.demos_md.content, what="page 2 of the table")
    page.get_by_text(re.compile(r"page 2 of \d+")).first.wait_for(timeout=10_000)


def test_train_button_says_starting_at_once_and_plots_validation(app, page):
    page.get_by_role("tab", name="Train").click()
    set_number(page, "Iterations", 20)
    until(lambda: app.ui.learn.iters.value == 20, what="the iteration count")
    page.get_by_role("button", name="Train", exact=True).click()
    until(lambda: app.ui.learn.train_btn.disabled, timeout=2.0, what="the Train button to be disabled at once")
    until(lambda: app.state.jobs.list() != [], timeout=60, what="the job")
    job = app.state.jobs.list()[-1]
    app.state.jobs.wait(job.id, timeout=240)
    until(lambda: not app.ui.learn.train_btn.disabled, timeout=30, what="the button back")
    uuid = app.ui.learn.loss_plot._impl.uuid
    js = f"() => window.__viserTestpoints?.uplots?.['{uuid}']?.chart?.series?.map(s => s.label) ?? null"
    until(lambda: page.evaluate(js) is not None, what="the loss plot")
    assert {"training loss", "validation MSE"} <= set(page.evaluate(js))
    axes = page.evaluate(f"() => window.__viserTestpoints.uplots['{uuid}'].chart.axes.map(a => a.label)")
    assert axes == ["optimiser step", "loss / MSE"]


def test_sample_100_has_a_legend_and_greys_the_misses(app, page):
    if app.state.policies.policy is None:
        job = app.state.jobs.start_training(app.state.dataset_path, "light", 20)
        app.state.jobs.wait(job.id, timeout=240)
    until(lambda: app.state.policies.policy is not None, timeout=60, what="a policy")
    page.get_by_role("tab", name="Grasp").click()
    set_number(page, "Euler steps", 4)
    until(lambda: app.ui.learn.steps.value == 4, what="the step count")
    page.get_by_role("button", name=f"Sample {SAMPLE_N}", exact=True).click()
    page.get_by_text(re.compile(rf"\d+/{SAMPLE_N} grasp")).first.wait_for(timeout=240_000)
    k = int(re.search(rf"(\d+)/{SAMPLE_N} grasp", app.ui.learn.sample_md.content).group(1))
    page.get_by_text(re.compile(rf"{k} of {SAMPLE_N}.*sequences that grasped in simulation")).first.wait_for(
        timeout=20_000)
    uuid = app.ui.learn.sample_plot._impl.uuid
    js = f"""() => {{
        const c = window.__viserTestpoints?.uplots?.['{uuid}']?.chart;
        if (!c) return null;
        return [c.series.filter(s => /^L \\d+$/.test(s.label)).map(s => s._stroke ?? s.stroke),
                c.axes.map(a => a.label)];
    }}"""
    until(lambda: page.evaluate(js) is not None, what="the sample plot")

    def greys() -> int:
        strokes, _ = page.evaluate(js)
        return sum("120,120,120" in str(s) for s in strokes)

    until(lambda: greys() == SAMPLE_N - k, timeout=20, what="the missed sequences drawn grey")
    assert page.evaluate(js)[1] == ["t / T", "force [N]"]
    close_webgl_notice(page)
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "sample100.png"))


def test_api_docs_work_with_the_internet_blocked(app, pw):
    ctx = launch(pw)
    outside = []

    def block(route):
        if route.request.url.startswith(app.url):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    try:
        ctx.route("**/*", block)
        page = ctx.pages[0]
        page.goto(app.url + "docs")
        page.get_by_text("/api/grasp").first.wait_for(timeout=60_000)
        assert page.get_by_text("/api/policies").first.is_visible()
        assert not outside, outside
        favicon = page.request.get(app.url + "favicon.ico")
        assert favicon.status == 200 and favicon.headers["content-type"] == "image/x-icon"
        assert np.frombuffer(favicon.body()[:4], np.uint8).tolist() == [0, 0, 1, 0]  # an ICO header
    finally:
        ctx.close()


# Records, at every painted frame, what a person would see: the app's cover, the app's tabs, and whether
# viser's own panel (its server URL box) is the topmost thing at its place on the screen.
BOOT_RECORDER = """
window.__boot = [];
const rec = () => {
  const cover = document.getElementById('spiroflow-loading');
  const tabs = !!document.querySelector('[role="tab"]');
  let viserPanel = false;
  for (const i of document.querySelectorAll('input')) {
    if (!/^wss?:\\/\\//.test(i.value)) continue;
    const r = i.getBoundingClientRect();
    const hit = r.width >= 2 && r.height >= 2 && document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2);
    if (hit && (hit === i || i.contains(hit))) viserPanel = true;
  }
  window.__boot.push({cover: !!cover, tabs, viserPanel});
  if (window.__boot.length < 5000) requestAnimationFrame(rec);
};
requestAnimationFrame(rec);
"""


def test_the_viewer_never_shows_visers_own_panel_while_it_connects(app, ctx):
    page = ctx.new_page()
    try:
        page.add_init_script(BOOT_RECORDER)
        page.goto(app.url + "viewer")
        page.wait_for_function("() => { const b = window.__boot; return b.length && b.at(-1).tabs && !b.at(-1).cover; }",
                               timeout=60_000)
        time.sleep(0.5)  # a few frames after the cover went: viser's panel must stay hidden behind the app's
        frames = page.evaluate("() => window.__boot")
        assert any(f["cover"] and not f["tabs"] for f in frames), "the connecting cover was never shown"
        assert not [f for f in frames if f["viserPanel"]], "viser's own panel showed through"
        assert page.get_by_role("tab", name="Teleop").is_visible()
    finally:
        page.close()


def test_a_junk_upload_gets_one_message_without_a_server_path(app, page, tmp_path):
    page.get_by_role("tab", name="Demos").click()
    # Every painted frame: the visible notifications' text.
    page.evaluate("""() => { window.__notes = new Set(); const rec = () => {
        for (const n of document.querySelectorAll('.mantine-Notification-root'))
          if (n.offsetParent !== null) window.__notes.add(n.innerText);
        requestAnimationFrame(rec); }; requestAnimationFrame(rec); }""")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"definitely not HDF5 " * 10)
    n0 = app.state.data.num_demos()
    page.locator('input[type="file"]').set_input_files(str(junk))
    page.get_by_text("junk.h5 arrived but is not a valid spiroflow dataset").first.wait_for(timeout=20_000)
    time.sleep(0.5)
    seen = page.evaluate("() => [...window.__notes]")
    assert not [t for t in seen if "uploaded successfully" in t], seen
    refusals = [t for t in seen if "not a valid spiroflow dataset" in t]
    assert refusals and not [t for t in refusals if "/" in t.split("junk.h5", 1)[1] or ".partial" in t], refusals
    assert app.state.data.num_demos() == n0


def test_after_a_replay_the_sliders_show_the_forces_the_arm_is_under(app, page):
    page.get_by_role("tab", name="Demos").click()
    demo = app.state.data.demo(app.ui.demos.demo_pick.value)
    page.get_by_role("button", name="Replay", exact=True).click()
    page.get_by_text(re.compile(rf"Replay done.*{demo.name}")).first.wait_for(timeout=60_000)
    end = np.round(np.round(demo.forces[-1] / 0.05) * 0.05, 2)  # the sequence's last forces on the sliders' grid
    until(lambda: np.array_equal(app.state.sim.forces, end), what="the arm to hold the sequence's end forces")
    page.get_by_role("tab", name="Teleop").click()
    until(lambda: (box_value(page, "Left tendon"), box_value(page, "Right tendon")) == tuple(end.tolist()),
          what="the sliders to show the forces the arm is under")


def test_a_grasp_during_a_recording_is_refused_and_the_recording_goes_on(app, page):
    """Grasp, Replay and Reset would each end a recording: each is refused with a notification, and
    the recording keeps sampling (it starts from rest at 0 N)."""
    app.state.sim.set_forces(np.array([5.0, 0.0]))
    page.get_by_role("button", name="Record", exact=True).click()
    until(lambda: app.state.sim.recording, what="recording")
    assert app.state.sim.forces.tolist() == [0.0, 0.0]
    page.get_by_role("tab", name="Grasp").click()
    page.get_by_role("button", name="Grasp", exact=True).click()
    page.get_by_text(re.compile(r"recording is running: press Stop first \(a grasp would end it\)")).first.wait_for(
        timeout=20_000)
    page.get_by_role("tab", name="Teleop").click()
    page.get_by_role("button", name="Reset", exact=True).click()
    page.get_by_text(re.compile(r"Reset would end it")).first.wait_for(timeout=20_000)
    assert app.state.sim.recording and app.state.sim.mode == "teleop"
    time.sleep(0.5)
    page.get_by_role("button", name="Stop", exact=True).click()
    until(lambda: app.state.data.pending is not None, what="the stopped recording")
    demo, _ = app.state.data.pending
    assert demo.duration_s > 0.5 and demo.forces.max() == 0.0  # one recording, from before the refusals on
    page.get_by_role("button", name="Discard", exact=True).click()


def test_a_replay_is_scrubbed_to_three_moments_and_stepped_a_frame(app, page):
    """Typed into the timeline, the replay pauses at each moment: the arm is in the recording's
    state there (set in an Env of its own), and the force plot's cursor and the now line are at it."""
    sim, panel = app.state.sim, app.ui.demos.replay
    page.get_by_role("tab", name="Demos").click()
    name = next(r["name"] for r in app.state.data.demo_summaries() if r["success"])
    app.ui.demos.demo_pick.value = name  # what choosing it in the Demo list does
    demo = app.state.data.demo(name)
    until(lambda: panel.demo is not None and panel.demo.name == name, what="the picked demo in the replay panel")

    def shown(k):
        r = sim.frame().replay
        return r is not None and r.demo == name and r.k == k and r.paused

    k = 0
    for frac in (0.35, 0.8, 0.15):  # forward, then back
        t = round(frac * demo.duration_s / 0.02) * 0.02
        k = sample_at(demo.t, t)
        set_number(page, "Time [s]", f"{t:.2f}")
        until(lambda k=k: shown(k), what=f"the replay to pause at sample {k}")
        assert np.allclose(sim.frame().geom_xpos, recorded_pose(demo, k), atol=1e-9)
        page.get_by_text(f"sample {k + 1} of {len(demo.t)}, paused").first.wait_for(timeout=20_000)
        cursor = panel.plot.data[3:]
        assert [np.flatnonzero(~np.isnan(c)).tolist() for c in cursor] == [[k], [k]]
        assert (cursor[0][k], cursor[1][k]) == tuple(demo.forces[k])
    page.get_by_role("button", name="frame ▶", exact=True).click()
    until(lambda: shown(k + 1), what="one frame forward")
    for _ in range(2):
        page.get_by_role("button", name="◀ frame", exact=True).click()
    until(lambda: shown(k - 1), what="two frames back")
    assert np.allclose(sim.frame().geom_xpos, recorded_pose(demo, k - 1), atol=1e-9)
    close_webgl_notice(page)
    page.screenshot(path=str(SHOTS / "replay_scrub.png"))
    app.ui.demos.replay.speed.value = "2×"  # what choosing it in the list does
    page.get_by_role("button", name="Play", exact=True).click()
    until(lambda: sim.frame().replay is None or sim.frame().replay.speed == 2.0, what="playing at 2x")
    page.get_by_text(re.compile(rf"Replay done.*{name}")).first.wait_for(timeout=60_000)
    assert sim.mode == "teleop"
    until(lambda: f"Replay of {name} ended" in panel.now_md.content, what="the time line to say the replay ended")


def test_recording_follows_a_ghost_of_the_nearest_grasp(app, page):
    """At a demo's own target the ghost is that demo; while recording, the plot carries the forces
    recorded so far beside it, and the contact line is live."""
    demo = next(d for d in dataset.read(app.state.dataset_path).demos if d.success)
    page.get_by_role("tab", name="Teleop").click()
    set_number(page, "Target x [m]", round(demo.target[0], 4))
    set_number(page, "Target z [m]", round(demo.target[1], 4))
    page.get_by_role("button", name="Place target", exact=True).click()
    until(lambda: np.allclose(app.state.sim.target, demo.target, atol=1e-3), what="the target to move")
    guide = app.ui.guide
    until(lambda: guide.ghost is not None and guide.ghost.name == demo.name, what="the ghost for the new target")
    assert guide.ghost.distance_m < 1e-3 and not guide.ghost.mirrored
    page.get_by_text(re.compile(rf"Ghost: {demo.name}, a grasp [01] mm from this target")).first.wait_for(timeout=20_000)
    page.get_by_text(re.compile(r"Contact: (none|\d+ links? on the object)")).first.wait_for(timeout=20_000)
    page.get_by_role("button", name="Record", exact=True).click()
    until(lambda: app.state.sim.recording, what="recording")
    set_number(page, "Left tendon", 1.5)
    until(lambda: app.state.sim.forces[0] == 1.5, what="the force")
    until(lambda: 1.5 in guide.plot.data[1], what="the plot to show the recorded force")
    page.get_by_role("button", name="Stop", exact=True).click()
    until(lambda: app.state.data.pending is not None, what="the stopped recording")
    rec, _ = app.state.data.pending
    t, left, right, ghost_l, ghost_r = guide.plot.data
    k = int(np.sum(~np.isnan(left)))
    assert 0 < k <= len(rec.forces) and np.array_equal(left[:k], rec.forces[:k, 0]) and np.array_equal(right[:k], rec.forces[:k, 1])
    drawn = ~np.isnan(ghost_l)
    on_grid = demo.t <= t[drawn][-1]  # the ghost's samples on the plot's 50 Hz grid
    assert np.allclose(np.interp(demo.t[on_grid], t[drawn], ghost_l[drawn]), demo.forces[on_grid, 0], atol=1e-6)
    close_webgl_notice(page)
    page.screenshot(path=str(SHOTS / "teleop_guide.png"))
    page.get_by_role("button", name="Discard", exact=True).click()


def test_the_keyboard_drives_the_tendons_under_the_controls_rule(app, page, pw):
    """Keys only: W held ramps the left tendon, Shift+↑ the right one slowly, a tap of S steps 0.05 N
    down, Space releases both; the sliders show what the arm gets. A watching browser's keys do nothing."""
    sim = app.state.sim
    page.get_by_role("tab", name="Teleop").click()
    app.ui._set_sliders(np.zeros(2))
    sim.set_forces(np.zeros(2))
    # A ramp starts from what the slider shows, so the zeros must have reached the page first.
    until(lambda: box_value(page, "Left tendon") == 0.0 and box_value(page, "Right tendon") == 0.0, what="the sliders at 0 N")
    page.evaluate("() => document.activeElement?.blur()")  # keys go to the page, not into a text box
    page.keyboard.down("KeyW")
    time.sleep(1.0)
    page.keyboard.up("KeyW")
    until(lambda: page.evaluate("() => window.__spiroflowKeys.lastSent?.[1]") == sim.forces[0], what="the last key update")
    left = sim.forces[0]
    hold = page.evaluate("() => window.__spiroflowKeys.lastHold")
    # 1 N/s from one 0.05 N step, for as long as the page saw the key held (a loaded CI page sees the
    # key-up late, so the hold's own clock, not the test's sleep, sets the end value), in 0.05 N steps.
    assert hold["side"] == 0 and hold["v0"] == pytest.approx(0.05) and hold["rate"] == 1.0 and hold["held_ms"] >= 700
    assert left == pytest.approx(round((0.05 + hold["held_ms"] / 1000) / 0.05) * 0.05, abs=1e-9)
    assert 0.75 <= left and sim.forces[1] == 0.0
    page.keyboard.down("Shift")
    page.keyboard.down("ArrowUp")
    time.sleep(1.0)
    page.keyboard.up("ArrowUp")
    page.keyboard.up("Shift")
    until(lambda: page.evaluate("() => window.__spiroflowKeys.lastSent?.[0]") == 1
          and page.evaluate("() => window.__spiroflowKeys.lastSent?.[1]") == sim.forces[1], what="the right tendon")
    hold = page.evaluate("() => window.__spiroflowKeys.lastHold")
    assert hold["side"] == 1 and hold["rate"] == 0.25 and hold["held_ms"] >= 700  # fine: a quarter of the rate
    assert sim.forces[1] == pytest.approx(round((0.05 + 0.25 * hold["held_ms"] / 1000) / 0.05) * 0.05, abs=1e-9)
    page.keyboard.press("KeyS")
    until(lambda: sim.forces[0] == round(left - 0.05, 2), what="one 0.05 N step down")
    until(lambda: box_value(page, "Left tendon") == sim.forces[0], what="the slider to show it")
    page.keyboard.press("Space")
    until(lambda: sim.forces.tolist() == [0.0, 0.0], what="Space to release both")
    # A second browser watches: its keys change nothing.
    ctx2 = launch(pw)
    try:
        other = open_viewer(ctx2, app.url)
        other.evaluate("() => document.activeElement?.blur()")
        other.keyboard.down("KeyW")
        time.sleep(0.8)
        other.keyboard.up("KeyW")
        other.get_by_text("Controls are taken").first.wait_for(timeout=20_000)
        assert sim.forces.tolist() == [0.0, 0.0]
    finally:
        ctx2.close()


PAD = """
window.__pad = { connected: false, buttons: Array.from({ length: 17 }, () => ({ value: 0, pressed: false, touched: false })) };
navigator.getGamepads = () => [window.__pad.connected ? { id: "test pad", index: 0, connected: true, mapping: "standard",
  buttons: window.__pad.buttons, axes: [0, 0, 0, 0], timestamp: performance.now() } : null];
"""
"""No gamepad is attached to this machine: the Gamepad API's one entry point is replaced by a pad
whose trigger values the test sets (the page's code reads it as it reads a real one)."""


def test_a_gamepads_triggers_set_the_two_tendons(app, page):
    sim = app.state.sim
    page.add_init_script(PAD)
    page.reload()
    page.locator("label", has_text="Left tendon").wait_for(timeout=60_000)
    # The reloaded page may connect before the pages it replaces are gone, and watch until then: what
    # a watcher sends is undone, and the pad sends a value once. So wait until this page is the only
    # one connected and the controls are free or its own; the pad's first change then claims them.
    until(lambda: len(clients := app.viser.get_clients()) == 1 and app.state.controls.holder in (None, *clients),
          what="the pages before the reload to let go of the controls")
    app.ui._set_sliders(np.zeros(2))
    sim.set_forces(np.zeros(2))
    page.evaluate("() => { window.__pad.connected = true; window.dispatchEvent(new Event('gamepadconnected')); }")
    page.evaluate("() => { window.__pad.buttons[6].value = 0.5; window.__pad.buttons[7].value = 0.25; }")
    until(lambda: sim.forces.tolist() == [2.0, 1.0], what="both triggers to reach the arm")  # 0..4 N over the travel
    until(lambda: (box_value(page, "Left tendon"), box_value(page, "Right tendon")) == (2.0, 1.0),
          what="the sliders to show them")
    page.evaluate("() => { window.__pad.buttons[6].value = 0.0; }")
    until(lambda: sim.forces.tolist() == [0.0, 1.0], what="the released left trigger")
    page.evaluate("() => { window.__pad.buttons[7].value = 0.0; }")
    until(lambda: sim.forces[1] == 0.0, what="the released right trigger")
    page.evaluate("() => { window.__pad.connected = false; }")  # unplugged: polling stops, the forces stay


def test_refine_rescues_a_near_miss_into_a_new_demo_beside_it(app, page, tmp_path):
    """Refine on a teleop demo that missed: the page's job finds a grasp near its forces, saves it as a
    new expert demo that names the original, selects it, and keeps the original."""
    from tests.test_data_refine import slowed_miss

    ds, miss = slowed_miss()
    original = app.state.data.dataset_bytes()
    upload = tmp_path / "with_a_miss.h5"
    dataset.create(upload, ds.cfg, [*ds.demos, miss])
    app.state.data.upload(upload.read_bytes(), upload.name)
    try:
        page.get_by_role("tab", name="Demos").click()
        n = len(ds.demos)
        until(lambda: f"demo_{n}" in app.ui.demos.demo_pick.options, what="the uploaded dataset in the picker")
        app.ui.demos.demo_pick.value = f"demo_{n}"
        until(lambda: app.ui.demos._shown_demo == f"demo_{n}", what="the near miss picked")
        page.get_by_role("button", name="Refine this demo").click()
        page.get_by_text("Refined").first.wait_for(timeout=240_000)
        rows = app.state.data.demo_summaries()
        assert [r["name"] for r in rows][-2:] == [f"demo_{n}", f"demo_{n + 1}"]
        new = app.state.data.demo(f"demo_{n + 1}")
        assert new.source == "expert" and new.success and new.provenance["refined_from"] == f"demo_{n}"
        assert app.state.data.demo(f"demo_{n}").source == "teleop"  # the original is kept
        until(lambda: app.ui.demos.demo_pick.value == f"demo_{n + 1}", what="the refined demo selected")
        page.get_by_text(f"refined into demo_{n + 1}").first.wait_for(timeout=20_000)
        dataset.validate(app.state.dataset_path)
        close_webgl_notice(page)
        page.screenshot(path=str(SHOTS / "refine.png"))
    finally:
        restore = tmp_path / "demos.h5"
        restore.write_bytes(original)
        app.state.data.upload(restore.read_bytes(), restore.name)


def _keys_follow(page, sim, ghost, lead_s: float, until_s: float) -> None:
    """A person at the keyboard: each tendon's up key held while it is below the ghost's force a
    little ahead of the arm's sim time, its down key while above, neither when within 0.1 N."""
    keys = (("KeyW", "KeyS"), ("ArrowUp", "ArrowDown"))
    down: set[str] = set()

    def want(key: str, on: bool) -> None:
        if on and key not in down:
            page.keyboard.down(key)
            down.add(key)
        elif not on and key in down:
            page.keyboard.up(key)
            down.discard(key)

    while (t := sim.frame().time_s) < until_s:
        g = [float(np.interp(t + lead_s, ghost.t, ghost.forces[:, j])) for j in (0, 1)]
        for j, (up, dn) in enumerate(keys):
            err = g[j] - float(sim.forces[j])
            want(up, err > 0.1)
            want(dn, err < -0.1)
        time.sleep(1 / 60)
    for key in list(down):
        want(key, False)


def test_a_person_records_an_enclosing_demo_with_keys_only(app, page, tmp_path):
    """Keys only, at 0.25×: follow the ghost of a slow-tempo grasp (tendon rates a hand can follow)
    at its band target, Stop, Save; the demo encloses and the dataset validates."""
    from data.demo import record_demo
    from data.schedule_family import plan_curve

    cfg, sim = app.state.cfg, app.state.sim
    # The ghost: the expert's slow-tempo plan for this band target (`ExpertConfig(family="slow",
    # stop_when_caged=False)` found it), kept as its parameters so every machine follows the same ghost.
    target = (-0.1354, 0.2754)
    u = np.array([0.211774, 0.700423, 0.592464, 0.283189, 0.966957, 0.006061, 0.532296, 0.488691, 0.622165, 0.568426])
    curve = plan_curve(u, target, cfg.f_max_n, "slow")
    ghost_demo, planned = record_demo(curve, curve.duration_s, target, cfg, source="expert")
    assert planned.enclosed  # played exactly, the plan grasps
    original = app.state.data.dataset_bytes()
    upload = tmp_path / "one_slow_grasp.h5"
    dataset.create(upload, cfg, [ghost_demo])
    app.state.data.upload(upload.read_bytes(), upload.name)
    try:
        page.get_by_role("tab", name="Teleop").click()
        set_number(page, "Target x [m]", round(target[0], 4))
        set_number(page, "Target z [m]", round(target[1], 4))
        page.get_by_role("button", name="Place target", exact=True).click()
        until(lambda: np.allclose(sim.target, target, atol=1e-3), what="the target to move")
        set_number(page, "Speed [× real time]", 0.25)
        until(lambda: sim.speed == 0.25, what="slow motion")
        until(lambda: app.ui.guide.ghost is not None and app.ui.guide.ghost.name == "demo_0", what="the ghost")
        ghost = app.ui.guide.ghost
        # As a person does, a missed take is discarded and recorded again: this grasp is sensitive to
        # a tenth of a newton, and a key press lands a frame early or late on a loaded machine.
        misses = []
        for _take in range(3):
            page.get_by_role("button", name="Record", exact=True).click()
            until(lambda: sim.recording, what="recording")
            page.evaluate("() => document.activeElement?.blur()")
            sent0 = page.evaluate("() => window.__spiroflowKeys.sent")
            _keys_follow(page, sim, ghost, lead_s=0.05, until_s=float(ghost.t[-1]) + cfg.hold_s)
            assert page.evaluate("() => window.__spiroflowKeys.sent") > sent0 + 20  # the keys did the driving
            page.get_by_role("button", name="Stop", exact=True).click()
            until(lambda: app.state.data.pending is not None, what="the stopped recording")
            rec, verdict = app.state.data.pending
            err = np.abs(rec.forces - np.stack([np.interp(rec.t, ghost.t, ghost.forces[:, j]) for j in (0, 1)], 1))
            if verdict.enclosed:
                break
            misses.append(f"{verdict.links_in_contact} links, |force - ghost| median {np.median(err):.2f} N")
            page.get_by_role("button", name="Discard", exact=True).click()
            until(lambda: app.state.data.pending is None, what="the discarded take")
        assert verdict.enclosed, f"three takes missed: {misses}"
        page.get_by_role("button", name="Save", exact=True).click()
        until(lambda: len(app.state.data.demo_summaries()) == 2, what="the saved demo")
        saved = dataset.validate(app.state.dataset_path).demos[-1]
        assert saved.source == "teleop" and saved.success and np.allclose(saved.target, target, atol=1e-3)
        close_webgl_notice(page)
        page.screenshot(path=str(SHOTS / "teleop_keys.png"))
    finally:
        set_number(page, "Speed [× real time]", 1.0)
        restore = tmp_path / "demos.h5"
        restore.write_bytes(original)
        app.state.data.upload(restore.read_bytes(), restore.name)
