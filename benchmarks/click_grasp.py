"""The click as a person sees it: Grasp in the page → the arm starts moving, and → the verdict shows.

    python -m benchmarks.click_grasp [--targets 5] [--repeats 2] [--in-use default|flow] [-o results/bench_click_basin_seed0.json]

Headless Chromium (software WebGL, on the same 2 cores as the server) holds the controls; for each
band target and N in (32, 1) it clicks *Grasp* in the Grasp tab and times two things from the
click (the page's own click event, on the same machine's clock): the live arm entering ``play`` (the server's frames, polled at 200 Hz; the browser draws it
one scene update later, ≤ 33 ms) and the verdict line ("Grasp k at … grasped / did not grasp")
appearing in the page. With N = 32 the arm starts on the first candidate that grasps in simulation
while the others are still being run (``app/ui_policy.py``). Goal: click → motion ≤ 3 s at N = 32.
"""

from __future__ import annotations

import argparse
import re
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from playwright.sync_api import sync_playwright

from app.cli_args import default_policy_path
from app.server import start
from benchmarks.browser import open_viewer
from data.region import TRAINING_BAND
from experiments import records


def _set(page: Any, label: str, value: float) -> None:
    row = page.locator("label", has_text=label).locator("xpath=ancestor::div[contains(@class,'Flex-root')][1]")
    box = row.locator("input:not([type='hidden'])").last
    box.fill(str(value), force=True)
    box.press("Enter")


def _one(page: Any, sim: Any, n: int, number: int) -> dict[str, float]:
    """One click on Grasp; (click → play, click → verdict) [s]."""
    started: list[float] = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            if sim.frame().mode == "play":
                started.append(time.time())
                return
            time.sleep(0.005)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    page.evaluate("() => { window.__clickAt = null; }")
    page.get_by_role("button", name="Grasp", exact=True).click()
    page.get_by_text(re.compile(rf"Grasp {number} at \(.*\) m: (grasped|did not grasp)")).first.wait_for(timeout=300_000)
    shown = time.time()
    stop.set()
    th.join(1.0)
    # The click as the person makes it: the page's own click event (the same machine's clock).
    t0 = page.evaluate("() => window.__clickAt") / 1000.0
    return {"motion_s": started[0] - t0 if started else float("nan"), "verdict_s": shown - t0}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=5, help="band targets (scrambled Halton, seed 1)")
    ap.add_argument("--repeats", type=int, default=2, help="clicks per target and N")
    ap.add_argument("--in-use", choices=("default", "flow"), default="default",
                    help="the policy in use: the default (basin replay) or the shipped flow, as serve --policy puts it")
    ap.add_argument("-o", "--output", type=Path, default=None, help="the result record (.json)")
    a = ap.parse_args(argv)
    running = start(port=0, workdir=Path(tempfile.mkdtemp(prefix="bench_click_")), shipped_policy=default_policy_path(),
                    in_use=None if a.in_use == "default" else a.in_use)
    sim, ui = running.state.sim, running.ui
    rows: list[dict[str, Any]] = []
    with sync_playwright() as pw:
        ctx, page = open_viewer(pw, running.url)
        page.get_by_role("button", name="Got it, hide this", exact=True).click()
        page.evaluate("() => window.addEventListener('click', () => { window.__clickAt = Date.now(); }, true)")
        page.get_by_role("tab", name="Grasp").click()
        for n in (32, 1):
            _set(page, "Candidates N", n)
            while ui.learn.verify_n.value != n:
                time.sleep(0.05)
            for target in TRAINING_BAND.sample(a.targets, seed=1):
                for _ in range(a.repeats):
                    sim.reset(target=(float(target[0]), float(target[1])))
                    time.sleep(0.5)
                    r = _one(page, sim, n, ui.learn._grasps + 1)
                    rows.append({"n": n, "target": target.tolist(), **r})
                    print(f"N = {n:2d} at ({target[0]:+.3f}, {target[1]:.3f}): motion {r['motion_s']:.2f} s, "
                          f"verdict {r['verdict_s']:.2f} s", flush=True)
        ctx.close()
    running.stop()
    summary = {str(n): {"clicks": sum(r["n"] == n for r in rows),
                        "motion_s_median": statistics.median(r["motion_s"] for r in rows if r["n"] == n),
                        "motion_s_max": max(r["motion_s"] for r in rows if r["n"] == n),
                        "verdict_s_median": statistics.median(r["verdict_s"] for r in rows if r["n"] == n)}
               for n in (32, 1)}
    print(f"\nclick in the page, policy in use: {a.in_use} (headless Chromium, software WebGL, same 2 cores)\n")
    print("| N | clicks | click → motion, median (max) | click → verdict, median |")
    print("|---|---|---|---|")
    for n, s in summary.items():
        print(f"| {n} | {s['clicks']} | {s['motion_s_median']:.2f} s ({s['motion_s_max']:.2f}) | {s['verdict_s_median']:.2f} s |")
    print("\ngoal: click → motion <= 3 s at N = 32")
    if a.output:
        records.write(a.output, {"in_use": a.in_use, "summary": summary, "clicks": rows}, "bench_click",
                      "Grasp in the page: click → the arm moves, click → the verdict shows")
        print(f"wrote {a.output}")


if __name__ == "__main__":
    main()
