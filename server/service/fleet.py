"""The operator service's view of the fleet, built only from the bus messages of ``server.schema``.

``FleetView`` subscribes to every glider's telemetry, events and liveliness on one Zenoh session, keeps the
latest telemetry per glider, fans every message out to WebSocket clients and sends commands, waiting for the
vehicle's ack. It never imports the vehicle: a simulator, a hardware bridge or a replay look the same.

Threading: Zenoh runs callbacks on its own threads. They only copy the payload out and hand it to the asyncio
loop with ``loop.call_soon_threadsafe`` (one wake-up per burst of messages); parsing, validation and all state
below live on the loop thread only, so nothing needs a lock and the two threads do not fight over the GIL.
Each WebSocket client has a bounded queue that drops its oldest message when a slow browser falls behind (and
counts the drops), so one slow client never delays another or the bus.
"""
from __future__ import annotations

import asyncio
import json
import logging
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import zenoh
from pydantic import ValidationError

from server.bus import RateLimitedLog
from server.schema import (
    ALL_ALIVE,
    ALL_EVENTS,
    ALL_TELEMETRY,
    COMMAND,
    EVENT,
    AckEvent,
    Command,
    Telemetry,
    VehicleConfig,
    cmd_key,
    config_key,
    glider_of_key,
)

log = logging.getLogger(__name__)
_bad_input = RateLimitedLog(log)  # a flood of garbage on the bus logs once per 5 s per key, with a count


