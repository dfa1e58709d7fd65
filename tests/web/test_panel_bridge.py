"""The panel with a hardware-bridge glider: its serial link's counters in the header (headless Chromium).

A real bridge vehicle (``server.vehicle.runtime.start_vehicle`` on a ``SerialPlant``) steers the simulated
board (``server.vehicle.board.Board``) through a null-modem pair of real ptys, and the service shows it.
"""
from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest
from conftest import TOKEN
from nullmodem import NullModem
from playwright.sync_api import Page, expect
from support import ServiceThread, free_port, wait_for

from server.bus import ZenohOptions, open_session
from server.service.app import create_app
from server.service.settings import Settings

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]

GLIDER = "hw-1"


@pytest.fixture(scope="module")
def bridge_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    from server.vehicle.board import Board
    from server.vehicle.runtime import start_vehicle
    from server.vehicle.serial_plant import SerialPlant

    modem = NullModem(Path(tmp_path_factory.mktemp("pty")))
    board = Board(modem.board_path, seed=4).start()
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        fleet = start_vehicle(vehicle_bus, GLIDER, SerialPlant(modem.host_path), pilot="paper")
        app = create_app(Settings(token=TOKEN), service_bus)  # type: ignore[arg-type]
        try:
            with ServiceThread(app, port) as svc:
                url = svc.url
                with httpx.Client(base_url=url, timeout=10.0) as http:
                    wait_for(lambda: any(g["glider"] == GLIDER for g in http.get("/api/gliders").json()), 20.0,
                             "the bridge glider on the bus")
                    yield {"url": url, "modem": modem}
        finally:
            fleet.stop()
            board.stop()
            modem.close()


def test_the_link_badge_shows_the_bridges_counters_and_flags_garbage(page: Page,
                                                                      bridge_service: dict[str, Any]) -> None:
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(bridge_service["url"] + f"/#token={TOKEN}")
    expect(page.locator("#glider-name")).to_have_text(GLIDER, timeout=10_000)
    expect(page.locator("#b-source")).to_have_text("source bridge", timeout=10_000)
    badge = page.locator("#b-link")
    expect(badge).to_be_visible()
    expect(badge).to_have_text(re.compile(r"^link rtt \d+ ms · age \d+ ms · bad 0 · garbage 0 · timeouts 0 · "
                                          r"reconnects 0$"))
    expect(badge).not_to_have_class(re.compile(r"warn"))
    bridge_service["modem"].inject("host", b"line noise\r\n$PGLDATT,1,2,3,4,5*00\r\n")  # garbage, a bad checksum
    expect(badge).to_contain_text("bad 1 · garbage 1", timeout=10_000)
    expect(badge).to_have_class(re.compile(r"warn"))
    assert not errors, errors
