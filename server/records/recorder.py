"""The dive recorder: every dive of every glider on the bus into ``<data>/dives/<dive>/`` and the catalog.

Threads: telemetry and events come **parsed** from a :class:`server.ingest.BusIngest` (validated once on its
thread: in ``glider serve``/``up`` the one the service's fleet view reads too, so the recorder never parses a
payload again, nor a junk flood; in ``glider record`` the recorder is its only reader; a recorder given none
runs one of its own). Its parsed batches wait in the recorder's bounded inbox (``RecorderOptions.inbox``
messages; past it the oldest batches go, counted in ``dropped``, and show as their dives' seq gaps, as do the
records the ingest's per-key mailbox drops when a flood overruns it); the inbox never waits for the service's
event loop. Changes and config answers come through a small :class:`server.bus.Inbox`. One writer thread does
everything else, on this **flush schedule**:

* every ``flush_period_s`` (0.1 s) it takes the parsed batches, appends the rows and events to
  their dive's files and hands them to the operating system (``flush``): a record put on the bus is on disk
  (in the page cache: it survives a kill of this process) at most ~0.1 s plus one cycle's work after it
  arrives, well inside the promised 0.2 s (the put -> flushed delay is measured, :meth:`Recorder.stats`);
* every ``meta_period_s`` (10 s, the dives' turns spread) it rewrites the ``meta.json`` of each dive that
  changed (atomically) and its catalog row (what the CSV says is recounted from it after a crash; only parse
  errors of the last 10 s can be missing then);
* Rerun has a thread of its own (:class:`server.records.rerun_live.RerunWorker`), so that opening a stream or
  sending to it never delays a CSV row: it sends each dive's new rows column-wise every ``rerun_period_s``
  (1 s, up to 0.2 s x open dives for a big fleet: one record batch per dive; Rerun's cost is per call, not
  per row);
* ``fsync`` only when a dive is closed: a power cut (not a process crash) can cost the last seconds the OS had
  not written yet.

A message the recorder cannot parse (not JSON, not the schema, a key and body of different gliders, a dive id
that is not a safe folder name) is not written; it is counted in its dive's ``parse_errors`` (the dive named
in the payload if readable, else the glider's current dive), or in the recorder's ``unattributed`` count, and
never stops the recorder. Telemetry between dives (``dive: null``) is counted as ``outside_dive``.

Dives end with the vehicle's ``dive`` end event (state ``ended``, files closed after a short grace for records
still in flight). If the recorder stops first (Ctrl-C), or a glider falls silent for ``idle_close_s``, the dive
is closed ``interrupted``. At start-up (:meth:`Recorder.start`) the recorder repairs what a crash left: a dive
still ``recording`` is recounted from its CSV (a torn last line is cut, with a warning), its ``recording.rrd``
is rebuilt from the CSV and events, and it is marked ``interrupted``. If records of an interrupted dive arrive
again (the vehicle kept diving), the recorder goes on appending to the same folder: the state goes back to
``recording``, ``resumes`` notes when, and the missing seqs are a gap with ``cause: "recorder down"``.

One recorder per data folder: a second one is refused (``RecorderBusy``; an ``flock`` the OS releases when the
holder dies, even by ``kill -9``).
"""
from __future__ import annotations

import collections
import csv
import fcntl
import json
import logging
import math
import os
import random
import threading
import time
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from server import bus
from server.ingest import Batch, BusIngest, Parsed, Refused
from server.records.catalog import Catalog
from server.records.dive_files import (
    DIVES_DIR,
    EVENTS_JSONL,
    RECORDING_RRD,
    TELEMETRY_CSV,
    DiveFileError,
    DiveFiles,
    catalog_fields,
    dive_dir,
    is_dive_id,
    iter_events,
    read_meta,
    scan_csv,
    write_json_atomic,
)
from server.records.rerun_live import RerunLive, RerunWorker, rebuild_rrd
from server.records.series_copy import SeriesCopier
from server.records.telemetry_csv import DEFAULT_HORIZON, drop_torn_tail, read_telemetry_csv
from server.schema import EVENT, AlarmEvent, DiveEvent, Telemetry, event_key, glider_of_key, telemetry_key

