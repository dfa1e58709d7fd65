"""``/api/dives/{dive}/replays`` and ``/api/replays``: recorded dives played back onto the bus.

A replay puts a dive of the data folder back on the bus as glider ``replay-<glider>`` (or the body's
``glider``), source ``replay``, at its original relative time divided by ``speed``
(:mod:`server.records.replay_bus`, docs/records.md "Replay"). The service runs them on its own Zenoh session,
each on a thread of its own (never on the event loop), at most :data:`~server.records.replay_bus.MAX_REPLAYS`
at once, and stops them at shutdown. Reads are open; writes need the token (401 before anything else).

* ``POST /api/dives/{dive}/replays`` ``{speed, from_s, to_s, loop, glider}``: 201 with the replay (``id``,
  ``glider``, ...); 404 unknown dive; 409 when the maximum of replays runs already, the glider id is on the
  bus, or the dive has no row to replay; 422 naming the field (speed out of [0.25, 1000], ``to_s <= from_s``, a
  window with no record: ``from_s``).
* ``GET /api/replays``: every replay: ``state`` (playing, paused, finished, stopped), ``t_s`` (its position in
  the dive), ``speed``, ``paused``, ``glider``, ``dive``, ``records`` (published), ``stopped_at`` (where a
  damaged file ended it: file, line, reason), ``commands_refused``, lateness of its schedule.
* ``PATCH /api/replays/{id}`` ``{speed?, paused?, seek_s?}``: 200 with the replay; 404 unknown; 422 for a
  ``seek_s`` outside the window.
* ``DELETE /api/replays/{id}``: 204; the replay's glider leaves the bus. 404 unknown.
"""
from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Request, Response
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import Receive, Scope, Send

from server.records.dive_files import DIVE_ID_RE, DiveFileError
from server.records.replay_bus import ReplayLimit, ReplaySet, UnknownDive
from server.schema import ReplayBody, ReplayPatchBody
from server.service.routes.deps import AuthFirst, Authorized, FleetDep


class SharedPath(APIRoute):
    """A route whose 405 (a method no route of its path takes) names every method of this module's routes on
    the path in ``Allow``: Starlette names only those of the first route that matched the path, and
    ``/api/replays/{id}`` has three."""

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.methods and scope["method"] not in self.methods:
            methods = sorted({m for r in (*reads.routes, *writes.routes)
                              if getattr(r, "path_format", None) == self.path_format
                              for m in (getattr(r, "methods", None) or ())})
            raise StarletteHTTPException(405, headers={"Allow": ", ".join(methods)})
        await super().handle(scope, receive, send)


class SharedPathAuthFirst(SharedPath, AuthFirst):
    """:class:`SharedPath` for the writes (token checked before the body, as every write)."""


reads = APIRouter(tags=["replays"], route_class=SharedPath)
writes = APIRouter(tags=["replays"], dependencies=[Authorized], route_class=SharedPathAuthFirst)

DiveName = Annotated[str, Path(pattern=DIVE_ID_RE.pattern, description="a dive id, as listed by /api/dives")]
ReplayId = Annotated[str, Path(max_length=32, description="a replay id, as POST answered it")]
_AUTH: dict[int | str, dict[str, Any]] = {401: {"description": "missing or wrong bearer token"},
                                          403: {"description": "the user's role does not allow it"}}


def replay_set(request: Request) -> ReplaySet:
    """The service's replays (made by the app's lifespan)."""
    return request.app.state.replays  # type: ignore[no-any-return]


def _row(replay_id: str, rep: Any) -> dict[str, Any]:
    return {"id": replay_id, **rep.status()}


def _field_error(field: str, msg: str) -> HTTPException:
    return HTTPException(422, [{"loc": ["body", field], "msg": msg, "type": "value_error"}])


@writes.post("/api/dives/{dive}/replays", status_code=201, summary="play a recorded dive back onto the bus",
             responses={**_AUTH, 404: {"description": "unknown dive"},
                        409: {"description": "too many replays, the glider id is on the bus, or nothing to "
                                             "replay"}})
async def post_replay(dive: DiveName, body: ReplayBody, request: Request, fleet: FleetDep) -> dict[str, Any]:
    replays = replay_set(request)

    def taken(glider: str) -> bool:
        st = fleet.get(glider)
        return st is not None and st.alive

    try:  # opening the dive scans its CSV: off the event loop
        replay_id, rep = await asyncio.to_thread(
            replays.create, dive, glider=body.glider, speed=body.speed, from_s=body.from_s, to_s=body.to_s,
            loop=body.loop, taken=taken)
    except UnknownDive:
        raise HTTPException(404, f"unknown dive {dive!r}") from None
    except ReplayLimit as exc:
        raise HTTPException(409, str(exc)) from None
    except DiveFileError as exc:
        raise HTTPException(409, f"nothing to replay: {exc}") from None
    except ValueError as exc:  # the window holds no record
        raise _field_error("from_s", str(exc)) from None
    return _row(replay_id, rep)


@reads.get("/api/replays", summary="the replays: state, position, speed, glider, dive, records, damage")
def list_replays(request: Request) -> list[dict[str, Any]]:
    return [_row(i, rep) for i, rep in replay_set(request).items()]


@reads.get("/api/replays/{replay_id}", summary="one replay", responses={404: {"description": "unknown replay"}})
def get_replay(replay_id: ReplayId, request: Request) -> dict[str, Any]:
    rep = replay_set(request).get(replay_id)
    if rep is None:
        raise HTTPException(404, f"unknown replay {replay_id!r}")
    return _row(replay_id, rep)


@writes.patch("/api/replays/{replay_id}", summary="pause, resume, seek or change the speed of a replay",
              responses={**_AUTH, 404: {"description": "unknown replay"}})
def patch_replay(replay_id: ReplayId, body: ReplayPatchBody, request: Request) -> dict[str, Any]:
    rep = replay_set(request).get(replay_id)
    if rep is None:
        raise HTTPException(404, f"unknown replay {replay_id!r}")
    player = rep.replay
    if body.seek_s is not None and not player.start_s <= body.seek_s <= player.end_s:
        raise _field_error("seek_s", f"seek_s must be in the replay's window {player.start_s:g} .. "
                                     f"{player.end_s:g} s")
    if body.paused is True:
        player.pause()
    if body.speed is not None:
        player.set_speed(body.speed)
    if body.seek_s is not None:
        player.seek(body.seek_s)
    if body.paused is False:
        player.resume()
    return _row(replay_id, rep)


@writes.delete("/api/replays/{replay_id}", status_code=204, summary="stop a replay; its glider leaves the bus",
               responses={**_AUTH, 404: {"description": "unknown replay"}})
async def delete_replay(replay_id: ReplayId, request: Request) -> Response:
    if not await asyncio.to_thread(replay_set(request).delete, replay_id):
        raise HTTPException(404, f"unknown replay {replay_id!r}")
    return Response(status_code=204)
