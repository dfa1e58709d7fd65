"""The bus -> loop path of the operator service: bounded per key, parsed off the event loop.

Zenoh callbacks (Zenoh's threads) only copy a payload into a :class:`KeyedMailbox`: a bounded queue **per key**
that drops the oldest message of that key when it is full (a flood on one key never evicts another glider's
records), refuses new keys past ``max_keys`` and payloads past ``max_payload_bytes``, and counts all of it. One
ingest thread drains the mailbox, parses and validates every payload (pydantic, JSON) and hands the parsed batch
to the asyncio loop; the loop only applies parsed messages (state updates, fan-out). The thread hands over one
batch at a time and waits until the loop has applied it, so a flood that outruns the loop piles up nowhere but in
the bounded mailbox, where it is dropped and counted: REST answers never queue behind a million junk puts
(``bench/flood.py``).

The parsing itself is bounded too, because it competes with the loop for the GIL: of a key whose glider the fleet
does not know, only the newest item of a drain is parsed, and at most ``MAX_NEW_KEYS`` such keys per drain
(liveliness excepted: it comes once per change), so a flood of invented ids costs a bounded parse rate; after a
large drain (``BUSY_ITEMS``), the thread pauses ``BUSY_PAUSE_S`` before the next one, so that a flood collects
(and is dropped per key) in the mailbox instead of being parsed as fast as it arrives. A fleet's normal burst
(100 gliders on one tick) is far below that.
"""
from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from server.bus import name_os_thread
from server.schema import EVENT, Telemetry, glider_of_key

log = logging.getLogger(__name__)

MAX_PAYLOAD_BYTES = 64 * 1024  # a telemetry record with a 50-step horizon is ~3 KiB
MAX_NEW_KEYS = 64  # keys of gliders the fleet does not know, parsed per drain (the newest item of each)
BUSY_ITEMS = 512  # a drain this large is a flood, not a fleet's tick ...
BUSY_PAUSE_S = 0.01  # ... and the next drain waits this long


class KeyedMailbox:
    """Bounded, thread-safe queues per key; the oldest item of a key is dropped when that key's queue is full.

    Parameters
    ----------
    per_key
        Items kept per key between two drains.
    max_keys
        Distinct keys kept between two drains; an item of a new key past this is refused (counted as dropped).
    """

    def __init__(self, per_key: int = 32, max_keys: int = 4096) -> None:
        if per_key < 1 or max_keys < 1:
            raise ValueError(f"per_key and max_keys must be >= 1, got {per_key}, {max_keys}")
        self.per_key, self.max_keys = per_key, max_keys
        self._queues: dict[str, deque[Any]] = {}
        self._lock = threading.Lock()
        self.dropped = 0  # items dropped: the oldest of a full key, or a new key past max_keys
        self.oversize = 0  # payloads refused for their size before any copy

    def offer(self, key: str, item: Any) -> None:
        with self._lock:
            q = self._queues.get(key)
            if q is None:
                if len(self._queues) >= self.max_keys:
                    self.dropped += 1
                    return
                q = self._queues[key] = deque()
            elif len(q) >= self.per_key:
                q.popleft()
                self.dropped += 1
            q.append(item)

    def count_dropped(self, n: int) -> None:
        with self._lock:
            self.dropped += n

    def refuse_oversize(self) -> None:
        with self._lock:
            self.oversize += 1

    def drain(self) -> list[tuple[str, Any]]:
        """Everything queued, oldest first within each key."""
        with self._lock:
            queues, self._queues = self._queues, {}
        return [(key, item) for key, q in queues.items() for item in q]

    def __len__(self) -> int:
        with self._lock:
            return sum(len(q) for q in self._queues.values())


@dataclass(frozen=True, slots=True)
class Parsed:
    """One valid bus message: ``kind`` is ``"telemetry"``, ``"event"`` or ``"alive"``."""

    kind: str
    glider: str
    message: Any  # Telemetry | Event model | bool (alive)
    raw: str  # the payload as text ("" for alive)


@dataclass(frozen=True, slots=True)
class Refused:
    """One refused bus message: ``why`` is ``"malformed"`` or ``"mismatch"`` (its glider is not its key's)."""

    key: str
    why: str
    detail: str


def parse(key: str, item: bytes | bool) -> Parsed | Refused:
    """Validate one mailbox item of ``key`` (ingest thread)."""
    leaf = key.rsplit("/", 1)[-1]
    try:
        glider = glider_of_key(key)
        if leaf == "alive":
            return Parsed("alive", glider, bool(item), "")
        assert isinstance(item, bytes)
        msg: Any = Telemetry.model_validate_json(item) if leaf == "telemetry" else EVENT.validate_json(item)
        raw = item.decode()
    except ValueError as exc:  # pydantic's ValidationError and UnicodeDecodeError are ValueErrors
        return Refused(key, "malformed", str(exc).splitlines()[0] if str(exc) else "")
    if msg.glider != glider:
        return Refused(key, "mismatch", f"{leaf} of {msg.glider!r} on the key of {glider!r}")
    return Parsed("telemetry" if leaf == "telemetry" else "event", glider, msg, raw)


