"""Reading the recorded dives back: the catalog's rows, each dive's ``meta.json``, events and file downloads.

:class:`DiveArchive` is what the service's ``/api/dives*`` routes read (``server.service.routes.dives``). It
never writes. A dive's files are found only through :func:`server.records.dive_files.dive_dir` and only for a
dive the catalog knows, so a name from a URL can never reach outside the data folder. A corrupt file is
reported in the answer (``meta_error``, a warning in the log), never fatal: the other files of the dive and the
other dives stay readable.
"""
from __future__ import annotations

import collections
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from server.records.catalog import Catalog
from server.records.dive_files import (
    EVENTS_JSONL,
    FILES,
    TELEMETRY_CSV,
    DiveFileError,
    dive_dir,
    is_dive_id,
    iter_events,
    read_meta,
)
from server.records.telemetry_csv import complete_lines, iter_csv_window

log = logging.getLogger(__name__)


class UnknownDive(LookupError):
    """No such dive in the catalog (or no such file of it)."""


class DiveArchive:
    """Read-only access to the dives of one data folder.

    Parameters
    ----------
    data_dir
        The data folder (``dives/`` under it).
    catalog
        Its catalog.
    """

    def __init__(self, data_dir: Path, catalog: Catalog) -> None:
        self.data_dir = Path(data_dir)
        self.catalog = catalog

    def dives(self, glider: str | None = None, state: str | None = None, limit: int | None = None,
              ) -> list[dict[str, Any]]:
        """Catalog rows, newest first."""
        return self.catalog.dives(glider=glider, state=state, limit=limit)

    def folder(self, dive: str) -> Path:
        """The folder of a known dive; :class:`UnknownDive` otherwise (invalid names included)."""
        if not is_dive_id(dive) or self.catalog.dive(dive) is None:
            raise UnknownDive(dive)
        return dive_dir(self.data_dir, dive)

    def file(self, dive: str, name: str) -> Path:
        """One of the dive's files (:data:`~server.records.dive_files.FILES`); :class:`UnknownDive` if absent."""
        if name not in FILES:
            raise UnknownDive(f"{dive}/{name}")
        path = self.folder(dive) / name
        if not path.is_file():
            raise UnknownDive(f"{dive}/{name}")
        return path

    def detail(self, dive: str, last_events: int = 20) -> dict[str, Any]:
        """The catalog row, ``meta.json`` (or why it could not be read), and a summary of the events."""
        row = self.catalog.dive(dive) if is_dive_id(dive) else None
        if row is None:
            raise UnknownDive(dive)
        folder = dive_dir(self.data_dir, dive)
        meta: dict[str, Any] | None = None
        meta_error = None
        try:
            meta = read_meta(folder)
        except DiveFileError as exc:
            meta_error = str(exc)
            log.warning("dive %s: %s", dive, exc)
        by_type: collections.Counter[str] = collections.Counter()
        last: collections.deque[dict[str, Any]] = collections.deque(maxlen=last_events)
        for ev in iter_events(folder / EVENTS_JSONL):
            by_type[str(ev.get("type"))] += 1
            last.append(ev)
        files = {name: (folder / name).stat().st_size for name in FILES if (folder / name).is_file()}
        return {"dive": row, "meta": meta, "meta_error": meta_error, "files": files,
                "events": {"count": sum(by_type.values()), "by_type": dict(by_type), "last": list(last)}}

    def telemetry_window(self, dive: str, from_s: float | None = None, to_s: float | None = None,
                         ) -> Iterator[str]:
        """The dive's CSV (header and rows with ``from_s <= t_s <= to_s``) as chunks of text."""
        return iter_csv_window(self.file(dive, TELEMETRY_CSV), from_s, to_s)

    def events_lines(self, dive: str) -> Iterator[str]:
        """The complete lines of the dive's ``events.jsonl``."""
        path = self.file(dive, EVENTS_JSONL)

        def lines() -> Iterator[str]:
            with path.open(encoding="utf-8") as f:
                yield from complete_lines(f, str(path))

        return lines()
