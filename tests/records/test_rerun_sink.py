"""server.records.rerun_sink: the Rerun sink writes readable recordings with the schema's entity paths and a
blueprint."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb

from server.records.rerun_sink import RerunSink, blueprint, describe
from server.schema import AckEvent, Change, Estimate, MpcInfo, NoticeEvent, Telemetry


def _record(seq: int, glider: str = "sg-1") -> Telemetry:
    return Telemetry(
        glider=glider, source="sim", seq=seq, t_s=0.1 * seq, wall_time=1.7e9 + 0.1 * seq, yaw_rad=0.01 * seq,
        roll_rad=None, pitch_rad=-0.5, depth_m=float(seq), ref_yaw_rad=0.2, u_m=1e-4 * seq, mode="auto", w1=1.0,
        w2=0.1, estimate=Estimate(order=2, a=[0.5, -0.25], b=[-0.1, -0.2], cov_trace=3.0),
        mpc=MpcInfo(status="solved", solve_us=40.0),
    )


def _read(path: Path) -> Any:
    from rerun.chunk import RrdReader

    store = RrdReader(str(path)).stream().collect()
    return store.reader(index="sim_time", contents="/glider/**", fill_latest_at=False).to_pandas()


def test_live_and_batch_logging_read_back(tmp_path: Path) -> None:
    path = tmp_path / "recording.rrd"
    rec = rr.RecordingStream("glider_steering", recording_id="test-viz")
    rec.save(path, default_blueprint=blueprint(["sg-1", "sg-2"]))
    sink = RerunSink(rec)
    for k in range(3):
        sink.log_telemetry(_record(k))
    sink.log_telemetry_batch([_record(k, "sg-2") for k in range(5)])
    sink.log_event(NoticeEvent(type="solver", glider="sg-1", t_s=0.2, wall_time=1.7e9, detail="held: osqp"))
    rec.flush()
    rec.disconnect()
    df = _read(path)
    one = df["/glider/sg-1/yaw_rad:Scalars:scalars"].dropna()
    two = df["/glider/sg-2/depth_m:Scalars:scalars"].dropna()
    assert len(one) == 3 and len(two) == 5
    np.testing.assert_allclose(sorted(v[0] for v in two), [0, 1, 2, 3, 4])
    a = df["/glider/sg-2/estimate/a:Scalars:scalars"].dropna()
    assert all(len(v) == 2 for v in a)
    assert "/glider/sg-1/roll_rad:Scalars:scalars" not in df.columns  # a null field is not logged
    assert "/glider/sg-1/events:TextLog:text" in df.columns


def test_blueprint_and_descriptions() -> None:
    assert isinstance(blueprint(["sg-1"]), rrb.Blueprint)
    with pytest.raises(ValueError):
        blueprint([])
    ack = AckEvent(glider="sg-1", t_s=1.0, wall_time=1.7e9, cmd_id="c1", ok=True,
                   changes={"w2": Change(old=0.1, new=0.2)})
    assert describe(ack) == "command c1 applied (w2: 0.1 -> 0.2)"
    bad = AckEvent(glider="sg-1", t_s=1.0, wall_time=1.7e9, cmd_id="c2", ok=False, error="w1: too big")
    assert describe(bad) == "command c2 rejected: w1: too big"


def test_a_batch_with_gaps_logs_each_signal_only_where_it_has_a_value(tmp_path: Path) -> None:
    """One record batch per send: a signal missing in some records has rows only where it has values, and a
    vector whose width changes keeps each row's own values (NaN-padded to the widest, as before)."""
    path = tmp_path / "recording.rrd"
    rec = rr.RecordingStream("glider_steering", recording_id="test-gaps")
    rec.save(path)
    records = []
    for k in range(6):
        r = _record(k)
        est = r.estimate.model_copy(update={"order": 3, "a": [1.0, 2.0, 3.0], "b": [4.0, 5.0, 6.0]}) if k >= 3 \
            else r.estimate
        records.append(r.model_copy(update={"roll_rad": 0.5 * k if k % 2 else None, "estimate": est}))
    RerunSink(rec).log_telemetry_batch(records)
    rec.flush()
    rec.disconnect()
    df = _read(path)
    roll = df["/glider/sg-1/roll_rad:Scalars:scalars"].dropna()
    np.testing.assert_allclose([v[0] for v in roll], [0.5, 1.5, 2.5])
    a = df["/glider/sg-1/estimate/a:Scalars:scalars"].dropna().tolist()
    np.testing.assert_allclose(a[0], [0.5, -0.25, np.nan])
    np.testing.assert_allclose(a[5], [1.0, 2.0, 3.0])
    assert len(df["/glider/sg-1/yaw_rad:Scalars:scalars"].dropna()) == 6
