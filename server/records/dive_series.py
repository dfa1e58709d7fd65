"""A dive's telemetry as columns, for the panel's dive view: decimated draws and the values at a time.

:func:`load_series` reads the numeric columns the plots draw (:data:`SIGNALS`) out of a ``telemetry.csv`` into
float64 arrays, with Apache Arrow's CSV reader (``pyarrow``, already installed with rerun-sdk): a 6-hour dive
of 216,000 rows (86 MB) parses in about 0.5 s on this machine, against about 6 s for the ``csv`` module
(``bench/dive_view.py`` measures it). The text columns ``mode`` and ``mpc.status`` are kept as codes
(:data:`TEXT_CODES`). Float64 keeps every value exact (the CSV holds each float's shortest exact form), so
:meth:`DiveSeries.values_at` answers the recorded values, not approximations.

The rules, as for every reader of the records (docs/records.md):

- a torn last line (no newline: its writer is in the middle of it) is not read; it is read once it is complete;
- a corrupt line (a wrong number of cells, a cell that is not a number where one is expected) stops the load:
  the rows before it are kept and :attr:`DiveSeries.error` names its line (the header is line 1);
- a dive still being recorded grows: :class:`SeriesCache` keys each load by the file's (size, mtime) and, when
  the file only grew, parses just the appended bytes; anything else (a shorter file, a changed prefix) reloads.

**The columnar copy** (``series.arrow`` beside the CSV, :func:`write_copy`, written by the recorder when a dive
closes: :mod:`server.records.series_copy`): the same columns as an Arrow IPC file, float64 (the values exactly
as parsed), the CSV's size and mtime, the rows' checksum and the load's own account (bytes and lines read, the
corrupt line) in its schema's metadata. :func:`read_copy` memory-maps it: a 6-hour dive's columns in tens of
ms instead of the parse of 91 MB of text. It is used only while the CSV's (size, mtime) are the recorded ones
(a dive that went on after a restart has a stale copy: the CSV is read); a copy that cannot be read, or whose
checksum differs, is logged and counted, and the CSV is read (:class:`SeriesCache`).

:meth:`DiveSeries.decimate` gives min and max per time bucket (so extremes are never dropped, whatever the
zoom); :meth:`DiveSeries.index_at` is the last row at or before a time (``searchsorted``). :func:`dive_marks`
and :func:`config_at` read the dive's ``events.jsonl``: the changes and events as marks on the time axis, and
the configuration in force at a time.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import math
import os
import threading
import zlib
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.ipc as paipc

from server.records.dive_files import config_with_changes
from server.records.telemetry_csv import MAX_ORDER

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

# The numeric columns of telemetry.csv the dive view draws or shows (SI, as recorded).
SIGNALS: tuple[str, ...] = (
    "seq", "wall_time", "yaw_rad", "ref_yaw_rad", "roll_rad", "pitch_rad", "depth_m", "x_m", "y_m", "speed_m_s",
    "buoyancy_n", "u_m", "w1", "w2", "estimate.order",
    *(f"estimate.a[{i}]" for i in range(1, MAX_ORDER + 1)), *(f"estimate.b[{i}]" for i in range(1, MAX_ORDER + 1)),
    "estimate.pred_yaw_rad", "estimate.err_rad", "estimate.cov_trace", "mpc.solve_us", "mpc.iters", "mpc.cost",
    "cost.energy_j", "cost.rms_err_rad",
)
# Text columns kept as the index of their value in the tuple (NaN for an empty or unknown cell).
TEXT_CODES: dict[str, tuple[str, ...]] = {"mode": ("auto", "manual", "off"),
                                          "mpc.status": ("solved", "held", "off")}
# Angles drawn as continuous lines: ``yaw_rad`` unwrapped, the others kept within pi of it (as the live view).
UNWRAPPED = ("yaw_rad", "ref_yaw_rad", "estimate.pred_yaw_rad")
MAX_BUCKETS = 4000


@dataclasses.dataclass
class DiveSeries:
    """The columns of one ``telemetry.csv`` (rows sorted by ``t_s``).

    Attributes
    ----------
    t_s
        Vehicle time of each row, s.
    values
        Column name -> float64 array (NaN: an empty cell); the text columns of :data:`TEXT_CODES` as codes.
    offset
        Bytes of the file read (the end of its last complete line read).
    error
        Where and why the load stopped at a corrupt line (``"line 1234: ..."``), or None.
    """

    t_s: FloatArray
    values: dict[str, FloatArray]
    header: list[str]
    offset: int = 0
    error: str | None = None
    lines: int = 1  # lines read, the header included (the line number of the last row read)
    size: int = 0
    mtime_ns: int = 0
    unsorted: bool = False
    _drawn: dict[str, FloatArray] = dataclasses.field(default_factory=dict, repr=False)

    @property
    def rows(self) -> int:
        return int(self.t_s.size)

    def span(self) -> dict[str, Any]:
        """The whole dive: first and last ``t_s`` (null without rows) and the number of rows."""
        if not self.rows:
            return {"t0_s": None, "t1_s": None, "rows": 0}
        return {"t0_s": float(self.t_s[0]), "t1_s": float(self.t_s[-1]), "rows": self.rows}

    def signals(self) -> list[str]:
        """The signals with at least one value in this dive (a bridge has no ``x_m``, order 2 no ``a[3]``)."""
        return [name for name, v in self.values.items() if v.size and not np.isnan(v).all()]

    def index_at(self, t_s: float) -> int | None:
        """The last row with ``t_s`` at or before ``t_s`` (None before the first row)."""
        i = int(np.searchsorted(self.t_s, t_s, side="right")) - 1
        return i if i >= 0 else None

    def values_at(self, t_s: float) -> dict[str, Any] | None:
        """Every signal's value in the last row at or before ``t_s`` (None before the first row)."""
        i = self.index_at(t_s)
        if i is None:
            return None
        out: dict[str, Any] = {"t_s": float(self.t_s[i]), "row": i}
        for name, v in self.values.items():
            x = float(v[i])
            if name in TEXT_CODES:
                out[name] = None if math.isnan(x) else TEXT_CODES[name][int(x)]
            else:
                out[name] = x if math.isfinite(x) else None
        return out

    def drawn(self, name: str) -> FloatArray:
        """A signal as drawn: the angles of :data:`UNWRAPPED` made continuous (cached until the next append)."""
        if name not in UNWRAPPED:
            return self.values[name]
        if name not in self._drawn:
            yaw = self.values["yaw_rad"]
            ok = ~np.isnan(yaw)
            yaw_u = yaw.copy()
            yaw_u[ok] = np.unwrap(yaw[ok])
            if name == "yaw_rad":
                self._drawn[name] = yaw_u
            else:  # within pi of the unwrapped yaw, as the live view's unwrapNear
                d = self.values[name] - yaw
                self._drawn[name] = yaw_u + (d - 2 * np.pi * np.round(d / (2 * np.pi)))
        return self._drawn[name]

    def decimate(self, from_s: float, to_s: float, buckets: int, signals: Sequence[str]) -> dict[str, Any]:
        """Min and max of each signal in ``buckets`` equal time buckets of ``[from_s, to_s]``.

        When the window holds no more rows than ``buckets``, the rows themselves are given (``decimated``
        false, ``min`` = ``max`` = the value at each row's ``t_s``). Empty buckets (and all-empty cells) are
        None. Angles are unwrapped (:meth:`drawn`).
        """
        i0 = int(np.searchsorted(self.t_s, from_s, side="left"))
        i1 = int(np.searchsorted(self.t_s, to_s, side="right"))
        n = max(i1 - i0, 0)
        out: dict[str, Any] = {"from_s": from_s, "to_s": to_s, "rows": n, "signals": {}}
        if n <= buckets:
            out.update(decimated=False, buckets=n, t_s=self.t_s[i0:i1].tolist())
            for name in signals:
                vals = _json_floats(self.drawn(name)[i0:i1])
                out["signals"][name] = {"min": vals, "max": vals}
            return out
        width = (to_s - from_s) / buckets
        edges = from_s + width * np.arange(1, buckets)
        starts = np.concatenate(([0], np.searchsorted(self.t_s[i0:i1], edges, side="left")))
        counts = np.diff(np.append(starts, n))
        full = counts > 0
        idx = starts[full]
        out.update(decimated=True, buckets=buckets, t_s=(from_s + width * (np.arange(buckets) + 0.5)).tolist())
        for name in signals:
            v = self.drawn(name)[i0:i1]
            lo = np.full(buckets, np.nan)
            hi = np.full(buckets, np.nan)
            with np.errstate(invalid="ignore"):
                lo[full] = np.fmin.reduceat(v, idx)  # fmin/fmax: an empty cell (NaN) never wins over a value
                hi[full] = np.fmax.reduceat(v, idx)
            out["signals"][name] = {"min": _json_floats(lo), "max": _json_floats(hi)}
        return out


