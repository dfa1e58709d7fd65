"""One recorded dive, read for replay: a time index over its ``telemetry.csv``, its events, its configuration.

:class:`DiveIndex` scans ``telemetry.csv`` once (binary, line by line) and keeps two arrays: ``t_s`` of every
complete row and its byte offset. A seek is then a binary search (``searchsorted``) plus one read of the row at
that offset, whatever the length of the dive; rows are parsed into validated :class:`~server.schema.Telemetry`
only when they are played (:meth:`DiveIndex.records`, a chunk at a time), so a 6-hour dive is never held in
memory as records.

**The damage rule.** The index ends at the first line that cannot be played: a torn last line (no newline: its
writer stopped in the middle of it, e.g. a dive still being recorded or a crash), a row with the wrong number of
cells, a ``t_s`` that is not a finite number or goes backwards. A row whose cells the schema refuses is found when
it is played (parsing every row up front would cost seconds on a long dive): the replay then ends there too.
Either way :class:`Damage` says where (file, line, ``t_s`` of the last good row, why); nothing after it is
played, nothing before it is lost.

:class:`ReplayDive` adds the dive's events (``events.jsonl``: those that are bus events, acks, notices and
alarms; a dive's own start/end is not replayed, see docs/records.md) and the configuration in force at any time
(:meth:`ReplayDive.config_at`): the ``config`` of ``meta.json`` (the vehicle's answer when the dive opened), with
every accepted change (an ``ack`` with ``ok: true``) applied at its ``t_s``, and the settings every record
carries (``w1``, ``w2``, ``ref_yaw_rad``, ``mode``, the estimator's order) taken from the last record at or
before that time.
"""
from __future__ import annotations

import bisect
import csv
import io
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import ValidationError

from server.records.dive_files import EVENTS_JSONL, TELEMETRY_CSV, DiveFileError, config_with_changes, read_meta
from server.records.telemetry_csv import read_telemetry_csv
from server.schema import EVENT, AckEvent, DiveEvent, Event, Telemetry, VehicleConfig

log = logging.getLogger(__name__)

CHUNK_ROWS = 64  # rows parsed at a time while playing
DEFAULT_DT_S = 0.1


@dataclass(frozen=True)
class Damage:
    """Where a replay stops short of the end of a file: ``line`` (1-based) of ``file`` and why; ``t_s`` is the
    time of the last row before it (``None`` if there is none)."""

    file: str
    line: int
    reason: str
    t_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"file": self.file, "line": self.line, "reason": self.reason, "t_s": self.t_s}

    def sentence(self) -> str:
        at = f" (after t_s {self.t_s:g} s)" if self.t_s is not None else ""
        return f"replay stops at {self.file} line {self.line}{at}: {self.reason}"


