"""The what-if preview in the panel (headless Chromium): candidates over the setting in force, the figure
table, the trade-off curve with the current setting marked, "apply" on a row, and the measured cost."""
from __future__ import annotations

import math
from typing import Any

import pytest
from playwright.sync_api import Page, expect
from support import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]

GLIDER = "wa"  # tests/web/conftest.py
TOKEN = "panel-test-token-42"


def _open(page: Page, service: dict[str, Any]) -> list[str]:
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(service["url"] + f"/#token={TOKEN}")
    expect(page.locator("#glider-name")).to_have_text(GLIDER, timeout=10_000)
    expect(page.locator("#conn")).to_have_text("live", timeout=10_000)
    return errors


def _telemetry(service: dict[str, Any]) -> dict[str, Any]:
    return service["http"].get(f"/api/gliders/{GLIDER}").json()["telemetry"]


def test_preview_draws_candidates_figures_and_the_curve_and_applies_a_row(page: Page,
                                                                          service: dict[str, Any]) -> None:
    errors = _open(page, service)
    expect(page.locator("#weights-cost")).to_contain_text("this setting since t", timeout=5_000)
    expect(page.locator("#weights-cost")).to_contain_text("RMS error")
    health = page.locator("#pv-health")
    expect(health).to_contain_text("model health over", timeout=10_000)
    expect(health).to_contain_text("50 steps ahead")
    expect(health).to_contain_text("free run")

    def agrees() -> bool:   # the panel's warning follows the service's verdict (which may change as it flies)
        verdict = service["http"].get(f"/api/gliders/{GLIDER}/model-health").json()["no_better_than_persistence"]
        return (health.get_attribute("data-warn") == "true") == bool(verdict)

    wait_for(agrees, 10.0, "the panel's model-health warning to match the service's")
    page.locator("#pv-w2").fill("0.05, 1")
    page.locator("#pv-heading").fill("30")
    page.locator("#pv-span").fill("30")
    page.locator("#pv-run").click()
    expect(page.locator("#pv-status")).to_contain_text("2 candidates over 30 s", timeout=30_000)
    rows = page.locator("#pv-body tr")
    expect(rows).to_have_count(3)
    expect(rows.first).to_have_class("current")
    expect(rows.first).to_contain_text("now w1 1 w2")
    expect(rows.nth(1)).to_contain_text("w1 1 w2 0.05")
    expect(rows.nth(2)).to_contain_text("w1 1 w2 1")
    assert rows.nth(2).locator("td").nth(1).inner_text() == "30°"
    assert rows.first.locator("button.pv-apply").count() == 0, "the setting in force has nothing to apply"
    plots = page.locator("#pv-plots")
    expect(plots).to_have_attribute("data-rows", "3")
    assert plots.locator("canvas").count() == 3
    assert page.locator("#pv-heading-plot").get_attribute("data-series") == "4"   # 3 settings + the reference
    assert int(plots.get_attribute("data-current") or -1) >= 0, "the current setting is marked on the curve"
    # more move suppression: less energy (the energy column), as the curve shows
    energy = [float(rows.nth(i).locator("td").nth(6).inner_text().split()[0]) for i in (1, 2)]
    assert energy[0] > energy[1] > 0.0
    # nothing was sent by the preview
    assert _telemetry(service)["w2"] not in (0.05, 1.0)
    rows.nth(2).locator("button.pv-apply").click()
    expect(page.locator("#weights-status")).to_contain_text("acknowledged (preview row)", timeout=5_000)
    heading_status = page.locator("#heading-status")
    expect(heading_status).to_contain_text("acknowledged (preview row): heading 30°", timeout=5_000)

    def applied() -> bool:   # the weights and then the heading, each at the vehicle's next step
        t = _telemetry(service)
        return t["w2"] == 1.0 and abs(math.degrees(t["ref_yaw_rad"]) - 30.0) < 1e-6

    wait_for(applied, 5.0, "the applied weights and heading in telemetry")
    # the change history keeps the ended setting's measured figures
    weights_row = page.locator("#history-body tr", has_text="weights").first
    expect(weights_row).to_contain_text("w2", timeout=5_000)
    expect(weights_row).to_contain_text("(ended setting: ")
    expect(weights_row).to_contain_text("RMS error")
    assert not errors, errors


def test_the_six_dof_traces_are_drawn_beside_the_identified_model(page: Page, service: dict[str, Any]) -> None:
    _open(page, service)
    page.locator("#pv-w2").fill("0.3")
    page.locator("#pv-span").fill("10")
    page.locator("#pv-sixdof").check()
    page.locator("#pv-run").click()
    expect(page.locator("#pv-status")).to_contain_text("1 candidates over 10 s", timeout=30_000)
    plot = page.locator("#pv-heading-plot")
    expect(plot).to_contain_text("dotted: six-DOF")
    assert plot.get_attribute("data-series") == "5"   # 2 settings, their 2 six-DOF traces, the reference
    expect(page.locator("#pv-six-head")).to_be_visible()
    assert "mJ" in page.locator("#pv-body tr").nth(1).locator("td").nth(8).inner_text()


def test_a_refused_preview_shows_the_field(page: Page, service: dict[str, Any]) -> None:
    _open(page, service)
    page.locator("#pv-w2").fill("-1")
    page.locator("#pv-run").click()
    expect(page.locator("#pv-status")).to_contain_text("refused (422)", timeout=10_000)
    expect(page.locator("#pv-status")).to_contain_text("w2")


def test_the_health_line_warns_when_the_model_is_no_better_than_persistence(page: Page,
                                                                            service: dict[str, Any]) -> None:
    _open(page, service)
    out = page.evaluate("""async () => {
        const { describeHealth } = await import("/preview.js");
        const h = { samples: 600, horizon: 5, pred_p_rms_rad: 0.02, pred_p_persist_rms_rad: 0.01,
                    free_run_rms_rad: 0.05, free_run_persist_rms_rad: 0.04, no_better_than_persistence: true,
                    warning: "no better than persistence" };
        return [describeHealth(h), describeHealth({ ...h, no_better_than_persistence: false, warning: null })];
    }""")
    assert out[0].startswith("⚠ no better than persistence — model health over 60 s: 5 steps ahead 1.15°")
    assert "(persistence 0.573°)" in out[0] and "free run 2.86° (persistence 2.29°)" in out[0]
    assert not out[1].startswith("⚠")
