"""server.records.telemetry_csv: columns derived from the schema, flushed rows, exact round trip, clear errors."""
from __future__ import annotations

import csv
import io
import math
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.records.telemetry_csv import (
    MAX_ORDER,
    TelemetryCsvWriter,
    _json_line,
    read_telemetry_csv,
    rows_to_text,
    telemetry_columns,
)
from server.schema import Estimate, MpcInfo, Telemetry


def _record(seq: int = 0, order: int = 5, horizon: int = 5) -> Telemetry:
    return Telemetry(
        glider="sg-042", source="sim", seq=seq, t_s=0.1 * seq, wall_time=1.7e9 + 0.1 * seq, dive="d-1",
        yaw_rad=0.123456789012345, roll_rad=None, pitch_rad=-0.5, depth_m=3.25, ref_yaw_rad=-3.0,
        u_m=-0.0012345678901234, mode="auto", w1=1.0, w2=0.1,
        estimate=Estimate(order=order, a=[0.1 * i for i in range(order)], b=[-1e-3 * i for i in range(order)],
                          pred_yaw_rad=0.12, err_rad=None, cov_trace=12.5),
        mpc=MpcInfo(status="solved", solve_us=55.5, iters=7, cost=1e-9,
                    horizon_u_m=[1e-4 * i for i in range(horizon)], horizon_yaw_rad=[0.01] * horizon),
    )


def test_columns_follow_the_schema() -> None:
    cols = telemetry_columns()
    assert len(cols) == len(set(cols))
    assert cols[:4] == ["glider", "source", "seq", "t_s"]
    assert "estimate.err_rad" in cols and "counters.cmds_ok" in cols and "mpc.iters" in cols
    a_cols = [c for c in cols if c.startswith("estimate.a[")]
    assert a_cols == [f"estimate.a[{i}]" for i in range(1, MAX_ORDER + 1)]
    assert MAX_ORDER == 10  # the schema's bound on Estimate.order
    assert [c for c in telemetry_columns(horizon=3) if c.startswith("mpc.horizon_u_m[")] == [
        "mpc.horizon_u_m[1]", "mpc.horizon_u_m[2]", "mpc.horizon_u_m[3]"]
    # every scalar leaf of the schema has its column
    for name in Telemetry.model_fields:
        if name not in ("estimate", "mpc", "counters", "alarms", "link", "cost"):
            assert name in cols
    assert [c for c in cols if c.startswith("alarms[")] == [f"alarms[{i}]" for i in range(1, 7)]
    assert [c for c in cols if c.startswith("cost.")] == ["cost.since_t_s", "cost.energy_j", "cost.energy_60s_j",
                                                          "cost.rms_err_rad", "cost.limit_s"]


def test_round_trip_is_exact() -> None:
    records = [_record(0), _record(1, order=2, horizon=0), _record(2)]
    back = list(read_telemetry_csv(io.StringIO(rows_to_text(records))))
    assert back == records


def test_a_bridge_records_link_round_trips_and_a_simulators_reads_back_null() -> None:
    import json

    bridge = Telemetry.model_validate(json.loads((Path(__file__).parents[1] / "fixtures" /
                                                  "telemetry_bridge.json").read_text()))
    assert "link.rtt_s" in telemetry_columns() and bridge.link is not None
    assert list(read_telemetry_csv(io.StringIO(rows_to_text([bridge, _record(1)])))) == [bridge, _record(1)]


def test_each_row_is_flushed(tmp_path: Path) -> None:
    path = tmp_path / "dive" / "telemetry.csv"
    writer = TelemetryCsvWriter(path)
    writer.write(_record(0))
    writer.write(_record(1))
    lines = path.read_text().splitlines()          # read while the writer is still open
    assert len(lines) == 3 and lines[0].split(",") == telemetry_columns()
    writer.close()


