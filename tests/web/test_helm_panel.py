"""The helm in two browsers at once (two Chromium contexts, two users): one takes the helm, the other takes it
over, and the first sees it at once."""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, expect
from support import ServiceThread, free_port

from server.bus import ZenohOptions, open_session
from server.service.app import create_app
from server.service.auth import add_user
from server.service.settings import Settings

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]
GLIDER = "hp-1"


@pytest.fixture(scope="module")
def helm_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    from server.vehicle.runtime import start_fleet

    auth: Path = tmp_path_factory.mktemp("auth") / "users.json"
    tokens = {name: add_user(auth, name, "operator") for name in ("alice", "bob")}
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        fleet = start_fleet(vehicle_bus, [GLIDER], speed=1.0)
        try:
            with ServiceThread(create_app(Settings(auth_file=auth), service_bus), port) as svc:
                yield {"url": svc.url, "tokens": tokens}
        finally:
            fleet.stop()


def test_a_takeover_is_shown_at_once_to_the_operator_who_lost_the_helm(browser: Browser,
                                                                        helm_service: dict[str, Any]) -> None:
    pages = {}
    for name in ("alice", "bob"):
        page = browser.new_context(viewport={"width": 1400, "height": 1000}).new_page()
        page.goto(f"{helm_service['url']}/#token={helm_service['tokens'][name]}")
        expect(page.locator("#glider-name")).to_have_text(GLIDER, timeout=15_000)
        expect(page.locator("#me")).to_have_text(f"{name} · operator")
        expect(page.locator("#helm-holder")).to_have_text("helm: free", timeout=10_000)
        pages[name] = page
    alice, bob = pages["alice"], pages["bob"]

    alice.locator("#helm-take").click()
    expect(alice.locator("#helm-holder")).to_have_text("helm: alice (you)")
    expect(alice.locator("#helm-release")).to_be_visible()
    expect(bob.locator("#helm-holder")).to_have_text("helm: alice", timeout=5_000)
    expect(bob.locator("#helm-take")).to_have_text("take over")

    bob.locator("#w2").fill("0.3")  # bob is not at the helm: his command is refused, naming the holder
    bob.locator("#w2").press("Enter")
    expect(bob.locator("#weights-status")).to_contain_text("held by 'alice'", timeout=5_000)

    bob.locator("#helm-take").click()
    expect(bob.locator("#helm-holder")).to_have_text("helm: bob (you)")
    banner = alice.locator("#helm-banner")
    expect(banner).to_be_visible(timeout=5_000)
    expect(banner).to_contain_text(f"bob took the helm of {GLIDER} from you")
    expect(alice.locator("#helm-holder")).to_have_text("helm: bob")

    bob.locator("#helm-release").click()
    expect(alice.locator("#helm-holder")).to_have_text("helm: free", timeout=5_000)
    for page in pages.values():
        page.context.close()