class DiveIndex:
    """The time index of one ``telemetry.csv`` (see the module docstring).

    Attributes
    ----------
    t_s
        ``t_s`` of every indexed row, s (non-decreasing).
    offsets
        Byte offset of each row, and one more: the end of the last row.
    damage
        Where the index stopped before the end of the file, else ``None``.
    build_s
        How long the scan took, s.
    """

    def __init__(self, path: Path, header: str, t_s: npt.NDArray[np.float64], offsets: npt.NDArray[np.int64],
                 damage: Damage | None, build_s: float) -> None:
        self.path = path
        self.header = header
        self.t_s = t_s
        self.offsets = offsets
        self.damage = damage
        self.build_s = build_s

    @classmethod
    def build(cls, path: Path) -> DiveIndex:
        """Scan ``path`` once; :class:`DiveFileError` if it is missing or has no complete header line."""
        t0 = time.perf_counter()
        try:
            f = path.open("rb")
        except OSError as exc:
            raise DiveFileError(f"{path}: {exc.strerror or exc}") from None
        with f:
            header = f.readline()
            if not header.endswith(b"\n"):
                raise DiveFileError(f"{path} has no complete header line")
            columns = next(csv.reader([header.decode("utf-8")]))
            if "t_s" not in columns:
                raise DiveFileError(f"{path}: the header has no t_s column")
            t_col, commas = columns.index("t_s"), len(columns) - 1
            times: list[float] = []
            offsets: list[int] = []
            offset = len(header)
            damage = None
            last = -math.inf
            for n, line in enumerate(f, start=2):
                reason = _row_problem(line, t_col, commas, last)
                if isinstance(reason, str):
                    damage = Damage(path.name, n, reason, times[-1] if times else None)
                    break
                times.append(reason)
                offsets.append(offset)
                offset += len(line)
                last = reason
        offsets.append(offset)
        if damage is not None:
            log.warning("%s: %s", path, damage.sentence())
        return cls(path, header.decode("utf-8"), np.asarray(times, dtype=np.float64),
                   np.asarray(offsets, dtype=np.int64), damage, time.perf_counter() - t0)

    def __len__(self) -> int:
        return len(self.t_s)

    def last_at_or_before(self, t_s: float) -> int:
        """Index of the last row with ``t_s <= t_s`` (-1 if every row is later)."""
        return int(np.searchsorted(self.t_s, t_s, side="right")) - 1

    def first_after(self, t_s: float) -> int:
        """Index of the first row with ``t_s > t_s`` (``len`` if none)."""
        return int(np.searchsorted(self.t_s, t_s, side="right"))

    def records(self, start: int, stop: int, file: io.BufferedReader | None = None,
                ) -> tuple[list[Telemetry], Damage | None]:
        """Rows ``start`` .. ``stop - 1`` as validated records, read from their offsets.

        Returns the records up to the first row the schema refuses, and that row's :class:`Damage` (else
        ``None``). ``file`` is an open binary handle of the CSV to reuse (a player keeps one open).
        """
        if stop <= start:
            return [], None
        own = file is None
        f = file if file is not None else self.path.open("rb")
        try:
            f.seek(int(self.offsets[start]))
            text = f.read(int(self.offsets[stop] - self.offsets[start])).decode("utf-8", errors="replace")
        finally:
            if own:
                f.close()
        try:
            return list(read_telemetry_csv(io.StringIO(self.header + text))), None
        except ValueError:
            pass
        good: list[Telemetry] = []  # find the refused row: one at a time (only ever on a damaged file)
        for i, line in enumerate(text.splitlines(keepends=True)):
            try:
                good.extend(read_telemetry_csv(io.StringIO(self.header + line)))
            except ValueError as exc:
                reason = str(exc).split(": ", 1)[-1].splitlines()[0][:200]
                return good, Damage(self.path.name, start + i + 2, f"a row the schema refuses ({reason})",
                                    float(self.t_s[start + i - 1]) if start + i > 0 else None)
        return good, None

    def truncate(self, n: int, damage: Damage) -> None:
        """Keep the first ``n`` rows only (a row found refused when played), remembering why."""
        self.t_s = self.t_s[:n]
        self.offsets = self.offsets[: n + 1]
        if self.damage is None or damage.line < self.damage.line:
            self.damage = damage


def _row_problem(line: bytes, t_col: int, commas: int, last: float) -> float | str:
    """The row's ``t_s``, or why the row cannot be indexed."""
    if not line.endswith(b"\n"):
        return f"a torn last line ({len(line)} bytes without a newline: its writer stopped in the middle of it)"
    if b'"' in line:  # a quoted cell may hold commas: the csv module counts the cells
        cells = next(csv.reader([line.decode("utf-8", errors="replace")]), [])
        count, cell = len(cells) - 1, cells[t_col] if len(cells) > t_col else ""
    else:
        count = line.count(b",")
        parts = line.split(b",", t_col + 1)
        cell = parts[t_col].decode("ascii", errors="replace") if len(parts) > t_col else ""
    if count != commas:
        return f"the row has {count + 1} cells, the header {commas + 1}"
    try:
        t_s = float(cell)
    except ValueError:
        return f"t_s {cell[:20]!r} is not a number"
    if not math.isfinite(t_s):
        return f"t_s {cell[:20]!r} is not finite"
    if t_s < last:
        return f"t_s goes backwards ({t_s:g} after {last:g})"
    return t_s


# --- the events and the configuration ------------------------------------------------------------------------
@dataclass
class EventLog:
    """The replayable events of a dive, sorted by ``t_s`` (stable), and what was not replayed."""

    t_s: list[float] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    not_replayed: dict[str, int] = field(default_factory=dict)  # type -> count (dive, change, recorder)
    unreadable: int = 0
    damage: Damage | None = None

    @classmethod
    def read(cls, path: Path) -> EventLog:
        out = cls()
        if not path.exists():
            return out
        pairs: list[tuple[float, Event]] = []
        with path.open("rb") as f:
            for n, raw in enumerate(f, start=1):
                if not raw.endswith(b"\n"):
                    out.damage = Damage(path.name, n, f"a torn last line ({len(raw)} bytes without a newline)")
                    break
                try:
                    doc = json.loads(raw)
                    kind = str(doc.get("type"))
                except (ValueError, AttributeError):
                    out.unreadable += 1
                    continue
                if kind not in ("ack", "solver", "estimator", "error", "stale", "alarm"):
                    out.not_replayed[kind] = out.not_replayed.get(kind, 0) + 1
                    continue
                try:
                    ev = EVENT.validate_python(doc)
                except ValidationError:
                    out.unreadable += 1
                    continue
                assert not isinstance(ev, DiveEvent)
                pairs.append((ev.t_s, ev))
        pairs.sort(key=lambda p: p[0])
        out.t_s = [t for t, _ in pairs]
        out.events = [e for _, e in pairs]
        if out.unreadable:
            log.warning("%s: %d lines unreadable, not replayed", path, out.unreadable)
        return out

    def first_at_or_after(self, t_s: float) -> int:
        return bisect.bisect_left(self.t_s, t_s)


