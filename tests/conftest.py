"""Shared fixtures: one default Env per test session keeps model compiles off the hot path."""

import pytest

from sim import Env, SimConfig


@pytest.fixture(scope="session")
def cfg() -> SimConfig:
    return SimConfig()


@pytest.fixture()
def env(cfg: SimConfig) -> Env:
    e = Env(cfg)
    e.reset(target=(-0.144, 0.317))
    return e


BROWSER_TEST_LIGHTING = "simple"
"""The browser tests' servers light the 3D view simply: Chromium renders it on the CPU here, and
with the app's full lighting the page took most of the 2 cores (``app.scene.LIGHTING``)."""


@pytest.fixture(scope="module")
def pw():
    """Playwright's sync API for a browser-test module (the browser itself is Debian's chromium)."""
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    """One running app (live sim, viser, HTTP on a free port) per test module that asks for it; a
    module that needs another setup defines its own ``app``."""
    from app.server import start

    running = start(port=0, workdir=tmp_path_factory.mktemp("app"), lighting=BROWSER_TEST_LIGHTING)
    yield running
    running.stop()


@pytest.fixture()
def http(app):
    """An HTTP client for the module's own running server (its ``app`` fixture)."""
    import httpx

    with httpx.Client(base_url=app.url, timeout=120) as c:
        yield c
