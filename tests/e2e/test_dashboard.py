"""The operator dashboard in a real browser: headless Debian Chromium driven by Playwright.

A real uvicorn on 127.0.0.1 (free port, SQLite in a temporary folder, Zenoh off, an API token
set) serves the page at `/`. The page submits narrow_passage through its file input, draws the
plan once it is planned, executes it against a simulated fleet (sim_bridge, loopback MAVLink),
shows the vehicles moving with trails and their telemetry (battery, GPS, EKF, speed, heading,
altitude, lat/lon, link quality), the timeline and the event log, raises the alarm when the
mission is held after a confirmation, draws the 3-D view, brings one vehicle home alone from
its row of the vehicles table (asked first, naming it), then the rest of the fleet.
Screenshots at 1400 × 900 and 1280 × 720 go to `artifacts/dashboard/` under the repository root
(git-ignored). `/docs` and `/redoc` render with every request outside the service refused
(offline).
"""

from __future__ import annotations

import contextlib
import copy
import json
import re
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Browser, Dialog, Page, expect, sync_playwright

from corridor_gcs.harness import Server, free_port, make_fleet, with_links
from gcs_service.settings import Settings
from planning_core.scenarios import load_scenario

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "dashboard"
TIME_SCALE = 2.0
TOKEN = "dashboard-test-token"
PYMAVLINK = ("pymavlink", "pymavlink", "pymavlink")
VEHICLE_COLOURS = ("#1f6feb", "#d81b60", "#2e9d3a")  # PALETTE[:3] in gcs_service/web/app.js
UAV0_COLOUR = VEHICLE_COLOURS[0]

# Pixels of one colour on a canvas (within a small tolerance): proof that something was drawn.
COUNT_COLOUR_JS = """([id, hex]) => {
  const c = document.getElementById(id);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const n = parseInt(hex.slice(1), 16), r = (n >> 16) & 255, g = (n >> 8) & 255, b = n & 255;
  let k = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (Math.abs(d[i] - r) < 14 && Math.abs(d[i + 1] - g) < 14 && Math.abs(d[i + 2] - b) < 14
        && d[i + 3] > 200) k++;
  }
  return k;
}"""

SIZES = ((1400, 900), (1280, 720))

# The vehicles table's last row is inside the window: visible without scrolling.
TABLE_IN_VIEW_JS = """() => {
  const rows = document.querySelectorAll('#vehicles tr');
  const last = rows[rows.length - 1];
  if (!last) return false;
  const r = last.getBoundingClientRect();
  return r.bottom <= window.innerHeight && r.right <= window.innerWidth + 1;
}"""

POSITIONS_JS = """() => Object.fromEntries([...document.querySelectorAll('#vehicles tr')].map(
  (tr) => [tr.dataset.vehicleId, ['v-x', 'v-y', 'v-z'].map((t) =>
    parseFloat(tr.querySelector(`[data-testid=${t}]`).dataset.value))]))"""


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


@pytest.fixture
def page(browser: Browser, server: Server) -> Iterator[Page]:
    with open_page(browser, server) as pg:
        yield pg


def screenshots(page: Page, name: str) -> None:
    """The window at both sizes (not the full page: what an operator sees without scrolling)."""
    for w, h in SIZES:
        page.set_viewport_size({"width": w, "height": h})
        page.wait_for_timeout(300)  # a resize redraws the maps on the next frame
        page.screenshot(path=str(ARTIFACTS / f"{name}-{w}x{h}.png"))
    page.set_viewport_size({"width": SIZES[0][0], "height": SIZES[0][1]})


def mission_count(server: Server) -> int:
    return len(httpx.get(f"{server.url}/v1/missions", timeout=10).json()["missions"])


def test_page_and_assets_are_served(server: Server) -> None:
    r = httpx.get(server.url + "/", timeout=10)
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert 'src="ui/app.js"' in r.text
    for asset, ctype in (("app.js", "javascript"), ("style.css", "text/css")):
        a = httpx.get(f"{server.url}/ui/{asset}", timeout=10)
        assert a.status_code == 200 and ctype in a.headers["content-type"], asset
    missing = httpx.get(server.url + "/ui/nope.js", timeout=10)
    assert missing.status_code == 404 and "error" in missing.json()
    assert httpx.get(server.url + "/v1/missions/nope/document", timeout=10).status_code == 404


