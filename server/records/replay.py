"""The replay engine: one recorded dive played back at its original relative time divided by ``speed``.

:class:`Replay` plays the records and events of a :class:`~server.records.replay_dive.ReplayDive` between
``from_s`` and ``to_s`` (the dive's ``t_s``) through a ``publish(kind, message)`` callback, on a thread of its
own; :mod:`server.records.replay_bus` puts them on the bus, a test can collect them. Nothing here knows Zenoh.

**Time.** The schedule is anchored: an item of dive time ``t`` is due at ``anchor_mono + (t - anchor_t) / speed``
on the injectable monotonic :class:`Clock`, and the thread sleeps until the next item's due time (never by
adding sleeps, so lateness never accumulates: 60 s of dive at 10x ends 6.0 s after it started, plus the last
wake-up's latency). When the thread is late (100x and more, a loaded machine) it publishes every item already due
in one go, in order, up to :data:`BATCH` per turn: it catches up, it never skips. Each published item's lateness
(actual - planned, s) is kept for :meth:`Replay.status` and the bench.

**Control** (any thread): :meth:`pause` holds the position, :meth:`resume` goes on from it, :meth:`set_speed`
re-anchors at the current position (no jump), :meth:`seek` moves to a time in the window. After a seek, and at
the start of every pass, the last record at or before that time is published at once ("primed"): every signal
shows its value then, never a blank or a value from before the seek; events after that time follow as they
fall due. With ``loop`` the window restarts at its end, the next pass anchored where the previous one was due to
end (so the period is exact); without, the replay waits at its end (``finished``) until a seek or :meth:`stop`.

**Damage** (:mod:`server.records.replay_dive`): the window ends where the file is damaged; the ``on_damage``
callback is called once, with where and why, when the replay reaches it (or at the start if the window is
already cut by it).
"""
from __future__ import annotations

import collections
import io
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any, Literal, Protocol

from pydantic import BaseModel

from server.records.replay_dive import CHUNK_ROWS, Damage, ReplayDive
from server.schema import Telemetry

log = logging.getLogger(__name__)

BATCH = 256  # items published at most per turn of the thread, when it is behind (then the control calls run)
LATENESS_KEPT = 100_000
MIN_SPEED, MAX_SPEED = 0.25, 1000.0
State = Literal["ready", "playing", "paused", "finished", "stopped"]
Kind = Literal["telemetry", "event"]


class Clock(Protocol):
    """Monotonic time (injectable: a test runs a minute of replay in milliseconds)."""

    def now(self) -> float:
        ...

    def sleep_until(self, t: float, wake: threading.Event) -> None:
        """Return at ``now() >= t``, or earlier once ``wake`` is set."""
        ...


class MonotonicClock:
    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float, wake: threading.Event) -> None:
        delay = t - time.monotonic()
        if delay > 0.0:
            wake.wait(delay)


def check_speed(speed: float) -> float:
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and MIN_SPEED <= speed <= MAX_SPEED):
        raise ValueError(f"speed must be in [{MIN_SPEED:g}, {MAX_SPEED:g}], got {speed!r}")
    return float(speed)


