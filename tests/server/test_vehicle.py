"""server.vehicle.runtime on real Zenoh sessions (loopback, multicast off), with the real simulator and autopilot.

The vehicle is stepped by hand here (``Vehicle.step``) so each test controls exactly which step a command
reaches (commands are answered on receipt by the vehicle's own desk thread and applied at the next step); the
scheduler is tested on its own (test_vehicle_scheduler.py) and end to end in a subprocess
(test_vehicle_process.py).
"""
from __future__ import annotations

import itertools
import json
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import support
import zenoh
from support import free_port

from control.autopilot import Autopilot
from server import bus, schema
from server.vehicle.plant import SimPlant
from server.vehicle.runtime import Fleet, Vehicle, VehicleOptions, pilot_config, start_fleet

pytestmark = pytest.mark.timeout(90)


def wait_for(cond: Callable[[], Any], timeout_s: float = 5.0) -> Any:
    return support.wait_for(cond, timeout_s, poll_s=0.005)


class Collector:
    """Everything a session hears on ``glider/*/telemetry`` and ``glider/*/event``, parsed by the schema."""

    def __init__(self, session) -> None:
        self.telemetry: list[schema.Telemetry] = []
        self.events: list = []
        self._lock = threading.Lock()
        self._subs = [session.declare_subscriber(schema.ALL_TELEMETRY, self._tel),
                      session.declare_subscriber(schema.ALL_EVENTS, self._ev)]

    def _tel(self, sample) -> None:
        with self._lock:
            self.telemetry.append(schema.Telemetry.model_validate_json(bus.payload_bytes(sample)))

    def _ev(self, sample) -> None:
        with self._lock:
            self.events.append(schema.EVENT.validate_json(bus.payload_bytes(sample)))

    def acks(self) -> list[schema.AckEvent]:
        return [e for e in self.events if isinstance(e, schema.AckEvent)]

    def of_type(self, cls) -> list:
        return [e for e in self.events if isinstance(e, cls)]


@pytest.fixture
def sessions():
    """The vehicle's session (listening) and an operator's session (connected), on a free loopback port."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    veh = bus.open_session(bus.ZenohOptions(listen=(ep,)))
    op = bus.open_session(bus.ZenohOptions(connect=(ep,)))
    try:
        assert wait_for(lambda: len(op.info.peers_zid()) == 1)
        yield veh, op
    finally:
        op.close()
        veh.close()


def wait_ready(veh_session, op, glider: str) -> None:
    """Until the declarations have crossed both ways: the operator's puts reach the vehicle's command
    subscriber, and the vehicle's telemetry and events reach the operator's subscribers."""
    support.wait_matched(op, schema.cmd_key(glider))
    support.wait_matched(veh_session, schema.telemetry_key(glider), schema.event_key(glider))
    querier = op.declare_querier(schema.config_key(glider))  # and its config queryable is known to the operator
    try:
        support.wait_for(lambda: querier.matching_status.matching, 10.0, "the config queryable")
    finally:
        querier.undeclare()


def make_vehicle(session, glider: str = "v1", **options) -> Vehicle:
    config = pilot_config("recommended")
    plant = SimPlant("calm", rng=np.random.default_rng(0), dt_s=config.dt_s)
    return Vehicle(session, glider, plant, Autopilot(config, ref_yaw_rad=0.0),
                   options=VehicleOptions(**options), scenario="calm")


@pytest.fixture
def rig(sessions):
    veh_session, op = sessions
    col = Collector(op)
    v = make_vehicle(veh_session)
    wait_ready(veh_session, op, v.glider)
    try:
        yield v, op, col
    finally:
        v.close()


def answered(v: Vehicle) -> int:
    return v.counts.cmds_ok + v.counts.cmds_rejected


def send(op, v: Vehicle, *payloads: bytes | str) -> None:
    """Put raw payloads on the vehicle's cmd key and wait until the vehicle answered them all (ack on receipt)."""
    before = answered(v)
    for p in payloads:
        op.put(schema.cmd_key(v.glider), p)
    assert wait_for(lambda: answered(v) - before == len(payloads))


