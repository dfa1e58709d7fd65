"""The control panel in headless Chromium: it loads cleanly, plots live data, and writes through the API."""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Page, expect
from support import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]

GLIDER = "wa"  # the service fixture's glider (tests/web/conftest.py)
TOKEN = "panel-test-token-42"


def _open(page: Page, service: dict[str, Any], token: str | None = TOKEN) -> list[str]:
    """Open the panel; console errors, page errors and any request off this host are collected."""
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    local = ("http://127.0.0.1:", "ws://127.0.0.1:", "data:")
    page.on("request", lambda r: None if r.url.startswith(local) else errors.append(f"external request {r.url}"))
    page.goto(service["url"] + (f"/#token={token}" if token else "/"))
    expect(page.locator("#glider-name")).to_have_text(GLIDER, timeout=10_000)
    return errors


def _points(page: Page, plot: str) -> int:
    return int(page.locator(f"#plot-{plot}").get_attribute("data-points") or 0)


def test_panel_loads_cleanly_plots_live_data_and_adopts_the_token(page: Page, service: dict[str, Any]) -> None:
    errors = _open(page, service)
    assert "token" not in page.url, "the token is removed from the address bar"
    expect(page.locator("#auth")).to_have_text("write access")
    expect(page.locator("#conn")).to_have_text("live", timeout=10_000)
    expect(page.locator(f'#fleet-list li[data-glider="{GLIDER}"] .dot.live')).to_be_visible()
    page.wait_for_function("Number(document.querySelector('#plot-yaw').dataset.points) >= 5", timeout=10_000)
    before = {p: _points(page, p) for p in ("yaw", "u", "roll", "pitch", "depth", "est", "solve")}
    wait_for(lambda: all(_points(page, p) >= before[p] + 5 for p in before), 10.0, "every plot to grow")
    assert page.locator("#plot-yaw canvas").count() == 1
    expect(page.locator("#b-mpc")).to_contain_text(re.compile(r"MPC (solved|held|off)"))
    expect(page.locator("#b-counters")).to_contain_text(re.compile(r"refused \d+ · misses \d+ · holds \d+"))
    heading = page.locator("#heading-now").inner_text()
    assert heading.endswith("°") and 0.0 <= float(heading[:-1]) < 360.0
    assert not errors, errors


def test_w2_change_is_acknowledged_and_reaches_the_telemetry(page: Page, service: dict[str, Any]) -> None:
    errors = _open(page, service)
    expect(page.locator("#conn")).to_have_text("live", timeout=10_000)
    old = service["http"].get(f"/api/gliders/{GLIDER}").json()["telemetry"]["w2"]
    new = round(old + 0.25, 2)
    w2 = page.locator("#w2")
    w2.click()
    w2.fill(str(new))
    status = page.locator("#weights-status")
    page.wait_for_timeout(300)
    assert status.inner_text() == "", "nothing is sent before Enter"
    w2.press("Enter")
    expect(status).to_contain_text("acknowledged", timeout=5_000)
    expect(status).to_contain_text(f"w2 {old:g} → {new:g}")
    wait_for(lambda: service["http"].get(f"/api/gliders/{GLIDER}").json()["telemetry"]["w2"] == new, 5.0,
             "the new w2 in telemetry")
    expect(page.locator("#history-body tr").first).to_contain_text("weights")
    expect(page.locator("#history-body tr").first).to_contain_text(f"w2 {old:g} → {new:g}")
    w2.blur()
    expect(w2).to_have_value(f"{new:g}", timeout=5_000)
    assert not errors, errors


def test_refused_value_shows_the_reason(page: Page, service: dict[str, Any]) -> None:
    _open(page, service)
    w2 = page.locator("#w2")
    w2.fill("5000")
    w2.press("Enter")
    status = page.locator("#weights-status")
    expect(status).to_contain_text("refused (422)", timeout=5_000)
    expect(status).to_contain_text("w2: Input should be less than or equal to 1000")
    manual = page.locator("#manual")
    manual.fill("9")
    manual.press("Enter")
    expect(page.locator("#controller-status")).to_contain_text("refused (422): u_m", timeout=5_000)


