"""Make the app screenshots of the README and docs/app.md in headless Chromium:
`python -m docs.screenshots [--policy CKPT]`.

Teleop: the scripted grasp played live at the default target, caught while wrapped. Grasp: 100
samples of the given policy (default: the shipped one) at a training-band target, the ones that
grasped in colour. By hand (docs/app.md's walkthrough): a recording at 0.25× following the ghost of
the nearest demo, caught halfway; the verdict after Stop; and Refine on a demo in the Demos tab.
Train (``--train-only``): the quick preset with its estimate, the run's check against the policy in
use, and the Grasp tab's table of checked policies. Writes docs/img/app_teleop.png, app_grasp.png,
app_record_ghost.png, app_record_stopped.png, app_refine.png, app_train.png and app_train_checked.png.
"""

from __future__ import annotations

import argparse
import re
import tempfile
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

from app.cli_args import default_policy_path, policy_arg
from app.server import start
from benchmarks.browser import open_viewer
from policy.check import CheckSet
from sim import DEFAULT_TARGET, scripted_grasp

OUT = Path(__file__).parent / "img"


def _close_notifications(page) -> None:
    for b in page.locator(".mantine-Notification-closeButton").all():
        try:
            b.click(timeout=3000, force=True)
        except Exception:  # it closed itself meanwhile
            pass
    time.sleep(1.5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=policy_arg, default="default", help="checkpoint or default (the shipped policy)")
    ap.add_argument("--target", nargs=2, type=float, default=(0.0646, 0.3172))
    ap.add_argument("--hand-only", action="store_true", help="only the by-hand walkthrough's shots")
    ap.add_argument("--train-only", action="store_true", help="only the Train tab's shots (a quick run and its check)")
    ap.add_argument("--workdir", type=Path, help="the app's working folder (default: a new one)")
    a = ap.parse_args()
    shipped = a.policy == default_policy_path()
    running = start(port=0, workdir=a.workdir or Path(tempfile.mkdtemp(prefix="shots_")),
                    policy=None if shipped else a.policy, shipped_policy=a.policy if shipped else None,
                    check_set=CheckSet())
    if a.train_only:
        with sync_playwright() as pw:
            ctx, page = open_viewer(pw, running.url, 1400, 1000)
            page.get_by_role("button", name="Got it, hide this", exact=True).click()
            _train(page)
            ctx.close()
        running.stop()
        return
    ui, sim = running.ui, running.state.sim
    with sync_playwright() as pw:
        ctx, page = open_viewer(pw, running.url, 1400, 1000)
        page.get_by_role("button", name="Got it, hide this", exact=True).click()
        sim.reset(target=DEFAULT_TARGET)
        sched = scripted_grasp(DEFAULT_TARGET)
        done = []
        sim.play(sched, sched.duration, on_done=done.append)
        while not done:
            time.sleep(0.1)
        ui._set_sliders(sim.forces)
        time.sleep(4.0)
        _close_notifications(page)
        OUT.mkdir(exist_ok=True)
        page.screenshot(path=str(OUT / "app_teleop.png"))
        if running.state.policies.policy is not None and not a.hand_only:
            sim.reset(target=tuple(a.target))
            page.get_by_role("tab", name="Grasp").click()
            page.get_by_role("button", name="Sample 100", exact=True).click()
            page.get_by_text(re.compile(r"\d+/100 grasp")).first.wait_for(timeout=300_000)
            time.sleep(2.0)
            _close_notifications(page)
            page.screenshot(path=str(OUT / "app_grasp.png"))
        _by_hand(page, running)
        ctx.close()
    running.stop()
    print("wrote", *sorted(OUT.glob("app_*.png")))


def _train(page) -> None:
    page.get_by_role("tab", name="Train").click()
    page.get_by_text(re.compile(r"about \d+(\.\d)? (s|min) on this machine")).first.wait_for(timeout=120_000)
    _close_notifications(page)
    page.screenshot(path=str(OUT / "app_train.png"))
    page.get_by_role("button", name="Train", exact=True).click()
    page.get_by_text(re.compile(r"Checked on \d+ fixed targets")).first.wait_for(timeout=1_800_000)
    _close_notifications(page)
    page.screenshot(path=str(OUT / "app_train_checked.png"))
    page.get_by_role("tab", name="Grasp").click()
    time.sleep(2.0)
    _close_notifications(page)
    page.screenshot(path=str(OUT / "app_policy_checks.png"))


def _by_hand(page, running) -> None:
    """The walkthrough's shots: the ghost of demo_2 followed at its own target at 0.25× (forces set as
    the sliders set them), the verdict after Stop, then Refine on the saved demo."""
    import numpy as np

    state, sim, ui = running.state, running.state.sim, running.ui
    demo = state.data.demo("demo_2")
    page.get_by_role("tab", name="Teleop").click()
    sim.reset(target=demo.target)
    sim.set_speed(0.25)
    ui.speed.value = 0.25
    time.sleep(2.0)
    page.get_by_role("button", name="Record", exact=True).click()
    while not sim.recording:
        time.sleep(0.05)
    shot_at = 0.55 * demo.duration_s
    shot = False
    while (t := sim.frame().time_s) < demo.duration_s + sim.cfg.hold_s:
        f = np.array([np.interp(t, demo.t, demo.forces[:, j]) for j in (0, 1)])
        sim.set_forces(f)
        ui._set_sliders(f)
        if not shot and t >= shot_at:
            time.sleep(0.6)  # the plot's 5 Hz refresh
            page.screenshot(path=str(OUT / "app_record_ghost.png"))
            shot = True
        time.sleep(1 / 30)
    page.get_by_role("button", name="Stop", exact=True).click()
    page.get_by_text("Save or Discard").first.wait_for(timeout=60_000)
    time.sleep(1.0)
    _close_notifications(page)
    page.screenshot(path=str(OUT / "app_record_stopped.png"))
    page.get_by_role("button", name="Save", exact=True).click()
    time.sleep(2.0)
    sim.set_speed(1.0)
    ui.speed.value = 1.0
    page.get_by_role("tab", name="Demos").click()
    ui.demos.demo_pick.value = state.data.demo_summaries()[-1]["name"]
    time.sleep(1.0)
    page.get_by_role("button", name="Refine this demo").click()
    try:
        page.get_by_text(re.compile(r"refined into|No grasp found")).first.wait_for(timeout=300_000)
    except Exception:
        print("Refine did not finish in 300 s:", ui.demos.refine_md.content, state.jobs.list(), page.locator(".mantine-Notification-root").all_inner_texts())
        raise
    time.sleep(1.5)
    page.screenshot(path=str(OUT / "app_refine.png"))


if __name__ == "__main__":
    main()
