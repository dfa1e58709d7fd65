"""The ``telemetry.csv`` of a dive or an experiment: columns derived from :class:`server.schema.Telemetry`.

The column set is computed from the schema's fields, never spelled by hand, so a schema change changes the
CSV with it. The rules (documented in ``docs/results.md``):

- a scalar field is one column named by its dotted path: ``yaw_rad``, ``estimate.err_rad``, ``counters.cmds_ok``;
- a list field becomes a fixed number of columns with **1-based** indices in brackets, following the paper's
  numbering: ``estimate.a[1]`` .. ``estimate.a[10]`` are a_1..a_n of Eq. (23) (width: the schema's upper bound
  on ``Estimate.order``), ``mpc.horizon_u_m[i]`` is u(k+i-1) of z_k and ``mpc.horizon_yaw_rad[i]`` is y(k+i)
  of Eq. (29) (width: the MPC horizon p, 5 by default). Unused trailing cells of a list are empty;
- ``None`` is an empty cell (an optional object that is ``None``, such as a simulator's ``link``, is all
  empty cells, and reads back as ``None``); floats are written as ``str(x)``, Python's shortest exact form (the
  round trip is
  exact); text is CSV-quoted as needed.

:class:`TelemetryCsvWriter` writes the header, then one row per record and flushes each row, so a killed
process loses nothing that was written (or appends to an existing file of the same columns: a resumed dive).
:func:`read_telemetry_csv` reads such a file back into validated :class:`~server.schema.Telemetry` records (an
empty text cell reads as ``None``); :func:`iter_csv_window` streams the raw lines of a time window. Both drop a
torn last line (a writer killed in the middle of a row leaves one without its newline) with a warning, never
an exception.
"""
from __future__ import annotations

import csv
import functools
import io
import logging
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from pydantic import BaseModel
from pydantic_core import to_json

from server.schema import VEHICLE_ALARMS, Estimate, Telemetry

DEFAULT_HORIZON = 5  # the paper's prediction horizon p (Sec. 4)

log = logging.getLogger(__name__)


def _max_order() -> int:
    """The schema's upper bound on ``Estimate.order`` (its ``le`` constraint), the width of a[] and b[]."""
    for meta in Estimate.model_fields["order"].metadata:
        le = getattr(meta, "le", None)
        if le is not None:
            return int(le)
    raise RuntimeError("schema.Estimate.order has no upper bound: the CSV width of a[]/b[] is undefined")


MAX_ORDER = _max_order()


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model class inside an annotation (``Model`` or ``Model | None``), else None."""
    is_union = typing.get_origin(annotation) in (typing.Union, types.UnionType)
    candidates = typing.get_args(annotation) if is_union else (annotation,)
    for cand in candidates:
        if isinstance(cand, type) and issubclass(cand, BaseModel):
            return cand
    return None


def _is_list(annotation: Any) -> bool:
    return typing.get_origin(annotation) is list


def list_widths(horizon: int = DEFAULT_HORIZON) -> dict[str, int]:
    """Number of CSV columns of each list field of Telemetry, by dotted path."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    return {
        "estimate.a": MAX_ORDER,
        "estimate.b": MAX_ORDER,
        "mpc.horizon_u_m": horizon,
        "mpc.horizon_yaw_rad": horizon,
        "alarms": len(VEHICLE_ALARMS),  # each at most once
    }


def _walk(model: type[BaseModel], prefix: str, widths: Mapping[str, int]) -> Iterator[tuple[str, int | None]]:
    """Yield (dotted path, list width or None for a scalar) for every leaf field, in schema order."""
    for name, info in model.model_fields.items():
        path = f"{prefix}{name}"
        sub = _model_of(info.annotation)
        if sub is not None:
            yield from _walk(sub, f"{path}.", widths)
        elif _is_list(info.annotation):
            if path not in widths:
                raise RuntimeError(f"list field {path!r} of the schema has no CSV width: add it to list_widths()")
            yield path, widths[path]
        else:
            yield path, None