class Replay:
    """Play ``dive`` from ``from_s`` to ``to_s`` (default: all of it) at ``speed`` (see the module docstring).

    Parameters
    ----------
    dive
        The opened dive.
    publish
        ``publish(kind, message)``, ``kind`` ``"telemetry"`` (the recorded :class:`~server.schema.Telemetry`,
        unchanged) or ``"event"``; called on the replay's thread, in time order.
    speed
        Dive seconds per second of the clock, in [0.25, 1000].
    from_s, to_s
        The window, in the dive's ``t_s``, s; clamped to the records' span. ``ValueError`` if it holds no record.
    loop
        Start again at ``from_s`` after ``to_s``.
    on_damage
        Called once with the :class:`Damage` when the replay reaches a damaged line.
    clock
        Monotonic clock (:class:`MonotonicClock` by default).
    """

    def __init__(self, dive: ReplayDive, publish: Callable[[Kind, BaseModel], None], *, speed: float = 1.0,
                 from_s: float | None = None, to_s: float | None = None, loop: bool = False,
                 on_damage: Callable[[Damage], None] | None = None, clock: Clock | None = None) -> None:
        self.dive = dive
        self.index = dive.index
        self.publish = publish
        self.on_damage = on_damage
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.speed = check_speed(speed)
        self.loop = bool(loop)
        self.start_s, self.end_s = self._window(from_s, to_s)
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._file: io.BufferedReader | None = None
        self.state: State = "ready"
        self._anchor_mono = 0.0
        self._anchor_t = self.start_s
        self._pause_t: float | None = None
        self._prime_at: float | None = self.start_s  # publish the record in force at this time first
        self._reanchor = True
        self._row = 0  # next record to publish
        self._event = 0  # next event to publish
        self._buf: list[Telemetry] = []
        self._buf_start = 0
        self._damage_told = False
        self.last: Telemetry | None = None  # the last record published
        self.records = 0
        self.events = 0
        self.loops = 0
        self.seeks = 0
        self.lateness: collections.deque[float] = collections.deque(maxlen=LATENESS_KEPT)

    def _window(self, from_s: float | None, to_s: float | None) -> tuple[float, float]:
        lo, hi = self.dive.t_first, self.dive.t_last
        start = lo if from_s is None else max(float(from_s), lo)
        end = hi if to_s is None else min(float(to_s), hi)
        if not (math.isfinite(start) and math.isfinite(end)) or start > end:
            raise ValueError(f"the window from_s={from_s} to_s={to_s} holds no record: the dive's records span "
                             f"t_s {lo:g} .. {hi:g} s")
        return start, end

    # --- life cycle -------------------------------------------------------------------------------------------
    def start(self) -> Replay:
        """Start playing on a thread of its own."""
        with self._lock:
            self._file = self.index.path.open("rb")
            self._anchor_mono, self.state = self.clock.now(), "playing"
        self._thread = threading.Thread(target=self._run, name=f"replay-{self.dive.dive}"[:60], daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        with self._lock:
            if self.state == "stopped":
                return
            self.state = "stopped"
            self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None

    # --- control (any thread) ---------------------------------------------------------------------------------
    def pause(self) -> None:
        with self._lock:
            if self.state in ("playing", "finished") and self._pause_t is None:
                self._pause_t = self._position()
                if self.state == "playing":
                    self.state = "paused"
                self._wake.set()

    def resume(self) -> None:
        with self._lock:
            if self._pause_t is None:
                return
            self._anchor_t, self._anchor_mono = self._pause_t, self.clock.now()
            self._pause_t = None
            if self.state == "paused":
                self.state = "playing"
            self._wake.set()

    def set_speed(self, speed: float) -> None:
        speed = check_speed(speed)
        with self._lock:
            self._anchor_t, self._anchor_mono = self._position(), self.clock.now()
            self.speed = speed
            self._wake.set()

    def seek(self, t_s: float) -> None:
        """Go to dive time ``t_s`` (in the window; ``ValueError`` otherwise): the last record at or before it is
        published at once, then play goes on from there (or stays paused there)."""
        with self._lock:
            if not (math.isfinite(t_s) and self.start_s <= t_s <= self.end_s):
                raise ValueError(f"seek_s must be in the window {self.start_s:g} .. {self.end_s:g} s, got {t_s!r}")
            self._anchor_t, self._anchor_mono = float(t_s), self.clock.now()
            if self._pause_t is not None:
                self._pause_t = float(t_s)
            self._prime_at, self._reanchor = float(t_s), True
            self.seeks += 1
            if self.state == "finished":
                self.state = "paused" if self._pause_t is not None else "playing"
            self._wake.set()

    # --- reads ------------------------------------------------------------------------------------------------
    def _position(self) -> float:
        """The dive time now (under the lock), within the window."""
        if self._pause_t is not None:
            t = self._pause_t
        elif self.state == "finished":
            t = self.end_s
        elif self.state == "playing":
            t = self._anchor_t + (self.clock.now() - self._anchor_mono) * self.speed
        else:
            t = self._anchor_t
        return min(max(t, self.start_s), self.end_s)

    def position_s(self) -> float:
        with self._lock:
            return self._position()

    def status(self) -> dict[str, Any]:
        """State, position and counts (what ``GET /api/replays`` and the CLI show)."""
        with self._lock:
            late = sorted(self.lateness)
            damage = (self.index.damage or self.dive.events.damage) if self._damage_told else None

            def pct(q: float) -> float | None:
                return late[min(len(late) - 1, int(q * len(late)))] if late else None

            return {"state": self.state, "t_s": self._position(), "from_s": self.start_s, "to_s": self.end_s,
                    "speed": self.speed, "paused": self._pause_t is not None, "loop": self.loop,
                    "records": self.records, "events": self.events, "loops": self.loops, "seeks": self.seeks,
                    "lateness_p50_s": pct(0.5), "lateness_p99_s": pct(0.99), "lateness_max_s": late[-1] if late
                    else None, "stopped_at": damage.as_dict() if damage is not None else None}

    # --- the thread -------------------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while True:
                with self._lock:
                    if self.state == "stopped":
                        return
                    self._wake.clear()
                    due = self._turn()
                if due is None:
                    self._wake.wait()
                elif due > 0.0:
                    self.clock.sleep_until(due, self._wake)
        except Exception:  # a bug must end this replay with a log line, never silently
            log.exception("replay of %s failed", self.dive.dive)
            with self._lock:
                self.state = "stopped"

    def _turn(self) -> float | None:
        """Publish what is due; the clock time to wake at (0: at once, ``None``: when told)."""
        if self._prime_at is not None:
            self._prime(self._prime_at, reanchor=self._reanchor)
        if self._pause_t is not None or self.state != "playing":
            return None
        now = self.clock.now()
        published = 0
        while published < BATCH:
            nxt = self._next()
            if nxt is None or self._due(nxt[0]) > now:  # due times, as slept to (no rounding through t_s)
                break
            self._emit(nxt)
            published += 1
        if published == BATCH:
            return 0.0
        nxt = self._next()
        if nxt is not None:
            return self._due(nxt[0])
        end_due = self._due(self.end_s)  # the pass ends at end_s (its records and events all out)
        if self.clock.now() < end_due:
            return end_due
        self._tell_damage()
        if self.loop and self.end_s > self.start_s:
            self.loops += 1
            self._anchor_mono, self._anchor_t = end_due, self.start_s
            self._prime_at, self._reanchor = self.start_s, False
            return 0.0
        self.state = "finished"
        return None

    def _due(self, t_s: float) -> float:
        return self._anchor_mono + (t_s - self._anchor_t) / self.speed

    def _prime(self, t_s: float, reanchor: bool) -> None:
        """Position the cursors at ``t_s`` and publish the last record at or before it; with ``reanchor`` (a
        start or a seek, not a loop: its anchor is where the last pass was due to end), the schedule starts
        when that record is out (reading its chunk must not make the next ones late)."""
        self._prime_at = None
        i = max(self.index.last_at_or_before(t_s), 0)
        rec = self._record(i, chunk=1)  # that row alone: a seek answers in one row's parse, not a chunk's
        if rec is None:  # that row is refused: the index now ends before it
            i = len(self.index) - 1
            rec = self._record(i, chunk=1)
        self._row = i + 1
        if rec is not None:
            self._publish("telemetry", rec, None)
        self._event = self.dive.events.first_at_or_after(t_s)
        if reanchor:
            self._anchor_t, self._anchor_mono = t_s, self.clock.now()

    def _next(self) -> tuple[float, Kind, int] | None:
        """The next item in the window: (t_s, kind, index); events first at equal times (as a vehicle puts an
        ack before the record of the step that applies it)."""
        ev = self.dive.events
        e_t = ev.t_s[self._event] if self._event < len(ev.t_s) else math.inf
        r_t = float(self.index.t_s[self._row]) if self._row < len(self.index) else math.inf
        t, kind, i = (e_t, "event", self._event) if e_t <= r_t else (r_t, "telemetry", self._row)
        if t > self.end_s:
            return None
        return t, kind, i  # type: ignore[return-value]

    def _emit(self, item: tuple[float, Kind, int]) -> None:
        t_s, kind, i = item
        planned = self._due(t_s)
        if kind == "event":
            self._event += 1
            self._publish("event", self.dive.events.events[i], planned)
            return
        rec = self._record(i)
        if rec is None:  # the row is refused: the window now ends before it (see _record)
            return
        self._row += 1
        self._publish("telemetry", rec, planned)

    def _publish(self, kind: Kind, msg: BaseModel, planned: float | None) -> None:
        """Hand one item over; ``planned`` is its due time (``None`` for a primed record: due now)."""
        if planned is not None:
            self.lateness.append(self.clock.now() - planned)
        self.publish(kind, msg)
        if kind == "telemetry":
            self.records += 1
            self.last = msg  # type: ignore[assignment]
        else:
            self.events += 1

    def _record(self, i: int, chunk: int = CHUNK_ROWS) -> Telemetry | None:
        """Record ``i``, parsed ``chunk`` rows at a time; ``None`` if it is refused (the index is then cut)."""
        if not (self._buf_start <= i < self._buf_start + len(self._buf)):
            stop = min(i + chunk, len(self.index))
            recs, damage = self.index.records(i, stop, self._file)
            self._buf, self._buf_start = recs, i
            if damage is not None:
                self.index.truncate(i + len(recs), damage)
                self.end_s = min(self.end_s, float(self.index.t_s[-1])) if len(self.index) else self.start_s
                self._tell_damage()
        k = i - self._buf_start
        return self._buf[k] if 0 <= k < len(self._buf) else None

    def _tell_damage(self) -> None:
        """Say once where the replay stops short of the file's end (when it reaches that point)."""
        damage = self.index.damage or self.dive.events.damage
        if damage is None or self._damage_told:
            return
        if self.index.damage is not None and self.end_s < float(self.index.t_s[-1]):
            return  # the window ends before the damage: nothing is cut from what was asked
        self._damage_told = True
        log.warning("%s: %s", self.dive.dive, damage.sentence())
        if self.on_damage is not None:
            self.on_damage(damage)
