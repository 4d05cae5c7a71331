"""Headless Chromium for the app's benchmark and screenshots (Debian's /usr/bin/chromium via Playwright)."""

from __future__ import annotations

import tempfile
from typing import Any

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run"]


def open_viewer(pw: Any, url: str, width: int = 1280, height: int = 800) -> tuple[Any, Any]:
    """Launch a fresh browser process, open ``url``'s viewer and wait for the server-sent panel; (context, page)."""
    ctx = pw.chromium.launch_persistent_context(tempfile.mkdtemp(prefix="udd_"), executable_path=CHROMIUM,
                                                headless=True, args=ARGS, viewport={"width": width, "height": height})
    page = ctx.pages[0]
    page.goto(url + "viewer")
    page.locator("label", has_text="Left tendon").wait_for(timeout=60_000)
    return ctx, page
