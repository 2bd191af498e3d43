"""The dashboard tests' fixtures: one real uvicorn (SQLite, Zenoh off, an API token) and one
headless Chromium per test module, and a fresh page per test."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, Page, sync_playwright

from corridor_gcs.harness import Server, free_port
from gcs_service.settings import Settings
from tests.e2e.dashboard.page import CHROMIUM, CHROMIUM_ARGS, TIME_SCALE, TOKEN, open_page


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    tmp = tmp_path_factory.mktemp("dashboard")
    settings = Settings(port=free_port(), data_dir=tmp / "data", workers=1, zenoh_enabled=False,
                        time_scale=TIME_SCALE, api_token=TOKEN, instance=f"dash{free_port()}")
    srv = Server(settings).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def browser(server: Server) -> Iterator[Browser]:
    """Chromium; torn down before the server (its open event stream would delay the stop)."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's chromium (`make browser`)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser: Browser, server: Server) -> Iterator[Page]:
    with open_page(browser, server) as pg:
        yield pg