log = logging.getLogger(__name__)
_bad_input = bus.RateLimitedLog(log)

LOCK_FILE = "recorder.lock"
STATUS_FILE = "recorder.json"
STATUS_PERIOD_S = 2.0  # closing ended or idle dives and rewriting recorder.json
_CHANGE, _CONFIG, _ALARM = "change", "config", "alarm"


class RecorderBusy(RuntimeError):
    """Another recorder holds the data folder."""


@dataclass(frozen=True)
class RecorderOptions:
    """The recorder's schedule and bounds (module docstring).

    Parameters
    ----------
    flush_period_s
        Rows and events are handed to the OS at least this often, s (the promise is 0.2 s; keep it <= 0.15).
    meta_period_s
        ``meta.json`` and the catalog row of a changed dive are rewritten this often, s.
    rerun_period_s
        New rows go to a dive's Rerun stream this often, s.
    end_grace_s
        After a dive's end event its files stay open this long for records still in flight, s.
    idle_close_s
        A dive whose glider has sent nothing for this long is closed ``interrupted``, s.
    inbox
        Parsed messages waiting for the writer thread beyond this many: the oldest batches are dropped (counted;
        they show as gaps in their dive).
    query_config
        Ask each new dive's vehicle for its configuration (``glider/<id>/config``) for ``meta.json``.
    """

    flush_period_s: float = 0.1
    meta_period_s: float = 10.0  # an atomic rewrite costs ~0.3 ms: a fleet of 100 dives makes 10 a second
    rerun_period_s: float = 1.0
    end_grace_s: float = 3.0
    idle_close_s: float = 300.0
    inbox: int = 100_000
    query_config: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.flush_period_s <= 0.15:
            raise ValueError(f"flush_period_s must be in (0, 0.15] to keep the 0.2 s promise, got "
                             f"{self.flush_period_s}")


class _OpenDive:
    """A dive being recorded: its files and when it was last heard of."""

    def __init__(self, files: DiveFiles) -> None:
        self.files = files
        self.last_seen = time.monotonic()
        self.meta_due = 0.0
        self.metas = 0  # meta.json writes so far
        self.ending_at: float | None = None


