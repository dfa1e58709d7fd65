"""Helpers shared by the tests that run real sessions, servers and processes (on ``pythonpath`` via pytest)."""
from __future__ import annotations

import socket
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
