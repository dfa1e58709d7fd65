"""A replay on the bus: a recorded dive put back as glider ``replay-<glider>``, with the messages of a vehicle.

:class:`BusReplay` wraps a :class:`~server.records.replay.Replay` and declares what a vehicle declares
(:mod:`server.vehicle.runtime`) on a Zenoh session:

* ``glider/<id>/telemetry``: every record, rewritten: ``glider`` the replay's id, ``source: "replay"``, ``seq``
  the replay's own count (0, 1, 2, ... without gaps across seeks and loops), ``wall_time`` the time it is put,
  ``dive: null`` (a replay is not a dive: a recorder on the bus must not write it into the recorded dive's
  folder); ``t_s`` and every other field stay the dive's. Put with congestion control *block*: a replay is late
  rather than lossy;
* ``glider/<id>/event``: the dive's acks, notices and alarms, with the replay's ``glider`` and ``wall_time``; an
  ack's ``cmd_id`` gets the prefix ``replay:`` (the service's record of the original command must not take it
  for a second answer); the dive's own start/end events are not replayed (as ``dive: null``); where the file is
  damaged, an ``error`` notice saying where the replay stops;
* ``glider/<id>/config``: the configuration in force at the replay's current time
  (:meth:`~server.records.replay_dive.ReplayDive.config_at`);
* ``glider/<id>/alive``: a liveliness token while the replay exists;
* ``glider/<id>/cmd``: every command is answered at once with an ack ``ok: false``, "a replay takes no commands",
  and counted; nothing changes.

:class:`ReplaySet` holds the replays of one process (the service's, at most ``max_replays``), by id.
"""
from __future__ import annotations

import logging
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import zenoh
from pydantic import BaseModel

from server import bus, schema
from server.records.dive_files import TELEMETRY_CSV, DiveFileError, dive_dir, is_dive_id
from server.records.replay import Kind, Replay
from server.records.replay_dive import Damage, ReplayDive

log = logging.getLogger(__name__)
_bad_input = bus.RateLimitedLog(log)

REFUSAL = "a replay takes no commands"
MAX_REPLAYS = 4


def replay_glider_id(glider: str) -> str:
    """``replay-<glider>``, cut to the 32 characters a glider id may have."""
    return f"replay-{glider}"[:32].rstrip("-_") or "replay"


