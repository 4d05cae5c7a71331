"""The soak benchmark's smoke run: half a minute of mixed use against a real server and browser (every activity at least once).

Timing goals (real-time factor, latencies) are reported by ``python -m benchmarks.soak``, never
asserted here; this asserts what must hold on any machine: no request failed, the browser stayed
connected, every activity ran, and memory did not run away.
"""

import os
from pathlib import Path

import pytest

from benchmarks import soak

# CI installs chromium (.ci/run), so there a missing browser is a failure, not a skip.
pytestmark = pytest.mark.skipif(not Path("/usr/bin/chromium").exists() and not os.environ.get("CI"),
                                reason="needs Debian's chromium (apt-get install chromium)")


def test_half_a_minute_of_mixed_use_has_no_errors():
    # Every activity within 30 s: saves at 10 and 20 s, the swap at 5 s, Sample 100 at 15 s.
    r = soak.run(minutes=0.5, save_every_s=10.0, first_sample_s=15.0)
    assert r["errors"] == []
    assert r["browser_connected"]
    used = r["requests"]  # every activity ran (how often depends on the machine's speed: not asserted)
    assert used["/api/forces"] >= 50 and used["/api/grasp"] >= 1 and used["/api/demos"] >= 1
    assert used["/api/dataset.h5"] == 1 and used["/api/dataset"] == 1
    assert r["rss_mb"]["growth_after_warmup"] < 500  # a leak check with room for a busy machine; goal: < 50 MB
