"""The operator service's view of the fleet, built only from the bus messages of ``server.schema``.

``FleetView`` subscribes to every glider's telemetry, events and liveliness on one Zenoh session, keeps the
latest telemetry per glider, fans every message out to WebSocket clients and sends commands, waiting for the
vehicle's ack. It never imports the vehicle: a simulator, a hardware bridge or a replay look the same.

Threading: Zenoh runs callbacks on its own threads; they only copy the payload into the bounded mailbox of a
:class:`server.ingest.BusIngest` (the view's own, or the one it shares with the recorder), whose thread parses
and validates it; :mod:`server.service.ingest` hands the parsed batches to the asyncio loop.
All state below lives on the loop thread only, so nothing needs a lock. Each WebSocket client has a bounded
queue that drops its oldest message when a slow browser falls behind (and counts the drops), so one slow client
never delays another or the bus.

Trust: on an open bus no field of a message proves who sent it (docs/operator.md, "What an open bus allows").
What the view can check, it checks: a record or event whose ``glider`` is not its key's is refused; the fleet
has a maximum (``max_gliders``, refusals counted) and gliders with neither liveliness nor telemetry for
``prune_after_s`` are pruned; a command takes its **first** ack only, a second, different ack for it is a
spoofing notice, and an accepted change is confirmed against the vehicle's config reply before it counts;
two different config replies to one query are a notice and never overwrite the cached config. Notices are log
lines, ``notice`` stream messages, the glider's ``notices`` and counters in ``/api/health``; they are events,
not alarms of :mod:`server.service.alarms` (which hold while their cause lasts).
"""
from __future__ import annotations

import asyncio
import json
import logging
import math
import time
import uuid
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

import zenoh
from pydantic import ValidationError

from server.bus import CONSOLIDATION_NONE, RateLimitedLog, undeclare_all
from server.ingest import Batch, BusIngest, Parsed
from server.schema import (
    ALL_ALIVE,
    COMMAND,
    AckEvent,
    Command,
    SettingCost,
    Telemetry,
    VehicleConfig,
    cmd_key,
    config_key,
)
from server.service.ingest import LoopHandover

log = logging.getLogger(__name__)
_bad_input = RateLimitedLog(log)  # a flood of garbage on the bus logs once per 5 s per key, with a count


class AckTimeout(Exception):
    """The vehicle did not answer a command within the ack timeout."""


class AckUnconfirmed(Exception):
    """An ack the service cannot trust: a second, different ack for the command, or a change the vehicle's config
    reply does not show (or no config reply at all). Nothing enters the history."""


# Commands remembered after their first ack, to tell a later, different ack for the same id (a forgery).
SETTLED_KEPT = 4096


# Records kept per glider for previews and model health: 60 s at 10 Hz (bounded: 100 gliders keep 60,000 rows).
HISTORY_LEN = 600


@dataclass(frozen=True, slots=True)
class HistoryRow:
    """What a preview needs of one record: yaw y(k), command u(k) (Eq. 23's data) and the MPC's last
    predicted yaw y(k+p|k) (NaN when it did not solve), in SI units."""

    seq: int
    t_s: float
    yaw_rad: float
    u_m: float
    pred_p_rad: float
    p: int


# The latest telemetry's fields in a fleet row (``GliderState.summary``), in this order.
_SUMMARY_FIELDS = ("source", "seq", "mode", "yaw_rad", "ref_yaw_rad", "depth_m", "w1", "w2")