def telemetry_columns(horizon: int = DEFAULT_HORIZON) -> list[str]:
    """The header of ``telemetry.csv``, derived from the fields of :class:`server.schema.Telemetry`.

    Parameters
    ----------
    horizon
        The MPC prediction horizon p: the number of ``mpc.horizon_*[i]`` columns.
    """
    cols: list[str] = []
    for path, width in _walk(Telemetry, "", list_widths(horizon)):
        if width is None:
            cols.append(path)
        else:
            cols.extend(f"{path}[{i}]" for i in range(1, width + 1))
    return cols


def _cell(value: object) -> object:
    """A value as the csv module should write it: None -> "" and floats -> ``str`` (= ``repr``, exact) are the
    module's own conversions; booleans are spelled ``true``/``false``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return value


def flatten(record: Telemetry, horizon: int = DEFAULT_HORIZON) -> list[object]:
    """One CSV row (cells in :func:`telemetry_columns` order) of a Telemetry record.

    Raises
    ------
    ValueError
        If a list is longer than its columns (e.g. an MPC horizon longer than ``horizon``).
    """
    return _flatten(record, list_widths(horizon))


def _flatten(record: Telemetry, widths: Mapping[str, int], truncate: bool = False) -> list[object]:
    return _row_function(tuple(sorted(widths.items())), truncate)(record)


def _fit(values: list[float] | None, width: int, path: str, truncate: bool) -> list[float | None]:
    """A list field's cells: padded with empty cells to ``width``; a longer list refused or truncated."""
    if values is None:
        return [None] * width
    n = len(values)
    if n < width:
        return [*values, *([None] * (width - n))]
    if n > width:
        if not truncate:
            raise ValueError(f"{path} has {n} values but the CSV has {width} columns")
        return values[:width]
    return values


def _annotation(path: str) -> Any:
    """The annotation of a leaf field of Telemetry, by dotted path."""
    model: Any = Telemetry
    *parents, leaf = path.split(".")
    for part in parents:
        model = _model_of(model.model_fields[part].annotation)
    return model.model_fields[leaf].annotation


def _may_be_bool(annotation: Any) -> bool:
    """Whether a value of ``annotation`` can be a bool (``bool``, ``bool | None``, a union or literal with one, or
    anything this cannot tell, such as ``Any``)."""
    if annotation is type(None):
        return False
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return _may_be_bool(args[0])
    if origin in (typing.Union, types.UnionType):
        return any(_may_be_bool(a) for a in args)
    if origin is typing.Literal:
        return any(isinstance(a, bool) for a in args)
    if isinstance(annotation, type):
        return issubclass(annotation, bool) or not issubclass(annotation, (int, float, str))
    return True


@functools.cache
def _row_function(widths: tuple[tuple[str, int], ...], truncate: bool) -> Any:
    """``row(record) -> cells``, generated once per column set from the schema's leaf paths (``r.estimate.a``).

    Why generated: the live recorder flattens every record of a fleet (1000 a second for 100 gliders) and a
    loop over the leaf paths with ``getattr`` cost four times as much as one list display of the attributes.
    The source is built only from the schema's own field names, never from data.
    """
    cells = []
    for path, width in _walk(Telemetry, "", dict(widths)):
        if not all(part.isidentifier() for part in path.split(".")):
            raise RuntimeError(f"schema field {path!r} is not an identifier")
        expr = "r"
        for i, part in enumerate(path.split(".")):  # inside a null object (an optional sub-model): empty cells
            expr = f"r.{part}" if i == 0 else f"(None if {expr} is None else {expr}.{part})"
        if width is None:  # only a field that can hold a bool needs _cell (true/false): one call less per cell
            cells.append(f"_cell({expr})" if _may_be_bool(_annotation(path)) else expr)
        else:
            cells.append(f"*_fit({expr}, {width}, {path!r}, {truncate!r})")
    namespace: dict[str, Any] = {"_cell": _cell, "_fit": _fit}
    exec(f"def row(r):\n    return [{', '.join(cells)}]\n", namespace)
    return namespace["row"]


