"""Soak: the app under a lab's day of use, compressed; memory, real time, latencies and errors.

Starts ``spiroflow serve`` as its own process with a real browser (headless Chromium) on the
viewer, then for ``--minutes``: teleop force changes at 10 Hz, one long training job, Sample 100
(``/api/grasp`` with n = 100) every minute, a recorded demo saved every ``--save-every`` seconds, and
a download + upload of the dataset once. Reports the server's memory (RSS) after warm-up and at
the end, its real-time factor (sampled every second), request latencies per endpoint and every
error. Goals: 0 errors, RSS growth under 50 MB after warm-up, ≥ 0.95× real time throughout.

    .venv/bin/python -m benchmarks.soak [--minutes 30] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from benchmarks.browser import open_viewer

WARMUP_S = 20.0
"""RSS growth is measured from the first sample after every activity has run once (the first
Sample 100 loads torch's and MuJoCo's pools), or from here if none has by then."""
TARGET = [-0.144, 0.317]


FIRST_SAMPLE_S = 30.0
"""When the first Sample 100 runs; then every minute."""
SWAP_BEFORE_S = 10.0
"""The one download + upload runs this long before the first Sample 100, which can hold this
thread for a minute on a loaded machine: even the shortest soak swaps the dataset once."""


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _serve(workdir: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", "0", "--workdir", str(workdir)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    while True:
        line = proc.stdout.readline()
        if line.startswith("PORT="):
            return proc, f"http://127.0.0.1:{int(line.split('=')[1])}"
        if not line and proc.poll() is not None:
            raise RuntimeError("spiroflow serve did not start")


class Soak:
    """The load: each activity in its own thread, every request timed and every failure kept."""

    def __init__(self, url: str, minutes: float, save_every_s: float, first_sample_s: float = FIRST_SAMPLE_S) -> None:
        self.url, self.end = url, time.perf_counter() + 60.0 * minutes
        self.save_every_s, self.first_sample_s = save_every_s, first_sample_s
        self.latency: dict[str, list[float]] = defaultdict(list)
        self.errors: list[str] = []
        self.rtf: list[tuple[float, float]] = []
        self.counts: dict[str, int] = defaultdict(int)
        self.t0 = time.perf_counter()
        self.warm_s: float | None = None  # when every activity had run once

    def call(self, c: httpx.Client, method: str, path: str, expect: int = 200, **kw: Any) -> httpx.Response | None:
        t0 = time.perf_counter()
        try:
            r = c.request(method, path, **kw)
        except httpx.HTTPError as e:
            self.errors.append(f"{method} {path}: {type(e).__name__}: {e}")
            return None
        self.latency[f"{method} {path.split('?', maxsplit=1)[0]}"].append(time.perf_counter() - t0)
        self.counts[path] += 1
        if r.status_code != expect:
            self.errors.append(f"{method} {path}: HTTP {r.status_code}: {r.text[:200]}")
        return r

    def running(self) -> bool:
        return time.perf_counter() < self.end

    def teleop(self) -> None:
        with httpx.Client(base_url=self.url, timeout=60) as c:
            k = 0
            while self.running():
                f = [4.0 + 3.0 * np.sin(0.3 * k), 4.0 + 3.0 * np.cos(0.2 * k)]
                self.call(c, "POST", "/api/forces", json={"forces": f})
                k += 1
                time.sleep(0.1)

    def health(self) -> None:
        with httpx.Client(base_url=self.url, timeout=60) as c:
            while self.running():
                r = self.call(c, "GET", "/api/health")
                if r is not None and r.status_code == 200:
                    self.rtf.append((time.perf_counter() - self.t0, float(r.json()["realtime_factor"])))
                time.sleep(1.0)

    def work(self) -> None:
        """Training, Sample 100 every minute, saves, one download + upload."""
        with httpx.Client(base_url=self.url, timeout=300) as c:
            r = self.call(c, "POST", "/api/train", expect=202, json={"model": "light", "iters": 1_000_000})
            job = r.json()["id"] if r is not None and r.status_code == 202 else None
            # Sample 100 needs a policy: a nearest-demo one trains in a second once the long job is off.
            next_sample, next_save = time.perf_counter() + self.first_sample_s, time.perf_counter() + 10
            swap_at, swapped = max(0.0, self.first_sample_s - SWAP_BEFORE_S), False
            while self.running():
                now = time.perf_counter()
                if now >= next_save:
                    forces = [[0.0, 0.0]] * 5 + [[4.0, 1.0]] * 40 + [[1.0, 6.0]] * 55
                    self.call(c, "POST", "/api/demos", expect=201, json={"target": TARGET, "forces": forces})
                    next_save = now + self.save_every_s
                if not swapped and now - self.t0 > swap_at:  # before the first (long) grasp call
                    r = self.call(c, "GET", "/api/dataset.h5")
                    if r is not None and r.status_code == 200:
                        self.call(c, "POST", "/api/dataset", content=r.content)
                    swapped = True
                if now >= next_sample:
                    if job is not None:  # a policy to sample from: stop the long job, train nearest-demo replay
                        self.call(c, "POST", f"/api/train/{job}/cancel")
                        self._wait_job(c, job)
                        # no check: Sample 100 waits for this policy, and the check is minutes of rollouts
                        r = self.call(c, "POST", "/api/train", expect=202,
                                      json={"model": "nearest", "iters": 1, "check": False})
                        if r is not None and r.status_code == 202:
                            self._wait_job(c, r.json()["id"])
                        r = self.call(c, "POST", "/api/train", expect=202, json={"model": "light", "iters": 1_000_000})
                        job = None  # the new long job keeps running to the end
                    self.call(c, "POST", "/api/grasp", json={"target": TARGET, "n": 100, "steps": 30})
                    next_sample = now + 60.0
                    if self.warm_s is None:
                        self.warm_s = time.perf_counter() - self.t0
                time.sleep(0.5)

    def _wait_job(self, c: httpx.Client, job: str) -> None:
        while True:
            r = self.call(c, "GET", f"/api/train/{job}")
            if r is None or r.json().get("state") not in ("running", "cancelling"):
                return
            time.sleep(0.2)


def run(minutes: float = 30.0, save_every_s: float = 120.0, first_sample_s: float = FIRST_SAMPLE_S) -> dict[str, Any]:
    """Run the soak; returns the report (also what ``--json`` prints). ``first_sample_s``: when the
    first Sample 100 runs [s] (then every minute)."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        proc, url = _serve(Path(tmp) / "app")
        try:
            with sync_playwright() as pw:
                ctx, page = open_viewer(pw, url + "/")
                soak = Soak(url, minutes, save_every_s, first_sample_s)
                threads = [threading.Thread(target=f) for f in (soak.teleop, soak.health, soak.work)]
                for th in threads:
                    th.start()
                rss: list[tuple[float, float]] = []
                while soak.running():
                    rss.append((time.perf_counter() - soak.t0, _rss_mb(proc.pid)))
                    time.sleep(2.0)
                for th in threads:
                    th.join(timeout=600)
                frames_ok = page.locator("label", has_text="Left tendon").count() > 0
                ctx.close()
        finally:
            proc.terminate()
            proc.wait(timeout=60)
    warm = max(WARMUP_S, soak.warm_s or 0.0)
    after = [m for t, m in rss if t >= min(warm, rss[-1][0] / 2)]
    timeline = {f"{round(t / 60)} min": round(m, 1) for t, m in rss if abs(t / 60 - round(t / 60)) < 1 / 30}
    rtf = [v for t, v in soak.rtf if t >= 5.0]  # the first seconds include the browser's connection
    return {
        "minutes": minutes, "errors": soak.errors, "requests": dict(soak.counts), "browser_connected": frames_ok,
        "rss_mb": {"start": round(rss[0][1], 1), "after_warmup": round(after[0], 1), "end": round(rss[-1][1], 1),
                   "max": round(max(m for _, m in rss), 1), "growth_after_warmup": round(rss[-1][1] - after[0], 1),
                   "warmup_s": round(warm, 1), "timeline": timeline},
        "rtf": {"min": round(min(rtf), 3), "p5": round(float(np.percentile(rtf, 5)), 3),
                "median": round(statistics.median(rtf), 3), "samples": len(rtf)} if rtf else None,
        "latency_s": {k: {"n": len(v), "median": round(statistics.median(v), 4),
                          "p95": round(float(np.percentile(v, 95)), 4), "max": round(max(v), 4)}
                      for k, v in sorted(soak.latency.items())},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--save-every", type=float, default=120.0, help="seconds between saved demos (default 120)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    r = run(a.minutes, a.save_every)
    if a.json:
        print(json.dumps(r))
        return
    m, t = r["rss_mb"], r["rtf"]
    print(f"\n## Soak: {a.minutes:g} min of `spiroflow serve` with a browser, teleop at 10 Hz, training, "
          "Sample 100 every minute, saves, download + upload\n")
    print("| measure | value | goal |\n| --- | --- | --- |")
    print(f"| errors | {len(r['errors'])} | 0 |")
    print(f"| RSS after warm-up ({m['warmup_s']:.0f} s) → end | {m['after_warmup']:.0f} → {m['end']:.0f} MB "
          f"(growth {m['growth_after_warmup']:+.0f} MB, max {m['max']:.0f}) | < 50 MB growth |")
    print("| RSS by minute | " + ", ".join(f"{k}: {v:.0f}" for k, v in m["timeline"].items()) + " MB | |")
    if t:
        print(f"| real-time factor, min / p5 / median | {t['min']:.2f} / {t['p5']:.2f} / {t['median']:.2f} "
              f"({t['samples']} samples) | ≥ 0.95 throughout |")
    print("\n| request | n | median [s] | p95 [s] | max [s] |\n| --- | --- | --- | --- | --- |")
    for k, v in r["latency_s"].items():
        print(f"| `{k}` | {v['n']} | {v['median']:.3f} | {v['p95']:.3f} | {v['max']:.3f} |")
    for e in r["errors"][:20]:
        print(f"- error: {e}")


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_soak", "The app under a lab's day of use, compressed: memory, real time, latencies, errors")