def test_too_long_horizon_is_refused_and_nothing_written(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    with TelemetryCsvWriter(path, horizon=3) as writer:
        with pytest.raises(ValueError, match=r"mpc.horizon_u_m has 5 values but the CSV has 3 columns"):
            writer.write(_record(0))
        writer.write(_record(1, horizon=3))
    assert [r.seq for r in read_telemetry_csv(path)] == [1]
    with TelemetryCsvWriter(path, horizon=3, truncate=True) as writer:
        writer.write(_record(0))
    (back,) = read_telemetry_csv(path)
    assert back.mpc.horizon_u_m == _record(0).mpc.horizon_u_m[:3]


def test_a_file_older_than_the_schema_reads_with_the_defaults_of_the_new_fields() -> None:
    """A dive recorded before ``alarms``, ``link``, ``cost`` and ``counters.estimate_resets`` existed."""
    text = rows_to_text([_record(0), _record(1)])
    header, *rows = text.splitlines()
    cols = header.split(",")
    newer_fields = ("alarms[", "link.", "cost.", "counters.estimate_resets")
    newer = [i for i, c in enumerate(cols) if c.startswith(newer_fields)]
    assert newer, "the schema has fields to drop"
    keep = [i for i in range(len(cols)) if i not in newer]
    old = "\n".join(",".join(line.split(",")[i] for i in keep) for line in [header, *rows]) + "\n"
    back = list(read_telemetry_csv(io.StringIO(old)))
    assert [r.seq for r in back] == [0, 1]
    assert back[0].alarms == [] and back[0].link is None and back[0].counters.estimate_resets == 0
    assert back[1].yaw_rad == _record(1).yaw_rad
    dropped_required = ",".join(c for c in cols if c != "yaw_rad")
    with pytest.raises(ValueError, match=r"header lacks.*yaw_rad"):
        list(read_telemetry_csv(io.StringIO(dropped_required + "\n")))


def test_malformed_rows_name_their_line() -> None:
    text = rows_to_text([_record(0), _record(1)])
    header, row0, row1 = text.splitlines()
    cols = header.split(",")
    cells = row1.split(",")
    cells[cols.index("estimate.a[2]")] = ""        # a gap inside a[]
    with pytest.raises(ValueError, match=r"line 3: estimate\.a has a gap"):
        list(read_telemetry_csv(io.StringIO("\n".join([header, row0, ",".join(cells)]) + "\n")))
    cells = row0.split(",")
    cells[cols.index("yaw_rad")] = "7.5"            # outside (-pi, pi]
    with pytest.raises(ValueError, match="line 2"):
        list(read_telemetry_csv(io.StringIO("\n".join([header, ",".join(cells)]) + "\n")))
    with pytest.raises(ValueError, match="header lacks"):
        list(read_telemetry_csv(io.StringIO("glider,seq\nx,1\n")))


# --- the compiled row writer (_json_line) against the csv module it stands in for ------------------------------
_cells = st.lists(st.one_of(st.none(), st.integers(-2**70, 2**70),
                            st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                            st.sampled_from(["sg-042", "null", "", "a,b", 'q"q', "back\\slash", "line\nbreak",
                                             "NaN", "é"])), min_size=1, max_size=30)


def _needs_the_csv_module(cell: object) -> bool:
    if isinstance(cell, float):
        return not math.isfinite(cell)
    return isinstance(cell, str) and (bool(set(cell) & set(',"\\')) or any(ord(ch) < 32 for ch in cell)
                                      or "NaN" in cell or "Infinity" in cell)


def _csv_cells(line: str) -> list[str]:
    return next(csv.reader(io.StringIO(line)))


@settings(max_examples=400, deadline=None)
@given(_cells)
def test_a_row_line_reads_back_as_the_csv_modules_row(cells: list[object]) -> None:
    """Every cell the compiled writer writes reads back (csv.reader) as the csv module's: strings, ints and
    empty cells the same text, floats the same float bit for bit (-0.0 included); a row it cannot write the same
    way (a string to quote, a non-finite float) is left to the csv module."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    line = _json_line(cells)
    if line is None:
        assert len(cells) == 1 or any(map(_needs_the_csv_module, cells))
        return
    assert line.endswith("\n") and line.count("\n") == 1
    ours, theirs = _csv_cells(line), _csv_cells(buf.getvalue())
    assert len(ours) == len(theirs) == len(cells)
    for cell, a, b in zip(cells, ours, theirs, strict=True):
        if isinstance(cell, float):
            assert struct.pack("<d", float(a)) == struct.pack("<d", cell), (a, b)
        else:
            assert a == b


def test_rows_that_need_quoting_are_written_by_the_csv_module(tmp_path: Path) -> None:
    """A dive id with a comma (the schema allows it; the recorder would refuse it as a folder name) is quoted and
    reads back whole, and so do the other rows of the same call."""
    records = [_record(0).model_copy(update={"dive": "d,1"}), _record(1)]
    text = rows_to_text(records)
    assert '"d,1"' in text
    assert [r.dive for r in read_telemetry_csv(io.StringIO(text))] == ["d,1", "d-1"]
