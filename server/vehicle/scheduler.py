"""Deadline scheduling: call a tick function at ``t0 + k * period_s`` on an injectable monotonic clock.

The vehicle runtime (:mod:`server.vehicle.runtime`) runs one :class:`Scheduler` thread per process, stepping every
vehicle of the fleet once per tick; tests drive it with a fake :class:`Clock`. See docs/interfaces.md
(Deadline scheduling).
"""
from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Protocol

log = logging.getLogger(__name__)


class Clock(Protocol):
    """Monotonic time for the scheduler (injectable, so that tests run ten minutes in milliseconds)."""

    def now(self) -> float:
        """Seconds on a monotonic scale."""
        ...

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        """Return at ``now() >= t``, or earlier once ``stop`` is set."""
        ...


class MonotonicClock:
    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        delay = t - time.monotonic()
        if delay > 0.0:
            stop.wait(delay)


class Scheduler:
    """Calls ``tick(k, missed)`` for k = 0, 1, 2, ... at deadlines ``t0 + k * period_s``.

    Deadlines are absolute, so lateness never accumulates: a slow tick delays the next one, then the schedule
    catches up. ``missed`` is true when tick k started more than one period after its deadline. Only when the
    schedule is hopelessly behind (more than ``resync_after_s``, e.g. after the process was suspended) is it
    re-anchored at the current time instead of bursting through the backlog (counted in ``resyncs``).
    ``period_s = 0`` runs as fast as possible.
    """

    def __init__(self, tick: Callable[[int, bool], None], *, period_s: float, clock: Clock | None = None,
                 resync_after_s: float = 1.0) -> None:
        if not (math.isfinite(period_s) and period_s >= 0.0):
            raise ValueError(f"period_s must be finite and >= 0, got {period_s!r}")
        self.tick = tick
        self.period_s = period_s
        self.clock = clock if clock is not None else MonotonicClock()
        self.resync_after_s = max(resync_after_s, period_s)
        self.misses = 0
        self.resyncs = 0
        self.ticks = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def run(self, max_ticks: int | None = None) -> None:
        """Run in the calling thread until :meth:`stop` (or ``max_ticks`` ticks)."""
        clock, period = self.clock, self.period_s
        t0 = clock.now()
        for k in itertools.count():
            if self._stop.is_set() or (max_ticks is not None and k >= max_ticks):
                return
            missed = False
            if period > 0.0:
                deadline = t0 + k * period
                clock.sleep_until(deadline, self._stop)
                if self._stop.is_set():
                    return
                late = clock.now() - deadline
                if late > self.resync_after_s:
                    self.resyncs += 1
                    t0 += late  # drop the backlog: the next deadlines follow from now
                missed = late > period
                self.misses += missed
            self.tick(k, missed)
            self.ticks = k + 1

    def start(self, name: str = "glider-scheduler") -> None:
        self._thread = threading.Thread(target=self.run, name=name, daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("scheduler thread did not stop within %.1f s", timeout_s)
