"""The change history: every accepted change, append-only (what, old -> new, when, from which client).

The operator service appends one ``ChangeRecord`` per command the vehicle accepted; the API lists them and the
dive recorder keeps them in the dive's ``events.jsonl`` (``ChangeHistory.add_listener`` hands each new record
over as it is appended, and ``records(since_seq=...)`` reads everything after a known point). Records are never
edited or removed. They are stored in the data folder's SQLite catalog (:class:`server.records.catalog.Catalog`,
table ``changes``), committed before :meth:`ChangeHistory.append` returns, so the history survives a restart;
without a catalog the history lives in an in-memory one (as long as the process).
"""
from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from server.records.catalog import Catalog
from server.schema import Change, CommandType, SettingCost


class ChangeRecord(BaseModel):
    """One accepted change of one glider's configuration."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seq: int = Field(description="position in the history, 1, 2, ... (never reused)")
    wall_time: float = Field(description="UNIX time the vehicle's ack reached the service, s")
    glider: str
    dive: str | None = Field(None, description="the glider's dive when the change was made (null between dives)")
    cmd_id: str
    type: CommandType
    request: dict[str, Any] = Field(description="the command as sent to the vehicle (SI units)")
    changes: dict[str, Change] = Field(description="field -> {old, new}, as the vehicle's ack reported it")
    client: str = Field(description="who asked: the HTTP client's address and its X-Client label, if any")
    ack_ms: float = Field(description="REST request to the vehicle's ack, ms")
    setting_cost: SettingCost | None = Field(
        None, description="a weights change: the final measured cost of the setting it ended (the vehicle's "
        "figures in the latest telemetry when the ack came)")


Listener = Callable[[ChangeRecord], None]


class ChangeHistory:
    """Append-only, thread-safe history of ``ChangeRecord`` in a catalog; ``seq`` numbers them from 1.

    Parameters
    ----------
    catalog
        Where the records live (the data folder's ``catalog.sqlite``); an in-memory catalog if ``None``.
    """

    def __init__(self, catalog: Catalog | None = None) -> None:
        self._lock = threading.Lock()
        self.catalog = catalog if catalog is not None else Catalog(":memory:")
        self._listeners: list[Listener] = []

    def append(self, **fields: Any) -> ChangeRecord:
        """Add a record (all ``ChangeRecord`` fields but ``seq``) and return it; listeners see it at once.

        The record is committed to the catalog before listeners run and before this returns.
        """
        draft = ChangeRecord(seq=0, **fields)  # validate before anything is stored
        with self._lock:
            seq = self.catalog.add_change(**draft.model_dump(exclude={"seq"}, mode="json"))  # setting_cost too
            listeners = list(self._listeners)
        record = draft.model_copy(update={"seq": seq})
        for listener in listeners:
            listener(record)
        return record

    def records(
        self, glider: str | None = None, since_seq: int = 0, limit: int | None = None, dive: str | None = None,
    ) -> list[ChangeRecord]:
        """Records with ``seq > since_seq`` (of one glider / dive if given), oldest first, at most the last
        ``limit``."""
        rows = self.catalog.changes(glider=glider, dive=dive, since_seq=since_seq, limit=limit)
        return [ChangeRecord.model_validate(r) for r in rows]

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener(record)`` for every record appended from now on (on the appending thread)."""
        with self._lock:
            self._listeners.append(listener)

    def remove_listener(self, listener: Listener) -> None:
        with self._lock:
            self._listeners.remove(listener)

    def __len__(self) -> int:
        return self.catalog.count_changes()