def _json_floats(a: FloatArray) -> list[float | None]:
    """A float array as a JSON-ready list, NaN (and a non-finite value, which JSON cannot carry) as None."""
    nan = ~np.isfinite(a)
    if not nan.any():
        return a.tolist()  # type: ignore[no-any-return]
    out = a.astype(object)
    out[nan] = None
    return out.tolist()  # type: ignore[no-any-return]


# --- loading --------------------------------------------------------------------------------------------------
def _empty(header: list[str]) -> DiveSeries:
    values = {c: np.empty(0) for c in (*SIGNALS, *TEXT_CODES) if c in header}
    return DiveSeries(np.empty(0), values, header)


def load_series(path: str | Path) -> DiveSeries:
    """Read a ``telemetry.csv`` into columns (a torn last line not read, a corrupt line stopping the load)."""
    return extend(None, path)


def extend(series: DiveSeries | None, path: str | Path) -> DiveSeries:
    """``series`` with the rows appended to ``path`` since it was read (a new load if ``series`` is None)."""
    path = Path(path)
    st = path.stat()
    with path.open("rb") as f:
        if series is None:
            head = f.readline()
            if not head.endswith(b"\n"):  # no complete header yet
                return dataclasses.replace(_empty([]), size=st.st_size, mtime_ns=st.st_mtime_ns)
            header = next(csv.reader([head.decode("utf-8")]))
            if "t_s" not in header:
                raise ValueError(f"{path}: the header has no t_s column")
            series = dataclasses.replace(_empty(header), offset=len(head))
        elif series.error is not None:  # stopped at a corrupt line: nothing after it is read
            return dataclasses.replace(series, size=st.st_size, mtime_ns=st.st_mtime_ns)
        f.seek(series.offset)
        data = f.read()
    complete = data.rfind(b"\n") + 1  # a torn last line waits until it is complete
    new, used, lines, error = _parse(series.header, data[:complete], series.lines)
    grown = _concat(series, new)
    grown.offset = series.offset + used
    grown.lines = lines
    grown.error = error
    grown.size, grown.mtime_ns = st.st_size, st.st_mtime_ns
    if error:
        log.warning("%s: %s (the rows before it are shown)", path, error)
    return grown