class TelemetryCsvWriter:
    """Write Telemetry records to a CSV file: the header first, then one flushed row per record.

    Parameters
    ----------
    target
        A path (opened for writing, parents created, truncated) or an open text stream (not closed by us).
    horizon
        The MPC horizon p: number of ``mpc.horizon_*[i]`` columns.
    truncate
        Keep only the first ``horizon`` values of a longer MPC plan instead of refusing the record (a recorder
        that must not lose rows of a vehicle with a long horizon).
    append
        With a path: append to the file instead of truncating it; the header is written only if the file is
        empty, else it must be the header of ``horizon`` (``ValueError`` otherwise). The caller drops a torn
        last line first (:func:`drop_torn_tail`).

    Examples
    --------
    >>> with TelemetryCsvWriter(path) as w:   # doctest: +SKIP
    ...     w.write(record)
    """

    def __init__(self, target: str | Path | TextIO, horizon: int = DEFAULT_HORIZON,
                 truncate: bool = False, append: bool = False) -> None:
        self._widths = list_widths(horizon)
        self._truncate = truncate
        self._row = _row_function(tuple(sorted(self._widths.items())), truncate)  # once, not per record
        self.columns = telemetry_columns(horizon)
        header = True
        if isinstance(target, (str, Path)):
            path = Path(target)
            path.parent.mkdir(parents=True, exist_ok=True)
            if append and path.exists() and path.stat().st_size > 0:
                existing = read_header(path)
                if existing != self.columns:
                    raise ValueError(f"{path}: cannot append, its header is not the one of horizon {horizon}")
                header = False
            self._file: TextIO = path.open("a" if append else "w", newline="", encoding="utf-8")
            self._owns = True
        else:
            self._file = target
            self._owns = False
        self._csv = csv.writer(self._file, lineterminator="\n")
        if header:
            self._csv.writerow(self.columns)
            self._file.flush()
        self.rows = 0

    def write(self, record: Telemetry) -> None:
        """Append one record and flush it to the file.

        Raises
        ------
        ValueError
            If a list of the record is longer than its columns; nothing is written then.
        """
        row = self._row(record)
        self._csv.writerow(row)
        self._file.flush()
        self.rows += 1

    def write_many(self, records: Sequence[Telemetry], flush: bool = True) -> None:
        """Append many records (one flush at the end, or none with ``flush=False``: the caller's schedule)."""
        rows = list(map(self._row, records))
        lines = list(map(_json_line, rows))
        if None in lines:  # a cell that needs the csv module's quoting: every row through it, in order
            self._csv.writerows(rows)
        else:
            self._file.write("".join(lines))  # type: ignore[arg-type]
        if flush:
            self._file.flush()
        self.rows += len(rows)

    def flush(self) -> None:
        """Hand what is written to the operating system (it then survives a kill of this process)."""
        self._file.flush()

    def write_columns(self, columns: Mapping[str, Sequence[object]]) -> None:
        """Append rows given column-wise (a batch writer's fast path; one flush at the end).

        ``columns`` maps every column of the header to a sequence of cells (``None`` for an empty cell), all of
        the same length. The caller owns the values' validity; :func:`read_telemetry_csv` validates them.

        Raises
        ------
        ValueError
            If a column is missing or unknown, or the lengths differ; nothing is written then.
        """
        missing = [c for c in self.columns if c not in columns]
        extra = [c for c in columns if c not in set(self.columns)]
        if missing or extra:
            raise ValueError(f"columns do not match the header: missing {missing[:3]}, unknown {extra[:3]}")
        lengths = {len(v) for v in columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"columns differ in length: {sorted(lengths)}")
        rows = zip(*(columns[c] for c in self.columns), strict=True)
        self._csv.writerows(rows)
        self._file.flush()
        self.rows += lengths.pop() if lengths else 0

    def close(self) -> None:
        if self._owns and not self._file.closed:
            self._file.close()

    def __enter__(self) -> TelemetryCsvWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _json_line(cells: list[object]) -> str | None:
    """A row's CSV line from its cells' JSON array (``pydantic_core.to_json``: compiled, and its shortest
    round-trip floats cost a fifth of Python's ``repr``; the recorder writes a fleet's 1000 rows a second), or
    ``None`` where the csv module must write it: a string with a comma or with anything JSON escapes (a quote, a
    backslash, a control character), which CSV quotes instead, or a non-finite float.

    The same cells as ``csv.writer`` writes: strings unquoted, ``None`` empty, ``true``/``false``, ints as they
    are; floats in JSON's spelling of the shortest round-trip digits (``0.00001`` where ``repr`` gives ``1e-05``:
    the same float read back, bit for bit, ``tests/records/test_telemetry_csv.py``)."""
    if len(cells) < 2:
        return None  # a lone empty cell: csv writes "" (an empty line reads as no row)
    text = to_json(cells)
    if text.count(b",") != len(cells) - 1 or b"\\" in text or b"NaN" in text or b"Infinity" in text:
        return None  # (a non-finite float: csv spells it nan/inf, JSON NaN/Infinity)
    # [1:-1] drops the brackets; a null token is the only one that starts ",n" (a string starts with a quote)
    return (b"," + text[1:-1]).replace(b",null", b",")[1:].replace(b'"', b"").decode() + "\n"


