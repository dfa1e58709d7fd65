"""Bus messages parsed once: the bounded per-key mailbox, the parse, and the ingest thread that feeds its sinks.

One :class:`BusIngest` per process that reads telemetry and events: in ``glider serve`` and ``glider up`` the
recorder (:mod:`server.records.recorder`) and the service's fleet view (:mod:`server.service.ingest` hands the
batches to the event loop) are both **sinks** of it, so each payload is copied, validated (pydantic) and
parsed once, on the ingest thread, whoever reads it; ``glider record`` runs one for its recorder alone. A sink
is called on the ingest thread with each parsed batch and must not block (the recorder and the fleet view only
enqueue it).

Zenoh callbacks (Zenoh's threads) only copy a payload into a :class:`KeyedMailbox`: a bounded queue **per key**
that drops the oldest message of that key when it is full (a flood on one key never evicts another glider's
records), refuses new keys past ``max_keys`` and payloads past ``max_payload_bytes``, and counts all of it. A
record dropped there shows in its dive as a seq gap (the recorder) and in ``/api/health`` as ``bus_dropped``.

The thread drains telemetry at most every ``DRAIN_PERIOD_S`` (5 ms), ``COALESCE_S`` after the sample that
woke it, so that a fleet's tick is one batch for every sink, not one per record (each batch costs the fleet
view a wake-up of the event loop); an event (a command's ack) is drained at once. The parsing
is bounded, because it competes with everything else of the process for the GIL:

* of a key whose glider is not known (:attr:`BusIngest.known`), the newest item of a drain is parsed first;
  only when it is valid (a new real glider's first records, not junk) are the key's other items parsed too, in
  order; else they are dropped, counted. At most ``MAX_NEW_KEYS`` such keys are parsed per drain; the items of
  the other new keys go back to the mailbox for the next drain (still bounded by it), so a fleet that appears
  at once (100 gliders in one second) loses none of its first records while a flood of invented ids costs a
  bounded parse rate;
* when a drain finds the mailbox overrun (items dropped since the previous drain) or large (``BUSY_ITEMS``:
  a flood, not a fleet's tick), the thread pauses twice as long as that drain took to parse, at least
  ``BUSY_PAUSE_S``, so a flood costs at most about a third of a core of parsing and otherwise collects (dropped
  per key) in the mailbox. A fleet's normal burst (100 gliders on one tick) is far below both. The mailbox's
  bounds are for memory, not for the parse: ``PER_KEY`` (4096) items a key and ``MAX_ITEMS`` (100,000) in all,
  so that a vehicle's burst (a bridge catching up after a link outage, a fast replay, a test's loop) is parsed
  whole, however the threads are scheduled.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import zenoh

from server.bus import name_os_thread, undeclare_all
from server.schema import ALL_EVENTS, ALL_TELEMETRY, EVENT, Telemetry, glider_of_key

log = logging.getLogger(__name__)

MAX_PAYLOAD_BYTES = 64 * 1024  # a telemetry record with a 50-step horizon is ~3 KiB
PER_KEY = 4096  # items kept per key between two drains: a vehicle's burst (a bridge catching up, a fast replay)
MAX_ITEMS = 100_000  # items kept in all (the recorder's ring channels held 100,000 before this ingest)
MAX_NEW_KEYS = 64  # keys of gliders not known, parsed per drain (the newest item of each first)
COALESCE_S = 0.002  # after a wake, the drain waits this long for the rest of a burst ...
DRAIN_PERIOD_S = 0.005  # ... and comes at most this often
BUSY_ITEMS = 512  # a drain this large is a flood, not a fleet's tick ...
BUSY_PAUSE_S = 0.01  # ... and the next drain waits at least this long


class KeyedMailbox:
    """Bounded, thread-safe queues per key; the oldest item of a key is dropped when that key's queue is full.

    Parameters
    ----------
    per_key
        Items kept per key between two drains.
    max_keys
        Distinct keys kept between two drains; an item of a new key past this is refused (counted as dropped).
    max_items
        Items kept in all; past it the oldest item of the offering key is dropped, counted, if that key holds at
        least its share (``max_items`` / keys): the memory bound, whatever the number of keys (at most twice
        ``max_items`` are held: the keys below their share hold less than ``max_items`` together).
    """

    def __init__(self, per_key: int = 32, max_keys: int = 4096, max_items: int | None = None) -> None:
        if per_key < 1 or max_keys < 1:
            raise ValueError(f"per_key and max_keys must be >= 1, got {per_key}, {max_keys}")
        self.per_key, self.max_keys = per_key, max_keys
        self.max_items = max_items if max_items is not None else per_key * max_keys
        self._items = 0
        self._queues: dict[Any, deque[Any]] = {}
        self._lock = threading.Lock()
        self.dropped = 0  # items dropped: the oldest of a full key, or a new key past max_keys
        self.oversize = 0  # payloads refused for their size before any copy

    def offer(self, key: Any, item: Any) -> None:
        with self._lock:
            q = self._queues.get(key)
            if q is None:
                if len(self._queues) >= self.max_keys:
                    self.dropped += 1
                    return
                q = self._queues[key] = deque()
            # Past the total, only a key holding at least its share of it (max_items / keys) loses its oldest: the
            # keys that flood pay, and a vehicle's few records between two drains are kept (refusing them, as the
            # total once did, lost real gliders' records to a flood of invented ids: docs/performance.md).
            if len(q) >= self.per_key or (self._items >= self.max_items
                                          and len(q) * len(self._queues) >= self.max_items):
                q.popleft()
                self.dropped += 1
                self._items -= 1
            q.append(item)
            self._items += 1

    def put_back(self, items: Iterable[tuple[Any, Any]]) -> None:
        """Return drained items (oldest first per key) to the front: before what arrived since, and first in the
        next drain; the per-key and key-count bounds still hold (the oldest dropped, counted)."""
        back: dict[Any, deque[Any]] = {}
        for key, item in items:
            back.setdefault(key, deque()).append(item)
        with self._lock:
            for key, q in self._queues.items():
                if key in back:
                    back[key].extend(q)
                elif len(back) < self.max_keys:
                    back[key] = q
                else:
                    self.dropped += len(q)
            for q in back.values():
                while len(q) > self.per_key:
                    q.popleft()
                    self.dropped += 1
            self._queues = back
            self._items = sum(len(q) for q in back.values())

    def count_dropped(self, n: int) -> None:
        with self._lock:
            self.dropped += n

    def refuse_oversize(self) -> None:
        with self._lock:
            self.oversize += 1

    def drain(self) -> list[tuple[Any, Any]]:
        """Everything queued, oldest first within each key."""
        with self._lock:
            queues, self._queues, self._items = self._queues, {}, 0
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
    """One refused bus message: ``why`` is ``"malformed"`` or ``"mismatch"`` (its glider is not its key's).

    ``error`` renders (``str``) only when a warning is written: a junk flood must not pay for pydantic's error
    text. ``raw`` is the payload, so that a reader can attribute it (the recorder: to the dive it names)."""

    key: str
    why: str
    error: Any
    raw: bytes = b""

    @property
    def detail(self) -> str:
        text = str(self.error)
        return text.splitlines()[0] if text else ""

    def __str__(self) -> str:
        return self.detail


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
        return Refused(key, "malformed", exc, item if isinstance(item, bytes) else b"")
    if msg.glider != glider:
        return Refused(key, "mismatch", f"{leaf} of {msg.glider!r} on the key of {glider!r}", item)
    return Parsed("telemetry" if leaf == "telemetry" else "event", glider, msg, raw)


Batch = list[Parsed | Refused]
Sink = Callable[[Batch], None]


class BusIngest:
    """The Zenoh callbacks and the ingest thread; each parsed batch goes to every sink (see the module docstring).

    Parameters
    ----------
    sinks
        Called on the ingest thread with each parsed batch, in order; must not block. More can be added
        (:meth:`add_sink`) and removed while it runs.
    per_key, max_keys, max_items, max_payload_bytes
        Bounds of the mailbox (see :class:`KeyedMailbox`) and of one payload, bytes.
    known
        Whether a glider is known (its keys' items are all parsed); settable while it runs.
    name
        The ingest thread's name (also in the OS: ``threads_cpu`` of the benches).
    """

    def __init__(self, sinks: Iterable[Sink] = (), *, per_key: int = PER_KEY, max_keys: int = 4096,
                 max_items: int = MAX_ITEMS, max_payload_bytes: int = MAX_PAYLOAD_BYTES,
                 known: Callable[[str], bool] = lambda glider: True, name: str = "bus-ingest") -> None:
        self._sinks: tuple[Sink, ...] = tuple(sinks)
        self.known = known
        self.name = name
        self.mailbox = KeyedMailbox(per_key, max_keys, max_items)
        self.max_payload_bytes = max_payload_bytes
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._declared: list[Any] = []
        self._urgent = False  # an event waits: drain without the coalescing wait

    # --- sinks and subscriptions ----------------------------------------------------------------------------
    def add_sink(self, sink: Sink) -> None:
        self._sinks = (*self._sinks, sink)  # a new tuple: the ingest thread reads the attribute once a batch

    def remove_sink(self, sink: Sink) -> None:
        self._sinks = tuple(s for s in self._sinks if s != sink)

    def subscribe(self, session: zenoh.Session) -> BusIngest:
        """Declare the telemetry and event subscribers of ``session`` (undeclared by :meth:`stop`)."""
        self._declared += [session.declare_subscriber(ALL_TELEMETRY, self.on_sample),
                           session.declare_subscriber(ALL_EVENTS, self.on_sample)]
        return self

    # --- Zenoh threads --------------------------------------------------------------------------------------
    def on_sample(self, sample: zenoh.Sample) -> None:
        if len(sample.payload) > self.max_payload_bytes:
            self.mailbox.refuse_oversize()
            return
        key = str(sample.key_expr)
        self.mailbox.offer(key, sample.payload.to_bytes())
        if key.endswith("/event"):
            self._urgent = True  # an ack is waited for: no coalescing wait for it
        if not self._wake.is_set():  # a flag read, not Event.set's lock and notify, for all but the first
            self._wake.set()

    def on_alive(self, sample: zenoh.Sample) -> None:
        self.mailbox.offer(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        if not self._wake.is_set():
            self._wake.set()

    # --- the ingest thread ----------------------------------------------------------------------------------
    def start(self) -> BusIngest:
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Undeclare the subscribers, parse and deliver what waits, and end the thread."""
        undeclare_all(self._declared)
        self._declared = []
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    def wake(self) -> None:
        self._wake.set()

    def _run(self) -> None:
        name_os_thread(self.name)
        dropped_before, last = 0, 0.0
        while True:
            self._wake.wait()
            # A burst (a fleet's tick: 100 records within a few ms) in one drain, not one per sample: each drain
            # costs its sinks a hand-over (the loop's wake-up among them) whatever its size. An event (a command's
            # ack, which a REST answer waits for) is not held back; liveliness waits with the telemetry (a glider
            # that appears with its first record, not before it).
            if not self._urgent:
                self._stop.wait(max(COALESCE_S, last + DRAIN_PERIOD_S - time.monotonic()))
            self._urgent = False
            last = time.monotonic()
            self._wake.clear()  # before draining: an offer during the drain wakes the next round
            stopping = self._stop.is_set()  # set before the wake of stop(): this drain is the last
            t0 = time.perf_counter()
            n = self.drain_once()
            if stopping:
                return
            dropped = self.mailbox.dropped
            if n >= BUSY_ITEMS or dropped != dropped_before:
                # a flood: let it collect (bounded, dropped per key) while this thread leaves the GIL alone
                self._stop.wait(max(BUSY_PAUSE_S, 2.0 * (time.perf_counter() - t0)))
                self._wake.set()
            dropped_before = dropped

    def drain_once(self) -> int:
        """Drain the mailbox, parse what is worth it and hand the batch to every sink; the items drained."""
        items = self.mailbox.drain()
        batch: Batch = self._parse(items)
        if batch:
            for sink in self._sinks:
                try:
                    sink(batch)
                except Exception:  # a bug in one reader must not stop the others or the ingest
                    log.exception("a bus reader failed on a batch")
        return len(items)

    def _parse(self, items: list[tuple[str, Any]]) -> Batch:
        """Parse ``items``; of keys of gliders not known, see the module docstring (dropped ones counted, the
        new keys past ``MAX_NEW_KEYS`` put back)."""
        out: Batch = []
        new: dict[str, list[Any]] = {}
        known = self.known
        for key, item in items:
            parts = key.split("/")
            # Liveliness is sent once per change (never dropped here); the fleet's maximum bounds it.
            if len(parts) == 3 and (parts[2] == "alive" or known(parts[1])):
                out.append(parse(key, item))
            else:
                new.setdefault(key, []).append(item)
        dropped = 0
        for i, (key, queued) in enumerate(new.items()):
            if i == MAX_NEW_KEYS:
                self.mailbox.put_back((k, item) for k, q in list(new.items())[i:] for item in q)
                self._wake.set()  # they wait for the next drain, not for the next sample
                break
            newest = parse(key, queued[-1])
            if isinstance(newest, Parsed):  # a real glider's records: all of them, in order
                out.extend(parse(key, item) for item in queued[:-1])
            else:
                dropped += len(queued) - 1
            out.append(newest)
        if dropped:
            self.mailbox.count_dropped(dropped)
        return out
