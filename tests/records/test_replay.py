"""Replaying a recorded dive: the schedule (on a virtual clock and on a real Zenoh bus), values equal to the CSV,
seek, pause and resume, speed, loop, refused commands, and the damage rule."""
from __future__ import annotations

import json
import statistics
import threading
from pathlib import Path
from typing import Any

import pytest
import zenoh
from dive_maker import DT_S, write_dive
from support import wait_for, wait_matched

from server.bus import query_config
from server.records.replay import Replay
from server.records.replay_bus import REFUSAL, BusReplay
from server.records.replay_dive import Damage, DiveIndex, ReplayDive
from server.records.telemetry_csv import read_telemetry_csv
from server.schema import EVENT, Telemetry, WeightsCmd, cmd_key, event_key, telemetry_key

pytestmark = pytest.mark.timeout(60)
REWRITTEN = {"glider", "source", "seq", "wall_time", "dive"}


class VirtualClock:
    """Virtual time: every sleep wakes ``late_s`` after its due time (a machine that always oversleeps)."""

    def __init__(self, late_s: float = 0.003) -> None:
        self.t = 100.0
        self.late_s = late_s
        self.lock = threading.Lock()

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float, wake: threading.Event) -> None:
        if not wake.is_set():
            self.t = max(self.t, t + self.late_s)


@pytest.fixture
def dive(tmp_path: Path) -> ReplayDive:
    return ReplayDive(write_dive(tmp_path, "sg-042-d1", 900))  # 90 s of dive


def _collect(dive: ReplayDive, **kw: Any) -> tuple[Replay, list[tuple[float, str, Any]]]:
    out: list[tuple[float, str, Any]] = []
    clock = kw.pop("clock", None)
    holder: dict[str, Replay] = {}
    rep = Replay(dive, lambda k, m: out.append((holder["r"].clock.now(), k, m)), clock=clock, **kw)
    holder["r"] = rep
    return rep, out


# --- the schedule, on a virtual clock -------------------------------------------------------------------------
def test_sixty_seconds_at_ten_x_take_six_seconds_and_lateness_never_accumulates(dive: ReplayDive) -> None:
    clock = VirtualClock(late_s=0.003)
    rep, out = _collect(dive, speed=10.0, from_s=10.0, to_s=70.0, clock=clock)
    t0 = clock.now()
    rep.start()
    wait_for(lambda: rep.status()["state"] == "finished", 20.0, "the replay to finish")
    rep.stop()
    records = [(t, m) for t, k, m in out if k == "telemetry"]
    assert [m.t_s for _, m in records] == [round(10.0 + DT_S * i, 6) for i in range(601)]
    # each record at t0 + (t_s - 10) / 10, late by one wake-up at most: 3 ms after 600 sleeps, not 600 x 3 ms
    errors = [t - (t0 + (m.t_s - 10.0) / 10.0) for t, m in records]
    assert max(errors) <= 0.003 + 1e-9 and min(errors) >= 0.0
    assert records[-1][0] - t0 == pytest.approx(6.0, abs=0.0031)
    assert max(rep.lateness) <= 0.003 + 1e-9


def test_a_speed_change_reanchors_at_the_current_position_without_a_jump(dive: ReplayDive) -> None:
    clock = VirtualClock(late_s=0.0)
    rep, out = _collect(dive, speed=1.0, from_s=0.0, to_s=20.0, clock=clock)
    rep.set_speed(4.0)  # before start: the anchor moves with it
    t0 = clock.now()
    rep.start()
    wait_for(lambda: rep.status()["state"] == "finished", 20.0, "the replay to finish")
    rep.stop()
    times = [t for t, k, _ in out if k == "telemetry"]
    assert times[-1] - t0 == pytest.approx(5.0, abs=1e-6)  # 20 s of dive at 4x


# --- the index and the damage rule ----------------------------------------------------------------------------
def test_the_index_finds_the_last_row_at_or_before_any_time(dive: ReplayDive) -> None:
    idx = dive.index
    assert len(idx) == 900 and idx.damage is None
    assert idx.last_at_or_before(12.34) == 123 and idx.last_at_or_before(12.3) == 123
    assert idx.last_at_or_before(-1.0) == -1 and idx.last_at_or_before(1e9) == 899
    recs, damage = idx.records(123, 125)
    assert damage is None and [r.t_s for r in recs] == [12.3, 12.4]
    csv_rows = list(read_telemetry_csv(dive.folder / "telemetry.csv"))
    assert recs == csv_rows[123:125]