class AckTimeout(Exception):
    """The vehicle did not answer a command within the ack timeout."""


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
    config: VehicleConfig | None = None
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=50))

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
    ) -> None:
        self.session = session
        self.loop = loop
        self.ack_timeout_s = ack_timeout_s
        self.config_timeout_s = config_timeout_s
        self.stale_after_s = stale_after_s
        self.queue_size = queue_size
        self._gliders: dict[str, GliderState] = {}
        self._clients: set[StreamClient] = set()
        self._pending: dict[str, asyncio.Future[AckEvent]] = {}
        self._declared: list[Any] = []
        self._inbox: deque[tuple[Any, tuple[Any, ...]]] = deque()  # Zenoh threads -> loop (see _handover)
        self._wake_pending = False
        self._wake_t = 0.0
        self._lags: deque[list[Any]] = deque(maxlen=60)  # [second, worst hand-over delay in it (ms)]
        self.malformed = 0  # bus messages that failed validation (dropped, counted)
        self.dropped_total = 0  # messages dropped by closed clients, plus live clients' counts in stats()

    # --- life cycle ---------------------------------------------------------------------------------------
    def start(self) -> None:
        """Declare the subscribers (telemetry, events, liveliness with history)."""
        s = self.session
        self._declared = [
            s.declare_subscriber(ALL_TELEMETRY, self._zenoh_telemetry),
            s.declare_subscriber(ALL_EVENTS, self._zenoh_event),
            s.liveliness().declare_subscriber(ALL_ALIVE, self._zenoh_alive, history=True),
        ]

    def close(self) -> None:
        for d in self._declared:
            try:
                d.undeclare()
            except zenoh.ZError:  # the session may already be closed
                pass
        self._declared = []
        for fut in self._pending.values():
            if not fut.done():
                fut.cancel()

    # --- Zenoh threads: copy the payload out, hand it over to the loop ----------------------------------
    def _handover(self, fn: Any, *args: Any) -> None:
        """Queue ``fn(*args)`` for the loop; one ``call_soon_threadsafe`` wakes it for a whole burst.

        A fleet publishing on the same tick delivers its records within a millisecond: waking the loop once per
        burst (rather than once per record) keeps the loop's self-pipe and scheduling cost per burst, not per
        glider. ``deque.append``/``popleft`` are atomic; the flag is cleared before draining, so an item
        appended during a drain either is drained by it or schedules the next one.
        """
        self._inbox.append((fn, args))
        if not self._wake_pending:
            self._wake_pending = True
            self._wake_t = time.perf_counter()
            try:
                self.loop.call_soon_threadsafe(self._drain_inbox)
            except RuntimeError:  # the loop is closed: the service is shutting down
                pass

    def _drain_inbox(self) -> None:
        self._wake_pending = False
        self._note_lag((time.perf_counter() - self._wake_t) * 1e3)
        while self._inbox:
            fn, args = self._inbox.popleft()
            try:
                fn(*args)
            except Exception:  # a bug in one handler must not stall the rest of the burst
                log.exception("handling a bus message failed")

    def _zenoh_telemetry(self, sample: zenoh.Sample) -> None:
        self._handover(self._on_telemetry_bytes, str(sample.key_expr), sample.payload.to_bytes())

    def _zenoh_event(self, sample: zenoh.Sample) -> None:
        self._handover(self._on_event_bytes, str(sample.key_expr), sample.payload.to_bytes())

    def _zenoh_alive(self, sample: zenoh.Sample) -> None:
        try:
            glider = glider_of_key(str(sample.key_expr))
        except ValueError:
            return
        self._handover(self._on_alive, glider, sample.kind == zenoh.SampleKind.PUT)

    # --- loop thread --------------------------------------------------------------------------------------
    def _note_lag(self, lag_ms: float) -> None:
        """Keep the worst bus -> loop hand-over delay of each second, for the last minute."""
        second = int(time.monotonic())
        if self._lags and self._lags[-1][0] == second:
            self._lags[-1][1] = max(self._lags[-1][1], lag_ms)
        else:
            self._lags.append([second, lag_ms])

    def handover_lag_ms(self) -> float:
        """The worst delay between a Zenoh callback and the loop running it over the last 60 s, ms."""
        horizon = int(time.monotonic()) - 60
        return max((lag for second, lag in self._lags if second > horizon), default=0.0)

    def _state(self, glider: str) -> GliderState:
        st = self._gliders.get(glider)
        if st is None:
            st = self._gliders[glider] = GliderState(glider)
        return st

    def _on_malformed(self, key: str, error: str) -> None:
        self.malformed += 1
        first_line = error.splitlines()[0] if error else ""
        _bad_input.warning(key, "dropped a malformed message on %s: %s", key, first_line)

    def _on_telemetry_bytes(self, key: str, raw: bytes) -> None:
        try:
            glider = glider_of_key(key)
            tel = Telemetry.model_validate_json(raw)
            if tel.glider != glider:
                raise ValueError(f"telemetry of {tel.glider!r} on the key of {glider!r}")
        except ValueError as exc:  # pydantic's ValidationError is a ValueError
            self._on_malformed(key, str(exc))
            return
        self._on_telemetry(glider, tel, raw.decode())

    def _on_event_bytes(self, key: str, raw: bytes) -> None:
        try:
            glider = glider_of_key(key)
            event = EVENT.validate_json(raw)
        except ValueError as exc:
            self._on_malformed(key, str(exc))
            return
        self._on_event(glider, event, raw.decode())

    def _on_telemetry(self, glider: str, tel: Telemetry, raw: str) -> None:
        st = self._state(glider)
        st.telemetry, st.telemetry_json, st.last_seen = tel, raw, time.monotonic()
        self._fan_out(glider, _envelope("telemetry", glider, raw))

    def _on_event(self, glider: str, event: Any, raw: str) -> None:
        st = self._state(glider)
        st.events.append(json.loads(raw))
        if isinstance(event, AckEvent) and event.cmd_id is not None:
            fut = self._pending.get(event.cmd_id)
            if fut is not None and not fut.done():
                fut.set_result(event)
        self._fan_out(glider, _envelope("event", glider, raw))

    def _on_alive(self, glider: str, alive: bool) -> None:
        st = self._state(glider)
        st.alive = alive
        self._fan_out(glider, _envelope("alive", glider, json.dumps({"alive": alive})))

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

    def summaries(self) -> list[dict[str, Any]]:
        now = time.monotonic()
        return [self._gliders[g].summary(now, self.stale_after_s) for g in self.ids()]

    async def fetch_config(self, glider: str) -> VehicleConfig | None:
        """Query ``glider/<id>/config``; the latest good reply is cached; ``None`` if never answered."""
        reply = await asyncio.to_thread(self._query_config, glider)
        st = self._state(glider)
        if reply is not None:
            st.config = reply
        return st.config

    def _query_config(self, glider: str) -> VehicleConfig | None:
        for r in self.session.get(config_key(glider), timeout=self.config_timeout_s):
            if r.ok is None:
                continue
            try:
                return VehicleConfig.model_validate_json(r.ok.payload.to_bytes())
            except ValidationError as exc:
                self._handover(self._on_malformed, config_key(glider), str(exc))
        return None

    # --- commands -----------------------------------------------------------------------------------------
    @staticmethod
    def new_cmd_id() -> str:
        return uuid.uuid4().hex[:16]

    async def send(self, glider: str, cmd: Command) -> AckEvent:
        """Put ``cmd`` on ``glider/<id>/cmd`` and wait for the ack carrying its id.

        Raises
        ------
        AckTimeout
            No ack within ``ack_timeout_s``.
        """
        COMMAND.validate_python(cmd)  # the same contract the vehicle applies; a bug here is ours, not theirs
        fut: asyncio.Future[AckEvent] = self.loop.create_future()
        self._pending[cmd.id] = fut
        try:
            self.session.put(cmd_key(glider), cmd.model_dump_json(), encoding=zenoh.Encoding.APPLICATION_JSON)
            return await asyncio.wait_for(fut, self.ack_timeout_s)
        except TimeoutError as exc:
            raise AckTimeout(f"no ack from glider {glider!r} within {self.ack_timeout_s:g} s") from exc
        finally:
            self._pending.pop(cmd.id, None)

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
        return {
            "gliders": len(self._gliders),
            "alive": sum(st.alive for st in self._gliders.values()),
            "ws_clients": len(self._clients),
            "ws_dropped": self.dropped_total + sum(c.dropped for c in self._clients),
            "malformed": self.malformed,
            "pending_commands": len(self._pending),
            "handover_lag_ms_max_60s": round(self.handover_lag_ms(), 3),
        }
