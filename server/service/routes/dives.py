"""``GET /api/dives*``: the recorded dives (the data folder's catalog) and their files; ``GET /api/rerun``.

Reads are open, like every read of the service. Status codes a client can get:

* 200 with JSON (``/api/dives``, ``/api/dives/{dive}``, ``/api/rerun``) or a file (``telemetry.csv`` streamed,
  optionally a ``from_s``..``to_s`` window of ``t_s``; ``events.jsonl`` streamed; ``recording.rrd``);
* 404 for a dive the catalog does not know, or a file the dive does not have (yet);
* 422 for a dive name that is not a dive id (``[A-Za-z0-9][A-Za-z0-9_.-]{0,127}``: a name that tries to leave
  the data folder never matches), or ``from_s > to_s``. Names with ``/`` (also encoded as ``%2F``) match no
  route at all: 404. ``/series`` also answers 422 for ``buckets`` outside 1..4000 or an unknown signal, and
  ``/at`` for a missing or non-finite ``t_s`` (``loc`` names the field).

The dive view's reads (``server.records.dive_series``): ``/series`` (min/max per time bucket of the signals,
for a decimated draw), ``/at`` (every signal's value in the row at or before a time, and the configuration in
force then) and ``/marks`` (the changes and events on the time axis). A corrupt line of the CSV stops what they
read there; their answers say where (``error``).

A ``meta.json`` that cannot be read is reported in ``meta_error``, not as an error of the request.
"""
from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Query, Response
from fastapi.responses import FileResponse, StreamingResponse

from server.records.archive import DiveArchive, UnknownDive
from server.records.dive_files import (
    DIVE_ID_RE,
    EVENTS_JSONL,
    RECORDING_RRD,
    TELEMETRY_CSV,
    DiveFileError,
    iter_events,
    read_meta,
)
from server.records.dive_series import MAX_BUCKETS, DiveSeries, SeriesCache, config_at, dive_marks
from server.service.history import ChangeHistory

TimeS = Annotated[float | None, Query(allow_inf_nan=False, description="vehicle time t_s, s")]
DiveName = Annotated[str, Path(pattern=DIVE_ID_RE.pattern, description="a dive id, as listed by /api/dives")]
log = logging.getLogger(__name__)
Buckets = Annotated[int, Query(ge=1, le=MAX_BUCKETS, description="time buckets (the plot's pixel columns)")]
Signals = Annotated[str | None, Query(max_length=4000, description="comma-separated telemetry.csv columns")]
_404: dict[int | str, dict[str, Any]] = {404: {"description": "unknown dive, or the dive has no such file"}}


RERUN_OFF: dict[str, Any] = {"mode": "off", "grpc_url": None, "viewer_url": None, "running": False, "error": None}

# ``/api/rerun`` of a service without a recorder (the app includes it after the recorder's own routers, so that a
# recorder's answer wins): the panel asks it on every load.
fallback_router = APIRouter(tags=["dives"])


@fallback_router.get("/api/rerun", summary="Rerun live: off (this service records nothing)")
def rerun_off() -> dict[str, Any]:
    return RERUN_OFF


def _field_error(field: str, msg: str) -> HTTPException:
    return HTTPException(422, [{"loc": ["query", field], "msg": msg, "type": "value_error"}])


def _json(body: dict[str, Any]) -> Response:
    """Large answers encoded once with ``json`` (FastAPI's encoder walks every float of a list: 10x slower)."""
    return Response(json.dumps(body, allow_nan=False, separators=(",", ":")), media_type="application/json")


class _DiveReads:
    """What the dive view reads of one data folder: the series cache and the marks, by file version."""

    def __init__(self, archive: DiveArchive) -> None:
        self.archive = archive
        self.cache = SeriesCache()
        self._warming = threading.Lock()
        self._marks: dict[str, tuple[tuple[int, int, int], list[dict[str, Any]]]] = {}

    def series(self, dive: str) -> DiveSeries:
        try:
            return self.cache.get(self.archive.file(dive, TELEMETRY_CSV))
        except (UnknownDive, FileNotFoundError):
            raise HTTPException(404, f"dive {dive!r} has no {TELEMETRY_CSV}") from None
        except ValueError as exc:
            raise HTTPException(422, f"dive {dive!r}: {exc}") from None

    def warm(self, dive: str) -> None:
        """Read ``dive`` into the cache in a background thread (one at a time): the dive a list's reader is
        likely to open next (the newest) is then in memory when they do (a 6-hour CSV parses in 0.4-2 s, a
        closed dive's series.arrow reads in about 50 ms)."""
        if not self._warming.acquire(blocking=False):
            return

        def run() -> None:
            try:
                self.cache.get(self.archive.file(dive, TELEMETRY_CSV))
            except (UnknownDive, OSError, ValueError) as exc:
                log.debug("warming %s: %s", dive, exc)
            finally:
                self._warming.release()

        threading.Thread(target=run, name="dive-series-warm", daemon=True).start()

    def marks(self, dive: str, series: DiveSeries) -> list[dict[str, Any]]:
        path = self.archive.folder(dive) / EVENTS_JSONL
        st = path.stat() if path.is_file() else None
        version = (st.st_size, st.st_mtime_ns, series.rows) if st else (0, 0, series.rows)
        cached = self._marks.get(dive)
        if cached is None or cached[0] != version:
            cached = (version, dive_marks(iter_events(path), series))
            if len(self._marks) > 64:
                self._marks.clear()
            self._marks[dive] = cached
        return cached[1]

    def start_config(self, dive: str) -> dict[str, Any] | None:
        try:
            config = read_meta(self.archive.folder(dive)).get("config")
        except DiveFileError:
            return None
        return config if isinstance(config, dict) else None