class ReplayDive:
    """A dive folder opened for replay: the index, the events, ``meta.json`` and the configuration timeline.

    Raises
    ------
    DiveFileError
        If the folder has no ``telemetry.csv`` with at least one readable row.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.index = DiveIndex.build(self.folder / TELEMETRY_CSV)
        if len(self.index) == 0:
            why = f": {self.index.damage.sentence()}" if self.index.damage else ""
            raise DiveFileError(f"{self.folder / TELEMETRY_CSV} has no rows to replay{why}")
        first, bad = self.index.records(0, 1)
        if not first:
            raise DiveFileError(f"{self.folder / TELEMETRY_CSV} has no rows to replay: "
                                f"{bad.sentence() if bad else 'unreadable'}")
        self.first = first[0]
        self.events = EventLog.read(self.folder / EVENTS_JSONL)
        try:
            self.meta: dict[str, Any] = read_meta(self.folder)
            self.meta_error: str | None = None
        except DiveFileError as exc:
            self.meta, self.meta_error = {}, str(exc)
        self.dive: str = str(self.meta.get("dive") or self.folder.name)
        self.glider: str = str(self.meta.get("glider") or self.first.glider)
        # accepted changes in t_s order: the configuration timeline beyond what records carry
        acks = [(t, e) for t, e in zip(self.events.t_s, self.events.events, strict=True)
                if isinstance(e, AckEvent) and e.ok and e.changes]
        self._change_t = [t for t, _ in acks]
        self._changes = [e.changes for _, e in acks]
        self.dt_s = self._dt_s()

    def changes_in_force(self, t_s: float) -> int:
        """How many accepted changes (acks) took effect at or before ``t_s``."""
        return bisect.bisect_right(self._change_t, t_s)

    @property
    def t_first(self) -> float:
        return float(self.index.t_s[0])

    @property
    def t_last(self) -> float:
        return float(self.index.t_s[-1])

    def _dt_s(self) -> float:
        config = self.meta.get("config")
        if isinstance(config, dict) and isinstance(config.get("dt_s"), (int, float)) and config["dt_s"] > 0:
            return float(config["dt_s"])
        steps = np.diff(self.index.t_s[:1000])
        steps = steps[steps > 0]
        return float(np.median(steps)) if steps.size else DEFAULT_DT_S

    def config_at(self, record: Telemetry, glider: str) -> VehicleConfig:
        """The configuration in force at ``record.t_s``, as glider ``glider`` (source ``replay``)."""
        base = self.meta.get("config")
        doc = config_with_changes(base if isinstance(base, dict) else None,
                                  ({path: c.new for path, c in changes.items()}
                                   for changes in self._changes[: self.changes_in_force(record.t_s)]))
        doc.update(glider=glider, source="replay", dt_s=self.dt_s, mode=record.mode, w1=record.w1, w2=record.w2,
                   ref_yaw_rad=record.ref_yaw_rad)
        doc.setdefault("horizon", max(1, len(record.mpc.horizon_u_m)))
        doc.setdefault("manual_u_m", record.u_m if record.mode == "manual" else 0.0)
        found = doc.get("estimator")
        est: dict[str, Any] = dict(found) if isinstance(found, dict) else {}
        est.pop("reset", None)  # an action in an ack's changes, not a setting
        # not recorded (no meta.json config): the estimator's forgetting reads 1.0 (none), adapting true
        doc["estimator"] = {"forgetting": 1.0, "adapting": True, **est, "order": record.estimate.order}
        try:
            return VehicleConfig.model_validate(doc)
        except ValidationError as exc:  # an older meta.json: keep what the records say
            log.debug("%s: recorded config not usable for replay (%s); from the records only", self.dive, exc)
            return VehicleConfig.model_validate({
                "glider": glider, "source": "replay", "dt_s": self.dt_s,
                "horizon": max(1, len(record.mpc.horizon_u_m)), "mode": record.mode, "w1": record.w1,
                "w2": record.w2, "ref_yaw_rad": record.ref_yaw_rad,
                "manual_u_m": record.u_m if record.mode == "manual" else 0.0,
                "estimator": {"order": record.estimate.order, "forgetting": 1.0, "adapting": True}})