class BusReplay:
    """One dive replayed on ``session`` as glider ``glider`` (default ``replay-<the dive's glider>``).

    The other parameters are :class:`~server.records.replay.Replay`'s. :meth:`start` declares and plays,
    :meth:`close` stops and withdraws (liveliness last).
    """

    def __init__(self, session: zenoh.Session, dive: ReplayDive, *, glider: str | None = None,
                 speed: float = 1.0, from_s: float | None = None, to_s: float | None = None, loop: bool = False,
                 clock: Any = None) -> None:
        self.glider = glider if glider is not None else replay_glider_id(dive.glider)
        if not schema.is_glider_id(self.glider):
            raise ValueError(f"invalid glider id {self.glider!r}: must match {schema.GLIDER_ID_RE}")
        self.session = session
        self.dive = dive
        self.seq = 0
        self.refused = 0
        self.damage: Damage | None = None
        self._config_key: tuple[Any, ...] | None = None
        self._config_json = dive.config_at(dive.first, self.glider).model_dump_json()
        self.replay = Replay(dive, self._publish, speed=speed, from_s=from_s, to_s=to_s, loop=loop,
                             on_damage=self._on_damage, clock=clock)
        self._inbox: bus.Inbox[bytes] = bus.Inbox(64)
        self._ring = threading.Event()
        self._closing = threading.Event()
        self._desk: threading.Thread | None = None
        self._declared: list[Any] = []

    def start(self) -> BusReplay:
        s, g = self.session, self.glider
        block = zenoh.CongestionControl.BLOCK
        self._telemetry = s.declare_publisher(schema.telemetry_key(g), encoding=bus.JSON, congestion_control=block)
        self._events = s.declare_publisher(schema.event_key(g), encoding=bus.JSON, congestion_control=block,
                                           priority=zenoh.Priority.DATA_HIGH)
        cmds = s.declare_subscriber(schema.cmd_key(g), self._on_cmd)
        queryable = s.declare_queryable(schema.config_key(g), self._on_query)
        token = s.liveliness().declare_token(schema.alive_key(g))
        self._declared = [cmds, queryable, self._telemetry, self._events, token]
        self._desk = threading.Thread(target=self._serve_commands, name=f"replay-desk-{g}", daemon=True)
        self._desk.start()
        self.replay.start()
        log.info("replaying dive %s as glider %s (speed %g, t_s %g .. %g%s)", self.dive.dive, g,
                 self.replay.speed, self.replay.start_s, self.replay.end_s, ", loop" if self.replay.loop else "")
        return self

    def close(self) -> None:
        """Stop playing and withdraw from the bus."""
        if self._closing.is_set():
            return
        self._closing.set()
        self._ring.set()
        self.replay.stop()
        if self._desk is not None:
            self._desk.join(5)
        for entity in self._declared:
            try:
                entity.undeclare()
            except zenoh.ZError as exc:  # the session may already be closed
                log.debug("%s: undeclare after session close: %s", self.glider, exc)
        self._declared = []

    def status(self) -> dict[str, Any]:
        return {"glider": self.glider, "dive": self.dive.dive, "source_glider": self.dive.glider,
                **self.replay.status(), "commands_refused": self.refused, "seq": self.seq,
                "events_not_replayed": dict(self.dive.events.not_replayed),
                "events_unreadable": self.dive.events.unreadable}

    # --- the replay's thread: rewrite and put ----------------------------------------------------------------
    def _publish(self, kind: Kind, msg: BaseModel) -> None:
        now = time.time()
        if kind == "telemetry":
            assert isinstance(msg, schema.Telemetry)
            self._note_config(msg)
            out = msg.model_copy(update={"glider": self.glider, "source": "replay", "seq": self.seq,
                                         "wall_time": now, "dive": None})
            self.seq += 1
            self._put(self._telemetry, out)
            return
        update: dict[str, Any] = {"glider": self.glider, "wall_time": now}
        if isinstance(msg, schema.AckEvent) and msg.cmd_id is not None:
            update["cmd_id"] = f"replay:{msg.cmd_id}"
        self._put(self._events, msg.model_copy(update=update))

    def _note_config(self, rec: schema.Telemetry) -> None:
        """The configuration snapshot the queryable answers, rebuilt only when a setting changes."""
        n_changes = self.dive.changes_in_force(rec.t_s)
        key = (rec.w1, rec.w2, rec.ref_yaw_rad, rec.mode, rec.estimate.order, len(rec.mpc.horizon_u_m), n_changes,
               rec.u_m if rec.mode == "manual" else None)
        if key != self._config_key:
            self._config_key = key
            self._config_json = self.dive.config_at(rec, self.glider).model_dump_json()

    def _put(self, publisher: zenoh.Publisher, msg: BaseModel) -> None:
        try:
            publisher.put(msg.model_dump_json())
        except zenoh.ZError as exc:  # closing
            _bad_input.warning(f"{self.glider}:put", "%s: put failed: %s", self.glider, exc)

    def _on_damage(self, damage: Damage) -> None:
        self.damage = damage
        t_s = damage.t_s if damage.t_s is not None else self.replay.start_s
        notice = schema.NoticeEvent(type="error", glider=self.glider, t_s=t_s, wall_time=time.time(),
                                    detail=f"dive {self.dive.dive}: {damage.sentence()}"[:500])
        self._put(self._events, notice)

    # --- Zenoh callbacks: answer from a snapshot, or enqueue -------------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(schema.config_key(self.glider), self._config_json, encoding=bus.JSON)

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        if self._inbox.offer_from(lambda: bytes(sample.payload.to_bytes()[: schema.MAX_COMMAND_BYTES + 1])):
            self._ring.set()

    def _serve_commands(self) -> None:
        """Refuse every command with an ack (its own thread, as the vehicle's desk: callbacks only enqueue)."""
        while not self._closing.is_set():
            self._ring.wait()
            self._ring.clear()
            for raw in self._inbox.drain():
                try:
                    cmd_id: str | None = schema.parse_command(raw, self.glider).id
                except schema.CommandError as exc:
                    cmd_id = exc.cmd_id
                self.refused += 1
                _bad_input.warning(f"{self.glider}:cmd", "%s: command %s refused: %s", self.glider, cmd_id,
                                   REFUSAL)
                ack = schema.AckEvent(glider=self.glider, t_s=self.replay.position_s(), wall_time=time.time(),
                                      cmd_id=cmd_id, ok=False, error=REFUSAL)
                self._put(self._events, ack)