def _damage(folder: Path, k: int, how: str) -> None:
    """Damage row k (line k + 2) of the dive's CSV."""
    path = folder / "telemetry.csv"
    lines = path.read_text().splitlines(keepends=True)
    cells = lines[k + 1].split(",")
    if how == "torn":
        lines = [*lines[: k + 1], ",".join(cells[:8])]  # the writer stopped in the middle of row k
    elif how == "value":
        cells[6] = "abc"  # yaw_rad: a cell the schema refuses, found only when the row is played
        lines[k + 1] = ",".join(cells)
    elif how == "cells":
        lines[k + 1] = ",".join(cells[:-3]) + "\n"
    path.write_text("".join(lines))


@pytest.mark.parametrize("how", ["torn", "value", "cells"])
def test_a_damaged_file_replays_up_to_the_damage_and_says_where_it_stopped(tmp_path: Path, how: str) -> None:
    folder = write_dive(tmp_path, "sg-042-d2", 60)
    _damage(folder, 40, how)
    told: list[Damage] = []
    out: list[Telemetry] = []
    rep = Replay(ReplayDive(folder), lambda k, m: out.append(m) if k == "telemetry" else None, speed=1000.0,
                 on_damage=told.append)
    rep.start()
    wait_for(lambda: rep.status()["state"] == "finished", 20.0, "the replay to finish")
    rep.stop()
    assert [r.seq for r in out] == list(range(40))
    assert len(told) == 1 and told[0].line == 42 and told[0].file == "telemetry.csv"
    assert rep.status()["stopped_at"]["line"] == 42 and told[0].t_s == pytest.approx(3.9)


def test_a_window_before_the_damage_is_not_cut_and_says_nothing(tmp_path: Path) -> None:
    folder = write_dive(tmp_path, "sg-042-d3", 60)
    _damage(folder, 50, "torn")
    told: list[Damage] = []
    rep = Replay(ReplayDive(folder), lambda k, m: None, speed=1000.0, to_s=2.0, on_damage=told.append).start()
    wait_for(lambda: rep.status()["state"] == "finished", 20.0, "the replay to finish")
    rep.stop()
    assert told == [] and rep.status()["stopped_at"] is None and rep.records == 21


def test_a_dive_still_being_recorded_replays_what_is_there(tmp_path: Path) -> None:
    folder = write_dive(tmp_path, "sg-042-d4", 30)
    with (folder / "telemetry.csv").open("a") as f:
        f.write("sg-042,sim,30,3.0,17")  # a row being written as the replay opens the file
    idx = DiveIndex.build(folder / "telemetry.csv")
    assert len(idx) == 30 and idx.damage is not None and "torn last line" in idx.damage.reason


# --- on a real Zenoh bus --------------------------------------------------------------------------------------
class Listener:
    """Everything the replay's glider puts, as received on another session."""

    def __init__(self, session: zenoh.Session, glider: str) -> None:
        self.records: list[Telemetry] = []
        self.events: list[Any] = []
        self._subs = [
            session.declare_subscriber(telemetry_key(glider), lambda s: self.records.append(
                Telemetry.model_validate_json(bytes(s.payload.to_bytes())))),
            session.declare_subscriber(event_key(glider), lambda s: self.events.append(
                EVENT.validate_json(bytes(s.payload.to_bytes())))),
        ]


def _bus_replay(buses: Any, dive: ReplayDive, **kw: Any) -> tuple[BusReplay, Listener]:
    play_bus, listen_bus = buses
    rep = BusReplay(play_bus, dive, **kw)
    heard = Listener(listen_bus, rep.glider)
    wait_matched(play_bus, telemetry_key(rep.glider), event_key(rep.glider))
    return rep.start(), heard


def _csv(dive: ReplayDive) -> list[Telemetry]:
    return list(read_telemetry_csv(dive.folder / "telemetry.csv"))