def _concat(series: DiveSeries, new: dict[str, FloatArray]) -> DiveSeries:
    if not new or not new["t_s"].size:
        return dataclasses.replace(series, _drawn={})
    t = np.concatenate((series.t_s, new["t_s"]))
    values = {c: np.concatenate((v, new[c])) for c, v in series.values.items()}
    unsorted = series.unsorted
    if t.size > 1 and np.any(np.diff(t) < 0):  # a replayed loop, a clock reset: drawn in time order
        order = np.argsort(t, kind="stable")
        t = t[order]
        values = {c: v[order] for c, v in values.items()}
        unsorted = True
    return dataclasses.replace(series, t_s=t, values=values, unsorted=unsorted, _drawn={})


def _read(header: list[str], body: bytes) -> pa.Table:
    wanted = [c for c in ("t_s", *SIGNALS) if c in header]
    texts = [c for c in TEXT_CODES if c in header]
    return pacsv.read_csv(
        pa.py_buffer(body),
        read_options=pacsv.ReadOptions(column_names=header),
        convert_options=pacsv.ConvertOptions(include_columns=wanted + texts,
                                             column_types={c: pa.float64() for c in wanted}
                                             | {c: pa.string() for c in texts},
                                             strings_can_be_null=True, quoted_strings_can_be_null=True))


