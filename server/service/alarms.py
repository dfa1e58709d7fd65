"""The fleet's alarms as the operator sees them: the vehicles' own, and the service's presence alarms.

The vehicle raises what only it knows (control: solver holds, saturation, heading error, depth) and lists its
active alarms in every telemetry record (``Telemetry.alarms``), so a service that joins late still sees them. The
service raises what only it knows (docs/operations.md):

* ``stale`` (warning): the glider is alive but its last telemetry is older than its ``stale_s`` threshold (from the
  glider's configuration, 5 s by default);
* ``lost`` (critical): its liveliness token went away (the process ended, or the bus to it broke).

A replay (telemetry ``source: "replay"``) raises neither: a paused or deleted replay is not a glider in trouble;
the alarms its records carry show as they were.

:meth:`AlarmBoard.check` runs every ``CHECK_PERIOD_S`` on the loop thread: it derives each glider's active set
from the fleet view, and each alarm raised or cleared since the last check is fanned out to the stream clients
as an ``alarm`` message (an :class:`server.schema.AlarmEvent` plus who acknowledged it). An operator may
acknowledge an active alarm (``POST /api/gliders/{id}/alarms/{alarm}/ack``): the alarm stays until its cause ends,
but is shown as acknowledged, with by whom, to every panel.
"""
from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from server.schema import ALARM_LEVELS, SERVICE_ALARMS, AlarmEvent, AlarmId, AlarmThresholds
from server.service.fleet import FleetView, GliderState

CHECK_PERIOD_S = 0.5
_DEFAULT = AlarmThresholds()


@dataclass
class ActiveAlarm:
    """One alarm in force: since when, why, and who acknowledged it."""

    alarm: AlarmId
    since_wall: float
    detail: str
    acked_by: str | None = None

    def row(self, glider: str) -> dict[str, Any]:
        return {"glider": glider, "alarm": self.alarm, "level": ALARM_LEVELS[self.alarm], "since": self.since_wall,
                "detail": self.detail, "acked_by": self.acked_by}


class AlarmBoard:
    """Active alarms per glider (loop thread only)."""

    def __init__(self, fleet: FleetView, listeners: Sequence[Callable[[AlarmEvent], None]] = ()) -> None:
        self.fleet = fleet
        self.listeners = tuple(listeners)  # e.g. the recorder: the service's alarms into the dive's events
        self._active: dict[str, dict[AlarmId, ActiveAlarm]] = {}
        self._task: asyncio.Task[None] | None = None
        self._asked: set[str] = set()  # gliders whose configuration (their stale_s) was asked for
        self._queries: set[asyncio.Task[object]] = set()

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def close(self) -> None:
        for task in (self._task, *self._queries):
            if task is not None:
                task.cancel()

    async def _run(self) -> None:
        while True:
            self.check()
            await asyncio.sleep(CHECK_PERIOD_S)

    # --- deriving the active set ------------------------------------------------------------------------
    def check(self, now: float | None = None) -> None:
        """Compare each glider's alarms now with the last check; fan out what was raised or cleared."""
        now = time.monotonic() if now is None else now
        for glider in [g for g in self._active if self.fleet.get(g) is None]:  # pruned from the fleet view
            for a in self._active.pop(glider).values():  # cleared, saying why (else they would stay forever)
                a.detail = f"{a.detail}; forgotten after {self.fleet.prune_after_s:g} s without liveliness or news"
                self._announce(glider, a, active=False)
            self._asked.discard(glider)
        for glider in self.fleet.ids():
            st = self.fleet.get(glider)
            if st is None:
                continue
            if st.config is None and glider not in self._asked:  # its thresholds: ask once, in the background
                self._asked.add(glider)
                task = asyncio.get_running_loop().create_task(self.fleet.fetch_config(glider))
                self._queries.add(task)
                task.add_done_callback(self._queries.discard)
            causes = self._causes(st, now)
            board = self._active.setdefault(glider, {})
            for alarm, detail in causes.items():
                if alarm not in board:
                    board[alarm] = ActiveAlarm(alarm, time.time(), detail)
                    self._announce(glider, board[alarm], active=True)
            for alarm in [a for a in board if a not in causes]:
                self._announce(glider, board.pop(alarm), active=False)

    @staticmethod
    def _causes(st: GliderState, now: float) -> dict[AlarmId, str]:
        causes: dict[AlarmId, str] = {}
        if st.telemetry is not None and st.telemetry.source == "replay":  # not at sea: paused or ended, not lost
            return {alarm: _vehicle_detail(st, alarm) for alarm in st.telemetry.alarms}
        if not st.alive and st.last_seen is not None:
            causes["lost"] = "left the bus (its liveliness token went away)"
        else:
            stale_s = (st.config.alarms if st.config is not None else _DEFAULT).stale_s
            age = st.age_s(now)
            if st.alive and age is not None and age > stale_s:
                causes["stale"] = f"no telemetry for more than {stale_s:g} s"
        if st.telemetry is not None and "lost" not in causes:
            for alarm in st.telemetry.alarms:
                causes[alarm] = _vehicle_detail(st, alarm)
        return causes

    def _announce(self, glider: str, a: ActiveAlarm, *, active: bool) -> None:
        st = self.fleet.get(glider)
        t_s = st.telemetry.t_s if st is not None and st.telemetry is not None else 0.0  # the glider's last step
        ev = AlarmEvent(glider=glider, t_s=t_s, wall_time=time.time(), alarm=a.alarm, level=ALARM_LEVELS[a.alarm],
                        active=active, detail=a.detail)
        data = {**json.loads(ev.model_dump_json()), "acked_by": a.acked_by, "since": a.since_wall}
        self.fleet.publish_local("alarm", glider, json.dumps(data))
        if a.alarm in SERVICE_ALARMS:  # the vehicle's own alarms reach the recorder as bus events already
            for listener in self.listeners:
                listener(ev)

    # --- reads and the operator's acknowledgement -------------------------------------------------------
    def active(self, glider: str | None = None) -> list[dict[str, Any]]:
        """The alarms in force (of one glider, or all), most severe first."""
        order = {"critical": 0, "warning": 1, "info": 2}
        rows = [a.row(g) for g, board in self._active.items() if glider in (None, g) for a in board.values()]
        return sorted(rows, key=lambda r: (order[r["level"]], r["glider"], r["since"]))

    def acknowledge(self, glider: str, alarm: str, client: str) -> dict[str, Any]:
        """Mark an active alarm acknowledged by ``client``; ``KeyError`` if it is not in force."""
        a = self._active.get(glider, {})[alarm]  # type: ignore[index]
        a.acked_by = client
        self.fleet.publish_local("alarm_ack", glider, json.dumps(a.row(glider)))
        return a.row(glider)


def _vehicle_detail(st: GliderState, alarm: str) -> str:
    """The sentence of the vehicle's latest event raising ``alarm``, if the service saw it."""
    for ev in reversed(st.events):
        if ev.get("type") == "alarm" and ev.get("alarm") == alarm and ev.get("active"):
            return str(ev.get("detail", ""))
    return "raised by the vehicle"