# --- the replays of a process ----------------------------------------------------------------------------------
class ReplayLimit(RuntimeError):
    """No room for another replay (``max_replays``), or its glider id is taken."""


class UnknownDive(LookupError):
    """No such dive folder (or no telemetry.csv in it)."""


class ReplaySet:
    """The replays of one process on one ``session``, over the dives of ``data_dir``, at most ``max_replays``."""

    def __init__(self, session: zenoh.Session, data_dir: Path, max_replays: int = MAX_REPLAYS) -> None:
        self.session = session
        self.data_dir = Path(data_dir)
        self.max_replays = max_replays
        self._replays: dict[str, BusReplay] = {}
        self._lock = threading.Lock()
        self.closed = False

    def folder(self, dive: str) -> Path:
        """The folder of a dive that has a ``telemetry.csv``; :class:`UnknownDive` otherwise."""
        if not is_dive_id(dive):
            raise UnknownDive(dive)
        folder = dive_dir(self.data_dir, dive)
        if not (folder / TELEMETRY_CSV).is_file():
            raise UnknownDive(dive)
        return folder

    def create(self, dive: str, *, glider: str | None = None, speed: float = 1.0, from_s: float | None = None,
               to_s: float | None = None, loop: bool = False, taken: Any = None) -> tuple[str, BusReplay]:
        """Open and start a replay of ``dive``; its id and the replay.

        ``taken(glider) -> bool`` says whether a glider id is already on the bus (it is refused then).

        Raises
        ------
        UnknownDive
            No such dive.
        DiveFileError
            The dive has nothing to replay.
        ValueError
            A window with no record in it, or a bad speed or glider id.
        ReplayLimit
            ``max_replays`` replays run already, or the glider id is in use.
        """
        folder = self.folder(dive)
        with self._lock:
            self._check_room(None)
        opened = ReplayDive(folder)
        rep = BusReplay(self.session, opened, glider=glider, speed=speed, from_s=from_s, to_s=to_s, loop=loop)
        with self._lock:
            self._check_room(rep.glider, taken)
            replay_id = f"r-{uuid.uuid4().hex[:10]}"
            self._replays[replay_id] = rep
        try:
            rep.start()
        except Exception:
            with self._lock:
                self._replays.pop(replay_id, None)
            rep.close()
            raise
        return replay_id, rep

    def _check_room(self, glider: str | None, taken: Any = None) -> None:
        if self.closed:
            raise ReplayLimit("the service is shutting down")
        if len(self._replays) >= self.max_replays:
            raise ReplayLimit(f"{self.max_replays} replays run already (the maximum): delete one first")
        if glider is not None and (any(r.glider == glider for r in self._replays.values())
                                   or (taken is not None and taken(glider))):
            raise ReplayLimit(f"glider {glider!r} is already on the bus: give the replay another id")

    def get(self, replay_id: str) -> BusReplay | None:
        with self._lock:
            return self._replays.get(replay_id)

    def items(self) -> list[tuple[str, BusReplay]]:
        with self._lock:
            return list(self._replays.items())

    def delete(self, replay_id: str) -> bool:
        with self._lock:
            rep = self._replays.pop(replay_id, None)
        if rep is None:
            return False
        rep.close()
        return True

    def close(self) -> None:
        """Stop every replay (the service's shutdown)."""
        with self._lock:
            self.closed = True
            reps, self._replays = list(self._replays.values()), {}
        for rep in reps:
            rep.close()


__all__ = ["REFUSAL", "BusReplay", "DiveFileError", "ReplayLimit", "ReplaySet", "UnknownDive", "replay_glider_id"]