def _columns(table: pa.Table, header: list[str]) -> dict[str, FloatArray]:
    out = {"t_s": table["t_s"].to_numpy(zero_copy_only=False).astype(np.float64)}
    for c in SIGNALS:
        if c in header:
            out[c] = table[c].to_numpy(zero_copy_only=False).astype(np.float64)
    for c, names in TEXT_CODES.items():
        if c in header:
            out[c] = _codes(table[c], names)
    return out


def _codes(col: pa.ChunkedArray, names: tuple[str, ...]) -> FloatArray:
    """A text column as the index of each value in ``names`` (NaN: empty or unknown), via Arrow's dictionary
    encoding: a handful of distinct values, so no Python loop over the rows."""
    enc = col.combine_chunks().dictionary_encode()
    lookup = np.array([float(names.index(x)) if x in names else np.nan for x in enc.dictionary.to_pylist()]
                      + [np.nan])
    idx = enc.indices.fill_null(len(lookup) - 1).to_numpy(zero_copy_only=False).astype(np.int64)
    return lookup[idx]  # type: ignore[no-any-return]


def _parse(header: list[str], body: bytes, lines_before: int,
           ) -> tuple[dict[str, FloatArray], int, int, str | None]:
    """Columns of the complete lines ``body``: (columns, bytes used, line number of the last row, error)."""
    if not body:
        return {}, 0, lines_before, None
    try:
        table = _read(header, body)
        cols = _columns(table, header)
        if np.isnan(cols["t_s"]).any():
            raise ValueError("a row without t_s")
        return cols, len(body), lines_before + table.num_rows, None
    except (pa.ArrowException, ValueError):
        pass
    # Find the first bad line (Python, only on this path), then read what comes before it.
    bad, used, reason = _first_bad_line(header, body)
    line = lines_before + bad + 1
    cols, _, _, _ = _parse(header, body[:used], lines_before) if used else ({}, 0, 0, None)
    return cols, used, lines_before + bad, f"line {line}: {reason}"


def _first_bad_line(header: list[str], body: bytes) -> tuple[int, int, str]:
    """(rows before the first bad line, their bytes, why it is bad) of complete lines."""
    numeric = [i for i, c in enumerate(header) if c == "t_s" or c in SIGNALS]
    used = 0
    for k, raw in enumerate(io.BytesIO(body)):
        try:
            cells = next(csv.reader([raw.decode("utf-8")]))
        except (UnicodeDecodeError, csv.Error, StopIteration) as exc:
            return k, used, f"unreadable ({exc})"
        if len(cells) != len(header):
            return k, used, f"{len(cells)} cells where the header has {len(header)}"
        for i in numeric:
            cell = cells[i]
            try:
                if cell != "" or header[i] == "t_s":
                    float(cell)
            except ValueError:
                return k, used, f"column {header[i]!r} is not a number: {cell[:40]!r}"
        used += len(raw)
    return k + 1, used, "unreadable"  # pragma: no cover - pyarrow refused what Python reads


# --- the columnar copy (series.arrow) ---------------------------------------------------------------------------
COPY_FILE = "series.arrow"
COPY_VERSION = 1
_COPY_KEY = b"glider.series"


class CopyError(ValueError):
    """A ``series.arrow`` that cannot be used (unreadable, another version, a checksum that differs)."""