def test_bad_mission_file_shows_the_field(page: Page, server: Server, tmp_path: Path) -> None:
    before = mission_count(server)
    bad = copy.deepcopy(load_scenario("narrow_passage"))
    bad["vehicles"][0]["start"] = [2, "north", 1.5]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    err = page.locator("#submit-error")

    page.set_input_files("#mission-file", str(path))
    page.click("#submit-btn")  # no token yet: the service refuses, naming the header
    expect(err).to_be_visible()
    expect(page.locator("#submit-error [data-testid=error-field]")).to_have_text("Authorization")

    page.fill("#api-token", TOKEN)
    page.click("#submit-btn")
    expect(page.locator("#submit-error [data-testid=error-field]")).to_have_text(
        "vehicles[0].start[1]")
    expect(err).to_contain_text("422")
    page.screenshot(path=str(ARTIFACTS / "00-bad-mission.png"), full_page=True)

    path.write_text("{not json")
    page.set_input_files("#mission-file", str(path))
    page.click("#submit-btn")
    expect(page.locator("#submit-error [data-testid=error-field]")).to_have_text("body")
    assert page.evaluate("() => localStorage.getItem('corridor-gcs.api-token')") == TOKEN
    assert mission_count(server) == before  # nothing was accepted


@pytest.mark.slow
def test_submit_plan_execute_abort(page: Page, server: Server, tmp_path: Path) -> None:
    page.fill("#api-token", TOKEN)
    assert page.evaluate(COUNT_COLOUR_JS, ["map-xy", UAV0_COLOUR]) == 0  # nothing drawn yet

    with make_fleet(load_scenario("narrow_passage"), TIME_SCALE, tmp_path / "logs") as fleet:
        mission = with_links(load_scenario("narrow_passage"), fleet.ports, PYMAVLINK)
        path = tmp_path / "narrow_passage.json"
        path.write_text(json.dumps(mission, indent=1))
        page.set_input_files("#mission-file", str(path))
        page.click("#submit-btn")
        expect(page.locator("#submit-ok")).to_be_visible()
        mid = page.locator("#submit-ok").get_attribute("data-mission-id")
        assert mid
        row = page.locator(f"#missions tr[data-mission-id='{mid}']")
        expect(row).to_have_count(1)
        expect(page.locator("#sel-id")).to_have_text(mid)

        # planned, then drawn: 3 trajectories, corridors, the 2 obstacles, on both views
        status = page.locator("#sel-status")
        expect(status).to_have_attribute("data-status", "planned", timeout=120_000)
        expect(row.locator("[data-testid=mission-status]")).to_have_text("planned")
        for view in ("#map-xy", "#map-xz"):
            expect(page.locator(view)).to_have_attribute("data-trajectories", "3")
            expect(page.locator(view)).to_have_attribute("data-obstacles", "2")
            assert int(page.locator(view).get_attribute("data-corridors") or 0) >= 3
        assert page.evaluate(COUNT_COLOUR_JS, ["map-xy", UAV0_COLOUR]) > 500
        side = sum(page.evaluate(COUNT_COLOUR_JS, ["map-xz", c]) for c in VEHICLE_COLOURS)
        assert side > 500  # in the side view the three overlap (uav_2 flies at uav_0's height)
        # "conflict-free" never breaks at its hyphen (a non-breaking one)
        expect(page.locator("#sel-plan")).to_contain_text("conflict\u2011free")
        expect(page.locator("#abort-btn")).to_be_disabled()
        # a disabled button looks disabled: grey, whatever its colour when enabled
        grey = "rgb(228, 231, 236)"
        assert page.eval_on_selector("#abort-btn", "b => getComputedStyle(b).backgroundColor") \
            == grey
        # missions are told apart by a short id and a date, not by the time of day only
        expect(row.locator("[data-testid=mission-short-id]")).to_have_text(mid[:6])
        assert row.locator("td.when").inner_text().count("-") == 1
        expect(page.locator("#tl-phase")).to_have_text("not started")
        # geography: a scale bar and north arrow are drawn; the cursor reads ENU and lat/lon
        assert float(page.locator("#map-xy").get_attribute("data-scale-m") or 0) > 0
        box = page.locator("#map-xy").bounding_box()
        assert box
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        readout = page.locator("#cursor-readout")
        expect(readout).to_contain_text("°N")
        lat = float(readout.get_attribute("data-lat") or 0)
        x = float(readout.get_attribute("data-x") or 0)
        assert abs(lat - 48.1351) < 0.001 and 0 < x < 40
        screenshots(page, "01-planned")

        # execute asks first: cancelling launches nothing; accepting launches the fleet
        expect(page.locator("#execute-btn")).to_be_enabled()
        expect(page.locator("#execute-why")).to_be_hidden()
        launches: list[str] = []

        def answer(accept: bool):
            def handler(d: Dialog) -> None:
                launches.append(d.message)
                d.accept() if accept else d.dismiss()
            return handler

        page.once("dialog", answer(False))
        page.click("#execute-btn")
        page.wait_for_timeout(500)
        assert len(launches) == 1 and "3 vehicles will arm" in launches[0]
        assert httpx.get(f"{server.url}/v1/missions/{mid}", timeout=10).json()["status"] == \
            "planned"
        assert all(not v.state.armed for v in fleet.vehicles)
        # execute: the vehicles appear, move, and leave trails
        page.once("dialog", answer(True))
        page.click("#execute-btn")
        # the POST answers once take-off and approach are planned and certified: seconds
        expect(status).to_have_attribute("data-status", "executing", timeout=60_000)
        expect(page.locator("#vehicles tr")).to_have_count(3, timeout=60_000)
        page.wait_for_function(f"() => Object.values(({POSITIONS_JS})()).every("
                               "(p) => p.every(Number.isFinite))", timeout=60_000)
        first = page.evaluate(POSITIONS_JS)
        page.wait_for_function(  # in the plan phase: everyone past x = 7 m
            f"() => Object.values(({POSITIONS_JS})()).every((p) => p[0] > 7)", timeout=90_000)
        later = page.evaluate(POSITIONS_JS)
        assert set(later) == {"uav_0", "uav_1", "uav_2"}
        for vid in later:
            assert later[vid][0] - first[vid][0] > 3.0, (vid, first[vid], later[vid])
        for vid in later:
            vrow = page.locator(f"#vehicles tr[data-vehicle-id={vid}]")
            expect(vrow.locator("[data-testid=v-link]")).to_have_text("connected")
            expect(vrow.locator("[data-testid=v-armed]")).to_have_text("armed")
            assert vrow.locator("[data-testid=v-age]").inner_text().endswith(" s")
        xy = page.locator("#map-xy")
        expect(xy).to_have_attribute("data-vehicles", "3")
        assert int(xy.get_attribute("data-trail-points") or 0) > 30
        # what an operator watches, from the simulated firmware's own messages
        for vid in later:
            vrow = page.locator(f"#vehicles tr[data-vehicle-id={vid}]")
            battery = float(vrow.locator("[data-testid=v-battery]").get_attribute(
                "data-value") or -1)
            assert 50 < battery <= 100, (vid, battery)
            expect(vrow.locator("[data-testid=v-gps]")).to_contain_text("3D")
            expect(vrow.locator("[data-testid=v-gps]")).to_contain_text("14 sats")
            expect(vrow.locator("[data-testid=v-ekf]")).to_have_text("ok")
            expect(vrow.locator("[data-testid=v-latlon]")).to_contain_text("°N")
            expect(vrow.locator("[data-testid=v-quality]")).to_contain_text("% rx")
            alt = float(vrow.locator("[data-testid=v-alt]").get_attribute("data-value") or -1)
            assert 0.5 < alt < 6, (vid, alt)
            heading = vrow.locator("[data-testid=v-heading]").get_attribute("data-value")
            assert heading is not None and 0 <= float(heading) < 360
        page.wait_for_function("""() => [...document.querySelectorAll(
            '#vehicles [data-testid=v-speed]')].some((c) => parseFloat(c.dataset.value) > 0.3)""")
        # the timeline: a flight phase, the mission clock, progress along the plan and an ETA
        page.wait_for_function("""() => [...document.querySelectorAll(
            '#vehicles [data-testid=v-progress]')].every((c) => parseFloat(c.dataset.value) > 0)""",
            timeout=30_000)
        expect(page.locator("#tl-time")).to_have_text(re.compile(r"^\d+:\d\d$"))
        assert page.locator("#tl-phase").inner_text() not in ("—", "not started")
        phases = {page.locator(f"#vehicles tr[data-vehicle-id={vid}] [data-testid=v-phase]")
                  .inner_text() for vid in later}
        assert phases <= {"approach", "mission", "at goal"}, phases
        # the event log: mode changes and arming seen, newest first
        events = page.locator("#events [data-testid=event]")
        expect(events.filter(has_text="armed").first).to_be_visible()
        expect(events.filter(has_text="mode").first).to_be_visible()
        expect(events.filter(has_text="mission executing").first).to_be_visible()
        assert page.evaluate(TABLE_IN_VIEW_JS)
        # one window size in flight (the mission lasts seconds); both sizes once it holds
        page.screenshot(path=str(ARTIFACTS / f"02-flight-{SIZES[0][0]}x{SIZES[0][1]}.png"))

        # abort: cancelling the confirmation changes nothing; accepting it aborts
        dialogs: list[str] = []

        def dismiss(d: Dialog) -> None:
            dialogs.append(d.message)
            d.dismiss()

        page.once("dialog", dismiss)
        page.click("#abort-btn")
        page.wait_for_timeout(500)
        assert len(dialogs) == 1 and "hold position" in dialogs[0]
        expect(page.locator("#alarm")).to_be_hidden()
        assert httpx.get(f"{server.url}/v1/missions/{mid}", timeout=10).json()["status"] == \
            "executing"

        def accept(d: Dialog) -> None:
            dialogs.append(d.message)
            d.accept()

        page.once("dialog", accept)
        page.click("#abort-btn")
        expect(status).to_have_attribute("data-status", "aborted")
        expect(page.locator("#sel-error")).to_contain_text("aborted by request")
        assert len(dialogs) == 2
        body = httpx.get(f"{server.url}/v1/missions/{mid}", timeout=10).json()
        assert body["status"] == "aborted"
        # the alarm: a banner naming the mission and why, and an error line in the event log
        expect(page.locator("#alarm")).to_be_visible()
        expect(page.locator("#alarm-text")).to_contain_text("aborted by request")
        aborted = events.filter(has_text="mission aborted").first
        expect(aborted).to_be_visible()
        assert aborted.get_attribute("data-severity") == "error"
        texts = events.all_inner_texts()  # newest first: the abort among the latest events
        assert any("mission aborted" in x for x in texts[:8]), texts[:8]
        expect(page.locator("#tl-phase")).to_have_text("holding (aborted)")
        page.wait_for_timeout(1000)  # let the hold show up in the table
        screenshots(page, "03-aborted")
        for w, h in SIZES:  # the vehicles table in view at both sizes, no scrolling
            page.set_viewport_size({"width": w, "height": h})
            page.wait_for_timeout(200)
            assert page.evaluate(TABLE_IN_VIEW_JS), (w, h)
        page.set_viewport_size({"width": SIZES[0][0], "height": SIZES[0][1]})
        # the 3-D view of the plan and the holding fleet, in the side view's place; drag turns it
        page.click("#view-3d")
        v3 = page.locator("#map-3d")
        expect(v3).to_be_visible()
        expect(page.locator("#map-xz")).to_be_hidden()
        expect(v3).to_have_attribute("data-trajectories", "3")
        expect(v3).to_have_attribute("data-vehicles", "3")
        expect(v3).to_have_attribute("data-obstacles", "2")
        assert page.evaluate(COUNT_COLOUR_JS, ["map-3d", UAV0_COLOUR]) > 100
        az = v3.get_attribute("data-az")
        b3 = v3.bounding_box()
        assert b3
        page.mouse.move(b3["x"] + b3["width"] / 2, b3["y"] + b3["height"] / 2)
        page.mouse.down()
        page.mouse.move(b3["x"] + b3["width"] / 2 + 80, b3["y"] + b3["height"] / 2 + 20,
                        steps=5)
        page.mouse.up()
        expect(v3).not_to_have_attribute("data-az", az or "")
        screenshots(page, "03-aborted-3d")
        page.click("#view-side")
        expect(page.locator("#map-xz")).to_be_visible()
        expect(v3).to_be_hidden()
        page.click("#alarm-ack")
        expect(page.locator("#alarm")).to_be_hidden()

        # the approach legs flown from the homes are drawn beside the plan
        expect(page.locator("#map-xy")).to_have_attribute("data-legs", "3")

        # one vehicle alone: it holds (Hold disabled, saying why); Return asks, naming it
        r0 = page.locator("#vehicles tr[data-vehicle-id=uav_0]")
        hold0, return0 = r0.locator("[data-testid=v-hold]"), r0.locator("[data-testid=v-return]")
        expect(hold0).to_be_disabled()
        expect(hold0).to_have_attribute("data-why", "already holding")
        expect(return0).to_be_enabled()
        expect(r0.locator("[data-testid=v-land]")).to_be_enabled()
        page.once("dialog", dismiss)
        return0.click()
        page.wait_for_timeout(500)
        assert "Return uav_0 only" in dialogs[-1] and "the other vehicles go on" in dialogs[-1]
        assert httpx.get(f"{server.url}/v1/missions/{mid}", timeout=10).json()["status"] == \
            "aborted"  # cancelled: nothing sent
        page.once("dialog", accept)
        return0.click()
        expect(status).to_have_attribute("data-status", "returning")
        expect(r0.locator("[data-testid=v-task]")).to_have_text("returning alone")
        expect(return0).to_be_disabled()
        expect(hold0).to_be_enabled()  # its return can be stopped
        expect(page.locator("#abort-btn")).to_be_enabled()  # and the fleet's too
        r1 = page.locator("#vehicles tr[data-vehicle-id=uav_1]")
        expect(r1.locator("[data-testid=v-hold]")).to_be_disabled()  # the others hold on
        expect(r1.locator("[data-testid=v-phase]")).to_have_text("holding")
        expect(page.locator("#tl-phase")).to_have_text("return (uav_0)")
        page.wait_for_timeout(1500)
        screenshots(page, "04-uav_0-returning")
        # its return stopped: Hold asks, naming it; it holds where it comes to rest, then
        # Return sends it on again
        page.once("dialog", accept)
        hold0.click()
        expect(hold0).to_be_disabled(timeout=30_000)
        expect(hold0).to_have_attribute("data-why", "already holding")
        assert "Hold uav_0 only" in dialogs[-1] and "hold where it comes to rest" in dialogs[-1]
        expect(status).to_have_attribute("data-status", "aborted", timeout=30_000)
        assert fleet.vehicles[0].state.armed and fleet.vehicles[0].state.in_air
        page.once("dialog", accept)
        return0.click()
        expect(status).to_have_attribute("data-status", "returning")
        expect(r0.locator("[data-testid=v-task]")).to_have_text("returning alone")
        # home and landed alone; the mission holds the others again, aborted
        expect(r0.locator("[data-testid=v-armed]")).to_have_text("disarmed", timeout=120_000)
        expect(status).to_have_attribute("data-status", "aborted", timeout=60_000)
        expect(return0).to_have_attribute("data-why", "landed")
        expect(page.locator("#sel-error")).to_contain_text(
            "since then uav_0 landed; the others hold")
        assert not fleet.vehicles[0].state.armed and not fleet.vehicles[0].state.in_air
        assert all(v.state.armed and v.state.in_air for v in fleet.vehicles[1:])
        sv = {v["id"]: v for v in httpx.get(f"{server.url}/v1/vehicles",
                                            timeout=10).json()["vehicles"]}
        assert sv["uav_0"]["task"] == "landed" and sv["uav_1"]["task"] == "holding"

        # one vehicle lands where it holds: asked first, naming it; down a certified column
        land1 = r1.locator("[data-testid=v-land]")
        expect(land1).to_be_enabled()
        page.once("dialog", accept)
        land1.click()
        expect(r1.locator("[data-testid=v-armed]")).to_have_text("disarmed", timeout=120_000)
        assert "Land uav_1 only" in dialogs[-1] and "land straight below" in dialogs[-1]
        expect(status).to_have_attribute("data-status", "aborted", timeout=60_000)
        assert not fleet.vehicles[1].state.armed and not fleet.vehicles[1].state.in_air
        assert fleet.vehicles[2].state.armed and fleet.vehicles[2].state.in_air
        expect(r1.locator("[data-testid=v-return]")).to_have_attribute("data-why", "landed")

        # return: asked first, then a planned leg home and a landing for the two others
        expect(page.locator("#return-btn")).to_be_enabled()
        expect(page.locator("#land-btn")).to_be_enabled()
        page.once("dialog", accept)
        page.click("#return-btn")
        expect(status).to_have_attribute("data-status", "landed", timeout=120_000)
        assert len(dialogs) == 8 and "take-off point" in dialogs[-1]
        assert all(not v.state.armed and not v.state.in_air for v in fleet.vehicles)
        expect(page.locator("#return-btn")).to_be_disabled()
        # the three approaches and the returns flown: uav_0's and uav_2's (uav_1 landed where
        # it held, on no leg)
        expect(page.locator("#map-xy")).to_have_attribute("data-legs", "5")
        expect(page.locator("#tl-phase")).to_have_text("landed")
        expect(events.filter(has_text="disarmed").first).to_be_visible()
        expect(page.locator("#alarm")).to_be_hidden()  # acknowledged: not raised again
        screenshots(page, "05-landed")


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
    # last in this module: the page selects the newest mission on load, and the flight test
    # above checks that nothing is drawn before its own submission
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