def test_heading_input_in_degrees_moves_the_reference(page: Page, service: dict[str, Any]) -> None:
    _open(page, service)
    heading = page.locator("#heading")
    heading.fill("90")
    heading.press("Enter")
    expect(page.locator("#heading-status")).to_contain_text("acknowledged", timeout=5_000)
    expect(page.locator("#heading-ref")).to_have_text("90.0°", timeout=5_000)


def test_without_a_token_writes_are_refused_as_unauthorized(page: Page, service: dict[str, Any]) -> None:
    page.goto(service["url"] + "/")  # a fresh context: no token in sessionStorage
    expect(page.locator("#auth")).to_contain_text("read only")
    expect(page.locator("#glider-name")).to_have_text(GLIDER, timeout=10_000)
    page.locator("#ctl-on").click()
    expect(page.locator("#controller-status")).to_contain_text("refused (401): not authorized", timeout=5_000)


FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"  # the schema's golden JSON (tests/test_schema)


def test_panel_modules_handle_the_golden_fixtures(page: Page, service: dict[str, Any]) -> None:
    """The same golden JSON as the schema tests: a sim record, a bridge record full of nulls, every event."""
    errors = _open(page, service)
    telemetry = [json.loads((FIXTURES / f"{name}.json").read_text()) for name in ("telemetry", "telemetry_bridge")]
    events = json.loads((FIXTURES / "events.json").read_text())
    out = page.evaluate("""async ([telemetry, events]) => {
        const { Plots } = await import("/plots.js");
        const { describeChanges, headingOf } = await import("/controls.js");
        const { reasonOf } = await import("/api.js");
        const box = document.createElement("div");
        document.body.append(box);
        const plots = new Plots(box);
        for (const tel of telemetry) plots.push(tel);
        plots.draw();
        const acks = events.filter((e) => e.type === "ack").map((e) => describeChanges(e.changes));
        return {
          points: box.querySelector("#plot-yaw").dataset.points,
          plots: box.querySelectorAll(".plot").length,
          acks, heading270: headingOf(-Math.PI / 2),
          r422: reasonOf(422, { detail: [{ loc: ["body", "w2"], msg: "Input should be <= 1000" }] }),
          r409: reasonOf(409, { detail: { error: "moving mass jammed", cmd_id: "x" } }),
        };
    }""", [telemetry, events])
    assert out["points"] == "2" and out["plots"] == 9
    assert out["acks"][0] == "w1 1 → 2, w2 0.1 → 0.2"
    assert out["heading270"] == 270
    assert out["r422"] == "w2: Input should be <= 1000"
    assert out["r409"] == "moving mass jammed"
    assert not errors, errors


def test_openapi_page_renders_from_local_assets(page: Page, service: dict[str, Any]) -> None:
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda r: None if r.url.startswith("http://127.0.0.1:") else errors.append(r.url))
    page.goto(service["url"] + "/docs")
    expect(page.locator(".swagger-ui .title").first).to_contain_text("Glider steering service", timeout=15_000)
    expect(page.locator(".opblock-summary-path", has_text="/api/gliders/{glider}/weights").first).to_be_visible()
    expect(page.locator("button.authorize").first).to_be_visible()
    assert not errors, errors


def test_a_vehicle_that_leaves_and_a_service_that_dies_are_shown(page: Page, service: dict[str, Any]) -> None:
    """The last test of the module: it stops the vehicle, then the service."""
    _open(page, service)
    expect(page.locator("#conn")).to_have_text("live", timeout=10_000)
    service["fleet"].stop()
    expect(page.locator("#conn")).to_have_text("vehicle gone", timeout=10_000)
    expect(page.locator("#stale-banner")).to_contain_text("left the bus")
    expect(page.locator(f'#fleet-list li[data-glider="{GLIDER}"] .dot.gone')).to_be_visible(timeout=5_000)
    service["server"].should_exit = True
    expect(page.locator("#conn")).to_have_text("disconnected — reconnecting", timeout=15_000)
    expect(page.locator("#stale-banner")).to_contain_text("Disconnected from the service")
    assert "is-stale" in (page.locator("body").get_attribute("class") or "")

