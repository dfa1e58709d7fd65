"""Writes: ``PUT .../weights|reference|controller|manual|alarms`` and ``POST .../estimator`` (bearer token needed).

Each write becomes one ``server.schema`` Command on ``glider/<id>/cmd`` and answers the vehicle's ack, which the
vehicle puts on receipt (the change applies at its next control step, the ack's ``t_s``):

* 200 ``CommandResult`` when the vehicle accepted it (and the change enters the history),
* 409 ``{"detail": {"error": <the vehicle's reason>, "cmd_id": ...}}`` when the vehicle refused it, or
  ``{"detail": {"error", "holder", "cmd_id"}}`` when another operator holds the glider's helm (nothing is sent),
  or ``{"detail": {"error", "cmd_id": null}}`` when the glider is a replay (its telemetry's source is
  ``replay``: a replay takes no commands; nothing is sent),
* 502 when the ack cannot be trusted: a second, different ack came for the command, or the vehicle's config
  reply (queried after every accepted ack) does not show the changes (on an open bus anyone can put an ack);
  nothing enters the history, and a notice says why,
* 504 when no ack came within the ack timeout (2 s by default), 404 for an unknown glider,
* 401 without a known token, 403 for a user whose role does not allow the write (both checked first, before the
  body is read; the alarm thresholds need the admin role), then 422 naming the field for a body of
  the wrong type or out of bounds (before anything is sent), 413 for a body over 16 KiB.
"""
from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, ConfigDict, Field

from server.schema import (
    AlarmsBody,
    AlarmsCmd,
    Change,
    ControllerBody,
    ControllerCmd,
    EstimatorBody,
    EstimatorCmd,
    ManualBody,
    ManualCmd,
    ReferenceBody,
    ReferenceCmd,
    SettingCost,
    WeightsBody,
    WeightsCmd,
)
from server.service.fleet import AckTimeout, AckUnconfirmed, FleetView
from server.service.helm import HelmHeld
from server.service.history import ChangeHistory
from server.service.routes.deps import AdminOnly, AuthFirst, Authorized, FleetDep, HistoryDep, client_label
from server.service.routes.gliders import CommandableGlider

router = APIRouter(tags=["commands"], dependencies=[Authorized], route_class=AuthFirst)

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "missing or wrong bearer token (checked before the body)"},
    403: {"description": "the user's role does not allow this write"},
    404: {"description": "unknown glider"},
    409: {"description": "the vehicle refused the command (`detail.error` is its reason), another operator "
                         "holds the helm (`detail.holder` names them), or the glider is a replay (nothing is "
                         "sent)"},
    413: {"description": "body over 16 KiB"},
    502: {"description": "the ack is not trusted: a second, different ack, or the vehicle's config does not "
                         "show the change; `detail.error` says which"},
    504: {"description": "no ack from the vehicle within the ack timeout"},
}


class CommandResult(BaseModel):
    """The vehicle's acceptance of one command."""

    model_config = ConfigDict(extra="forbid")

    ok: bool = Field(description="always true here; refusals are 409")
    glider: str
    cmd_id: str
    changes: dict[str, Change] = Field(description="field -> {old, new} as the vehicle reported it")
    ack_ms: float = Field(description="time from this request to the vehicle's ack, ms")
    history_seq: int = Field(description="seq of the change history record")


async def _command(
    request: Request, fleet: FleetView, history: ChangeHistory, glider: str, cmd: Any
) -> CommandResult:
    try:
        request.app.state.helm.check(glider, request.state.user)
    except HelmHeld as exc:
        raise HTTPException(409, {"error": str(exc), "holder": exc.holder, "cmd_id": cmd.id}) from None
    t0 = time.perf_counter()
    try:
        ack = await fleet.send(glider, cmd)
    except AckTimeout as exc:
        raise HTTPException(504, str(exc)) from exc
    except AckUnconfirmed as exc:
        raise HTTPException(502, {"error": str(exc), "cmd_id": cmd.id}) from exc
    ack_ms = _ms(t0, time.perf_counter())
    if not ack.ok:
        raise HTTPException(409, {"error": ack.error or "refused without a reason", "cmd_id": cmd.id})
    state = fleet.get(glider)
    dive = state.telemetry.dive if state is not None and state.telemetry is not None else None
    moved = any(k in ("w1", "w2") and c.old != c.new for k, c in ack.changes.items())  # a new setting begins
    ended = _ended_cost(fleet, glider, cmd) if moved else None
    record = history.append(
        wall_time=time.time(), glider=glider, dive=dive, cmd_id=cmd.id, type=cmd.type,
        request=cmd.model_dump(exclude={"id", "type"}), changes=ack.changes,
        client=client_label(request), ack_ms=ack_ms, setting_cost=ended,
    )
    return CommandResult(ok=True, glider=glider, cmd_id=cmd.id, changes=ack.changes, ack_ms=ack_ms,
                         history_seq=record.seq)


