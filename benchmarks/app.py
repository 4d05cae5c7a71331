"""App speed: real-time factor and scene update rate with one browser connected, idle and training.

    python -m benchmarks.app [--seconds 10]

A driver moves the arm continuously (sinusoidal tendon forces at 20 Hz, as a person at the
sliders would), so every frame has something to draw; the sim loop's frame rate, the pose
updates pushed to the browser, and the real-time factor are measured over each phase. Goal:
>= 1.0x real time and >= 25 Hz in both phases. Headless Chromium (software WebGL)
is connected and rendering throughout, so its CPU use is part of the measurement.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from app.server import start
from benchmarks.browser import open_viewer


def _drive(sim, stop: threading.Event) -> None:
    t0 = time.perf_counter()
    while not stop.is_set():
        t = time.perf_counter() - t0
        sim.set_forces(np.array([6.0 + 4.0 * math.sin(2 * math.pi * t / 3.0), 3.0 + 3.0 * math.cos(2 * math.pi * t / 2.0)]))
        stop.wait(0.05)


def _phase(running, seconds: float) -> dict[str, float]:
    sim, view = running.state.sim, running.ui.scene_view
    rtfs, rates, sent_rates = [], [], []
    for _ in range(int(seconds)):
        f0, s0, t0, w0 = sim.frames, view.sent, sim.frame().time_s, time.perf_counter()
        time.sleep(1.0)
        dw = time.perf_counter() - w0
        rtfs.append((sim.frame().time_s - t0) / dw)
        rates.append((sim.frames - f0) / dw)
        sent_rates.append((view.sent - s0) / dw)
    return {"rtf": statistics.median(rtfs), "rtf_min": min(rtfs), "frames_hz": statistics.median(rates),
            "updates_hz": statistics.median(sent_rates), "updates_hz_min": min(sent_rates)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright

    running = start(port=0, workdir=Path(tempfile.mkdtemp(prefix="bench_app_")))
    stop = threading.Event()
    rows = {}
    with sync_playwright() as pw:
        ctx, _page = open_viewer(pw, running.url)
        time.sleep(3.0)  # first render and shader compiles
        driver = threading.Thread(target=_drive, args=(running.state.sim, stop), daemon=True)
        driver.start()
        time.sleep(1.0)
        rows["idle (one browser)"] = _phase(running, a.seconds)
        job = running.state.jobs.start_training(running.state.dataset_path, "light", 1_000_000)
        time.sleep(3.0)  # torch import and model build are done; measure steady training
        rows["training light (one browser)"] = _phase(running, a.seconds)
        steps = running.state.jobs.get(job.id).step
        running.state.jobs.cancel(job.id)
        running.state.jobs.wait(job.id, 30)
        stop.set()
        ctx.close()
    running.stop()
    print(f"\napp benchmark, {a.seconds:.0f} s per phase, medians of 1 s windows (2-core CPU, headless Chromium)\n")
    print("| phase | real-time factor (min) | sim frames/s | scene updates/s (min) |")
    print("|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['rtf']:.2f}x ({r['rtf_min']:.2f}) | {r['frames_hz']:.1f} | "
              f"{r['updates_hz']:.1f} ({r['updates_hz_min']:.1f}) |")
    print(f"\ntraining ran {steps} optimiser steps during its phase (torch limited to 1 thread in jobs)")
    print("goal: >= 1.0x real time and >= 25 Hz in both phases")


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_app", "The live app's real-time factor and scene update rate with a browser connected")