def flood(op, v: Vehicle, *payloads: bytes | str) -> None:
    """Put raw payloads and wait until each was answered, is queued or was dropped."""
    def seen() -> int:
        return answered(v) + len(v.inbox) + v.inbox.dropped

    before = seen()
    for p in payloads:
        op.put(schema.cmd_key(v.glider), p)
    assert wait_for(lambda: seen() - before == len(payloads))


def cmd(**fields) -> str:
    return json.dumps(fields)


# --- the control step -----------------------------------------------------------------------------------------
def test_each_step_publishes_one_record_in_order(rig) -> None:
    v, _, col = rig
    for k in range(30):
        v.step(k)
    assert wait_for(lambda: len(col.telemetry) == 30)
    recs = col.telemetry
    assert [r.seq for r in recs] == list(range(30))
    assert [r.t_s for r in recs] == pytest.approx([0.1 * k for k in range(30)])
    assert {r.glider for r in recs} == {"v1"} and {r.source for r in recs} == {"sim"}
    assert {r.mode for r in recs} == {"auto"}
    assert recs[-1].depth_m > recs[0].depth_m >= 0.0  # it glides down
    assert all(abs(r.u_m) <= schema.U_MAX_M for r in recs)
    dive = recs[0].dive
    assert dive and dive.startswith("v1-") and {r.dive for r in recs} == {dive}
    starts = col.of_type(schema.DiveEvent)
    assert [(e.phase, e.dive) for e in starts] == [("start", dive)]
    assert all(r.mpc.status in ("solved", "held", "off") for r in recs)
    assert recs[-1].counters == schema.Counters(solver_holds=recs[-1].counters.solver_holds,
                                                samples_skipped=recs[-1].counters.samples_skipped)


def test_a_non_finite_estimate_is_reset_counted_and_announced(rig) -> None:
    """θ̂ not finite (planted in the vehicle's own autopilot): the next step resets it to θ(0); the telemetry
    counts it in ``counters.estimate_resets`` and an "estimator" notice says so; the MPC keeps solving."""
    v, _, col = rig
    for k in range(5):
        v.step(k)
    v.pilot._est.theta[0] = math.nan
    for k in range(5, 10):
        v.step(k)
    assert wait_for(lambda: len(col.telemetry) == 10)
    recs = col.telemetry
    assert [r.counters.estimate_resets for r in recs] == [0] * 5 + [1] * 5
    assert recs[-1].mpc.status == "solved" and recs[-1].counters.solver_holds == recs[4].counters.solver_holds
    assert wait_for(lambda: any(e.type == "estimator" and "θ(0)" in e.detail
                                for e in col.of_type(schema.NoticeEvent)))
    alarm = wait_for(lambda: next((e for e in col.of_type(schema.AlarmEvent)
                                   if e.alarm == "estimator_reset"), None))
    assert alarm.active and alarm.t_s == pytest.approx(recs[5].t_s) and recs[5].alarms == ["estimator_reset"]


def test_a_subscriber_on_the_vehicles_own_session_hears_it(sessions) -> None:
    veh_session, _ = sessions
    col = Collector(veh_session)  # glider up: service and vehicles may share one session
    v = make_vehicle(veh_session, "same")
    try:
        for k in range(5):
            v.step(k)
        assert wait_for(lambda: [r.seq for r in col.telemetry] == [0, 1, 2, 3, 4])
    finally:
        v.close()


def test_weights_command_changes_the_next_record_and_is_acked(rig) -> None:
    v, op, col = rig
    for k in range(3):
        v.step(k)
    old = v.pilot.weights
    send(op, v, cmd(type="weights", id="w-1", w1=2.5, w2=0.25))
    v.step(3)
    assert wait_for(lambda: len(col.telemetry) == 4 and col.acks())
    (ack,) = col.acks()
    assert ack.ok and ack.cmd_id == "w-1" and ack.error is None and ack.t_s == pytest.approx(0.3)
    assert ack.changes == {"w1": schema.Change(old=old.w1, new=2.5), "w2": schema.Change(old=old.w2, new=0.25)}
    assert (col.telemetry[2].w1, col.telemetry[2].w2) == (old.w1, old.w2)
    assert (col.telemetry[3].w1, col.telemetry[3].w2) == (2.5, 0.25)
    assert col.telemetry[3].counters.cmds_ok == 1
    cfg = bus.query_config(op, "v1", timeout_s=2.0)
    assert cfg is not None and (cfg.w1, cfg.w2) == (2.5, 0.25)


