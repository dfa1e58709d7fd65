"""``GET /api/dives*``: the recorded dives (the data folder's catalog) and their files; ``GET /api/rerun``.

Reads are open, like every read of the service. Status codes a client can get:

* 200 with JSON (``/api/dives``, ``/api/dives/{dive}``, ``/api/rerun``) or a file (``telemetry.csv`` streamed,
  optionally a ``from_s``..``to_s`` window of ``t_s``; ``events.jsonl`` streamed; ``recording.rrd``);
* 404 for a dive the catalog does not know, or a file the dive does not have (yet);
* 422 for a dive name that is not a dive id (``[A-Za-z0-9][A-Za-z0-9_.-]{0,127}``: a name that tries to leave
  the data folder never matches), or ``from_s > to_s``. Names with ``/`` (also encoded as ``%2F``) match no
  route at all: 404.

A ``meta.json`` that cannot be read is reported in ``meta_error``, not as an error of the request.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Query
from fastapi.responses import FileResponse, StreamingResponse

from server.records.archive import DiveArchive, UnknownDive
from server.records.dive_files import DIVE_ID_RE, EVENTS_JSONL, RECORDING_RRD, TELEMETRY_CSV
from server.service.history import ChangeHistory

TimeS = Annotated[float | None, Query(allow_inf_nan=False, description="vehicle time t_s, s")]
DiveName = Annotated[str, Path(pattern=DIVE_ID_RE.pattern, description="a dive id, as listed by /api/dives")]
_404: dict[int | str, dict[str, Any]] = {404: {"description": "unknown dive, or the dive has no such file"}}


RERUN_OFF: dict[str, Any] = {"mode": "off", "grpc_url": None, "viewer_url": None, "running": False, "error": None}

# ``/api/rerun`` of a service without a recorder (the app includes it after the recorder's own routers, so that a
# recorder's answer wins): the panel asks it on every load.
fallback_router = APIRouter(tags=["dives"])


@fallback_router.get("/api/rerun", summary="Rerun live: off (this service records nothing)")
def rerun_off() -> dict[str, Any]:
    return RERUN_OFF


def router_for(archive: DiveArchive, history: ChangeHistory,
               rerun_info: Callable[[], dict[str, Any]] | None = None) -> APIRouter:
    """The router over one data folder's ``archive``; ``history`` gives each dive's changes; ``rerun_info``
    what ``/api/rerun`` answers (the live viewer's links, for the panel)."""
    router = APIRouter(tags=["dives"])

    @router.get("/api/dives", summary="recorded dives, newest first")
    def list_dives(glider: Annotated[str | None, Query(max_length=32)] = None,
                   state: Annotated[str | None, Query(pattern="^(recording|ended|interrupted)$")] = None,
                   limit: Annotated[int, Query(ge=1, le=10_000)] = 1000) -> list[dict[str, Any]]:
        return archive.dives(glider=glider, state=state, limit=limit)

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

    @router.get("/api/rerun", summary="Rerun live: mode, gRPC URL and web viewer link (null when off)")
    def get_rerun() -> dict[str, Any]:
        return rerun_info() if rerun_info is not None else RERUN_OFF
    return router