def router_for(archive: DiveArchive, history: ChangeHistory,
               rerun_info: Callable[[], dict[str, Any]] | None = None) -> APIRouter:
    """The router over one data folder's ``archive``; ``history`` gives each dive's changes; ``rerun_info``
    what ``/api/rerun`` answers (the live viewer's links, for the panel)."""
    router = APIRouter(tags=["dives"])
    reads = _DiveReads(archive)
    router.dive_reads = reads  # type: ignore[attr-defined]  # the series cache, for tests and benches

    @router.get("/api/dives", summary="recorded dives, newest first")
    def list_dives(glider: Annotated[str | None, Query(max_length=32)] = None,
                   state: Annotated[str | None, Query(pattern="^(recording|ended|interrupted)$")] = None,
                   limit: Annotated[int, Query(ge=1, le=10_000)] = 1000) -> list[dict[str, Any]]:
        rows = archive.dives(glider=glider, state=state, limit=limit)
        if rows:
            reads.warm(rows[0]["dive"])
        return rows

    @router.get("/api/dives/{dive}", responses=_404,
                summary="one dive: its catalog row, meta.json, its changes and a summary of its events")
    def get_dive(dive: DiveName) -> dict[str, Any]:
        try:
            detail = archive.detail(dive)
        except UnknownDive:
            raise HTTPException(404, f"unknown dive {dive!r}") from None
        detail["changes"] = [r.model_dump() for r in history.records(dive=dive)]
        return detail

    @router.get(f"/api/dives/{{dive}}/{TELEMETRY_CSV}", responses=_404, response_class=StreamingResponse,
                summary="the dive's telemetry.csv, or the rows with from_s <= t_s <= to_s")
    def get_telemetry(dive: DiveName, from_s: TimeS = None, to_s: TimeS = None) -> StreamingResponse:
        if from_s is not None and to_s is not None and from_s > to_s:
            raise HTTPException(422, [{"loc": ["query", "from_s"], "msg": "from_s must not exceed to_s",
                                       "type": "value_error"}])
        try:
            chunks = archive.telemetry_window(dive, from_s, to_s)
        except UnknownDive:
            raise HTTPException(404, f"dive {dive!r} has no {TELEMETRY_CSV}") from None
        return StreamingResponse(chunks, media_type="text/csv; charset=utf-8",
                                 headers={"Content-Disposition": f'attachment; filename="{dive}.csv"'})

    @router.get(f"/api/dives/{{dive}}/{EVENTS_JSONL}", responses=_404, response_class=StreamingResponse,
                summary="every event, ack and change of the dive, one JSON object a line")
    def get_events(dive: DiveName) -> StreamingResponse:
        try:
            lines = archive.events_lines(dive)
        except UnknownDive:
            raise HTTPException(404, f"dive {dive!r} has no {EVENTS_JSONL}") from None
        return StreamingResponse(lines, media_type="application/x-ndjson")

    @router.get(f"/api/dives/{{dive}}/{RECORDING_RRD}", responses=_404, response_class=FileResponse,
                summary="the dive's Rerun recording (open it in the Rerun viewer)")
    def get_rrd(dive: DiveName) -> FileResponse:
        try:
            path = archive.file(dive, RECORDING_RRD)
        except UnknownDive:
            raise HTTPException(404, f"dive {dive!r} has no {RECORDING_RRD}") from None
        return FileResponse(path, media_type="application/octet-stream", filename=f"{dive}.rrd")

    @router.get("/api/dives/{dive}/series", responses=_404,
                summary="min/max per time bucket of the dive's signals (a decimated draw), or its rows")
    def get_series(dive: DiveName, from_s: TimeS = None, to_s: TimeS = None, buckets: Buckets = 1000,
                   signals: Signals = None) -> Response:
        series = reads.series(dive)
        span = series.span()
        lo = from_s if from_s is not None else (span["t0_s"] or 0.0)
        hi = to_s if to_s is not None else (span["t1_s"] or 0.0)
        if lo > hi:
            raise _field_error("from_s", "from_s must not exceed to_s")
        known = series.signals()
        if signals is None:
            names = known
        else:
            names = [n.strip() for n in signals.split(",") if n.strip()]
            unknown = [n for n in names if n not in series.values]
            if unknown:
                raise _field_error("signals", f"unknown signals {unknown[:5]}; this dive has {known}")
        body = series.decimate(lo, hi, buckets, names)
        return _json({"dive": dive, "span": span, "available": known, "error": series.error, **body})

    @router.get("/api/dives/{dive}/at", responses=_404,
                summary="every signal's value at or before t_s, and the configuration in force then")
    def get_at(dive: DiveName, t_s: Annotated[float, Query(allow_inf_nan=False, description="vehicle time, s")],
               ) -> dict[str, Any]:
        series = reads.series(dive)
        row = series.values_at(t_s)
        marks = reads.marks(dive, series)
        return {"dive": dive, "t_s": t_s, "values": row, "span": series.span(), "error": series.error,
                "config": config_at(reads.start_config(dive), marks, t_s, row)}

    @router.get("/api/dives/{dive}/marks", responses=_404,
                summary="the dive's changes (old -> new) and events at their t_s, for the time axis")
    def get_marks(dive: DiveName) -> dict[str, Any]:
        series = reads.series(dive)
        return {"dive": dive, "span": series.span(), "marks": reads.marks(dive, series)}

    @router.get("/api/rerun", summary="Rerun live: mode, gRPC URL and web viewer link (null when off)")
    def get_rerun() -> dict[str, Any]:
        return rerun_info() if rerun_info is not None else RERUN_OFF
    return router