def test_every_command_type_applies(rig) -> None:
    v, op, col = rig
    v.step(0)
    send(op, v, cmd(type="reference", id="r", yaw_rad=4.0),
         cmd(type="estimator", id="e", reset=True, order=2, forgetting=0.99))
    v.step(1)
    send(op, v, cmd(type="manual", id="m", u_m=0.002))
    v.step(2)
    send(op, v, cmd(type="controller", id="c", enabled=False))
    v.step(3)
    send(op, v, cmd(type="controller", id="c2", enabled=True))
    v.step(4)
    assert wait_for(lambda: len(col.acks()) == 5 and len(col.telemetry) == 5)
    acks = {a.cmd_id: a for a in col.acks()}
    assert all(a.ok for a in acks.values())
    assert acks["r"].changes["ref_yaw_rad"].new == pytest.approx(4.0 - 2 * math.pi)
    assert acks["e"].changes["estimator.order"].new == 2 and acks["e"].changes["estimator.forgetting"].new == 0.99
    assert acks["m"].changes["mode"] == schema.Change(old="auto", new="manual")
    assert acks["c"].changes["mode"] == schema.Change(old="manual", new="off")
    assert acks["c2"].changes["mode"] == schema.Change(old="off", new="auto")
    recs = col.telemetry
    assert recs[1].ref_yaw_rad == pytest.approx(4.0 - 2 * math.pi) and recs[1].estimate.order == 2
    assert recs[2].mode == "manual" and recs[3].mode == "off" and recs[4].mode == "auto"
    cfg = bus.query_config(op, "v1")
    assert cfg is not None
    assert cfg.estimator.order == 2 and cfg.estimator.forgetting == pytest.approx(0.99) and cfg.mode == "auto"
    assert cfg.ref_yaw_rad == pytest.approx(4.0 - 2 * math.pi) and cfg.max_depth_m == 200.0


@pytest.mark.parametrize("pilot", ["recommended", "paper"])
def test_the_vehicle_steers_to_a_commanded_heading(sessions, pilot: str) -> None:
    """Closed loop through the bus: simulator + estimator + MPC turn the glider to the new reference."""
    veh_session, op = sessions
    col = Collector(op)
    config = pilot_config(pilot)
    v = Vehicle(veh_session, "steer", SimPlant("calm", rng=np.random.default_rng(0)), Autopilot(config))
    wait_ready(veh_session, op, v.glider)
    send(op, v, cmd(type="reference", id="turn", yaw_rad=0.5))
    for k in range(900):
        v.step(k)
    assert wait_for(lambda: len(col.telemetry) == 900)
    yaw = np.array([r.yaw_rad for r in col.telemetry])
    assert abs(yaw[0]) < 1e-6 and abs(yaw[-100:] - 0.5).max() < 0.03
    assert {r.mpc.status for r in col.telemetry} == {"solved"}
    u = np.array([r.u_m for r in col.telemetry])
    assert np.abs(np.diff(u)).max() <= schema.DU_MAX_M * (1 + 1e-9)  # Eq. (34) holds on the wire
    assert len(col.telemetry[-1].mpc.horizon_u_m) == config.horizon
    v.close()


# --- bad input ------------------------------------------------------------------------------------------------
BAD = [
    (b"{not json", None, "Invalid JSON"),
    (cmd(type="teleport", id="b1"), "b1", "does not match any of the expected tags"),
    (cmd(type="weights", id="b2", w1=-1, w2=0.1), "b2", "greater than or equal to 0"),
    ('{"type": "weights", "id": "b3", "w1": NaN, "w2": 0.1}', "b3", "finite"),
    (cmd(type="manual", id="b4", u_m=1.0), "b4", "less than or equal to 0.005"),
    (cmd(type="weights", id="b5", glider="v2", w1=1, w2=1), "b5", "for glider 'v2' sent to 'v1'"),
    (cmd(type="weights", id="b6", w1=1, w2=1, extra=True), "b6", "Extra inputs"),
]


