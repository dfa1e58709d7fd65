"""Browser tests of the control panel: headless Debian Chromium (pytest-playwright) against a real service.

The service runs under uvicorn on a free loopback port, on a Zenoh session that a real simulated vehicle
(``server.vehicle.runtime.start_fleet``) joins over loopback TCP. Without ``/usr/bin/chromium`` the browser tests
fail when ``CI`` is set and are skipped otherwise.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest
from support import ServiceThread, free_port, wait_for

from server.bus import ZenohOptions, open_session
from server.service.app import create_app
from server.service.settings import Settings

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TOKEN = "panel-test-token-42"
GLIDER = "wa"


@pytest.fixture(scope="session", autouse=True)
def _chromium_present() -> None:
    if not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing (apt-get install chromium)")
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium); set CI to make this a failure")


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args: dict[str, Any]) -> dict[str, Any]:
    return {**browser_type_launch_args, "executable_path": str(CHROMIUM), "headless": True, "args": CHROMIUM_ARGS}


@pytest.fixture(scope="session")
def browser_context_args(browser_context_args: dict[str, Any]) -> dict[str, Any]:
    return {**browser_context_args, "viewport": {"width": 1500, "height": 1250}}


@pytest.fixture(scope="module")
def service() -> Iterator[dict[str, Any]]:
    """The service on a free port and one real simulated glider ``wa`` on the bus."""
    from server.vehicle.runtime import start_fleet  # the real vehicle: only the tests and `glider up` import it

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        fleet = start_fleet(vehicle_bus, [GLIDER], scenario="calm", speed=1.0, seed=3)
        app = create_app(Settings(token=TOKEN), service_bus)  # type: ignore[arg-type]
        try:
            with ServiceThread(app, port) as svc:
                url = svc.url
                server = svc.server
                with httpx.Client(base_url=url, timeout=10.0) as http:
                    wait_for(lambda: any(g["glider"] == GLIDER for g in http.get("/api/gliders").json()), 20.0,
                             "the glider on the bus")
                    yield {"url": url, "http": http, "fleet": fleet, "server": server, "glider": GLIDER,
                           "token": TOKEN}
        finally:
            fleet.stop()
