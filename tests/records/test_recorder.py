"""The dive recorder on a real Zenoh bus: whole dives on disk, the .rrd equal to the CSV, bad input counted."""
from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from support import wait_for

from server.bus import put_json
from server.records.catalog import Catalog
from server.records.dive_files import json_lines, read_meta, write_json_atomic
from server.records.recorder import Recorder, RecorderBusy, RecorderOptions
from server.records.rerun_live import RerunLive, RerunOptions
from server.records.telemetry_csv import read_telemetry_csv
from server.schema import Telemetry, telemetry_key

pytestmark = pytest.mark.timeout(90)
FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "telemetry.json"


def start_recorder(bus: zenoh.Session, data: Path, rerun: bool = True, **opts: Any) -> Recorder:
    live = RerunLive(RerunOptions(mode="off")) if rerun else None
    return Recorder(bus, data, Catalog(data / "catalog.sqlite"), live,
                    RecorderOptions(query_config=False, **opts)).start()


def record(glider: str, dive: str | None, seq: int, **changes: Any) -> Telemetry:
    doc = json.loads(FIXTURE.read_text())
    doc.update(glider=glider, dive=dive, seq=seq, t_s=round(0.1 * seq, 6), wall_time=time.time(),
               yaw_rad=math.sin(0.1 * seq), **changes)
    return Telemetry.model_validate(doc)


def csv_seqs(folder: Path) -> list[int]:
    return [r.seq for r in read_telemetry_csv(folder / "telemetry.csv")]