def test_bad_commands_are_refused_with_reasons_and_counted(rig) -> None:
    v, op, col = rig
    v.step(0)
    send(op, v, *(raw for raw, _, _ in BAD))
    v.step(1)
    v.step(2)
    assert wait_for(lambda: len(col.acks()) == len(BAD) and len(col.telemetry) == 3)
    for ack, (_, cmd_id, reason) in zip(col.acks(), BAD, strict=True):
        assert not ack.ok and ack.cmd_id == cmd_id and reason in ack.error and ack.changes == {}
    assert col.telemetry[1].counters.cmds_rejected == len(BAD)
    assert col.telemetry[1].counters.cmds_ok == 0
    assert (col.telemetry[2].w1, col.telemetry[2].w2) == (v.pilot.weights.w1, v.pilot.weights.w2)
    assert [r.seq for r in col.telemetry] == [0, 1, 2]  # the vehicle kept stepping


def test_a_flood_is_bounded_dropped_and_counted(sessions) -> None:
    veh_session, op = sessions
    col = Collector(op)
    v = make_vehicle(veh_session, cmd_queue=20, cmds_per_step=5)
    wait_ready(veh_session, op, v.glider)
    try:
        # Answered on receipt, but at most cmds_per_step per control step: the first 5 use up this step's budget
        send(op, v, *[b"first %d" % i for i in range(5)])
        flood(op, v, *[b"garbage %d" % i for i in range(200)])
        assert len(v.inbox) == 20 and v.inbox.dropped == 180 and v.counts.cmds_rejected == 5
        assert wait_for(lambda: len(col.acks()) == 5)
        for k in range(6):
            v.step(k)  # each step renews the budget: the desk answers 5 more (until the queue is empty)
            assert wait_for(lambda k=k: v.counts.cmds_rejected == min(5 * (k + 2), 25))
        assert wait_for(lambda: len(col.telemetry) == 6 and len(col.acks()) == 25)
        counters = [r.counters for r in col.telemetry]
        assert [c.cmds_rejected for c in counters] == [5, 10, 15, 20, 25, 25]  # at most cmds_per_step per step
        assert {c.cmds_dropped for c in counters} == {180}
        notices = [e for e in col.of_type(schema.NoticeEvent) if e.type == "error"]
        assert len(notices) == 1 and "180 commands dropped" in notices[0].detail  # rate-limited: one, not five
        send(op, v, cmd(type="weights", id="after", w1=3, w2=0.3))  # the queue is usable again
        v.step(6)
        assert wait_for(lambda: any(a.cmd_id == "after" and a.ok for a in col.acks()))
    finally:
        v.close()


# --- liveliness, config, dives --------------------------------------------------------------------------------
def test_liveliness_marks_the_vehicle_alive_until_it_closes(sessions) -> None:
    veh_session, op = sessions
    col = Collector(op)
    v = make_vehicle(veh_session, "live")
    changes: list[str] = []
    op.liveliness().declare_subscriber(
        schema.ALL_ALIVE, lambda s: changes.append(f"{'PUT' if s.kind == zenoh.SampleKind.PUT else 'DELETE'} "
                                                   f"{s.key_expr}"), history=True)
    assert wait_for(lambda: changes == ["PUT glider/live/alive"])
    v.step(0)
    v.close()
    assert wait_for(lambda: changes[-1] == "DELETE glider/live/alive")
    assert wait_for(lambda: [e.phase for e in col.of_type(schema.DiveEvent)] == ["start", "end"])
    assert wait_for(lambda: list(op.liveliness().get(schema.alive_key("live"), timeout=1.0)) == [])


def test_config_query_answers_the_active_configuration(rig) -> None:
    v, op, _ = rig
    cfg = bus.query_config(op, "v1")
    assert cfg is not None
    assert cfg.glider == "v1" and cfg.source == "sim" and cfg.scenario == "calm"
    assert cfg.dt_s == v.pilot.config.dt_s and cfg.horizon == v.pilot.config.horizon
    assert (cfg.w1, cfg.w2, cfg.mode) == (v.pilot.weights.w1, v.pilot.weights.w2, v.pilot.mode)
    replies = list(op.get(schema.ALL_CONFIG, timeout=2.0))  # a wildcard query gets the concrete key back
    assert [str(r.ok.key_expr) for r in replies] == ["glider/v1/config"]


