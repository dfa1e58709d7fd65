"""The panel's alarms in Chromium: a scenario raises one, the operator acknowledges it, and it clears."""
from __future__ import annotations

from typing import Any

import pytest
from playwright.sync_api import Page, expect

from server import schema

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]


def test_an_alarm_is_bannered_acknowledged_and_cleared(page: Page, service: dict[str, Any]) -> None:
    http, glider = service["http"], service["glider"]
    auth = {"Authorization": f"Bearer {service['token']}"}
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{service['url']}/#token={service['token']}")
    expect(page.locator("#conn")).to_have_text("live", timeout=15_000)
    banner = page.locator("#alarm-banner")
    expect(banner).to_be_hidden()

    # The scenario: the mass pinned at its limit, with a short saturation threshold.
    assert http.put(f"/api/gliders/{glider}/alarms", json={"saturated_s": 0.5}, headers=auth).status_code == 200
    assert http.put(f"/api/gliders/{glider}/manual", json={"u_m": schema.U_MAX_M}, headers=auth).status_code == 200
    row = banner.locator('.alarm[data-alarm="input_saturated"]')
    expect(row).to_be_visible(timeout=20_000)
    expect(row).to_contain_text("warning · input_saturated")
    expect(row).to_contain_text("at its limit")
    expect(page.locator(f'#fleet-list li[data-glider="{glider}"] .abadge')).to_contain_text("input_saturated")

    row.get_by_role("button", name="acknowledge").click()
    expect(row).to_contain_text("acknowledged by", timeout=5_000)
    expect(row.get_by_role("button", name="acknowledge")).to_have_count(0)

    assert http.put(f"/api/gliders/{glider}/controller", json={"enabled": True}, headers=auth).status_code == 200
    expect(banner).to_be_hidden(timeout=20_000)
    expect(page.locator(f'#fleet-list li[data-glider="{glider}"] .abadge')).to_have_count(0)
    expect(page.locator("#events")).to_contain_text("alarm input_saturated cleared")
    assert not errors, errors