def _ms(t0_s: float, t1_s: float) -> float:
    """The time from ``t0_s`` to ``t1_s`` (s, of one clock), ms; the clock is read by the caller."""
    return (t1_s - t0_s) * 1e3


def _ended_cost(fleet: FleetView, glider: str, cmd: Any) -> SettingCost | None:
    """A weights change ends a setting: its final figures are those of the latest record under it, or, if the
    new weights already show in telemetry, those the fleet view kept from the last record before them; None if
    the fleet view no longer knows the glider (pruned while the ack was confirmed) or has no telemetry of it."""
    st = fleet.get(glider)
    tel = st.telemetry if st is not None else None
    if cmd.type != "weights" or st is None or tel is None:
        return None
    return st.ended_cost if (tel.w1, tel.w2) == (cmd.w1, cmd.w2) else tel.cost


@router.put("/api/gliders/{glider}/weights", responses=_ERRORS, summary="set the MPC weights w1, w2")
async def put_weights(glider: CommandableGlider, body: WeightsBody, request: Request, fleet: FleetDep,
                      history: HistoryDep) -> CommandResult:
    cmd = WeightsCmd(type="weights", id=fleet.new_cmd_id(), glider=glider, w1=body.w1, w2=body.w2)
    return await _command(request, fleet, history, glider, cmd)


@router.put("/api/gliders/{glider}/reference", responses=_ERRORS,
            summary="set the reference heading (heading_deg in [0, 360) or yaw_rad in (-pi, pi])")
async def put_reference(glider: CommandableGlider, body: ReferenceBody, request: Request, fleet: FleetDep,
                        history: HistoryDep) -> CommandResult:
    cmd = ReferenceCmd(type="reference", id=fleet.new_cmd_id(), glider=glider, yaw_rad=body.to_yaw_rad())
    return await _command(request, fleet, history, glider, cmd)


@router.put("/api/gliders/{glider}/controller", responses=_ERRORS, summary="switch the MPC on (auto) or off")
async def put_controller(glider: CommandableGlider, body: ControllerBody, request: Request, fleet: FleetDep,
                         history: HistoryDep) -> CommandResult:
    cmd = ControllerCmd(type="controller", id=fleet.new_cmd_id(), glider=glider, enabled=body.enabled)
    return await _command(request, fleet, history, glider, cmd)


@router.put("/api/gliders/{glider}/manual", responses=_ERRORS, summary="command the moving mass y_G directly")
async def put_manual(glider: CommandableGlider, body: ManualBody, request: Request, fleet: FleetDep,
                     history: HistoryDep) -> CommandResult:
    cmd = ManualCmd(type="manual", id=fleet.new_cmd_id(), glider=glider, u_m=body.u_m)
    return await _command(request, fleet, history, glider, cmd)


@router.post("/api/gliders/{glider}/estimator", responses=_ERRORS, summary="reset or reconfigure the estimator")
async def post_estimator(glider: CommandableGlider, body: EstimatorBody, request: Request, fleet: FleetDep,
                         history: HistoryDep) -> CommandResult:
    cmd = EstimatorCmd(type="estimator", id=fleet.new_cmd_id(), glider=glider, reset=body.reset,
                       order=body.order, forgetting=body.forgetting)
    return await _command(request, fleet, history, glider, cmd)


@router.put("/api/gliders/{glider}/alarms", responses=_ERRORS, dependencies=[AdminOnly],
            summary="change some of the glider's alarm thresholds (docs/operations.md)")
async def put_alarm_thresholds(glider: CommandableGlider, body: AlarmsBody, request: Request, fleet: FleetDep,
                               history: HistoryDep) -> CommandResult:
    cmd = AlarmsCmd(type="alarms", id=fleet.new_cmd_id(), glider=glider, **body.model_dump(exclude_none=True))
    result = await _command(request, fleet, history, glider, cmd)
    await fleet.fetch_config(glider)  # the service's own alarm (stale) reads its threshold from the config
    return result