@dataclass
class GliderState:
    """What the service knows of one glider (mutated on the loop thread only)."""

    glider: str
    alive: bool = False
    telemetry: Telemetry | None = None
    telemetry_json: str | None = None
    last_seen: float | None = None  # time.monotonic() of the last telemetry, s
    last_heard: float = field(default_factory=time.monotonic)  # ... of any message (telemetry, event, alive), s
    config: VehicleConfig | None = None
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=50))
    notices: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=20))  # the service's own
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)  # one command in flight per glider
    history: deque[HistoryRow] = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))
    ended_cost: SettingCost | None = None  # the final measured cost of the weights before the ones in force

    def remember(self, tel: Telemetry) -> None:
        """Append to ``history``; a seq gap, a restart or another source starts it afresh (a preview primes
        the autopilot with consecutive steps only)."""
        h, last = self.history, self.telemetry
        if h and (tel.seq != h[-1].seq + 1 or (last is not None and tel.source != last.source)):
            h.clear()
        if last is not None and (tel.w1, tel.w2) != (last.w1, last.w2):
            self.ended_cost = last.cost
        yaws = tel.mpc.horizon_yaw_rad
        h.append(HistoryRow(tel.seq, tel.t_s, tel.yaw_rad, tel.u_m, yaws[-1] if yaws else math.nan, len(yaws)))

    def age_s(self, now: float) -> float | None:
        return None if self.last_seen is None else now - self.last_seen

    def summary(self, now: float, stale_after_s: float) -> dict[str, Any]:
        """A short row of the fleet list (SI units)."""
        age = self.age_s(now)
        tel = self.telemetry
        return {
            "glider": self.glider,
            "alive": self.alive,
            "stale": age is None or age > stale_after_s,
            "age_s": age,
            **{name: getattr(tel, name) if tel else None for name in _SUMMARY_FIELDS},
            "mpc_status": tel.mpc.status if tel else None,
        }


class StreamClient:
    """One WebSocket client's bounded queue of JSON texts; the oldest is dropped when it is full."""

    def __init__(self, glider: str | None, maxsize: int) -> None:
        self.glider = glider
        self.queue: asyncio.Queue[str] = asyncio.Queue(maxsize)
        self.dropped = 0
        self.sent = 0

    def offer(self, text: str) -> None:
        """Enqueue without ever blocking (loop thread only)."""
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(text)


def _envelope(kind: str, glider: str | None, data_json: str) -> str:
    """``{"kind": ..., "glider": ..., "data": <payload>}`` without re-serializing the payload."""
    return f'{{"kind":{json.dumps(kind)},"glider":{json.dumps(glider)},"data":{data_json}}}'