Batch = list[Parsed | Refused]


class Ingest:
    """The Zenoh callbacks and the ingest thread; ``apply(batch)`` runs on ``loop``, one batch at a time.

    Parameters
    ----------
    loop
        The serving asyncio loop.
    apply
        Called on the loop with each parsed batch; must not block.
    per_key, max_keys, max_payload_bytes
        Bounds of the mailbox (see :class:`KeyedMailbox`) and of one payload, bytes.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, apply: Callable[[Batch], None], *, per_key: int = 32,
                 max_keys: int = 4096, max_payload_bytes: int = MAX_PAYLOAD_BYTES,
                 known: Callable[[str], bool] = lambda glider: True) -> None:
        self.loop, self._apply, self._known = loop, apply, known
        self.mailbox = KeyedMailbox(per_key, max_keys)
        self.max_payload_bytes = max_payload_bytes
        self._wake = threading.Event()
        self._idle = threading.Event()  # set while no batch waits on the loop
        self._idle.set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lags: deque[list[float]] = deque(maxlen=60)  # [second, worst hand-over delay in it (ms)]

    # --- Zenoh threads --------------------------------------------------------------------------------------
    def on_sample(self, sample: zenoh.Sample) -> None:
        if len(sample.payload) > self.max_payload_bytes:
            self.mailbox.refuse_oversize()
            return
        self.mailbox.offer(str(sample.key_expr), sample.payload.to_bytes())
        if not self._wake.is_set():  # a flag read, not Event.set's lock and notify, for all but the first
            self._wake.set()

    def on_alive(self, sample: zenoh.Sample) -> None:
        self.mailbox.offer(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        if not self._wake.is_set():
            self._wake.set()

    # --- the ingest thread ----------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="fleet-ingest", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._idle.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def _run(self) -> None:
        name_os_thread("fleet-ingest")
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()  # before draining: an offer during the drain wakes the next round
            # One batch on the loop at a time: while it waits, new messages collect (bounded) in the mailbox.
            while not self._idle.wait(0.5):
                if self._stop.is_set():
                    return
            items = self.mailbox.drain()
            batch: Batch = [parse(key, item) for key, item in self._worth_parsing(items)]
            if len(items) >= BUSY_ITEMS:
                self._stop.wait(BUSY_PAUSE_S)  # a flood: let it collect (bounded, dropped per key) meanwhile
                self._wake.set()
            if not batch or self._stop.is_set():
                continue
            self._idle.clear()
            try:
                self.loop.call_soon_threadsafe(self._on_loop, batch, time.perf_counter())
            except RuntimeError:  # the loop is closed: the service is shutting down
                return

    def _worth_parsing(self, items: list[tuple[str, Any]]) -> list[tuple[str, Any]]:
        """``items`` less, for keys of unknown gliders, all but the newest item and all past ``MAX_NEW_KEYS``
        such keys (counted as dropped)."""
        out: list[tuple[str, Any]] = []
        newest: dict[str, Any] = {}
        for key, item in items:
            parts = key.split("/")
            # Liveliness is sent once per change (never dropped here); the fleet's maximum bounds it.
            if len(parts) == 3 and (parts[2] == "alive" or self._known(parts[1])):
                out.append((key, item))
            else:
                newest[key] = item
        kept = list(newest.items())[:MAX_NEW_KEYS]
        self.mailbox.count_dropped(len(items) - len(out) - len(kept))
        return out + kept

    # --- the loop -------------------------------------------------------------------------------------------
    def _on_loop(self, batch: Batch, t_handed: float) -> None:
        self._note_lag((time.perf_counter() - t_handed) * 1e3)
        try:
            self._apply(batch)
        except Exception:  # a bug in one handler must not stop the ingest
            log.exception("applying bus messages failed")
        finally:
            self._idle.set()

    def _note_lag(self, lag_ms: float) -> None:
        """Keep the worst thread -> loop hand-over delay of each second, for the last minute."""
        second = float(int(time.monotonic()))
        if self._lags and self._lags[-1][0] == second:
            self._lags[-1][1] = max(self._lags[-1][1], lag_ms)
        else:
            self._lags.append([second, lag_ms])

    def lag_ms(self) -> float:
        """The worst delay between the ingest thread handing a batch over and the loop running it, last 60 s."""
        horizon = int(time.monotonic()) - 60
        return max((lag for second, lag in self._lags if second > horizon), default=0.0)