def _unflatten(row: Mapping[str, str], widths: Mapping[str, int], line: int,
               absent: frozenset[str] = frozenset()) -> dict[str, Any]:
    nested = _unflatten_cells(row, widths, line, absent)
    for name, info in Telemetry.model_fields.items():  # an optional object written as empty cells is null
        sub = nested.get(name)
        if isinstance(sub, dict) and _model_of(info.annotation) is not None and not info.is_required() \
                and info.default is None and all(v is None for v in sub.values()):
            nested[name] = None
    return nested


def _unflatten_cells(row: Mapping[str, str], widths: Mapping[str, int], line: int,
                     absent: frozenset[str] = frozenset()) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for path, width in _leaves(tuple(sorted(widths.items()))):
        if path in absent:  # a field newer than the file: the schema's default fills it
            continue
        parts = path.split(".")
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        if width is None:
            cell = row.get(path)
            if cell is None:
                raise ValueError(f"line {line}: column {path!r} is missing")
            node[parts[-1]] = None if cell == "" else cell
            continue
        cells = [row.get(f"{path}[{i}]", "") for i in range(1, width + 1)]
        n = next((i for i, c in enumerate(cells) if c == ""), width)
        if any(c != "" for c in cells[n:]):
            raise ValueError(f"line {line}: {path} has a gap (empty cell before a value)")
        node[parts[-1]] = cells[:n]
    return nested


@functools.cache
def _leaves(widths: tuple[tuple[str, int], ...]) -> tuple[tuple[str, int | None], ...]:
    """:func:`_walk` of Telemetry, once per column set (a reader walked the schema for every row: most of its
    cost, measured in bench/replay.py)."""
    return tuple(_walk(Telemetry, "", dict(widths)))


def complete_lines(lines: Iterator[str] | TextIO, what: str = "telemetry.csv") -> Iterator[str]:
    """The lines of a text stream, without a torn last one (no newline: its writer died mid-line), which is
    dropped with a warning naming ``what``."""
    prev: str | None = None
    for line in lines:
        if prev is not None:
            yield prev
        prev = line
    if prev is None:
        return
    if prev.endswith("\n"):
        yield prev
    else:
        log.warning("%s: dropped a torn last line (%d characters without a newline: its writer stopped in the "
                    "middle of it)", what, len(prev))


def drop_torn_tail(path: Path) -> int:
    """Cut a file after its last newline (before appending to it); the number of bytes dropped."""
    size = path.stat().st_size
    if size == 0:
        return 0
    with path.open("rb+") as f:
        pos = size
        step = 4096
        while pos > 0:
            start = max(0, pos - step)
            f.seek(start)
            chunk = f.read(pos - start)
            nl = chunk.rfind(b"\n")
            if nl >= 0:
                keep = start + nl + 1
                break
            pos = start
        else:
            keep = 0
        if keep < size:
            f.truncate(keep)
            log.warning("%s: dropped a torn last line (%d bytes) before appending", path, size - keep)
    return size - keep


