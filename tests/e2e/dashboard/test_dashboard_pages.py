"""The dashboard's other pages and modes in a real browser: `/docs` and `/redoc` offline, the
polling fallback without an event stream, reads protected until the token is typed in, and the
method choice that rewrites only the planner's method (a server of their own, not the flight
test's)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Browser, Page, expect

from corridor_gcs.harness import Server, free_port
from gcs_service.settings import Settings
from planning_core.scenarios import load_scenario
from tests.e2e.dashboard.page import ARTIFACTS, TOKEN, open_page


@pytest.mark.parametrize(("path", "ready"), [
    ("/docs", ".swagger-ui .info .title"),
    ("/redoc", "h1"),
])
def test_api_docs_render_offline(browser: Browser, server: Server, path: str, ready: str) -> None:
    """Swagger UI and ReDoc come from the service itself: with every other host refused, the
    page still renders the API's title and its mission routes."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    ctx = browser.new_context(viewport={"width": 1280, "height": 720})
    outside: list[str] = []

    def only_the_service(route) -> None:
        if route.request.url.startswith(server.url):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    ctx.route("**/*", only_the_service)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        pg.goto(server.url + path)
        expect(pg.locator(ready).first).to_contain_text("corridor-gcs", timeout=30_000)
        expect(pg.get_by_text("/v1/missions/{mission_id}/execute").first).to_be_attached()
        pg.screenshot(path=str(ARTIFACTS / f"docs{path.replace('/', '-')}.png"))
    finally:
        ctx.close()
    assert not outside, f"{path} asked for outside resources: {outside}"
    assert not errors, errors


def test_falls_back_to_polling_without_the_stream(browser: Browser, server: Server,
                                                  tmp_path: Path) -> None:
    """With no EventSource at all the page polls: a submitted mission still reaches planned."""
    mission = copy.deepcopy(load_scenario("narrow_passage"))
    mission["name"] = "polled"
    mission["vehicles"] = mission["vehicles"][:1]
    path = tmp_path / "polled.json"
    path.write_text(json.dumps(mission))
    with open_page(browser, server, "delete window.EventSource;", conn="polling") as page:
        page.fill("#api-token", TOKEN)
        page.set_input_files("#mission-file", str(path))
        page.click("#submit-btn")
        expect(page.locator("#submit-ok")).to_be_visible()
        mid = page.locator("#submit-ok").get_attribute("data-mission-id")
        row = page.locator(f"#missions tr[data-mission-id='{mid}']")
        expect(row.locator("[data-testid=mission-status]")).to_have_text("planned",
                                                                          timeout=60_000)
        expect(page.locator("#map-xy")).to_have_attribute("data-trajectories", "1")
        expect(page.locator("#execute-btn")).to_be_enabled()
        page.once("dialog", lambda d: d.accept())  # the launch confirmation
        page.click("#execute-btn")  # no links in this mission: the service says which field
        expect(page.locator("#action-error [data-testid=error-field]")).to_have_text(
            "vehicles[0].link")


def test_protected_reads_need_the_token_typed_in(browser: Browser, tmp_path: Path) -> None:
    settings = Settings(port=free_port(), data_dir=tmp_path / "data", workers=1,
                        zenoh_enabled=False, api_token=TOKEN, protect_reads=True, warmup=False,
                        instance=f"guard{free_port()}")
    srv = Server(settings).start()
    try:
        auth = {"Authorization": f"Bearer {TOKEN}"}
        mid = httpx.post(f"{srv.url}/v1/missions", json=load_scenario("narrow_passage"),
                         headers=auth, timeout=10).json()["id"]
        with open_page(browser, srv, conn="polling") as pg:  # no token yet: 401 everywhere
            expect(pg.locator("#missions tr")).to_have_count(0)
            pg.fill("#api-token", TOKEN)
            expect(pg.locator("#conn")).to_have_attribute("data-state", "live")
            expect(pg.locator(f"#missions tr[data-mission-id='{mid}']")).to_have_count(1)
            expect(pg.locator("#sel-status")).to_have_attribute("data-status", "planned",
                                                                timeout=60_000)
    finally:
        srv.stop()


def test_method_choice_rewrites_only_the_planner_method(page: Page, server: Server,
                                                        tmp_path: Path) -> None:
    mission = {
        "schema": "corridor-gcs/mission/v1", "name": "choose-miqp",
        "map": {"bounds": {"min": [0, 0, 0], "max": [8, 6, 3]}, "resolution_m": 0.25,
                "obstacles": []},
        "vehicles": [{"id": "solo", "start": [1, 3, 1.5], "goal": [7, 3, 1.5],
                      "radius_m": 0.3, "v_max": 2.0, "a_max": 2.0}],
        "planner": {"corridor_penalty": "log"},
    }
    path = tmp_path / "choose.json"
    path.write_text(json.dumps(mission))
    page.fill("#api-token", TOKEN)
    page.select_option("#method-select", "miqp")
    page.set_input_files("#mission-file", str(path))
    page.click("#submit-btn")
    expect(page.locator("#submit-ok")).to_be_visible()
    mid = page.locator("#submit-ok").get_attribute("data-mission-id")
    expect(page.locator("#sel-status")).to_have_attribute("data-status", "planned",
                                                          timeout=60_000)
    expect(page.locator("#sel-plan")).to_contain_text("MIQP")
    stored = httpx.get(f"{server.url}/v1/missions/{mid}/document", timeout=10).json()
    assert stored["planner"] == {"corridor_penalty": "log", "method": "miqp"}
    assert stored["vehicles"] == mission["vehicles"] and stored["map"] == mission["map"]
    plan = httpx.get(f"{server.url}/v1/missions/{mid}/plan", timeout=10).json()
    assert plan["method"] == "miqp"
    assert plan["vehicles"][0]["repairs"][0].startswith("miqp (")
