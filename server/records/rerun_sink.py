"""Rerun sink: telemetry and events of any number of gliders into a ``rr.RecordingStream``, plus a blueprint.

The sink only logs; where the stream goes (a ``.rrd`` file, a live gRPC viewer, both via ``rec.set_sinks``)
is the caller's choice. Entity paths come from :func:`server.schema.rerun_path` (``/glider/<id>/<signal>``),
times go on two timelines: ``sim_time`` (the record's ``t_s``, a duration) and ``wall_time`` (its UNIX time).
Values stay in SI (radians, metres, newtons), as their entity names say.

Examples
--------
>>> rec = rr.RecordingStream("glider_steering", recording_id="dive-1")      # doctest: +SKIP
>>> sink = RerunSink(rec)
>>> sink.log_telemetry(record)          # one record (live recorder)
>>> sink.log_telemetry_batch(records)   # many records at once (experiments, replay), columnar
>>> rec.save("recording.rrd", default_blueprint=blueprint(["sg-042"]))
"""
from __future__ import annotations

import functools
import operator
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import ArrayLike

from server.schema import U_MAX_M, AckEvent, DiveEvent, Event, NoticeEvent, Telemetry, rerun_path

SIM_TIME = "sim_time"
WALL_TIME = "wall_time"

# The MPC's status as a number, so that holds show on a plot beside the solve time.
MPC_STATUS_CODE = {"solved": 0.0, "held": 1.0, "off": 2.0}

# signal (entity leaf under /glider/<id>/) -> the record's attribute it shows (a dotted path). Scalars only; a/b
# are below. "mpc/status_code" is ``mpc.status`` coded by MPC_STATUS_CODE.
SCALARS: dict[str, str] = {
    "yaw_rad": "yaw_rad",
    "ref_yaw_rad": "ref_yaw_rad",
    "estimate/pred_yaw_rad": "estimate.pred_yaw_rad",
    "estimate/err_rad": "estimate.err_rad",
    "estimate/cov_trace": "estimate.cov_trace",
    "u_m": "u_m",
    "roll_rad": "roll_rad",
    "pitch_rad": "pitch_rad",
    "depth_m": "depth_m",
    "buoyancy_n": "buoyancy_n",
    "speed_m_s": "speed_m_s",
    "x_m": "x_m",
    "y_m": "y_m",
    "w1": "w1",
    "w2": "w2",
    "mpc/solve_us": "mpc.solve_us",
    "mpc/cost": "mpc.cost",
    "mpc/status_code": "mpc.status",
}
VECTORS: dict[str, str] = {
    "estimate/a": "estimate.a",
    "estimate/b": "estimate.b",
}
_STATUS = list(SCALARS).index("mpc/status_code")
# A record's times and every signal in one C call (a tuple: t_s, wall_time, the scalars, then the vectors): the
# live recorder sends a fleet's rows, 1000 a second, and one getter call per signal and row cost as much as the
# rest of the send.
_ROW = operator.attrgetter("t_s", "wall_time", *SCALARS.values(), *VECTORS.values())


def value_row(t: Telemetry) -> tuple[Any, ...]:
    """``(t_s, wall_time, *signals)`` of a record: :data:`SCALARS` (the MPC status as its text) then
    :data:`VECTORS`, for :meth:`RerunSink.log_value_rows`."""
    return _ROW(t)  # type: ignore[no-any-return]


def signal_values(t: Telemetry) -> list[Any]:
    """The values of every signal of :data:`SCALARS` then :data:`VECTORS` in a record (``None``: no value)."""
    values = list(_ROW(t)[2:])
    values[_STATUS] = MPC_STATUS_CODE[values[_STATUS]]
    return values


EVENTS = "events"
_LEVEL = {"ack": "INFO", "dive": "INFO", "estimator": "INFO", "solver": "WARN", "error": "ERROR"}