def test_dives_end_at_max_depth_and_restart_at_the_surface(sessions) -> None:
    veh_session, op = sessions
    col = Collector(op)
    v = make_vehicle(veh_session, "diver", max_depth_m=2.0, surface_m=0.5)
    wait_ready(veh_session, op, v.glider)
    try:
        k, seen = 0, set()
        while len(seen) < 3 and k < 2000:  # until the vehicle itself starts its third dive
            v.step(k)
            if v.dive is not None:
                seen.add(v.dive)
            k += 1
        assert wait_for(lambda: len(col.telemetry) == k)
    finally:
        v.close()
    assert wait_for(lambda: len(col.of_type(schema.DiveEvent)) == 6)  # the last end comes from close()
    dives = col.of_type(schema.DiveEvent)
    phases = [(e.phase, e.dive) for e in dives]
    ids = list(dict.fromkeys(e.dive for e in dives))
    assert len(ids) == 3 and len(set(ids)) == 3
    assert phases == [("start", ids[0]), ("end", ids[0]), ("start", ids[1]), ("end", ids[1]), ("start", ids[2]),
                      ("end", ids[2])]  # the last end comes from close()
    recs = col.telemetry
    for a, b in itertools.pairwise(recs):
        if a.dive != b.dive:  # a new dive starts on top, above where the last one ended
            assert a.depth_m >= 2.0 and b.depth_m < 0.5
            assert b.x_m == pytest.approx(a.x_m, abs=1.0)
    assert [r.seq for r in recs] == list(range(len(recs)))


# --- the fleet ------------------------------------------------------------------------------------------------
def test_a_fleet_steps_all_its_gliders_on_one_thread(sessions) -> None:
    veh_session, op = sessions
    col = Collector(op)
    fleet = start_fleet(veh_session, ["f-0", "f-1", "f-2"], speed=0.0, seed=3)
    try:
        assert fleet.ids == ("f-0", "f-1", "f-2")
        assert [t.name for t in threading.enumerate() if t.name.startswith("fleet-")] == ["fleet-f-0"]
        assert wait_for(lambda: {r.glider for r in col.telemetry if r.seq >= 50} == set(fleet.ids))
    finally:
        fleet.stop()
    ends = [e.glider for e in col.of_type(schema.DiveEvent) if e.phase == "end"]
    assert wait_for(lambda: sorted(e.glider for e in col.of_type(schema.DiveEvent) if e.phase == "end")
                    == list(fleet.ids)), ends
    for g in fleet.ids:
        seqs = [r.seq for r in col.telemetry if r.glider == g]
        assert seqs == list(range(len(seqs)))
    assert wait_for(lambda: list(op.liveliness().get(schema.ALL_ALIVE, timeout=1.0)) == [])


@pytest.mark.parametrize(("ids", "kwargs"), [(["ok", "ok"], {}), (["Bad Id"], {}), ([], {}),
                                              (["ok"], {"scenario": "storm"}), (["ok"], {"speed": -1.0})])
def test_start_fleet_refuses_bad_arguments(sessions, ids, kwargs) -> None:
    with pytest.raises(ValueError):
        start_fleet(sessions[0], ids, **kwargs)


# --- claims of the docs, each with its test -----------------------------------------------------------------
class FlakyPlant:
    """A real simulator behind the Plant protocol that has no fresh reading at the steps in ``stale`` and
    raises from ``measure`` at every step from ``broken_from`` on; it records every command applied."""

    def __init__(self, stale: set[int] = frozenset(), broken_from: int | None = None) -> None:  # type: ignore[assignment]
        self.sim = SimPlant("calm", rng=np.random.default_rng(0))
        self.source, self.dt_s = self.sim.source, self.sim.dt_s
        self.stale, self.broken_from = stale, broken_from
        self.k = 0
        self.applied: list[float] = []

    def measure(self):
        k = self.k
        if self.broken_from is not None and k >= self.broken_from:
            self.k += 1
            raise RuntimeError(f"sensor bus fault at step {k}")
        return None if k in self.stale else self.sim.measure()

    def apply(self, u_m: float) -> None:
        self.applied.append(u_m)
        self.k += 1
        if self.k - 1 not in self.stale:
            self.sim.apply(u_m)

    def restart_dive(self) -> None:
        self.sim.restart_dive()

    def link_status(self) -> None:
        return None  # no serial link

    def close(self) -> None:
        self.sim.close()


