"""The folder of one dive, ``dives/<dive>/``: its files, their names, how they are appended, read and repaired.

``telemetry.csv`` (:mod:`server.records.telemetry_csv`), ``events.jsonl`` (one JSON object a line: every event
of the glider's bus, ``{"type": "change", "cmd_type": ..., ...}`` for every change of the history,
``{"type": "recorder", ...}`` for what the recorder itself noted: a resume after a gap, a rebuilt ``.rrd``),
``recording.rrd`` (Rerun) and ``meta.json`` (written whole to a temporary file, then renamed over the old one:
it is never half written).

Dive ids come from the bus (``Telemetry.dive``); only ids matching :data:`DIVE_ID_RE` become folder names, so a
dive id can never leave the data folder (:func:`dive_dir` is the one place that builds the path).

What can be derived from the CSV (rows, the seq range, the gaps) is recounted from it after a crash
(:func:`scan_csv`); ``meta.json`` adds what the CSV cannot say: the configuration at the start, the parse
errors, the state, the resumes.
"""
from __future__ import annotations

import copy
import csv
import json
import logging
import os
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from server.records.telemetry_csv import (
    DEFAULT_HORIZON,
    TelemetryCsvWriter,
    complete_lines,
    drop_torn_tail,
    horizon_of,
    read_header,
)
from server.schema import Telemetry

log = logging.getLogger(__name__)

DIVES_DIR = "dives"
TELEMETRY_CSV = "telemetry.csv"
EVENTS_JSONL = "events.jsonl"
RECORDING_RRD = "recording.rrd"
META_JSON = "meta.json"
FILES = (TELEMETRY_CSV, EVENTS_JSONL, RECORDING_RRD, META_JSON)
META_VERSION = 1

DIVE_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


class DiveFileError(ValueError):
    """A dive's file is missing or unreadable (the message names it)."""


def is_dive_id(dive: object) -> bool:
    """A dive id that is safe as a folder name: ``[A-Za-z0-9][A-Za-z0-9_.-]{0,127}``, no ``..``."""
    return isinstance(dive, str) and bool(DIVE_ID_RE.match(dive)) and ".." not in dive


def dive_dir(data_dir: Path, dive: str) -> Path:
    """``<data_dir>/dives/<dive>``; ``ValueError`` for an id that is not :func:`is_dive_id`."""
    if not is_dive_id(dive):
        raise ValueError(f"invalid dive id {dive!r}: must match {DIVE_ID_RE.pattern} without '..'")
    return data_dir / DIVES_DIR / dive


# --- what the CSV says ----------------------------------------------------------------------------------------
@dataclass
class Gap:
    """Records missing between two consecutive rows: seq ``after_seq`` then ``next_seq``."""

    after_seq: int
    next_seq: int
    wall_time: float | None
    cause: str = "not received"  # or "recorder down" (the recorder was not running), see Recorder

    @property
    def missing(self) -> int:
        return self.next_seq - self.after_seq - 1

    def as_dict(self) -> dict[str, Any]:
        return {"after_seq": self.after_seq, "next_seq": self.next_seq, "missing": self.missing,
                "wall_time": self.wall_time, "cause": self.cause}


@dataclass
class SeqTrack:
    """Rows, seq range and gaps of a dive, fed row by row (the recorder) or from the CSV (:func:`scan_csv`)."""

    rows: int = 0
    seq_first: int | None = None
    seq_last: int | None = None
    first_wall: float | None = None
    last_wall: float | None = None
    last_t_s: float | None = None
    backwards: int = 0  # rows whose seq is not above the previous one (a replay loop, a duplicate)
    gaps: list[Gap] = field(default_factory=list)

    def add(self, seq: int, wall_time: float | None, t_s: float | None, cause: str = "not received") -> None:
        if self.seq_last is not None:
            if seq > self.seq_last + 1:
                self.gaps.append(Gap(self.seq_last, seq, wall_time, cause))
            elif seq <= self.seq_last:
                self.backwards += 1
        if self.seq_first is None:
            self.seq_first, self.first_wall = seq, wall_time
        self.rows += 1
        self.seq_last, self.last_wall, self.last_t_s = seq, wall_time, t_s

    @property
    def lost(self) -> int:
        return sum(g.missing for g in self.gaps)