def test_twenty_seconds_at_ten_x_every_record_on_time_and_equal_to_the_csv(buses: Any, dive: ReplayDive) -> None:
    rep, heard = _bus_replay(buses, dive, speed=10.0, from_s=30.0, to_s=50.0)
    try:
        wait_for(lambda: rep.status()["state"] == "finished", 20.0, "the replay to finish")
        wait_for(lambda: len(heard.records) >= 201, 5.0, "every record")
    finally:
        rep.close()
    expected = [r for r in _csv(dive) if 30.0 <= r.t_s <= 50.0]
    assert len(heard.records) == len(expected) == 201
    assert [r.seq for r in heard.records] == list(range(201))
    assert {(r.glider, r.source, r.dive) for r in heard.records} == {("replay-sg-042", "replay", None)}
    assert [r.model_dump(exclude=REWRITTEN) for r in heard.records] == \
        [r.model_dump(exclude=REWRITTEN) for r in expected]
    # the schedule: each put's lateness against its planned time (robust to a loaded machine, unlike wall time)
    late = list(rep.replay.lateness)
    assert len(late) == 201 - 1 + 2  # every record but the primed first, and the two events in the window
    assert statistics.median(late) < 0.02, f"median lateness {statistics.median(late):.4f} s"
    kinds = [(type(e).__name__, getattr(e, "cmd_id", None)) for e in heard.events]
    assert kinds == [("AckEvent", "replay:c-1"), ("NoticeEvent", None)]  # no dive event, no history line


def test_a_hundred_x_keeps_every_record_in_order(buses: Any, dive: ReplayDive) -> None:
    rep, heard = _bus_replay(buses, dive, speed=100.0)  # 90 s of dive in 0.9 s: 1000 records a second
    try:
        wait_for(lambda: rep.status()["state"] == "finished", 20.0, "the replay to finish")
        wait_for(lambda: len(heard.records) >= 900, 5.0, "every record")
    finally:
        rep.close()
    assert [r.t_s for r in heard.records] == [r.t_s for r in _csv(dive)]
    assert [r.seq for r in heard.records] == list(range(900))
    assert statistics.median(rep.replay.lateness) < 0.05


def test_after_a_seek_the_last_record_at_or_before_it_comes_first_and_the_config_then(
        buses: Any, dive: ReplayDive) -> None:
    rep, heard = _bus_replay(buses, dive, speed=1.0)
    try:
        wait_for(lambda: heard.records, 5.0, "the first record")
        rep.replay.pause()
        for seek_s, t_s, w2 in [(62.37, 62.3, 0.4), (12.0, 12.0, 0.1), (45.05, 45.0, 0.4), (0.0, 0.0, 0.1)]:
            n = len(heard.records)
            rep.replay.seek(seek_s)
            wait_for(lambda n=n: len(heard.records) > n, 5.0, "the record at the seek time")
            first = heard.records[n]
            assert (first.t_s, first.w2) == (t_s, w2)
            config = query_config(buses[1], rep.glider)
            assert config is not None and (config.w2, config.source, config.glider) == (w2, "replay", rep.glider)
            assert config.estimator.forgetting == 0.995 and config.max_depth_m == 200.0  # from meta.json
            assert rep.replay.status()["t_s"] == seek_s
        with pytest.raises(ValueError, match="window"):
            rep.replay.seek(1000.0)
    finally:
        rep.close()
    assert [r.seq for r in heard.records] == list(range(len(heard.records)))  # the replay's own seq, no gaps


def test_pause_publishes_nothing_and_resume_goes_on_where_it_was(buses: Any, dive: ReplayDive) -> None:
    rep, heard = _bus_replay(buses, dive, speed=20.0)
    try:
        wait_for(lambda: len(heard.records) >= 20, 5.0, "some records")
        rep.replay.pause()
        n = rep.replay.records
        wait_for(lambda: len(heard.records) == n, 5.0, "what was put before the pause")
        position = rep.replay.status()["t_s"]
        threading.Event().wait(0.4)  # nothing may come while paused (20x: 80 records would)
        assert len(heard.records) == n and rep.replay.status()["t_s"] == position
        rep.replay.resume()
        wait_for(lambda: len(heard.records) >= n + 10, 5.0, "records after the resume")
    finally:
        rep.close()
    t = [r.t_s for r in heard.records]
    assert t == [round(DT_S * i, 6) for i in range(len(t))]  # resumed at the next record: none skipped or twice