def test_every_dive_of_a_fleet_is_recorded_whole_and_its_rrd_equals_the_csv(buses, tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    from server.vehicle.runtime import VehicleOptions, start_fleet

    rec_bus, veh_bus = buses
    recorder = start_recorder(rec_bus, tmp_path, end_grace_s=0.3)
    fleet = start_fleet(veh_bus, ["ra", "rb"], speed=4.0, seed=5,
                        options=VehicleOptions(max_depth_m=1.5, surface_m=0.5))
    try:
        wait_for(lambda: len(recorder.catalog.dives(state="ended")) >= 2, 60.0, "two dives to end")
    finally:
        fleet.stop()
    wait_for(lambda: recorder.counts["received"] == recorder.counts["written"] + recorder.counts["outside_dive"])
    wait_for(lambda: not recorder._open, 20.0, "every dive's end event")  # closed only by their end events
    recorder.stop()

    dives = recorder.catalog.dives()
    assert {d["glider"] for d in dives} == {"ra", "rb"}
    assert all(d["state"] == "ended" for d in dives), [(d["dive"], d["state"]) for d in dives]
    per_glider: dict[str, list[int]] = {}
    for d in dives:
        folder = tmp_path / "dives" / d["dive"]
        meta = read_meta(folder)
        seqs = csv_seqs(folder)
        assert seqs == list(range(seqs[0], seqs[-1] + 1)), "no gap inside a dive"
        counts = (meta["rows"], meta["seq_first"], meta["seq_last"], meta["lost"])
        assert counts == (len(seqs), seqs[0], seqs[-1], 0)
        assert d["rows"] == len(seqs) and d["parse_errors"] == 0
        events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
        phases = [e["phase"] for e in events if e["type"] == "dive"]
        assert phases == ["start", "end"]
        per_glider.setdefault(d["glider"], []).extend(seqs)
    for glider, seqs in per_glider.items():  # every record of the vehicle is in exactly one dive
        seqs.sort()
        outside = recorder.counts["outside_dive"]
        assert len(seqs) == len(set(seqs)) and seqs[-1] - seqs[0] + 1 - len(seqs) <= outside, glider

    # the .rrd, read back with Rerun's own reader, holds the same values on the same times as the CSV
    longest = max(dives, key=lambda d: d["rows"])
    folder = tmp_path / "dives" / longest["dive"]
    by_t = {round(r.t_s, 6): r for r in read_telemetry_csv(folder / "telemetry.csv")}
    store = RrdReader(folder / "recording.rrd").stream().collect()
    frame = store.reader(index="sim_time", contents="/glider/**", fill_latest_at=False).to_pandas()
    col = f"/glider/{longest['glider']}/yaw_rad:Scalars:scalars"
    got = {round(t.total_seconds(), 6): v[0] for t, v in zip(frame["sim_time"], frame[col], strict=True)
           if v is not None and len(v)}
    assert set(got) == set(by_t)
    assert all(got[t] == by_t[t].yaw_rad for t in by_t)
    status = frame[f"/glider/{longest['glider']}/mpc/status_code:Scalars:scalars"].dropna()
    assert {v[0] for v in status} <= {0.0, 1.0, 2.0} and len(status) == len(by_t)
    depth = f"/glider/{longest['glider']}/depth_m:Scalars:scalars"
    assert all(v[0] == by_t[round(t.total_seconds(), 6)].depth_m
               for t, v in zip(frame["sim_time"], frame[depth], strict=True) if v is not None and len(v))


def test_bad_records_are_counted_in_their_dive_and_never_stop_it(buses, tmp_path: Path) -> None:
    rec_bus, pub = buses
    recorder = start_recorder(rec_bus, tmp_path, rerun=False)
    key = telemetry_key("px")
    time.sleep(0.5)  # the subscription reaches the publisher's session
    for seq in range(10):
        put_json(pub, key, record("px", "px-d1", seq))
    wait_for(lambda: recorder.counts["written"] == 10, what="the first rows")
    bad_yaw = record("px", "px-d1", 10).model_dump()
    bad_yaw["yaw_rad"] = 7.5
    pub.put(key, b"\x00 not json")                                           # the glider's current dive
    pub.put(key, json.dumps(bad_yaw))                                        # the dive named in the payload
    put_json(pub, key, record("px", "../../escape", 11))                     # not a folder name: current dive
    put_json(pub, key, record("other", "px-d1", 12))                         # the key's glider is px
    for seq in range(13, 20):
        put_json(pub, key, record("px", "px-d1", seq))
    pub.put(telemetry_key("nobody"), b"{}")                                  # no dive to count it against
    wait_for(lambda: recorder.counts["written"] == 17 and recorder.counts["unattributed"] == 1, what="the rest")
    recorder.stop()

    folder = tmp_path / "dives" / "px-d1"
    assert csv_seqs(folder) == [*range(10), *range(13, 20)]
    meta = read_meta(folder)
    assert meta["parse_errors"] == 4
    assert [{k: v for k, v in g.items() if k != "wall_time"} for g in meta["gaps"]] == [
        {"after_seq": 9, "next_seq": 13, "missing": 3, "cause": "not received"}]
    assert recorder.catalog.dive("px-d1")["parse_errors"] == 4  # type: ignore[index]
    assert sorted(p.name for p in (tmp_path / "dives").iterdir()) == ["px-d1"]
    assert not (tmp_path.parent / "escape").exists()


def test_changes_of_the_history_are_kept_in_their_dive(buses, tmp_path: Path) -> None:
    rec_bus, pub = buses
    recorder = start_recorder(rec_bus, tmp_path, rerun=False)
    time.sleep(0.5)
    put_json(pub, telemetry_key("pc"), record("pc", "pc-d1", 0))
    wait_for(lambda: recorder.counts["written"] == 1)
    change = {"seq": 7, "wall_time": time.time(), "glider": "pc", "dive": None, "cmd_id": "c-1", "type": "weights",
              "request": {"w1": 1.0, "w2": 0.3}, "changes": {"w2": {"old": 0.1, "new": 0.3}},
              "client": "127.0.0.1:1 (t)", "ack_ms": 2.0}
    recorder.note_change(change)  # no dive given: the glider's current one
    wait_for(lambda: recorder.counts["changes"] == 1)
    recorder.stop()
    lines = [json.loads(x) for x in (tmp_path / "dives" / "pc-d1" / "events.jsonl").read_text().splitlines()]
    assert {**change, "type": "change", "cmd_type": "weights"} in lines
    assert read_meta(tmp_path / "dives" / "pc-d1")["state"] == "interrupted", "the recorder stopped first"


def test_a_second_recorder_on_the_same_folder_is_refused(buses, tmp_path: Path) -> None:
    rec_bus, pub = buses
    first = start_recorder(rec_bus, tmp_path, rerun=False)
    try:
        with pytest.raises(RecorderBusy, match="another recorder"):
            start_recorder(pub, tmp_path, rerun=False)
    finally:
        first.stop()
    start_recorder(pub, tmp_path, rerun=False).stop()  # free again once the first let go


def test_the_csv_columns_are_the_schema_columns_with_the_vehicle_horizon(buses, tmp_path: Path) -> None:
    rec_bus, pub = buses
    recorder = start_recorder(rec_bus, tmp_path, rerun=False)
    time.sleep(0.5)
    long_plan = record("ph", "ph-d1", 0).model_dump()
    long_plan["mpc"]["horizon_u_m"] = [0.001] * 12
    long_plan["mpc"]["horizon_yaw_rad"] = [0.1] * 12
    pub.put(telemetry_key("ph"), json.dumps(long_plan))
    wait_for(lambda: recorder.counts["written"] == 1)
    recorder.stop()
    with (tmp_path / "dives" / "ph-d1" / "telemetry.csv").open() as f:
        header = next(csv.reader(f))
    assert "mpc.horizon_u_m[12]" in header and "mpc.horizon_u_m[13]" not in header
    assert next(read_telemetry_csv(tmp_path / "dives" / "ph-d1" / "telemetry.csv")).mpc.horizon_u_m == [0.001] * 12


def test_a_recorder_sharing_the_services_ingest_records_while_the_loop_is_stalled(buses, tmp_path: Path) -> None:
    """``glider serve``/``up``: the recorder takes the messages the service's ingest parsed (one parse each), and
    a service loop that applies nothing (stalled) delays no row: the recorder is the ingest's sink before it."""
    import asyncio

    from server.ingest import BusIngest
    from server.service.ingest import LoopHandover

    rec_bus, pub = buses
    loop = asyncio.new_event_loop()  # never run
    handover = LoopHandover(loop, lambda batch: None)
    ingest = BusIngest(name="bus-ingest")
    recorder = Recorder(rec_bus, tmp_path, Catalog(tmp_path / "catalog.sqlite"), None,
                        RecorderOptions(query_config=False), ingest=ingest).start()
    ingest.add_sink(handover)
    ingest.subscribe(rec_bus).start()
    try:
        time.sleep(0.5)  # the subscription reaches the publisher's session
        for seq in range(30):
            put_json(pub, telemetry_key("ps"), record("ps", "ps-d1", seq))
            time.sleep(0.005)
        wait_for(lambda: recorder.counts["written"] == 30, 10.0, "every row, the loop stalled")
        assert handover.busy, "the loop got its first batch and never applied it"
    finally:
        ingest.stop()
        recorder.stop()
        loop.close()
    assert csv_seqs(tmp_path / "dives" / "ps-d1") == list(range(30))


def test_parsed_batches_past_the_inbox_are_dropped_oldest_first_and_counted(buses, tmp_path: Path) -> None:
    from server.ingest import BusIngest, Parsed

    rec_bus, _ = buses
    recorder = Recorder(rec_bus, tmp_path, Catalog(tmp_path / "catalog.sqlite"), None,
                        RecorderOptions(query_config=False, inbox=3), ingest=BusIngest())
    batches = [[r] for r in (record("pd", "pd-d1", seq) for seq in range(3))] + \
        [[record("pd", "pd-d1", 3), record("pd", "pd-d1", 4)]]
    for batch in batches:  # before the writer thread runs: it cannot take any in between
        recorder.offer([Parsed("telemetry", "pd", r, r.model_dump_json()) for r in batch])
    recorder.start()
    wait_for(lambda: recorder.counts["written"] == 3, 10.0, "the rows kept")
    assert recorder.stats()["dropped"] == 2
    recorder.stop()
    assert csv_seqs(tmp_path / "dives" / "pd-d1") == [2, 3, 4]


def test_meta_json_has_one_key_a_line_and_reads_back_equal(tmp_path: Path) -> None:
    """``write_json_atomic``'s text (``json_lines``): valid JSON equal to the document, each top-level key on a
    line of its own (readable, diffable), a non-finite number refused as ``json.dumps(allow_nan=False)`` does."""
    doc = {"dive": "d-1", "config": {"w1": 1.0, "alarms": {"saturated_s": 30.0}}, "gaps": [{"after_seq": 3}],
           "end_wall": None, "note": 'a "quoted"\nline', "rows": 12}
    write_json_atomic(tmp_path / "meta.json", doc)
    text = (tmp_path / "meta.json").read_text()
    assert json.loads(text) == doc
    assert [line.split(":")[0].strip() for line in text.splitlines()[1:-1]] == [f'"{k}"' for k in doc]
    assert json_lines({}) == "{}\n" and json.loads(json_lines({})) == {}
    with pytest.raises(ValueError, match="not JSON compliant"):
        json_lines({"x": math.inf})
