"""The helm: one operator in command of a glider at a time (docs/operations.md, The helm).

An operator takes a glider's helm explicitly (``POST /api/gliders/{id}/helm``) and releases it (``DELETE``). While
someone holds it, commands from anyone else are refused (409, naming the holder); while nobody does, any operator
may command, as before. Another operator may take over (``{"takeover": true}``): that is an event every panel sees
at once, the one who lost the helm first of all. The helm is released when its holder's session expires: no
request from them for ``timeout_s`` (the panel refreshes the helm it holds every 30 s).

Loop thread only; ``publish`` fans a change out to the stream clients (set by the app once the fleet runs).
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from server.service.auth import User

Action = Literal["take", "takeover", "release", "expired"]


class HelmHeld(Exception):
    """The helm of a glider is held by someone else."""

    def __init__(self, glider: str, holder: str) -> None:
        super().__init__(f"the helm of {glider!r} is held by {holder!r}")
        self.holder = holder


@dataclass
class _Holder:
    user: str
    since_wall: float
    last_seen: float  # time.monotonic() of the holder's latest request, s


class Helm:
    """Who holds each glider's helm."""

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout_s = timeout_s
        self._clock = clock
        self._holders: dict[str, _Holder] = {}
        self.publish: Callable[[str, str], None] = lambda glider, data: None

    def holder(self, glider: str) -> str | None:
        """The user holding ``glider``'s helm, after releasing it if the holder's session expired."""
        h = self._holders.get(glider)
        if h is not None and self._clock() - h.last_seen > self.timeout_s:
            del self._holders[glider]
            self._announce(glider, "expired", None, h.user, by=h.user)
            return None
        return h.user if h is not None else None

    def state(self, glider: str) -> dict[str, Any]:
        user = self.holder(glider)
        h = self._holders.get(glider)
        return {"glider": glider, "holder": user, "since": h.since_wall if h else None,
                "expires_in_s": round(self.timeout_s - (self._clock() - h.last_seen), 1) if h else None}

    def seen(self, user: User) -> None:
        """A request of ``user``: their session is alive, so are the helms they hold."""
        now = self._clock()
        for h in self._holders.values():
            if h.user == user.name:
                h.last_seen = now

    def take(self, glider: str, user: User, *, takeover: bool = False) -> dict[str, Any]:
        """Take the helm (again, if it is ``user``'s: that refreshes it). ``HelmHeld`` if someone else holds it
        and ``takeover`` is not set."""
        current = self.holder(glider)
        if current is not None and current != user.name and not takeover:
            raise HelmHeld(glider, current)
        now = self._clock()
        if current == user.name:
            self._holders[glider].last_seen = now
            return self.state(glider)
        self._holders[glider] = _Holder(user.name, time.time(), now)
        self._announce(glider, "takeover" if current is not None else "take", user.name, current, by=user.name)
        return self.state(glider)

    def release(self, glider: str, user: User) -> dict[str, Any]:
        """Release the helm: its holder may, and an admin may release anyone's. ``HelmHeld`` otherwise."""
        current = self.holder(glider)
        if current is None:
            return self.state(glider)
        if current != user.name and not user.may("admin"):
            raise HelmHeld(glider, current)
        del self._holders[glider]
        self._announce(glider, "release", None, current, by=user.name)
        return self.state(glider)

    def check(self, glider: str, user: User) -> None:
        """Before a command: ``HelmHeld`` if someone other than ``user`` holds the helm."""
        current = self.holder(glider)
        if current is not None and current != user.name:
            raise HelmHeld(glider, current)

    def _announce(self, glider: str, action: Action, holder: str | None, previous: str | None, *, by: str) -> None:
        self.publish(glider, json.dumps({"glider": glider, "action": action, "holder": holder,
                                         "previous": previous, "by": by, "wall_time": time.time()}))