def scan_csv(path: Path, down_after: Sequence[int] = ()) -> tuple[SeqTrack, int]:
    """Recount a ``telemetry.csv``: its :class:`SeqTrack` and the horizon of its header.

    Gaps starting at a seq of ``down_after`` are marked ``recorder down``. A torn last line is dropped (with a
    warning); a row whose seq cannot be read is skipped and logged.
    """
    track = SeqTrack()
    columns = read_header(path)
    if not columns:
        return track, DEFAULT_HORIZON
    i_seq, i_t, i_wall = columns.index("seq"), columns.index("t_s"), columns.index("wall_time")
    bad = 0
    with path.open(newline="", encoding="utf-8") as f:
        lines = complete_lines(f, str(path))
        next(lines, None)
        for row in csv.reader(lines):
            try:
                seq, t_s, wall = int(row[i_seq]), float(row[i_t]), float(row[i_wall])
            except (ValueError, IndexError):
                bad += 1
                continue
            cause = "recorder down" if track.seq_last in down_after else "not received"
            track.add(seq, wall, t_s, cause)
    if bad:
        log.warning("%s: %d rows without a readable seq/t_s/wall_time were not counted", path, bad)
    return track, horizon_of(columns) or DEFAULT_HORIZON


# --- meta.json ------------------------------------------------------------------------------------------------
def write_json_atomic(path: Path, doc: dict[str, Any]) -> None:
    """Write ``doc`` to a temporary file beside ``path``, then rename it over ``path`` (never half written)."""
    tmp = path.with_name(path.name + ".tmp")
    text = json_lines(doc)
    with tmp.open("w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)


def json_lines(doc: dict[str, Any]) -> str:
    """``doc`` as JSON text with one top-level key a line, each value compact (``{"a": 1, "b": [..]}``).

    Not ``json.dumps(indent=...)``: an indent makes Python take its pure-Python encoder, and the recorder writes a
    fleet's ``meta.json`` 10 times a second (measured: 108 µs a document indented, 6 µs compact; the key a line
    keeps it readable by eye and by ``diff``)."""
    if not doc:
        return "{}\n"
    items = ",\n".join(f" {_dumps(str(k))}: {_dumps(v)}" for k, v in doc.items())
    return "{\n" + items + "\n}\n"


_dumps = json.JSONEncoder(allow_nan=False, default=str).encode


def read_meta(folder: Path) -> dict[str, Any]:
    """The ``meta.json`` of a dive folder; :class:`DiveFileError` if it is missing or not a JSON object."""
    path = folder / META_JSON
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DiveFileError(f"{path} is missing") from None
    except (OSError, ValueError) as exc:
        raise DiveFileError(f"{path} is unreadable: {exc}") from None
    if not isinstance(doc, dict):
        raise DiveFileError(f"{path} is not a JSON object")
    return doc


def iter_events(path: Path) -> Iterator[dict[str, Any]]:
    """The objects of an ``events.jsonl``; a torn last line is dropped, an unreadable line skipped (logged)."""
    if not path.exists():
        return
    bad = 0
    with path.open(encoding="utf-8") as f:
        for line in complete_lines(f, str(path)):
            try:
                doc = json.loads(line)
            except ValueError:
                bad += 1
                continue
            if isinstance(doc, dict):
                yield doc
    if bad:
        log.warning("%s: skipped %d unreadable lines", path, bad)


# --- one dive being recorded ----------------------------------------------------------------------------------
class DiveFiles:
    """The open ``telemetry.csv`` and ``events.jsonl`` of one dive being recorded, and its ``meta.json``.

    Writes go to Python's buffers; :meth:`flush` hands them to the operating system (the recorder's schedule),
    after which a kill of the process loses none of them.

    Parameters
    ----------
    folder
        ``dives/<dive>`` (created).
    meta
        The dive's metadata so far: new (``glider``, ``source``, ``dive``, ``start_wall``), or the ``meta.json``
        of an interrupted dive being resumed (its files are then appended to, after a torn tail is cut).
    horizon
        MPC horizon of the CSV columns of a new dive (a resumed one keeps its header's).
    """

    def __init__(self, folder: Path, meta: dict[str, Any], horizon: int = DEFAULT_HORIZON) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.meta = meta
        self.dive: str = meta["dive"]
        self.glider: str = meta["glider"]
        csv_path = folder / TELEMETRY_CSV
        resumes = [r["after_seq"] for r in meta.get("resumes", [])]
        if csv_path.exists() and csv_path.stat().st_size > 0:
            drop_torn_tail(csv_path)
            self.track, horizon = scan_csv(csv_path, resumes)
        else:
            self.track = SeqTrack()
        events_path = folder / EVENTS_JSONL
        if events_path.exists():
            drop_torn_tail(events_path)
        self.csv = TelemetryCsvWriter(csv_path, horizon, truncate=True, append=True)
        self._events: TextIO = events_path.open("a", encoding="utf-8")
        self.events = sum(1 for _ in iter_events(events_path))
        self.next_gap_cause = "not received"
        self.dirty = True
        self.unflushed = self._rows_unflushed = self._events_unflushed = False

    def write_rows(self, records: Sequence[Telemetry]) -> None:
        """Append rows (not flushed yet); seq gaps are counted as they appear."""
        self.csv.write_many(records, flush=False)
        for r in records:
            self.track.add(r.seq, r.wall_time, r.t_s, self.next_gap_cause)
            self.next_gap_cause = "not received"
        self.dirty = self.unflushed = self._rows_unflushed = True

    def write_event(self, line: str) -> None:
        """Append one JSON object (already serialised, without a newline)."""
        self._events.write(line + "\n")
        self.events += 1
        self.dirty = self.unflushed = self._events_unflushed = True

    def flush(self) -> None:
        """Hand what was written since the last flush to the OS (only the files written to: a fleet's dives
        flush ten times a second, most of them without an event)."""
        if self._rows_unflushed:
            self.csv.flush()
            self._rows_unflushed = False
        if self._events_unflushed:
            self._events.flush()
            self._events_unflushed = False
        self.unflushed = False

    def meta_doc(self) -> dict[str, Any]:
        """``meta.json`` as it stands: the stored fields plus the counts of the rows written."""
        t = self.track
        return {**self.meta, "meta_version": META_VERSION, "rows": t.rows, "seq_first": t.seq_first,
                "seq_last": t.seq_last, "last_t_s": t.last_t_s, "last_wall": t.last_wall,
                "gaps": [g.as_dict() for g in t.gaps], "lost": t.lost, "seq_backwards": t.backwards,
                "events": self.events}

    def write_meta(self) -> dict[str, Any]:
        doc = self.meta_doc()
        write_json_atomic(self.folder / META_JSON, doc)
        self.dirty = False
        return doc

    def close(self) -> None:
        self.flush()
        self.csv.close()
        self._events.close()


def config_with_changes(start: Mapping[str, Any] | None, changes: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """A dive's configuration (``meta.json``'s ``config``, a ``VehicleConfig`` document) with accepted changes
    applied in order, each ``{field path: new value}`` (``"w2"``, ``"alarms.saturated_s"``); a new document.
    ``estimator.reset`` is an action in an ack's changes, not a setting: skipped."""
    cfg: dict[str, Any] = copy.deepcopy(dict(start)) if start else {}
    for change in changes:
        for path, new in change.items():
            if path == "estimator.reset":
                continue
            node = cfg
            *parents, leaf = path.split(".")
            for part in parents:
                nxt = node.get(part)
                if not isinstance(nxt, dict):
                    nxt = node[part] = {}
                node = nxt
            node[leaf] = new
    return cfg


def catalog_fields(meta: dict[str, Any]) -> dict[str, Any]:
    """The ``dives`` row of a ``meta.json`` (:class:`server.records.catalog.Catalog`)."""
    return {"glider": meta.get("glider"), "source": meta.get("source"), "start_wall": meta.get("start_wall"),
            "end_wall": meta.get("end_wall"), "state": meta.get("state", "interrupted"),
            "rows": int(meta.get("rows") or 0), "seq_first": meta.get("seq_first"),
            "seq_last": meta.get("seq_last"), "gaps": len(meta.get("gaps") or ()),
            "lost": int(meta.get("lost") or 0), "parse_errors": int(meta.get("parse_errors") or 0)}