class RerunSink:
    """Log Telemetry records and Events to a Rerun recording stream.

    Parameters
    ----------
    rec
        The stream to log to (owned by the caller: its sinks, saving and flushing are the caller's).
    """

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self._names: dict[tuple[str, str], int] = {}  # (glider, vector signal) -> series count announced

    # --- one record at a time (live) ----------------------------------------------------------------------
    def log_telemetry(self, t: Telemetry) -> None:
        """Log one record on ``sim_time`` = ``t.t_s`` and ``wall_time`` = ``t.wall_time``."""
        self._set_time(t.t_s, t.wall_time)
        got = signal_values(t)
        for signal, value in zip(SCALARS, got, strict=False):
            if value is not None:
                self.rec.log(rerun_path(t.glider, signal), rr.Scalars(float(value)))
        for signal, values in zip(VECTORS, got[len(SCALARS):], strict=True):
            self._announce(t.glider, signal, len(values))
            if values:
                self.rec.log(rerun_path(t.glider, signal), rr.Scalars(np.asarray(values, dtype=np.float64)))

    def log_event(self, event: Event) -> None:
        """Log one event (ack, dive start/end, notice) as a text line under ``/glider/<id>/events``."""
        self.log_text(event.glider, event.t_s, event.wall_time, describe(event), _LEVEL[event.type])

    def log_text(self, glider: str, t_s: float, wall_time: float, text: str, level: str = "INFO") -> None:
        """Log a free text line (e.g. an experiment's scheduled change) on the glider's event log."""
        self._set_time(t_s, wall_time)
        self.rec.log(rerun_path(glider, EVENTS), rr.TextLog(text, level=level))

    # --- many records at once (experiments, replay) ---------------------------------------------------------
    def log_telemetry_batch(self, records: Sequence[Telemetry]) -> None:
        """Log many records column-wise (``send_columns``): the same entities as :meth:`log_telemetry`."""
        by_glider: dict[str, list[Telemetry]] = defaultdict(list)
        for r in records:
            by_glider[r.glider].append(r)
        for glider, recs in by_glider.items():
            self.log_value_rows(glider, [value_row(r) for r in recs])

    def log_value_rows(self, glider: str, rows: Sequence[tuple[Any, ...]]) -> None:
        """Log one glider's records given as :func:`value_row` tuples, column-wise (what the live recorder keeps
        of a record until it is sent: a tuple, not the record's objects)."""
        if not rows:
            return
        t_s, wall_time, *columns = zip(*rows, strict=True)  # one tuple per signal
        columns[_STATUS] = tuple(MPC_STATUS_CODE[s] for s in columns[_STATUS])
        scalars = {signal: np.array(col, dtype=np.float64)  # None -> NaN: no value
                   for signal, col in zip(SCALARS, columns, strict=False)}
        vectors = {}
        for signal, vrows in zip(VECTORS, columns[len(SCALARS):], strict=True):
            width = max(map(len, vrows), default=0)
            if all(len(v) == width for v in vrows):
                data = np.array(vrows, dtype=np.float64).reshape(len(vrows), width)
            else:
                data = np.full((len(vrows), width), np.nan)
                for i, v in enumerate(vrows):
                    data[i, : len(v)] = v
            vectors[signal] = data
        self.log_columns(glider, np.array(t_s, dtype=np.float64), np.array(wall_time, dtype=np.float64), scalars,
                         vectors)

    def log_columns(self, glider: str, t_s: np.ndarray, wall_time: np.ndarray, scalars: Mapping[str, np.ndarray],
                    vectors: Mapping[str, np.ndarray]) -> None:
        """Log signals given as arrays over the times ``t_s`` (s) / ``wall_time`` (UNIX s) of one glider.

        ``scalars`` maps a signal of :data:`SCALARS` to an (N,) array (NaN: no value at that time, not logged);
        ``vectors`` maps a signal of :data:`VECTORS` to an (N, k) array (a NaN row is not logged).

        Every signal goes in **one** Arrow record batch (``send_record_batch``: one column per entity, Rerun
        splits it into one chunk per entity), not one ``send_columns`` per signal: Rerun's Python side costs
        per call, and the live recorder sends every dive's new rows every few seconds (measured, 50 rows of
        20 signals: 11 ms of CPU with one call per signal, 1.2 ms in one batch; the chunks read back equal).
        """
        unknown = [s for s in scalars if s not in SCALARS] + [s for s in vectors if s not in VECTORS]
        if unknown:
            raise ValueError(f"unknown signals {unknown}")
        n = len(t_s)
        fields, arrays = list(_INDEX_FIELDS), [c.as_arrow_array() for c in _time_columns(t_s, wall_time)]
        singles = pa.array(np.arange(n + 1, dtype=np.int32))  # list offsets: one value per row
        for signal, data in scalars.items():
            values = np.asarray(data, dtype=np.float64)
            missing = ~np.isfinite(values)
            if missing.all():
                continue  # a signal without any value makes no entity (as a record of nulls would not)
            arrays.append(pa.ListArray.from_arrays(singles, pa.array(values),
                                                   mask=pa.array(missing) if missing.any() else None))
            fields.append(_field(glider, signal))
        for signal, data in vectors.items():
            if data.ndim != 2 or data.shape[1] == 0:
                continue
            missing = ~np.isfinite(data).any(axis=1)
            if missing.all():
                continue
            self._announce(glider, signal, data.shape[1])
            k = data.shape[1]
            rows = pa.array(np.arange(0, (n + 1) * k, k, dtype=np.int32))
            arrays.append(pa.ListArray.from_arrays(rows, pa.array(np.ascontiguousarray(data, np.float64).ravel()),
                                                   mask=pa.array(missing) if missing.any() else None))
            fields.append(_field(glider, signal))
        if len(arrays) > len(_INDEX_FIELDS):
            self.rec.send_record_batch(pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields)))

    def log_texts_batch(self, glider: str, t_s: Sequence[float], wall_time: Sequence[float],
                        texts: Sequence[str], levels: Sequence[str]) -> None:
        """Log many event lines at once (column-wise)."""
        if not texts:
            return
        self.rec.send_columns(rerun_path(glider, EVENTS), indexes=_time_columns(t_s, wall_time),
                              columns=rr.TextLog.columns(text=list(texts), level=list(levels)))

    # --- internals ------------------------------------------------------------------------------------------
    def _set_time(self, t_s: float, wall_time: float) -> None:
        self.rec.set_time(SIM_TIME, duration=float(t_s))
        self.rec.set_time(WALL_TIME, timestamp=float(wall_time))

    def _announce(self, glider: str, signal: str, count: int) -> None:
        """Name the series of a vector signal (a1..an) once per glider and whenever n changes."""
        if count == 0 or self._names.get((glider, signal)) == count:
            return
        self._names[(glider, signal)] = count
        letter = signal.rsplit("/", 1)[-1]
        names = [f"{letter}{i}" for i in range(1, count + 1)]
        self.rec.log(rerun_path(glider, signal), rr.SeriesLines(names=names), static=True)


