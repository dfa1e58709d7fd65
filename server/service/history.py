"""The change history: every accepted change, append-only (what, old -> new, when, from which client).

The operator service appends one ``ChangeRecord`` per command the vehicle accepted; the API lists them and the
dive recorder can keep them (``ChangeHistory.add_listener`` hands each new record over as it is appended, and
``records(since_seq=...)`` reads everything after a known point). Records are never edited or removed.
"""
from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from server.schema import Change, CommandType


class ChangeRecord(BaseModel):
    """One accepted change of one glider's configuration."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seq: int = Field(description="position in the history, 1, 2, ... (never reused)")
    wall_time: float = Field(description="UNIX time the vehicle's ack reached the service, s")
    glider: str
    cmd_id: str
    type: CommandType
    request: dict[str, Any] = Field(description="the command as sent to the vehicle (SI units)")
    changes: dict[str, Change] = Field(description="field -> {old, new}, as the vehicle's ack reported it")
    client: str = Field(description="who asked: the HTTP client's address and its X-Client label, if any")
    ack_ms: float = Field(description="REST request to the vehicle's ack, ms")


Listener = Callable[[ChangeRecord], None]


class ChangeHistory:
    """Append-only, thread-safe list of ``ChangeRecord``; ``seq`` numbers them from 1."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._records: list[ChangeRecord] = []
        self._listeners: list[Listener] = []

    def append(self, **fields: Any) -> ChangeRecord:
        """Add a record (all ``ChangeRecord`` fields but ``seq``) and return it; listeners see it at once."""
        with self._lock:
            record = ChangeRecord(seq=len(self._records) + 1, **fields)
            self._records.append(record)
            listeners = list(self._listeners)
        for listener in listeners:
            listener(record)
        return record

    def records(
        self, glider: str | None = None, since_seq: int = 0, limit: int | None = None
    ) -> list[ChangeRecord]:
        """Records with ``seq > since_seq`` (of one glider if given), oldest first, at most the last ``limit``."""
        with self._lock:
            out = [r for r in self._records[since_seq:] if glider is None or r.glider == glider]
        return out[-limit:] if limit is not None else out

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener(record)`` for every record appended from now on (on the appending thread)."""
        with self._lock:
            self._listeners.append(listener)

    def remove_listener(self, listener: Listener) -> None:
        with self._lock:
            self._listeners.remove(listener)

    def __len__(self) -> int:
        with self._lock:
            return len(self._records)
