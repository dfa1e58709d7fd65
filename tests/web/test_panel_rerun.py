"""The panel's header links to the Rerun web viewer the recorder serves, and embeds it on request (Chromium)."""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Page, expect
from support import ServiceThread, free_port

from server.bus import ZenohOptions, open_session
from server.records.archive import DiveArchive
from server.records.catalog import Catalog
from server.records.rerun_live import RerunLive, RerunOptions
from server.service.app import create_app
from server.service.history import ChangeHistory
from server.service.routes.dives import router_for
from server.service.settings import Settings

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]


@pytest.fixture(scope="module")
def rerun_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """The service with a data folder and Rerun served (the real rerun binary) on free loopback ports."""
    data: Path = tmp_path_factory.mktemp("data")
    live = RerunLive(RerunOptions(mode="serve", grpc_port=free_port(), web_port=free_port())).start()
    assert live.running, live.error
    port = free_port()
    with open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as bus:
        catalog = Catalog(data / "catalog.sqlite")
        history = ChangeHistory(catalog)
        app = create_app(Settings(token="panel-rerun-token-0123"), bus, history,  # type: ignore[arg-type]
                         routers=[router_for(DiveArchive(data, catalog), history, live.info)])
        try:
            with ServiceThread(app, port) as svc:
                yield {"url": svc.url, "live": live}
        finally:
            live.close()


def test_the_header_links_to_the_served_viewer_and_embeds_it(page: Page, rerun_service: dict[str, Any]) -> None:
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(rerun_service["url"] + "/")
    viewer = rerun_service["live"].viewer_url
    link = page.locator("#rerun-link")
    expect(link).to_be_visible(timeout=10_000)
    assert link.get_attribute("href") == viewer
    assert link.get_attribute("target") == "_blank"
    expect(page.locator("#rerun-embed")).to_be_hidden()
    assert not errors, errors  # before the viewer loads: its own page is not ours to police

    with page.expect_response(lambda r: r.url == viewer, timeout=20_000) as answer:
        page.locator("#rerun-embed-toggle").click()
    assert answer.value.status == 200
    expect(page.locator("#rerun-embed")).to_be_visible()
    expect(page.locator("#rerun-embed-toggle")).to_have_text("hide Rerun")
    assert page.locator("#rerun-frame").get_attribute("src") == viewer
    page.locator("#rerun-embed-toggle").click()
    expect(page.locator("#rerun-embed")).to_be_hidden()


def test_without_a_recorder_the_header_has_no_viewer_link(page: Page, service: dict[str, Any]) -> None:
    page.goto(service["url"] + "/")
    expect(page.locator("#glider-name")).to_have_text(service["glider"], timeout=10_000)
    assert service["http"].get("/api/rerun").json()["mode"] == "off"
    expect(page.locator("#rerun-link")).to_be_hidden()
    expect(page.locator("#rerun-embed-toggle")).to_be_hidden()


def test_without_a_recorder_the_dives_tab_says_why_it_is_empty(page: Page, service: dict[str, Any]) -> None:
    page.goto(service["url"] + "/#dives")
    expect(page.locator("#dive-list-status")).to_have_text(
        "This service records no dives (it runs without a data folder: --no-record).", timeout=10_000)
    expect(page.locator("#live-view")).to_be_hidden()
    page.locator("#nav-live").click()
    expect(page.locator("#glider-name")).to_have_text(service["glider"], timeout=10_000)
    expect(page.locator("#dive-view")).to_be_hidden()