_SCALARS_DESCRIPTOR = next(iter(rr.Scalars.columns(scalars=np.zeros(1)))).component_descriptor()
_INDEX_FIELDS = tuple(pa.field(name, kind, metadata={b"rerun:kind": b"index", b"rerun:index_name": name.encode()})
                      for name, kind in ((SIM_TIME, pa.duration("ns")), (WALL_TIME, pa.timestamp("ns"))))


@functools.cache
def _field(glider: str, signal: str) -> pa.Field:
    """The record-batch column of one signal: the entity and the ``Scalars`` component that ``send_columns``
    would have named (``/glider/<id>/<signal>:Scalars:scalars``)."""
    path, d = rerun_path(glider, signal), _SCALARS_DESCRIPTOR
    return pa.field(f"{path}:{d.component}", pa.list_(pa.float64()), metadata={
        b"rerun:kind": b"data", b"rerun:entity_path": path.encode(), b"rerun:archetype": d.archetype.encode(),
        b"rerun:component": d.component.encode(), b"rerun:component_type": d.component_type.encode()})


def _time_columns(t_s: ArrayLike, wall_time: ArrayLike) -> list[rr.TimeColumn]:
    """The two timelines of a column-wise send: ``sim_time`` (durations, s) and ``wall_time`` (UNIX s)."""
    return [rr.TimeColumn(SIM_TIME, duration=np.asarray(t_s, dtype=np.float64)),
            rr.TimeColumn(WALL_TIME, timestamp=np.asarray(wall_time, dtype=np.float64))]


def describe(event: Event) -> str:
    """A one-line human description of an event."""
    if isinstance(event, AckEvent):
        if not event.ok:
            return f"command {event.cmd_id} rejected: {event.error}"
        changes = ", ".join(f"{k}: {c.old} -> {c.new}" for k, c in event.changes.items())
        return f"command {event.cmd_id} applied" + (f" ({changes})" if changes else "")
    if isinstance(event, DiveEvent):
        return f"dive {event.dive} {event.phase} ({event.source})"
    assert isinstance(event, NoticeEvent)
    return f"{event.type}: {event.detail}"


def _glider_tab(glider: str) -> rrb.Container:
    def p(signal: str) -> str:
        return rerun_path(glider, signal)

    def series(name: str, signals: Iterable[str], **kw: object) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin=p("").rstrip("/"), contents=[p(s) for s in signals],
                                  **kw)  # type: ignore[arg-type]

    return rrb.Vertical(
        rrb.Horizontal(
            series("heading: yaw, reference, prediction (rad)",
                   ["yaw_rad", "ref_yaw_rad", "estimate/pred_yaw_rad"]),
            # the axis spans the moving mass's travel, |y_G| <= U_MAX_M (Eq. 33): the plot's edges are its limits
            series("input y_G (m), axis = limits of Eq. 33", ["u_m"],
                   axis_y=rrb.ScalarAxis(range=(-U_MAX_M, U_MAX_M), zoom_lock=True)),
        ),
        rrb.Horizontal(
            series("estimate a1..an (Eq. 23)", ["estimate/a"]),
            series("estimate b1..bn (Eq. 23)", ["estimate/b"]),
            series("prediction error (rad)", ["estimate/err_rad"]),
        ),
        rrb.Horizontal(
            series("attitude: roll, pitch (rad)", ["roll_rad", "pitch_rad"]),
            series("depth (m)", ["depth_m"]),
            series("net buoyancy (N)", ["buoyancy_n"]),
            series("MPC solve time (us)", ["mpc/solve_us"]),
            series("MPC status (0 solved, 1 held, 2 off)", ["mpc/status_code"]),
        ),
        rrb.TextLogView(name="events", origin=p(EVENTS)),
        row_shares=[3, 2, 2, 1],
        name=glider,
    )


def blueprint(gliders: Sequence[str]) -> rrb.Blueprint:
    """The default layout: one tab per glider with heading, input, estimator, attitude, depth and events.

    Parameters
    ----------
    gliders
        Glider ids (``[a-z0-9_-]{1,32}``); at least one.
    """
    if not gliders:
        raise ValueError("blueprint() needs at least one glider id")
    tabs = [_glider_tab(g) for g in gliders]
    root = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs)
    return rrb.Blueprint(root, rrb.TimePanel(timeline=SIM_TIME), collapse_panels=True)
