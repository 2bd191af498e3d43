"""The dashboard tests' browser and page helpers: Debian Chromium's path and flags, the API
token, the screenshot sizes, a fresh page that fails on any JavaScript error."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import httpx
from playwright.sync_api import Browser, Page, expect

from corridor_gcs.harness import Server

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
ARTIFACTS = Path(__file__).resolve().parents[3] / "artifacts" / "dashboard"
TIME_SCALE = 2.0
TOKEN = "dashboard-test-token"
SIZES = ((1400, 900), (1280, 720))


@contextlib.contextmanager
def open_page(browser: Browser, server: Server, init_script: str | None = None,
              conn: str = "live") -> Iterator[Page]:
    """A fresh browser context on the dashboard; fails on any uncaught JavaScript error."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    ctx = browser.new_context(viewport={"width": SIZES[0][0], "height": SIZES[0][1]})
    if init_script:
        ctx.add_init_script(init_script)
    pg = ctx.new_page()
    pg.set_default_timeout(20_000)
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.goto(server.url + "/")
    expect(pg.locator("#conn")).to_have_attribute("data-state", conn)
    try:
        yield pg
    finally:
        ctx.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def screenshots(page: Page, name: str) -> None:
    """The window at both sizes (not the full page: what an operator sees without scrolling)."""
    for w, h in SIZES:
        page.set_viewport_size({"width": w, "height": h})
        page.wait_for_timeout(300)  # a resize redraws the maps on the next frame
        page.screenshot(path=str(ARTIFACTS / f"{name}-{w}x{h}.png"))
    page.set_viewport_size({"width": SIZES[0][0], "height": SIZES[0][1]})


def mission_count(server: Server) -> int:
    return len(httpx.get(f"{server.url}/v1/missions", timeout=10).json()["missions"])
