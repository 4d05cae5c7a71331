"""Make the README's app screenshots in headless Chromium: `python -m docs.screenshots [--policy CKPT]`.

Teleop: the scripted grasp played live at the default target, caught while wrapped. Grasp: 100
samples of the given policy (default: the shipped one) at a training-band target, the ones that
grasped in colour. Writes docs/img/app_teleop.png and docs/img/app_grasp.png.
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
    a = ap.parse_args()
    shipped = a.policy == default_policy_path()
    running = start(port=0, workdir=Path(tempfile.mkdtemp(prefix="shots_")), policy=None if shipped else a.policy,
                    shipped_policy=a.policy if shipped else None)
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
        if running.state.policy is not None:
            sim.reset(target=tuple(a.target))
            page.get_by_role("tab", name="Grasp").click()
            page.get_by_role("button", name="Sample 100", exact=True).click()
            page.get_by_text(re.compile(r"\d+/100 grasp")).first.wait_for(timeout=300_000)
            time.sleep(2.0)
            _close_notifications(page)
            page.screenshot(path=str(OUT / "app_grasp.png"))
        ctx.close()
    running.stop()
    print("wrote", *sorted(OUT.glob("app_*.png")))


if __name__ == "__main__":
    main()