def test_a_speed_change_while_playing_takes_effect(buses: Any, dive: ReplayDive) -> None:
    rep, heard = _bus_replay(buses, dive, speed=1.0)  # 90 s at 1x ...
    try:
        wait_for(lambda: heard.records, 5.0, "the first record")
        rep.replay.set_speed(200.0)  # ... done in under a second at 200x
        wait_for(lambda: rep.status()["state"] == "finished", 15.0, "the replay to finish at its new speed")
        wait_for(lambda: len(heard.records) >= 900, 5.0, "every record")
    finally:
        rep.close()
    assert [r.t_s for r in heard.records] == [r.t_s for r in _csv(dive)]


def test_loop_starts_again_at_from_s(buses: Any, dive: ReplayDive) -> None:
    rep, heard = _bus_replay(buses, dive, speed=50.0, from_s=2.0, to_s=3.0, loop=True)
    try:
        wait_for(lambda: rep.replay.loops >= 3, 10.0, "three loops")
    finally:
        rep.close()
    one_pass = [round(2.0 + DT_S * i, 6) for i in range(11)]
    assert [r.t_s for r in heard.records[:33]] == one_pass * 3


def test_commands_are_refused_with_a_reason_and_counted(buses: Any, dive: ReplayDive) -> None:
    rep, heard = _bus_replay(buses, dive, speed=1.0)
    try:
        wait_for(lambda: heard.records, 5.0, "the first record")
        alive = buses[1].liveliness().get(f"glider/{rep.glider}/alive", timeout=2.0)
        assert [str(r.ok.key_expr) for r in alive if r.ok is not None] == [f"glider/{rep.glider}/alive"]
        cmd = WeightsCmd(type="weights", id="w-1", w1=1.0, w2=2.0)
        buses[1].put(cmd_key(rep.glider), cmd.model_dump_json())
        buses[1].put(cmd_key(rep.glider), b"not json")
        acks = wait_for(lambda: [e for e in heard.events if e.type == "ack"] if len(
            [e for e in heard.events if e.type == "ack"]) >= 2 else None, 5.0, "two acks")
        assert [(a.cmd_id, a.ok, a.error) for a in acks] == [("w-1", False, REFUSAL), (None, False, REFUSAL)]
        assert rep.status()["commands_refused"] == 2
        config = query_config(buses[1], rep.glider)
        assert config is not None and config.w2 == 0.1  # nothing changed
    finally:
        rep.close()


def test_a_damaged_dive_on_the_bus_ends_with_a_notice_saying_where(buses: Any, tmp_path: Path) -> None:
    folder = write_dive(tmp_path, "sg-042-d5", 60)
    _damage(folder, 40, "value")
    rep, heard = _bus_replay(buses, ReplayDive(folder), speed=200.0)
    try:
        wait_for(lambda: rep.status()["state"] == "finished", 10.0, "the replay to finish")
        notice = wait_for(lambda: [e for e in heard.events if e.type == "error"], 5.0, "the notice")
    finally:
        rep.close()
    assert "telemetry.csv line 42" in notice[0].detail and len(heard.records) == 40
    assert json.loads(json.dumps(rep.status()["stopped_at"]))["line"] == 42


def test_without_meta_json_the_configuration_comes_from_the_records(tmp_path: Path) -> None:
    folder = write_dive(tmp_path, "sg-042-d6", 100)
    (folder / "meta.json").unlink()
    with (folder / "events.jsonl").open("a") as f:  # a reset: an action in the ack's changes, not a setting
        f.write(json.dumps({"type": "ack", "glider": "sg-042", "t_s": 7.0, "wall_time": 1.0, "cmd_id": "e-1",
                            "ok": True, "changes": {"estimator.reset": {"old": False, "new": True}}}) + "\n")
        f.write("not json\n")
    dive = ReplayDive(folder)
    assert dive.meta_error is not None and dive.glider == "sg-042" and dive.dt_s == pytest.approx(DT_S)
    assert dive.events.unreadable == 1 and dive.events.not_replayed == {"dive": 1, "change": 1}
    late = dive.index.records(80, 81)[0][0]
    config = dive.config_at(late, "replay-x")
    assert (config.w2, config.horizon, config.estimator.order, config.source) == (0.4, 5, 2, "replay")
