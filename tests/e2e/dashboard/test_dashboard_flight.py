"""The operator dashboard in a real browser: headless Debian Chromium driven by Playwright.

A real uvicorn on 127.0.0.1 (free port, SQLite in a temporary folder, Zenoh off, an API token
set) serves the page at `/`. The page submits narrow_passage through its file input, draws the
plan once it is planned, executes it against a simulated fleet (sim_bridge, loopback MAVLink),
shows the vehicles moving with trails and their telemetry (battery, GPS, EKF, speed, heading,
altitude, lat/lon, link quality), the timeline and the event log, raises the alarm when the
mission is held after a confirmation, draws the 3-D view, brings one vehicle home alone from
its row of the vehicles table (asked first, naming it), then the rest of the fleet.
Screenshots at 1400 × 900 and 1280 × 720 go to `artifacts/dashboard/` under the repository root
(git-ignored). The other pages and modes are in `test_dashboard_pages.py`.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Dialog, Page, expect

from corridor_gcs.harness import Server, make_fleet, with_links
from planning_core.scenarios import load_scenario
from tests.e2e.dashboard.page import ARTIFACTS, SIZES, TIME_SCALE, TOKEN, mission_count, screenshots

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