def copy_path(csv_path: str | Path) -> Path:
    """Where the columnar copy of a ``telemetry.csv`` is: ``series.arrow`` beside it."""
    return Path(csv_path).with_name(COPY_FILE)


def _checksum(columns: Iterable[FloatArray]) -> int:
    crc = 0
    for v in columns:  # about 30 ms for a 6-hour dive's 55 MB: a flipped byte is not served as a value
        crc = zlib.crc32(np.ascontiguousarray(v).data, crc)
    return crc


def write_copy(csv_path: str | Path) -> Path | None:
    """Write the columnar copy of ``csv_path`` (atomically: a temporary file, fsync, rename); its path, or None
    when the CSV changed while it was read (a dive still written to: its copy would be stale at once)."""
    csv_path = Path(csv_path)
    series = load_series(csv_path)
    st = csv_path.stat()
    if (st.st_size, st.st_mtime_ns) != (series.size, series.mtime_ns):
        return None
    empty = [c for c, v in series.values.items() if not v.size or np.isnan(v).all()]  # an order-2 dive's a[3..]
    kept = {"t_s": series.t_s, **{c: v for c, v in series.values.items() if c not in empty}}
    info = {"version": COPY_VERSION, "csv_size": series.size, "csv_mtime_ns": series.mtime_ns,
            "offset": series.offset, "lines": series.lines, "error": series.error, "header": series.header,
            "unsorted": series.unsorted, "rows": series.rows, "columns": list(series.values), "empty": empty,
            "crc32": _checksum(kept.values())}
    table = pa.table({c: pa.array(v, type=pa.float64()) for c, v in kept.items()},
                     metadata={_COPY_KEY: json.dumps(info).encode()})
    final = copy_path(csv_path)
    tmp = final.with_name(f".{COPY_FILE}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with pa.OSFile(str(tmp), "wb") as sink, paipc.new_file(sink, table.schema) as writer:
            writer.write_table(table, max_chunksize=max(series.rows, 1))  # one batch: one buffer a column
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)  # the rename never makes visible a file whose bytes a power cut could lose
        finally:
            os.close(fd)
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)
    return final


def copy_info(csv_path: str | Path) -> dict[str, Any] | None:
    """The metadata of the copy of ``csv_path`` (its schema only, no rows read); None without a copy.

    Raises
    ------
    CopyError
        The file is not a readable copy of this version.
    """
    path = copy_path(csv_path)
    try:
        with pa.memory_map(str(path)) as source:
            schema = paipc.open_file(source).schema
    except FileNotFoundError:
        return None
    except (OSError, pa.ArrowException) as exc:
        raise CopyError(f"{path}: unreadable ({exc})") from None
    return _info(path, schema)


def _info(path: Path, schema: pa.Schema) -> dict[str, Any]:
    try:
        info = json.loads((schema.metadata or {})[_COPY_KEY])
    except (KeyError, ValueError) as exc:
        raise CopyError(f"{path}: no series metadata ({exc!r})") from None
    if not isinstance(info, dict) or info.get("version") != COPY_VERSION:
        raise CopyError(f"{path}: not a version {COPY_VERSION} copy")
    return info


def is_current(info: Mapping[str, Any] | None, st: os.stat_result) -> bool:
    """The copy whose metadata is ``info`` was written from the CSV as it is now (``st``: its stat)."""
    return info is not None and (info.get("csv_size"), info.get("csv_mtime_ns")) == (st.st_size, st.st_mtime_ns)