class Recorder:
    """Record every dive seen on ``session`` into ``data_dir`` (see the module docstring).

    Parameters
    ----------
    session
        An open Zenoh session (the caller's; closed after :meth:`stop`).
    data_dir
        The data folder: ``catalog.sqlite`` (the ``catalog`` given) and ``dives/``.
    catalog
        The data folder's catalog (shared with the service's change history).
    rerun
        The live Rerun side (started by the caller); ``None`` writes no ``.rrd``.
    ingest
        A running bus ingest shared with the service (the recorder adds itself as a sink); by default the
        recorder runs its own on ``session`` (``recorder-ingest``).
    """

    def __init__(self, session: zenoh.Session, data_dir: Path, catalog: Catalog, rerun: RerunLive | None = None,
                 options: RecorderOptions | None = None, ingest: BusIngest | None = None) -> None:
        self.session = session
        self.data_dir = Path(data_dir)
        self.catalog = catalog
        self.rerun = rerun
        self.options = options if options is not None else RecorderOptions()
        self._rerun: RerunWorker | None = None
        self._inbox: bus.Inbox[tuple[str, str, Any]] = bus.Inbox(10_000)  # changes and config answers
        self._own_ingest = ingest is None
        self._ingest = ingest if ingest is not None else BusIngest(known=self.knows, name="recorder-ingest")
        self._batches: collections.deque[Batch] = collections.deque()  # parsed, from the ingest thread
        self._batch_lock = threading.Lock()
        self._queued = 0  # messages in _batches
        self._batch_dropped = 0
        self._open: dict[str, _OpenDive] = {}
        self._current: dict[str, str] = {}  # glider -> its dive being recorded
        self._pending_errors: collections.Counter[str] = collections.Counter()  # dive -> not yet in its meta
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock_fd: int | None = None
        self._configs = ThreadPoolExecutor(max_workers=2, thread_name_prefix="recorder-config")
        self._lags: collections.deque[float] = collections.deque(maxlen=200_000)
        self._flushed_times: list[float] = []  # wall_time (put time) of each row written this cycle
        self.counts: collections.Counter[str] = collections.Counter()
        self._next_status = 0.0
        self.started_wall = time.time()
        self.copies = SeriesCopier()  # closed dives' series.arrow, on a thread of its own (series_copy.py)

    # --- life cycle ---------------------------------------------------------------------------------------
    def start(self) -> Recorder:
        """Take the data folder, repair what a crash left, subscribe and start the writer thread."""
        (self.data_dir / DIVES_DIR).mkdir(parents=True, exist_ok=True)
        self._take_lock()
        self.recover()
        if self.rerun is not None:
            self._rerun = RerunWorker(self.rerun, self.options.rerun_period_s)
        self._ingest.add_sink(self.offer)
        if self._own_ingest:
            self._ingest.subscribe(self.session).start()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        log.info("recording every dive into %s", self.data_dir / DIVES_DIR)
        return self

    def stop(self) -> None:
        """Write what is waiting, close every open dive (``interrupted`` unless it ended) and let go."""
        if self._own_ingest:
            self._ingest.stop()  # what it holds is parsed and offered first
        self._ingest.remove_sink(self.offer)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(30)
            self._thread = None
        self._configs.shutdown(wait=False, cancel_futures=True)
        self._cycle(time.monotonic(), final=True)
        for dive in list(self._open):
            self._close(dive, "interrupted", "the recorder stopped while the dive went on")
        self.copies.stop()
        if self._rerun is not None:
            self._rerun.stop()
        self._write_status()
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _take_lock(self) -> None:
        fd = os.open(self.data_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RecorderBusy(f"another recorder is writing {self.data_dir} (it holds {LOCK_FILE})") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    # --- what other threads may call ----------------------------------------------------------------------
    def offer(self, batch: Batch) -> None:
        """A parsed batch of the bus ingest (its thread): queued for the writer thread, never blocking; past
        ``options.inbox`` messages the oldest batches are dropped (counted; their dives show the seq gaps)."""
        with self._batch_lock:
            self._batches.append(batch)
            self._queued += len(batch)
            while self._queued > self.options.inbox and len(self._batches) > 1:
                old = self._batches.popleft()
                self._queued -= len(old)
                self._batch_dropped += len(old)

    def _take_batches(self) -> list[Batch]:
        with self._batch_lock:
            batches, self._batches, self._queued = list(self._batches), collections.deque(), 0
        return batches

    def knows(self, glider: str) -> bool:
        """A glider being recorded (for an ingest of the recorder's own: its keys' items are all parsed)."""
        return glider in self._current

    def note_change(self, change: dict[str, Any]) -> None:
        """A change of the history (``ChangeRecord`` fields): appended to its dive's ``events.jsonl``."""
        self._inbox.offer((_CHANGE, str(change.get("glider")), change))

    def note_alarm(self, event: AlarmEvent) -> None:
        """An alarm the operator service raised or cleared (stale, lost: not on the bus): into its dive's
        ``events.jsonl`` beside the vehicle's own events."""
        self._inbox.offer((_ALARM, event.glider, event))

    def stats(self) -> dict[str, Any]:
        """Counts since the start and the put -> flushed delay of the last rows (s)."""
        # the q-th of the sorted delays, by index, without sorting 200,000 floats (35 ms; partition: 4 ms)
        lags = np.fromiter(self._lags, dtype=np.float64)
        n = len(lags)
        at = {q: min(n - 1, int(q * n)) for q in (0.5, 0.99)}
        if n:
            lags.partition(sorted(set(at.values())))

        def pct(q: float) -> float | None:
            return float(lags[at[q]]) if n else None

        rerun = {"dropped": self._rerun.dropped, "errors": self._rerun.errors} if self._rerun else None
        return {**{k: self.counts[k] for k in ("received", "written", "events", "parse_errors", "unattributed",
                                                "outside_dive", "changes")},
                "dropped": self._inbox.dropped + self._batch_dropped, "open_dives": len(self._open),
                "rerun": rerun,
                "flush_lag_s": {"n": n, "p50": pct(0.5), "p99": pct(0.99),
                                "max": float(lags.max()) if n else None}}

    # --- the writer thread ----------------------------------------------------------------------------------
    def _run(self) -> None:
        bus.name_os_thread("recorder")
        o = self.options
        next_meta = time.monotonic()
        while not self._stop.wait(o.flush_period_s):
            now = time.monotonic()
            try:
                self._cycle(now, meta=now >= next_meta)
            except Exception:  # a bug here must not end the recording of every other dive
                log.exception("recorder cycle failed; going on")
            if now >= next_meta:
                next_meta = now + STATUS_PERIOD_S

    def _cycle(self, now: float, meta: bool = False, final: bool = False) -> None:
        rows: dict[str, list[Telemetry]] = collections.defaultdict(list)
        events: list[Parsed | Refused] = []
        received, open_dives = 0, self._open
        for batch in self._take_batches():
            for item in batch:
                if isinstance(item, Parsed) and item.kind == "telemetry" and item.message.dive in open_dives:
                    rows[item.message.dive].append(item.message)  # the common case (a fleet's 1000 a second)
                    received += 1
                elif (item.kind if isinstance(item, Parsed) else item.key.rsplit("/", 1)[-1]) == "telemetry":
                    received += 1
                    try:
                        self._on_telemetry(item, rows)
                    except OSError as exc:  # a dive folder that cannot be made: counted, the others go on
                        _bad_input.warning("write", "recorder: could not open a dive for %s: %s", _key(item), exc)
                        self.counts["write_errors"] += 1
                elif isinstance(item, Refused) or item.kind == "event":
                    events.append(item)
        self.counts["received"] += received
        for dive in rows:
            open_dives[dive].last_seen = now
        self._write_pending(rows)
        for item in events:  # after the rows: a dive's end event comes after its last row
            try:
                self._on_event(item)
            except (OSError, ValueError) as exc:
                _bad_input.warning("write", "recorder: could not write an event of %s: %s", _key(item), exc)
                self.counts["write_errors"] += 1
        for kind, key, payload in self._inbox.drain():
            try:
                if kind == _CHANGE:
                    self._on_change(payload)
                elif kind == _CONFIG:
                    self._on_config(*payload)
                elif kind == _ALARM:
                    self._on_alarm(payload)
            except (OSError, ValueError) as exc:
                _bad_input.warning("write", "recorder: could not write a %s of %s: %s", kind, key, exc)
                self.counts["write_errors"] += 1
        self._write_pending(rows)
        for d in self._open.values():
            if d.files.unflushed:
                d.files.flush()
        # "written" counts rows handed to the OS (what a reader of the CSV, or a kill, finds), not rows buffered
        wall = time.time()
        self.counts["written"] += len(self._flushed_times)
        self._lags.extend(wall - t for t in self._flushed_times)
        self._flushed_times = []
        self._write_metas(now, final)
        if meta or final:
            for dive, d in list(self._open.items()):
                if d.ending_at is not None and (final or now - d.ending_at >= self.options.end_grace_s):
                    self._close(dive, "ended")
                elif now - d.last_seen >= self.options.idle_close_s:
                    self._close(dive, "interrupted", f"no message for {self.options.idle_close_s:g} s")
            if final or now >= self._next_status:  # the percentiles sort the last 200,000 delays: not too often
                self._write_status()
                self._next_status = now + 5 * STATUS_PERIOD_S

    def _write_pending(self, rows: dict[str, list[Telemetry]]) -> None:
        written: dict[str, list[Telemetry]] = {}
        for dive, recs in rows.items():
            d = self._open.get(dive)
            if d is None:
                continue
            d.files.write_rows(recs)
            written[dive] = recs
            self._flushed_times.extend(r.wall_time for r in recs)  # counted "written" once flushed
        if self._rerun is not None and written:
            self._rerun.rows(written)
        rows.clear()

    def _on_telemetry(self, item: Parsed | Refused, rows: dict[str, list[Telemetry]]) -> None:
        """A record the common case of ``_cycle`` does not take: refused, outside a dive, or of a dive to open."""
        if isinstance(item, Refused):
            self._refused(item)
            return
        tel: Telemetry = item.message
        d = self._open.get(tel.dive)  # type: ignore[arg-type]
        if d is None:  # not a dive being recorded (its id was checked when it opened)
            if tel.dive is None:
                self.counts["outside_dive"] += 1
                return
            if not is_dive_id(tel.dive):
                self._parse_error(item.glider, None, "%s: dive id %r is not a safe folder name", _key(item),
                                  tel.dive[:40])
                return
            d = self._open_dive(tel.dive, item.glider, tel.source, tel.wall_time, tel)
        d.last_seen = time.monotonic()
        rows[tel.dive].append(tel)

    def _on_event(self, item: Parsed | Refused) -> None:
        if isinstance(item, Refused):
            self._refused(item)
            return
        glider, event = item.glider, item.message
        self.counts["events"] += 1
        if isinstance(event, DiveEvent) and is_dive_id(event.dive):
            dive: str | None = event.dive
            d = self._open.get(event.dive) or self._open_dive(event.dive, glider, event.source, event.wall_time)
        else:
            dive = self._current.get(glider)
            d = self._open.get(dive) if dive else None
        if d is None:
            self.counts["events_outside_dive"] += 1
            return
        d.last_seen = time.monotonic()
        d.files.write_event(event.model_dump_json())
        if self._rerun is not None:
            self._rerun.event(d.files.dive, event)
        if isinstance(event, DiveEvent) and event.phase == "end":
            d.files.meta["end_wall"] = event.wall_time
            d.ending_at = time.monotonic()
            if self._current.get(glider) == dive:
                del self._current[glider]

    def _on_alarm(self, event: AlarmEvent) -> None:
        dive = self._current.get(event.glider)
        d = self._open.get(dive) if dive else None
        if d is None:
            self.counts["events_outside_dive"] += 1
            return
        self.counts["events"] += 1
        d.files.write_event(event.model_dump_json())
        if self._rerun is not None:
            self._rerun.event(d.files.dive, event)

    def _on_change(self, change: dict[str, Any]) -> None:
        self.counts["changes"] += 1
        dive = change.get("dive") or self._current.get(str(change.get("glider")))
        d = self._open.get(dive) if isinstance(dive, str) else None
        if d is None:
            return  # the change history (catalog) keeps it; no dive folder to note it in
        # the record's own "type" (weights, reference, ...) becomes "cmd_type": "type" says what the line is
        d.files.write_event(json.dumps({**change, "type": "change", "cmd_type": change.get("type")}, default=str))
        if self._rerun is not None:
            changes = ", ".join(f"{k}: {v.get('old')} -> {v.get('new')}" for k, v in change["changes"].items())
            self._rerun.text(d.files.dive, d.files.track.last_t_s or 0.0, float(change["wall_time"]),
                             f"change #{change['seq']} by {change['client']}: {changes}")

    def _on_config(self, dive: str, config: dict[str, Any] | None) -> None:
        d = self._open.get(dive)
        if d is not None and config is not None:
            d.files.meta["config"] = config
            d.files.dirty = True

    def _refused(self, item: Refused) -> None:
        """A message the ingest refused: counted against the dive its payload names, else its glider's current
        one (a record naming another glider than its key's: the key's glider's)."""
        glider = _glider_in(item.key)
        if glider is None:
            self._parse_error(None, None, "a message on a key that is not a glider's: %r", item.key)
        elif item.why == "mismatch":
            self._parse_error(glider, None, "%s: %s", item.key, item)
        else:
            self._parse_error(glider, _dive_in(item.raw), "%s: %.200s", item.key, item)

    def _parse_error(self, glider: str | None, dive: str | None, reason: str, *args: object) -> None:
        """Count a message that could not be parsed against its dive (payload's, else the glider's current).

        Cheap on purpose (a junk flood on the bus reaches the recorder too): the reason (``%`` format and its
        ``args``) is rendered only when the rate-limited warning is written, and the warning's topic is the
        glider only for a glider being recorded (invented ids share one topic: bounded, one line per 5 s)."""
        self.counts["parse_errors"] += 1
        target = dive if dive in self._open else self._current.get(glider or "")
        topic = f"parse:{glider}" if target is not None else "parse:unrecorded"
        _bad_input.warning(topic, "recorder: not recorded: " + reason, *args)
        if target is not None and target in self._open:
            d = self._open[target]
            d.files.meta["parse_errors"] = int(d.files.meta.get("parse_errors", 0)) + 1
            d.files.dirty = True
        else:
            self.counts["unattributed"] += 1

    # --- opening, resuming and closing dives ------------------------------------------------------------------
    def _open_dive(self, dive: str, glider: str, source: str, wall_time: float,
                   first: Telemetry | None = None) -> _OpenDive:
        folder = dive_dir(self.data_dir, dive)
        resumed = (folder / "meta.json").exists() or (folder / TELEMETRY_CSV).exists()
        if resumed:
            meta = self._meta_or_new(folder, dive, glider, source, wall_time)
            files = DiveFiles(folder, meta)
            resume = {"wall_time": time.time(), "after_seq": files.track.seq_last,
                      "previous_state": meta.get("state")}
            meta.setdefault("resumes", []).append(resume)
            meta["state"], meta["end_wall"] = "recording", None
            meta.pop("interrupted", None)
            files.next_gap_cause = "recorder down"
            files.write_event(json.dumps({"type": "recorder", "wall_time": resume["wall_time"],
                                          "detail": f"recording resumed after seq {resume['after_seq']}"}))
            log.info("dive %s: resuming the recording after seq %s", dive, resume["after_seq"])
        else:
            meta = {"dive": dive, "glider": glider, "source": source, "start_wall": wall_time, "end_wall": None,
                    "state": "recording", "parse_errors": 0, "config": None, "resumes": []}
            horizon = max(DEFAULT_HORIZON, len(first.mpc.horizon_u_m)) if first is not None else DEFAULT_HORIZON
            files = DiveFiles(folder, meta, horizon)
        if self._rerun is not None:  # a resumed dive's .rrd starts anew: the CSV's rows go back in first
            self._rerun.open(dive, glider, folder / RECORDING_RRD, folder / TELEMETRY_CSV if resumed else None)
        d = self._open[dive] = _OpenDive(files)
        # meta.json and the catalog row follow within 0.5 s (a crash before finds the CSV: recover() rebuilds)
        d.meta_due = time.monotonic() + random.uniform(0.0, min(0.5, self.options.meta_period_s))
        self._current[glider] = dive
        if self.options.query_config and not meta.get("config"):
            fut = self._configs.submit(bus.query_config, self.session, glider)
            fut.add_done_callback(lambda f: self._inbox.offer(
                (_CONFIG, glider, (dive, f.result().model_dump() if not f.exception() and f.result() else None))))
        return d

    @staticmethod
    def _meta_or_new(folder: Path, dive: str, glider: str, source: str, wall_time: float) -> dict[str, Any]:
        try:
            return read_meta(folder)
        except DiveFileError as exc:
            log.warning("dive %s: %s; starting its metadata anew", dive, exc)
            return {"dive": dive, "glider": glider, "source": source, "start_wall": wall_time, "end_wall": None,
                    "state": "interrupted", "parse_errors": 0, "config": None, "resumes": [],
                    "meta_rebuilt": str(exc)}

    def _write_metas(self, now: float, final: bool = False) -> None:
        """The ``meta.json`` and catalog row of every changed dive whose turn it is (each dive every
        ``meta_period_s``, the turns spread so that a fleet's dives, opened together, are not all written in
        one cycle); the catalog rows in one transaction."""
        due = [(d.meta_due, dive, d) for dive, d in self._open.items()
               if d.files.dirty and (final or d.meta_due <= now)]
        if not due:
            return
        if not final:  # a new dive's first one now; the others oldest turn first, a bounded number a cycle
            first = [t for t in due if t[2].metas == 0]
            due = first + sorted((t for t in due if t[2].metas), key=lambda t: t[0])[:self._metas_per_cycle()]
        with self.catalog.transaction():
            for _, dive, d in due:
                self.catalog.upsert_dive(dive, **catalog_fields(d.files.write_meta()))
                # after the first, a turn somewhere in the period: a fleet's dives, opened in the same second,
                # do not stay bunched in it (measured: 100 meta.json in one cycle held the rows 0.1 s)
                period = self.options.meta_period_s
                d.meta_due = now + (random.uniform(0.1 * period, period) if d.metas == 0 else period)
                d.metas += 1

    def _metas_per_cycle(self) -> int:
        """How many ``meta.json`` a cycle writes at most: twice the fleet's share (each open dive once per
        ``meta_period_s``), at least 4, so that turns spread over the period instead of bunching (a fleet's dives
        open together) and a backlog clears in half a period."""
        o = self.options
        return max(4, 2 * math.ceil(len(self._open) * o.flush_period_s / o.meta_period_s))

    def _close(self, dive: str, state: str, reason: str | None = None) -> None:
        d = self._open.pop(dive)
        meta = d.files.meta
        meta["state"] = state
        if state == "interrupted":
            meta["interrupted"] = reason
            meta["end_wall"] = d.files.track.last_wall
        d.files.close()
        self.copies.build(d.files.folder)
        _fsync(d.files.folder)
        doc = d.files.write_meta()
        self.catalog.upsert_dive(dive, **catalog_fields(doc))
        if self._rerun is not None:
            self._rerun.close(dive)
        if self._current.get(d.files.glider) == dive:
            del self._current[d.files.glider]
        log.info("dive %s %s: %d rows, %d lost in %d gaps%s", dive, state, doc["rows"], doc["lost"],
                 len(doc["gaps"]), f" ({reason})" if reason else "")

    def _write_status(self) -> None:
        try:
            write_json_atomic(self.data_dir / STATUS_FILE, {"pid": os.getpid(), "started_wall": self.started_wall,
                                                             "wall_time": time.time(), **self.stats()})
        except OSError as exc:
            _bad_input.warning("status", "recorder: cannot write %s: %s", STATUS_FILE, exc)

    # --- start-up repair ------------------------------------------------------------------------------------
    def recover(self) -> list[str]:
        """Mark interrupted every dive a crash left ``recording`` (recounted, ``.rrd`` rebuilt); catalog rows for
        dive folders it lacks. Returns the dives repaired. A dive that cannot be repaired is logged and left."""
        repaired = []
        known = {r["dive"]: r for r in self.catalog.dives()}
        for folder in sorted((self.data_dir / DIVES_DIR).iterdir()):
            if not folder.is_dir() or not is_dive_id(folder.name):
                continue
            try:
                meta = read_meta(folder)
            except DiveFileError as exc:
                if not (folder / TELEMETRY_CSV).exists():
                    log.warning("dive folder %s: %s and no telemetry.csv; skipped", folder, exc)
                    continue
                row = known.get(folder.name) or {}
                meta = {"dive": folder.name, "glider": row.get("glider") or _glider_of_csv(folder / TELEMETRY_CSV),
                        "source": row.get("source"), "start_wall": row.get("start_wall"), "state": "recording",
                        "parse_errors": row.get("parse_errors") or 0, "config": None, "resumes": [],
                        "meta_rebuilt": str(exc)}
            row = known.get(folder.name)
            if meta.get("state") == "recording" or (row is not None and row["state"] == "recording"):
                try:
                    self._repair(folder, meta)
                    repaired.append(folder.name)
                except (OSError, ValueError) as exc:
                    log.error("dive %s: repair failed: %s", folder.name, exc)
            elif row is None:
                self.catalog.upsert_dive(folder.name, **catalog_fields(meta))
        self.copies.refresh(self.data_dir / DIVES_DIR)  # the repaired dives', and any missing or stale
        return repaired

    def _repair(self, folder: Path, meta: dict[str, Any]) -> None:
        csv_path, events_path = folder / TELEMETRY_CSV, folder / EVENTS_JSONL
        for path in (csv_path, events_path):
            if path.exists():
                drop_torn_tail(path)
        track, _ = scan_csv(csv_path, [r["after_seq"] for r in meta.get("resumes", [])]) \
            if csv_path.exists() else (None, 0)
        notes = []
        if self.rerun is not None and csv_path.exists():
            try:
                records = list(read_telemetry_csv(csv_path))
                events = [EVENT.validate_python(e) for e in iter_events(events_path) if e.get("type") in
                          ("ack", "dive", "solver", "estimator", "error")]
                rebuild_rrd(folder, meta["glider"], records, events)
                notes.append("recording.rrd rebuilt from telemetry.csv")
            except (ValueError, OSError) as exc:
                notes.append(f"recording.rrd not rebuilt: {exc}")
        wall = time.time()
        doc = {**meta, "state": "interrupted",
               "interrupted": "the recorder stopped without closing the dive (crash, kill or power loss)"}
        if track is not None:
            doc.update(rows=track.rows, seq_first=track.seq_first, seq_last=track.seq_last,
                       last_t_s=track.last_t_s, last_wall=track.last_wall, gaps=[g.as_dict() for g in track.gaps],
                       lost=track.lost, end_wall=track.last_wall)
        with events_path.open("a", encoding="utf-8") as f:
            f.write(json.dumps({"type": "recorder", "wall_time": wall,
                                "detail": "; ".join(["marked interrupted at start-up", *notes])}) + "\n")
        write_json_atomic(folder / "meta.json", doc)
        self.catalog.upsert_dive(folder.name, **catalog_fields(doc))
        log.warning("dive %s was left recording by a crash: marked interrupted (%d rows; %s)", folder.name,
                    doc.get("rows", 0), "; ".join(notes) or "no .rrd")


def _key(item: Parsed | Refused) -> str:
    if isinstance(item, Refused):
        return item.key
    return telemetry_key(item.glider) if item.kind == "telemetry" else event_key(item.glider)


def _dive_in(raw: bytes) -> str | None:
    """The ``dive`` of a payload the schema refused, if it is a JSON object with a usable one."""
    if not raw.lstrip()[:1] == b"{":  # not an object: no dive to find (and no second parse of junk)
        return None
    try:
        doc = json.loads(raw)
    except (ValueError, RecursionError):
        return None
    dive = doc.get("dive") if isinstance(doc, dict) else None
    return dive if is_dive_id(dive) else None


def _glider_of_csv(path: Path) -> str | None:
    """The glider of the first complete row of a ``telemetry.csv`` (a dive folder whose meta.json is lost)."""
    with path.open(newline="", encoding="utf-8") as f:
        rows = csv.reader(f)
        header, first = next(rows, None), next(rows, None)
    return first[header.index("glider")] if header and first and "glider" in header else None


def _glider_in(key: str) -> str | None:
    try:
        return glider_of_key(key)
    except ValueError:
        return None


def _fsync(folder: Path, names: Iterable[str] = (TELEMETRY_CSV, EVENTS_JSONL)) -> None:
    for name in names:
        path = folder / name
        if path.exists():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
