"""Helpers shared by the tests that run real sessions, servers and processes (on ``pythonpath`` via pytest)."""
from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from typing import Any


def free_port() -> int:
    """A TCP port that is free on loopback right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(
    cond: Callable[[], Any], timeout_s: float = 10.0, what: str = "condition", poll_s: float = 0.01
) -> Any:
    """Poll ``cond`` until it returns something truthy and return that; ``AssertionError`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := cond():
            return value
        time.sleep(poll_s)
    if value := cond():  # one last look: the deadline may have passed while the condition came true
        return value
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def wait_matched(session: Any, *keys: str, timeout_s: float = 10.0) -> None:
    """Wait until ``session`` knows a subscriber on each of ``keys`` (a put from it would be delivered).

    Zenoh routes a put by the subscriber declarations the putting session has heard of; a put made before a
    declaration arrived is not delivered. A probe publisher's matching status says when it has arrived, instead
    of a fixed sleep that cannot tell slow from never.
    """
    for key in keys:
        probe = session.declare_publisher(key)
        try:
            wait_for(lambda p=probe: p.matching_status.matching, timeout_s, f"a subscriber on {key}")
        finally:
            probe.undeclare()


class ServiceThread:
    """uvicorn serving ``app`` on loopback ``port`` with the service's own uvicorn options, on its own loop in a
    thread; a context manager that waits until it listens and stops it on exit."""

    def __init__(self, app: Any, port: int | None = None) -> None:
        import asyncio

        import uvicorn

        from server.service.app import UVICORN_OPTIONS

        self.port = port if port is not None else free_port()
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",
                                                    lifespan="on", **UVICORN_OPTIONS))
        self.thread = threading.Thread(target=lambda: asyncio.run(self.server.serve()), daemon=True)
        self.url = f"http://127.0.0.1:{self.port}"

    def __enter__(self) -> ServiceThread:
        self.thread.start()
        wait_for(lambda: self.server.started, 15.0, "uvicorn to start")
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(10)


class HoldableClock:
    """Real time, until the test holds it: then the vehicle's scheduler waits (alive, but silent)."""

    def __init__(self) -> None:
        self.held = threading.Event()

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        while not stop.is_set() and (self.held.is_set() or time.monotonic() < t):
            stop.wait(min(0.05, max(t - time.monotonic(), 0.001)))