def read_copy(csv_path: str | Path, st: os.stat_result | None = None) -> DiveSeries | None:
    """The series of ``csv_path`` from its copy, memory-mapped (read-only arrays); None when there is no copy or
    it is stale (the CSV's size or mtime are not the recorded ones).

    Raises
    ------
    CopyError
        The copy is unreadable, of another version, or its rows do not match its checksum.
    """
    csv_path, path = Path(csv_path), copy_path(csv_path)
    st = st if st is not None else csv_path.stat()
    try:
        with pa.memory_map(str(path)) as source:
            reader = paipc.open_file(source)
            info = _info(path, reader.schema)
            if not is_current(info, st):
                return None
            table = reader.read_all()
            cols = {c: table.column(c).chunk(0).to_numpy(zero_copy_only=True) if table.column(c).num_chunks == 1
                    else table.column(c).to_numpy() for c in table.column_names}
    except FileNotFoundError:
        return None
    except (OSError, KeyError, pa.ArrowException) as exc:
        raise CopyError(f"{path}: unreadable ({exc})") from None
    rows = int(info["rows"])
    if "t_s" not in cols or any(v.size != rows or v.dtype != np.float64 for v in cols.values()):
        raise CopyError(f"{path}: columns of another shape than its {rows} rows")
    if _checksum(cols.values()) != info["crc32"]:
        raise CopyError(f"{path}: the rows do not match their checksum")
    values = {c: cols[c] if c in cols else np.full(rows, np.nan) for c in info["columns"]}
    return DiveSeries(cols["t_s"], values, list(info["header"]), offset=int(info["offset"]),
                      error=info["error"], lines=int(info["lines"]), size=st.st_size, mtime_ns=st.st_mtime_ns,
                      unsorted=bool(info["unsorted"]))


class SeriesCache:
    """Loaded dives by path, kept while their file is unchanged, extended when it only grew.

    A dive read anew comes from its columnar copy when there is a current one (``loads["copy"]``), else from the
    CSV (``"full"``); a stale copy is not used (``"copy_stale"``), an unusable one is logged and counted
    (``"copy_errors"``) and the CSV read instead. Bounded by rows (about 300 bytes a row: 650,000 rows are
    about 200 MB): the least recently used dives are dropped first. Thread-safe; one load per path at a time.
    """

    def __init__(self, max_rows: int = 650_000) -> None:
        self.max_rows = max_rows
        self._items: OrderedDict[Path, DiveSeries] = OrderedDict()
        self._lock = threading.Lock()
        self.loads = {"full": 0, "appended": 0, "cached": 0, "copy": 0, "copy_stale": 0, "copy_errors": 0}

    def get(self, path: str | Path) -> DiveSeries:
        path = Path(path)
        with self._lock:  # a load at a time keeps memory bounded and a second asker gets the first's result
            st = path.stat()
            old = self._items.get(path)
            if old is not None and (old.size, old.mtime_ns) == (st.st_size, st.st_mtime_ns):
                self.loads["cached"] += 1
                series = old
            elif old is not None and st.st_size >= old.offset and _same_prefix(path, old):
                self.loads["appended"] += 1
                series = extend(old, path)
            else:
                copied = self._from_copy(path, st)
                if copied is None:
                    self.loads["full"] += 1
                series = copied if copied is not None else load_series(path)
            self._items[path] = series
            self._items.move_to_end(path)
            while len(self._items) > 1 and sum(s.rows for s in self._items.values()) > self.max_rows:
                self._items.popitem(last=False)
            return series

    def _from_copy(self, path: Path, st: os.stat_result) -> DiveSeries | None:
        """The dive from its current columnar copy; None (counted) without one, when stale, or unusable."""
        if not copy_path(path).exists():
            return None
        try:
            series = read_copy(path, st)
        except CopyError as exc:
            self.loads["copy_errors"] += 1
            log.warning("%s; reading %s instead", exc, path.name)
            return None
        self.loads["copy" if series is not None else "copy_stale"] += 1
        return series


def _same_prefix(path: Path, series: DiveSeries) -> bool:
    """The file still ends its read part with the same line end (it was appended to, not rewritten)."""
    if series.offset == 0:
        return False
    with path.open("rb") as f:
        f.seek(series.offset - 1)
        return f.read(1) == b"\n"