class FleetView:
    """Latest telemetry, liveliness and config of every glider on the bus, and commands with acks.

    Parameters
    ----------
    session
        An open Zenoh session; the caller owns it (and closes it after ``close()``).
    loop
        The asyncio loop that serves the API; every callback is handed over to it.
    ack_timeout_s, config_timeout_s
        How long to wait for a command's ack and for a config query, s.
    stale_after_s
        Age of the last telemetry beyond which a glider is reported stale, s.
    queue_size
        Per WebSocket client queue length (messages).
    max_gliders
        Gliders kept at most; messages of more are refused and counted (``refused_gliders``).
    prune_after_s
        A glider with neither liveliness nor any message for this long is forgotten, s.
    ingest
        A running bus ingest shared with another reader (the recorder): the view adds itself as a sink and
        declares only its liveliness subscriber; by default it runs one of its own (``fleet-ingest``).
    """

    def __init__(
        self,
        session: zenoh.Session,
        loop: asyncio.AbstractEventLoop,
        *,
        ack_timeout_s: float = 2.0,
        config_timeout_s: float = 1.0,
        stale_after_s: float = 1.0,
        queue_size: int = 1024,
        max_gliders: int = 1024,
        prune_after_s: float = 300.0,
        ingest: BusIngest | None = None,
    ) -> None:
        self.session = session
        self.loop = loop
        self.ack_timeout_s = ack_timeout_s
        self.config_timeout_s = config_timeout_s
        self.stale_after_s = stale_after_s
        self.queue_size = queue_size
        self.max_gliders = max_gliders
        self.prune_after_s = prune_after_s
        self._gliders: dict[str, GliderState] = {}
        self._clients: set[StreamClient] = set()
        self._pending: dict[str, tuple[str, asyncio.Future[AckEvent]]] = {}  # cmd_id -> (glider, first ack)
        self._settled: OrderedDict[str, list[Any]] = OrderedDict()  # cmd_id -> [glider, first ack, conflicted]
        self._declared: list[Any] = []
        self._own_ingest = ingest is None
        self._ingest = BusIngest(name="fleet-ingest") if ingest is None else ingest
        self._handover = LoopHandover(loop, self._apply)
        self._known_before = self._ingest.known
        self._pruner: asyncio.Task[None] | None = None
        self.malformed = 0  # bus messages that failed validation (dropped, counted)
        self.mismatched = 0  # records and events whose glider is not their key's (dropped, counted)
        self.refused_gliders = 0  # messages of new gliders past max_gliders (dropped, counted)
        self.pruned = 0  # gliders forgotten after prune_after_s without liveliness or messages
        self.notice_counts: Counter[str] = Counter()  # ack_conflict, ack_unconfirmed, config_conflict, ...
        self.dropped_total = 0  # messages dropped by closed clients, plus live clients' counts in stats()

    # --- life cycle ---------------------------------------------------------------------------------------
    def start(self) -> None:
        """Declare the subscribers (telemetry, events, liveliness with history); start ingest and pruning."""
        s, ingest = self.session, self._ingest
        ingest.known = self._gliders.__contains__
        ingest.add_sink(self._handover)
        if self._own_ingest:
            ingest.subscribe(s).start()
        self._declared = [s.liveliness().declare_subscriber(ALL_ALIVE, ingest.on_alive, history=True)]
        self._pruner = self.loop.create_task(self._prune_every(max(0.5, min(self.prune_after_s / 4, 30.0))))

    def close(self) -> None:
        undeclare_all(self._declared)
        self._declared = []
        self._ingest.remove_sink(self._handover)
        if self._own_ingest:
            self._ingest.stop()
        else:
            self._ingest.known = self._known_before
        if self._pruner is not None:
            self._pruner.cancel()
        for _, fut in self._pending.values():
            if not fut.done():
                fut.cancel()

    # --- loop thread: parsed bus messages -----------------------------------------------------------------
    def _apply(self, batch: Batch) -> None:
        for item in batch:
            if not isinstance(item, Parsed):
                self._on_refused(item.key, item.why, item)  # its detail rendered only if logged
                continue
            st = self._admit(item.glider)
            if st is None:
                continue
            st.last_heard = time.monotonic()
            if item.kind == "telemetry":
                self._on_telemetry(st, item.message, item.raw)
            elif item.kind == "event":
                self._on_event(st, item.message, item.raw)
            else:
                self._on_alive(st, item.message)

    def handover_lag_ms(self) -> float:
        """The worst delay between the ingest thread and the loop running a batch over the last 60 s, ms."""
        return self._handover.lag_ms()

    def _admit(self, glider: str) -> GliderState | None:
        """The glider's state, created if there is room; ``None`` (counted) once the fleet is at its maximum."""
        st = self._gliders.get(glider)
        if st is None:
            if len(self._gliders) >= self.max_gliders:
                self.refused_gliders += 1
                _bad_input.warning("fleet-full", "fleet at its maximum of %d gliders: refused a message of %r",
                                   self.max_gliders, glider)
                return None
            st = self._gliders[glider] = GliderState(glider)
        return st

    def _on_refused(self, key: str, why: str, detail: object) -> None:
        if why == "mismatch":
            self.mismatched += 1
        else:
            self.malformed += 1
        _bad_input.warning(why, "dropped a %s message on %s: %s", why, key, detail)  # per kind: keys are unbounded

    def _on_malformed(self, key: str, error: str) -> None:
        self._on_refused(key, "malformed", error.splitlines()[0] if error else "")

    def _on_telemetry(self, st: GliderState, tel: Telemetry, raw: str) -> None:
        st.remember(tel)
        st.telemetry, st.telemetry_json, st.last_seen = tel, raw, time.monotonic()
        self._fan_out(st.glider, _envelope("telemetry", st.glider, raw))

    def _on_event(self, st: GliderState, event: Any, raw: str) -> None:
        st.events.append(json.loads(raw))
        if isinstance(event, AckEvent) and event.cmd_id is not None:
            self._on_ack(st.glider, event)
        self._fan_out(st.glider, _envelope("event", st.glider, raw))

    def _on_ack(self, glider: str, ack: AckEvent) -> None:
        """The first ack of a pending command settles it; a later, different one is a spoofing notice."""
        cmd_id = ack.cmd_id
        assert cmd_id is not None
        pending = self._pending.get(cmd_id)
        if pending is not None and not pending[1].done():
            if pending[0] != glider:  # our command went to another glider: this ack cannot be its answer
                self.notice(glider, "ack_conflict", f"ack of {pending[0]!r}'s command {cmd_id} put by {glider!r}")
                return
            pending[1].set_result(ack)
            self._settled[cmd_id] = [glider, ack, False]
            while len(self._settled) > SETTLED_KEPT:
                self._settled.popitem(last=False)
            return
        settled = self._settled.get(cmd_id)
        if settled is not None and _ack_view(settled[1]) != _ack_view(ack):
            settled[2] = True
            self.notice(settled[0], "ack_conflict",
                        f"a second, different ack for command {cmd_id} (first ok={settled[1].ok}, this "
                        f"ok={ack.ok}, on the key of {glider!r}): someone else on the bus answers for the vehicle")

    def _on_alive(self, st: GliderState, alive: bool) -> None:
        st.alive = alive
        self._fan_out(st.glider, _envelope("alive", st.glider, json.dumps({"alive": alive})))

    def notice(self, glider: str | None, kind: str, detail: str) -> None:
        """Record and announce something the operator must see (loop thread): a log line, a ``notice`` stream
        message, the glider's ``notices`` and ``notices`` counts in ``/api/health``."""
        self.notice_counts[kind] += 1
        log.warning("%s notice for %s: %s", kind, glider, detail)
        record = {"type": kind, "glider": glider, "wall_time": time.time(), "detail": detail}
        st = self._gliders.get(glider) if glider is not None else None
        if st is not None:
            st.notices.append(record)
        self._fan_out(glider, _envelope("notice", glider, json.dumps(record)))

    async def _prune_every(self, interval_s: float) -> None:
        while True:
            await asyncio.sleep(interval_s)
            self.prune()

    def prune(self, now: float | None = None) -> list[str]:
        """Forget the gliders with neither liveliness nor any message for ``prune_after_s``; their ids."""
        now = time.monotonic() if now is None else now
        gone = [g for g, st in self._gliders.items()
                if not st.alive and now - st.last_heard > self.prune_after_s and not st.lock.locked()]
        for g in gone:
            del self._gliders[g]
        self.pruned += len(gone)
        return gone

    def _fan_out(self, glider: str | None, text: str) -> None:
        for client in self._clients:
            if client.glider is None or glider is None or client.glider == glider:
                client.offer(text)

    def publish_local(self, kind: str, glider: str | None, data_json: str) -> None:
        """Fan a service-side message (e.g. a change record) out to the stream clients (loop thread)."""
        self._fan_out(glider, _envelope(kind, glider, data_json))

    # --- reads --------------------------------------------------------------------------------------------
    def ids(self) -> list[str]:
        return sorted(self._gliders)

    def get(self, glider: str) -> GliderState | None:
        return self._gliders.get(glider)

    def is_replay(self, glider: str) -> bool:
        """Whether the glider's latest telemetry is a replay's (``source: "replay"``): it takes no commands."""
        st = self._gliders.get(glider)
        return st is not None and st.telemetry is not None and st.telemetry.source == "replay"

    def summaries(self) -> list[dict[str, Any]]:
        now = time.monotonic()
        return [self._gliders[g].summary(now, self.stale_after_s) for g in self.ids()]

    async def fetch_config(self, glider: str) -> VehicleConfig | None:
        """Query ``glider/<id>/config``; the latest good reply is cached; ``None`` if never answered.

        Two different replies to one query (a rogue responder beside the vehicle) are a ``config_conflict``
        notice and leave the cached config as it was.
        """
        reply, _ = await self._ask_config(glider)
        st = self._gliders.get(glider)
        if st is None:
            return reply
        if reply is not None:
            st.config = reply
        return st.config

    async def _ask_config(self, glider: str) -> tuple[VehicleConfig | None, bool]:
        """The one config the vehicle's queryable answers (``None`` if none), and whether replies conflicted."""
        replies, errors = await asyncio.to_thread(self._query_config, glider)
        for error in errors:
            self._on_malformed(config_key(glider), error)
        distinct = {r.model_dump_json(): r for r in replies}
        if len(distinct) > 1:
            self.notice(glider, "config_conflict", f"{len(distinct)} different replies to one config query: "
                        "someone else on the bus answers for the vehicle; the cached config is kept")
            return None, True
        return next(iter(distinct.values()), None), False

    def _query_config(self, glider: str) -> tuple[list[VehicleConfig], list[str]]:
        """Every reply to one config query (a worker thread): the valid ones of this glider, and the errors."""
        replies: list[VehicleConfig] = []
        errors: list[str] = []
        for r in self.session.get(config_key(glider), timeout=self.config_timeout_s,
                                  consolidation=CONSOLIDATION_NONE):
            if r.ok is None:
                continue
            try:
                config = VehicleConfig.model_validate_json(r.ok.payload.to_bytes())
            except ValidationError as exc:
                errors.append(str(exc))
                continue
            if config.glider != glider:
                errors.append(f"config of {config.glider!r} on the key of {glider!r}")
            else:
                replies.append(config)
        return replies, errors

    # --- commands -----------------------------------------------------------------------------------------
    @staticmethod
    def new_cmd_id() -> str:
        return uuid.uuid4().hex[:16]

    async def send(self, glider: str, cmd: Command) -> AckEvent:
        """Put ``cmd`` on ``glider/<id>/cmd``, take its first ack and, if accepted, confirm it by a config query.

        Commands to one glider go one at a time, so that the config reply shows this command's changes.

        Raises
        ------
        AckTimeout
            No ack within ``ack_timeout_s``.
        AckUnconfirmed
            A second, different ack came for this command, or the config reply does not show the accepted
            changes (or nobody answered the query, or the answers conflict): a notice, and not a change.
        """
        COMMAND.validate_python(cmd)  # the same contract the vehicle applies; a bug here is ours, not theirs
        st = self._gliders.get(glider)
        lock = st.lock if st is not None else asyncio.Lock()
        async with lock:
            ack = await self._first_ack(glider, cmd)
            if ack.ok and ack.changes:  # an ack that reports no change has nothing the config could confirm
                await self._confirm(glider, cmd.id, ack)
            elif self._settled.get(cmd.id, [None, None, False])[2]:
                raise AckUnconfirmed(f"two different acks for command {cmd.id}: not trusted")
            return ack

    async def _first_ack(self, glider: str, cmd: Command) -> AckEvent:
        fut: asyncio.Future[AckEvent] = self.loop.create_future()
        self._pending[cmd.id] = (glider, fut)
        try:
            self.session.put(cmd_key(glider), cmd.model_dump_json(), encoding=zenoh.Encoding.APPLICATION_JSON)
            return await asyncio.wait_for(fut, self.ack_timeout_s)
        except TimeoutError as exc:
            raise AckTimeout(f"no ack from glider {glider!r} within {self.ack_timeout_s:g} s") from exc
        finally:
            self._pending.pop(cmd.id, None)

    async def _confirm(self, glider: str, cmd_id: str, ack: AckEvent) -> None:
        """Check the accepted ``ack`` against the vehicle's config reply (and against a second ack meanwhile).

        A query nobody answers is asked again until ``ack_timeout_s`` has passed (a busy vehicle may miss one
        ``config_timeout_s``); conflicting replies are not asked again.
        """
        deadline = self.loop.time() + self.ack_timeout_s
        config, conflicted = await self._ask_config(glider)
        while config is None and not conflicted and self.loop.time() < deadline:
            config, conflicted = await self._ask_config(glider)
        problem = None
        if self._settled.get(cmd_id, [None, None, False])[2]:
            problem = "a second, different ack came for it"
        elif config is None:
            problem = "conflicting config replies" if conflicted else "no config reply confirms it"
        else:
            wrong = _unconfirmed_changes(config, ack)
            if wrong:
                problem = f"the vehicle's config does not show {', '.join(wrong)}"
        if problem is not None:
            self.notice(glider, "ack_unconfirmed", f"ack of command {cmd_id} not trusted: {problem}")
            raise AckUnconfirmed(f"the ack of command {cmd_id} is not confirmed: {problem}")
        st = self._gliders.get(glider)
        if st is not None:
            st.config = config

    # --- stream clients -----------------------------------------------------------------------------------
    def subscribe(self, glider: str | None) -> StreamClient:
        """A new stream client of one glider (or of all with ``None``), primed with the latest telemetry."""
        client = StreamClient(glider, self.queue_size)
        for g in ([glider] if glider is not None else self.ids()):
            st = self._gliders.get(g)
            if st is None:
                continue
            client.offer(_envelope("alive", g, json.dumps({"alive": st.alive})))
            if st.telemetry_json is not None:
                client.offer(_envelope("telemetry", g, st.telemetry_json))
        self._clients.add(client)
        return client

    def unsubscribe(self, client: StreamClient) -> None:
        self._clients.discard(client)
        self.dropped_total += client.dropped

    def stats(self) -> dict[str, Any]:
        mailbox = self._ingest.mailbox
        return {
            "gliders": len(self._gliders),
            "max_gliders": self.max_gliders,
            "alive": sum(st.alive for st in self._gliders.values()),
            "ws_clients": len(self._clients),
            "ws_dropped": self.dropped_total + sum(c.dropped for c in self._clients),
            "malformed": self.malformed,
            "mismatched": self.mismatched,
            "refused_gliders": self.refused_gliders,
            "pruned": self.pruned,
            "bus_dropped": mailbox.dropped + self._handover.waiting.dropped,
            "bus_oversize": mailbox.oversize,
            "notices": dict(self.notice_counts),
            "pending_commands": len(self._pending),
            "handover_lag_ms_max_60s": round(self.handover_lag_ms(), 3),
        }


def _ack_view(ack: AckEvent) -> dict[str, Any]:
    """What two acks of one command must agree on (``wall_time`` and ``t_s`` of a repeat may differ)."""
    return ack.model_dump(include={"glider", "ok", "error", "changes"})


def _unconfirmed_changes(config: VehicleConfig, ack: AckEvent) -> list[str]:
    """The ack's ``changes`` whose ``new`` value the config does not show (paths the config lacks are skipped:
    ``estimator.reset`` is an action, not a setting)."""
    doc: Any = config.model_dump()
    wrong = []
    for path, change in ack.changes.items():
        value: Any = doc
        for part in path.split("."):
            value = value.get(part, _MISSING) if isinstance(value, dict) else _MISSING
        if value is not _MISSING and value != change.new:
            wrong.append(f"{path} = {change.new!r} (it has {value!r})")
    return wrong


_MISSING = object()