def read_header(path: str | Path) -> list[str]:
    """The columns of a ``telemetry.csv`` (empty if the file has no complete header line)."""
    with Path(path).open(newline="", encoding="utf-8") as f:
        first = f.readline()
    if not first.endswith("\n"):
        return []
    return next(csv.reader([first]))


def horizon_of(columns: Sequence[str]) -> int:
    """The MPC horizon p a header was written for (its number of ``mpc.horizon_u_m[i]`` columns)."""
    return sum(1 for c in columns if c.startswith("mpc.horizon_u_m["))


def iter_csv_window(path: str | Path, from_s: float | None = None, to_s: float | None = None,
                    chunk_lines: int = 512) -> Iterator[str]:
    """The header and the raw rows of a ``telemetry.csv`` with ``from_s <= t_s <= to_s``, in chunks of text.

    Rows whose ``t_s`` cannot be read are skipped (and counted in a warning); a torn last line is dropped.
    """
    with Path(path).open(newline="", encoding="utf-8") as f:
        lines = complete_lines(f, str(path))
        header = next(lines, None)
        if header is None:
            return
        yield header
        t_col = next(csv.reader([header])).index("t_s")
        lo = -float("inf") if from_s is None else from_s
        hi = float("inf") if to_s is None else to_s
        out: list[str] = []
        bad = 0
        for line in lines:
            try:
                t_s = float(next(csv.reader([line]))[t_col])
            except (ValueError, IndexError, StopIteration):
                bad += 1
                continue
            if lo <= t_s <= hi:
                out.append(line)
                if len(out) >= chunk_lines:
                    yield "".join(out)
                    out = []
        if out:
            yield "".join(out)
        if bad:
            log.warning("%s: skipped %d rows without a readable t_s", path, bad)


def read_telemetry_csv(source: str | Path | TextIO, stride: int = 1) -> Iterator[Telemetry]:
    """Read a ``telemetry.csv`` back into validated Telemetry records (every ``stride``-th row).

    The horizon is taken from the header. A torn last line (no newline) is dropped with a warning; an empty
    file, or one without a complete header, reads as no records. Raises ``ValueError`` naming the line for a
    malformed row (a missing column, a gap in a list, a value the schema rejects).
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if isinstance(source, (str, Path)):
        with Path(source).open(newline="", encoding="utf-8") as f:
            yield from read_telemetry_csv(f, stride)
        return
    reader = csv.DictReader(complete_lines(source, getattr(source, "name", "telemetry.csv")))
    header = reader.fieldnames or []
    if not header:
        return
    horizon = sum(1 for c in header if c.startswith("mpc.horizon_u_m["))
    widths = list_widths(max(horizon, 1))
    missing = {c.split("[")[0] for c in set(telemetry_columns(max(horizon, 1))) - set(header)}
    required = sorted(c for c in missing if not _has_default(c))
    if required:
        raise ValueError(f"telemetry.csv header lacks {required[:5]}")
    if missing:  # written before these fields existed: read with their defaults (null, 0, [])
        log.info("telemetry.csv: columns of newer fields absent, read with defaults: %s", sorted(missing)[:5])
    absent = frozenset(missing)
    for line, row in enumerate(reader, start=2):
        if (line - 2) % stride:
            continue
        try:
            yield Telemetry.model_validate(_unflatten(row, widths, line, absent))
        except ValueError as exc:  # pydantic's ValidationError is a ValueError
            raise ValueError(f"line {line}: {exc}") from exc


def _has_default(path: str) -> bool:
    """True if the schema field at dotted ``path`` (or an object on the way to it) is optional."""
    model: type[BaseModel] | None = Telemetry
    for part in path.split("."):
        info = model.model_fields[part] if model is not None else None
        if info is None:
            return False
        if not info.is_required():
            return True
        model = _model_of(info.annotation)
    return False


def rows_to_text(records: Sequence[Telemetry], horizon: int = DEFAULT_HORIZON) -> str:
    """The whole CSV of ``records`` as a string (header included)."""
    buf = io.StringIO()
    TelemetryCsvWriter(buf, horizon).write_many(records)
    return buf.getvalue()