# --- events: marks on the time axis, configuration in force -----------------------------------------------------
def dive_marks(events: Iterable[Mapping[str, Any]], series: DiveSeries) -> list[dict[str, Any]]:
    """The dive's changes and events as marks ``{t_s, kind, type, text, changes?, client?, ...}``, by time.

    An accepted command is marked at its ack's ``t_s`` (the step that applies it, the first row showing it), with
    the client of the history's change record of the same ``cmd_id``. A change record without an ack on file is
    placed at the row recorded at its wall time.
    """
    evs = list(events)
    changes = {e.get("cmd_id"): e for e in evs if e.get("type") == "change"}
    acked: set[Any] = set()
    marks: list[dict[str, Any]] = []
    for e in evs:
        kind = e.get("type")
        if kind == "ack":
            acked.add(e.get("cmd_id"))
            rec = changes.get(e.get("cmd_id"), {})
            if e.get("ok"):
                marks.append({"t_s": e.get("t_s"), "kind": "change", "type": rec.get("cmd_type") or _type_of(e),
                              "cmd_id": e.get("cmd_id"), "changes": e.get("changes") or {},
                              "client": rec.get("client"), "wall_time": e.get("wall_time")})
            else:
                marks.append({"t_s": e.get("t_s"), "kind": "event", "type": "refused",
                              "text": f"refused {e.get('cmd_id')}: {e.get('error')}",
                              "wall_time": e.get("wall_time")})
        elif kind in ("dive", "solver", "estimator", "error", "stale", "alarm"):
            marks.append({"t_s": e.get("t_s"), "kind": "event", "type": kind, "text": _event_text(e),
                          "wall_time": e.get("wall_time")})
    wall = series.values.get("wall_time")
    for cmd_id, rec in changes.items():
        if cmd_id in acked or wall is None or not series.rows:
            continue
        i = max(int(np.searchsorted(wall, float(rec.get("wall_time") or 0.0), side="right")) - 1, 0)
        marks.append({"t_s": float(series.t_s[i]), "kind": "change", "type": rec.get("cmd_type"),
                      "cmd_id": cmd_id, "changes": rec.get("changes") or {}, "client": rec.get("client"),
                      "wall_time": rec.get("wall_time")})
    return sorted((m for m in marks if isinstance(m["t_s"], (int, float))), key=lambda m: m["t_s"])


def _type_of(ack: Mapping[str, Any]) -> str:
    keys = set(ack.get("changes") or {})
    if keys & {"w1", "w2"}:
        return "weights"
    if "ref_yaw_rad" in keys:
        return "reference"
    return "change"


def _event_text(e: Mapping[str, Any]) -> str:
    if e.get("type") == "dive":
        return f"dive {e.get('phase')}: {e.get('dive')}"
    if e.get("type") == "alarm":
        return f"alarm {e.get('alarm')} {'raised' if e.get('active') else 'cleared'}: {e.get('detail')}"
    return f"{e.get('type')}: {e.get('detail')}"


def config_at(start_config: Mapping[str, Any] | None, marks: Sequence[Mapping[str, Any]], t_s: float,
              row: Mapping[str, Any] | None) -> dict[str, Any]:
    """The configuration in force at ``t_s``: the dive's configuration at its start (``meta.json``'s
    ``config``, the vehicle's ``VehicleConfig``), with every accepted change up to ``t_s`` applied (its
    ``VehicleConfig`` field paths, ``estimator.order``), then what the row at or before ``t_s`` shows itself
    (``mode``, ``w1``, ``w2``, ``ref_yaw_rad``, ``estimator.order``: the vehicle's own account wins)."""
    cfg = config_with_changes(start_config, (
        {path: ch.get("new") for path, ch in (m.get("changes") or {}).items() if isinstance(ch, Mapping)}
        for m in marks if m["kind"] == "change" and m["t_s"] <= t_s))
    if row is not None:
        for key in ("mode", "w1", "w2", "ref_yaw_rad"):
            if row.get(key) is not None:
                cfg[key] = row[key]
        if row.get("estimate.order") is not None:
            cfg.setdefault("estimator", {})["order"] = int(row["estimate.order"])
    return cfg
