"""The recorder's writer of the dives' columnar copies (``series.arrow``, :func:`dive_series.write_copy`).

A copy is written when a dive closes (ended or interrupted) and, at the recorder's start (after its repair of
what a crash left), for every closed dive whose copy is missing, stale (its CSV changed since: a dive that went
on after a restart) or unreadable: a copy lost in a crash is rebuilt, never needed for anything but speed (the
CSV stays the record; the dive view reads the CSV when there is no current copy).

Building a copy parses the whole CSV (0.4-2 s for a 6-hour dive), so it runs on a thread of its own, never on the
recorder's writer thread (whose flush must come round every 0.1 s). One copy at a time; closed dives before
the start-up backlog. :meth:`SeriesCopier.stop` finishes the copies of dives closed so far and leaves the
backlog to the next start. Every failure is logged and counted (``counts``), never raised.
"""
from __future__ import annotations

import collections
import logging
import threading
from pathlib import Path

import pyarrow as pa

from server.records.dive_files import TELEMETRY_CSV, DiveFileError, read_meta
from server.records.dive_series import COPY_FILE, CopyError, copy_info, is_current, write_copy

log = logging.getLogger(__name__)


class SeriesCopier:
    """Writes ``series.arrow`` of the dive folders given to :meth:`build` (and of :meth:`refresh`'s backlog)."""

    def __init__(self) -> None:
        self._closed: collections.deque[Path] = collections.deque()  # dives just closed: first
        self._backlog: collections.deque[Path] = collections.deque()  # found at start-up
        self._scan: Path | None = None
        self._cond = threading.Condition()
        self._stopping = False
        self._busy = False
        self._thread: threading.Thread | None = None
        self.counts: collections.Counter[str] = collections.Counter()  # written, changed, errors, stale, ...

    def build(self, folder: Path) -> None:
        """Write the copy of the closed dive in ``folder`` soon (in the copier's thread)."""
        with self._cond:
            if folder not in self._closed:
                self._closed.append(folder)
            self._start()

    def refresh(self, dives_dir: Path) -> None:
        """Look for the closed dives of ``dives_dir`` without a current copy (in the copier's thread) and write
        theirs; leftovers of a copy being written when the process died are removed."""
        with self._cond:
            self._scan = dives_dir
            self._start()

    def stop(self, timeout_s: float = 60.0) -> None:
        """Finish the copies of the dives closed so far (the backlog waits for the next start) and stop; after
        ``timeout_s`` the thread is left to the process's exit (a half-written copy is a temporary file, removed
        and written again at the next start)."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join(timeout_s)

    def idle(self) -> bool:
        """Nothing queued or being written."""
        with self._cond:
            return not (self._closed or self._backlog or self._scan or self._busy)

    def _start(self) -> None:
        if self._thread is None and not self._stopping:
            self._thread = threading.Thread(target=self._run, name="series-copy", daemon=True)
            self._thread.start()
        self._cond.notify_all()

    def _next(self) -> tuple[str, Path] | None:
        with self._cond:
            self._busy = False
            while True:
                job: tuple[str, Path] | None = None
                if self._closed:
                    job = ("write", self._closed.popleft())
                elif self._stopping:
                    return None
                elif self._scan is not None:
                    job, self._scan = ("scan", self._scan), None
                elif self._backlog:
                    job = ("write", self._backlog.popleft())
                if job is not None:
                    self._busy = True
                    return job
                self._cond.wait()

    def _run(self) -> None:
        while (job := self._next()) is not None:
            kind, path = job
            if kind == "scan":
                self._find_missing(path)
            else:
                self._write(path)

    def _write(self, folder: Path) -> None:
        try:
            if write_copy(folder / TELEMETRY_CSV) is None:
                self.counts["changed"] += 1  # written to while read: a dive that went on; its next close
                log.info("dive %s: telemetry.csv changed while its copy was made; not written", folder.name)
            else:
                self.counts["written"] += 1
        except (OSError, ValueError, pa.ArrowException) as exc:
            self.counts["errors"] += 1
            log.warning("dive %s: %s not written: %s (the dive view reads the CSV)", folder.name, COPY_FILE, exc)

    def _find_missing(self, dives_dir: Path) -> None:
        try:
            folders = sorted(p for p in dives_dir.iterdir() if p.is_dir())
        except OSError as exc:
            log.warning("%s: cannot list the dives for their copies: %s", dives_dir, exc)
            return
        for folder in folders:
            for tmp in folder.glob(f".{COPY_FILE}.*.tmp"):  # a copy being written when the process died
                tmp.unlink(missing_ok=True)
            csv_path = folder / TELEMETRY_CSV
            try:
                if read_meta(folder).get("state") == "recording" or not csv_path.is_file():
                    continue  # a dive the repair could not close: its CSV may still change
                if is_current(copy_info(csv_path), csv_path.stat()):
                    continue
                self.counts["rebuilt" if (folder / COPY_FILE).exists() else "missing"] += 1
            except CopyError as exc:
                self.counts["unreadable"] += 1
                log.warning("%s; rebuilding it", exc)
            except (DiveFileError, OSError):
                continue  # no meta.json (or no CSV): not a closed dive
            with self._cond:
                self._backlog.append(folder)