def test_a_step_without_a_fresh_reading_holds_the_command_counts_it_and_publishes_no_record(sessions) -> None:
    veh_session, op = sessions
    col = Collector(op)
    plant = FlakyPlant(stale={6, 7})
    v = Vehicle(veh_session, "stale", plant, Autopilot(pilot_config("recommended")))
    wait_ready(veh_session, op, "stale")
    try:
        send(op, v, cmd(type="reference", id="turn", yaw_rad=0.5))  # so the command moves from step to step
        for k in range(10):
            v.step(k)
        # records arrive in order: once step 9's is here, a record of step 6 or 7 would have arrived before it
        assert wait_for(lambda: col.telemetry and col.telemetry[-1].t_s == pytest.approx(0.9))
    finally:
        v.close()
    recs = col.telemetry
    assert [r.seq for r in recs] == list(range(8))  # nothing published for the two steps, and no seq gap
    assert [round(r.t_s, 6) for r in recs] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.8, 0.9]
    assert len(plant.applied) == 10  # the plant got a command at every step, fresh reading or not
    assert plant.applied[6] == plant.applied[7] == plant.applied[5] == recs[5].u_m  # the last command, held
    assert plant.applied[5] != plant.applied[4]  # (held, not a command that happened not to change)
    assert [r.counters.samples_skipped for r in recs] == [0] * 6 + [2, 2]
    assert wait_for(lambda: len(col.of_type(schema.NoticeEvent)) == 2)
    notices = col.of_type(schema.NoticeEvent)  # no record for a stale step: an event on hold, one on resuming
    assert [(n.type, round(n.t_s, 6)) for n in notices] == [("stale", 0.6), ("stale", 0.8)], notices
    assert {type(e) for e in col.events} == {schema.AckEvent, schema.DiveEvent, schema.NoticeEvent}


def test_one_vehicles_failing_step_leaves_the_others_running(sessions) -> None:
    veh_session, op = sessions
    col = Collector(op)
    config = pilot_config("recommended")
    vehicles = [Vehicle(veh_session, "ok-0", SimPlant("calm", rng=np.random.default_rng(1)), Autopilot(config)),
                Vehicle(veh_session, "broken", FlakyPlant(broken_from=3), Autopilot(config)),
                Vehicle(veh_session, "ok-1", SimPlant("calm", rng=np.random.default_rng(2)), Autopilot(config))]
    for v in vehicles:
        wait_ready(veh_session, op, v.glider)
    fleet = Fleet(vehicles, speed=0.0).start()
    try:
        assert wait_for(lambda: all(any(r.glider == g and r.seq >= 40 for r in col.telemetry)
                                    for g in ("ok-0", "ok-1")), 30.0)
        assert wait_for(lambda: any(e.glider == "broken" and e.type == "error" and "control step" in e.detail
                                    for e in col.of_type(schema.NoticeEvent)))
    finally:
        fleet.stop()
    for g in ("ok-0", "ok-1", "broken"):
        seqs = [r.seq for r in col.telemetry if r.glider == g]
        assert seqs == list(range(len(seqs))), g
    assert [r.seq for r in col.telemetry if r.glider == "broken"] == [0, 1, 2]  # it stopped at the fault ...
    notice = next(e for e in col.of_type(schema.NoticeEvent) if e.glider == "broken")
    assert "sensor bus fault at step 3" in notice.detail
    # ... and was still closed in order with the others: every dive ended, every token withdrawn
    assert wait_for(lambda: sorted(e.glider for e in col.of_type(schema.DiveEvent) if e.phase == "end")
                    == ["broken", "ok-0", "ok-1"])
    assert wait_for(lambda: list(op.liveliness().get(schema.ALL_ALIVE, timeout=1.0)) == [])
