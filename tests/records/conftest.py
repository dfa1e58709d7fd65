"""Fixtures of the records tests."""
from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh
from support import free_port

from server.bus import ZenohOptions, open_session


@pytest.fixture
def buses() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A session listening on a free loopback port (the recorder's, the replay's) and one connected to it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as first, \
            open_session(ZenohOptions(connect=(endpoint,))) as second:
        yield first, second
