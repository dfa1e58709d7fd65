"""The bus -> loop path of the operator service: parsed off the event loop, bounded per key, one batch at a time.

The fleet view reads the bus through a :class:`server.ingest.BusIngest` (its own, or in ``glider serve``/``up``
the one it shares with the recorder: each payload is parsed once, on the ingest thread). :class:`LoopHandover`
is the fleet view's sink of it: the parsed batches wait in a bounded :class:`~server.ingest.KeyedMailbox` (per
key, the oldest dropped and counted) and the loop applies them **one batch at a time**: the next hand-over is
scheduled only after the loop has applied the previous one, and takes everything that waits then. A flood that
outruns the loop therefore piles up nowhere but in bounded per-key queues, where it is dropped and counted:
REST answers never queue behind a million junk puts (``bench/flood.py``), and the ingest thread never waits for
the loop (the recorder, its other sink, goes on recording while the loop is busy).
"""
from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import deque
from collections.abc import Callable

from server.ingest import Batch, KeyedMailbox, Refused

log = logging.getLogger(__name__)


class LoopHandover:
    """A sink of a :class:`~server.ingest.BusIngest` that runs ``apply(batch)`` on ``loop``, one batch at a time.

    Parameters
    ----------
    loop
        The serving asyncio loop.
    apply
        Called on the loop with each batch; must not block.
    per_key, max_keys
        Bounds of what waits for the loop (see :class:`~server.ingest.KeyedMailbox`).
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, apply: Callable[[Batch], None], *, per_key: int = 32,
                 max_keys: int = 4096) -> None:
        self.loop, self._apply = loop, apply
        self.waiting = KeyedMailbox(per_key, max_keys)
        self._lock = threading.Lock()
        self._busy = False  # a hand-over is scheduled or running on the loop
        self._lags: deque[list[float]] = deque(maxlen=60)  # [second, worst hand-over delay in it (ms)]

    # --- the ingest thread ----------------------------------------------------------------------------------
    def __call__(self, batch: Batch) -> None:
        for item in batch:
            self.waiting.offer(item.key if isinstance(item, Refused) else (item.glider, item.kind), item)
        if self._claim():
            try:
                self.loop.call_soon_threadsafe(self._on_loop, time.perf_counter())
            except RuntimeError:  # the loop is closed: the service is shutting down
                pass

    def _claim(self) -> bool:
        """Take the one hand-over slot if something waits and no hand-over is under way."""
        with self._lock:
            if self._busy or not len(self.waiting):
                return False
            self._busy = True
            return True

    @property
    def busy(self) -> bool:
        return self._busy

    # --- the loop -------------------------------------------------------------------------------------------
    def _on_loop(self, t_handed: float) -> None:
        self._note_lag((time.perf_counter() - t_handed) * 1e3)
        try:
            self._apply([item for _, item in self.waiting.drain()])
        except Exception:  # a bug in one handler must not stop the ingest
            log.exception("applying bus messages failed")
        finally:
            with self._lock:
                self._busy = False
            if self._claim():  # what came while the loop applied this batch: the next one, after other work
                self.loop.call_soon(self._on_loop, time.perf_counter())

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
