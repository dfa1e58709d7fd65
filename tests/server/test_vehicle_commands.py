"""Commands acknowledged on receipt and applied at the next control step (server.vehicle.command_desk,
server.vehicle.runtime).

A real fleet (``start_fleet``) on real Zenoh sessions, driven by a gated clock: the scheduler thread parks
before every tick until the test lets it run, so "the ack arrived before the next control step" is a fact the
test arranges, not a race it hopes to win.
"""
from __future__ import annotations

import json
import math
import threading

import pytest
from test_vehicle import Collector, make_vehicle, sessions, wait_for, wait_ready  # noqa: F401 (fixture)

from control.autopilot import Autopilot, AutopilotConfig
from control.mpc import MpcWeights
from server import bus, schema
from server.vehicle.command_desk import PilotSettings
from server.vehicle.runtime import Fleet, VehicleOptions, start_fleet

pytestmark = pytest.mark.timeout(90)


class GateClock:
    """Virtual time for the scheduler; each ``sleep_until`` (one before every tick) waits for :meth:`release`."""

    def __init__(self) -> None:
        self.t = 100.0
        self.parked = 0  # sleeps entered: the scheduler is parked before tick ``parked - 1``
        self._cond = threading.Condition()
        self._allowed = 0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        with self._cond:
            self.parked += 1
            self._cond.notify_all()
            while self._allowed == 0 and not stop.is_set():
                self._cond.wait(0.05)
            self._allowed = max(self._allowed - 1, 0)
        self.t = max(self.t, t)

    def release(self, ticks: int = 1) -> None:
        with self._cond:
            self._allowed += ticks
            self._cond.notify_all()

    def wait_parked(self, n: int, timeout_s: float = 10.0) -> bool:
        """Wait until the scheduler has finished ``n - 1`` ticks and is parked before the next one."""
        with self._cond:
            return self._cond.wait_for(lambda: self.parked >= n, timeout_s)


@pytest.fixture
def gated(sessions):  # noqa: F811
    """A one-glider fleet ``g1`` on a gated clock, three steps done, parked before step 3."""
    veh_session, op = sessions
    col = Collector(op)
    clock = GateClock()
    fleet = start_fleet(veh_session, ["g1"], clock=clock, options=VehicleOptions(cmd_queue=20, cmds_per_step=5))
    try:
        wait_ready(veh_session, op, "g1")
        clock.release(3)
        assert clock.wait_parked(4) and wait_for(lambda: len(col.telemetry) == 3)
        yield fleet, clock, op, col
    finally:
        clock.release(1000)
        fleet.stop()


def put(op, glider: str, **fields) -> None:
    op.put(schema.cmd_key(glider), json.dumps(fields))


def ack_of(col: Collector, cmd_id: str) -> schema.AckEvent | None:
    return next((a for a in col.acks() if a.cmd_id == cmd_id), None)


def test_the_ack_arrives_before_the_next_step_and_that_step_applies_it(gated) -> None:
    fleet, clock, op, col = gated
    old = (col.telemetry[-1].w1, col.telemetry[-1].w2)
    put(op, "g1", type="weights", id="w-now", w1=2.5, w2=0.25)
    assert wait_for(lambda: ack_of(col, "w-now") is not None)
    ack = ack_of(col, "w-now")
    assert fleet.scheduler.ticks == 3 and clock.parked == 4  # the control thread is still parked before step 3
    assert ack.ok and ack.t_s == pytest.approx(0.3)  # t_s: the step that will apply it
    assert ack.changes == {"w1": schema.Change(old=old[0], new=2.5), "w2": schema.Change(old=old[1], new=0.25)}
    cfg = bus.query_config(op, "g1")  # right after the ack, before any step: the acknowledged settings
    assert cfg is not None and (cfg.w1, cfg.w2) == (2.5, 0.25)
    assert (fleet.vehicles[0].pilot.weights.w1, fleet.vehicles[0].pilot.weights.w2) == old  # not applied yet
    clock.release(1)
    assert wait_for(lambda: len(col.telemetry) == 4)
    before, after = col.telemetry[2], col.telemetry[3]
    assert (before.w1, before.w2) == old
    assert after.t_s == pytest.approx(ack.t_s) and (after.w1, after.w2) == (2.5, 0.25)  # the next record
    assert after.counters.cmds_ok == 1


def test_commands_between_two_steps_chain_old_to_new(gated) -> None:
    fleet, clock, op, col = gated
    w0 = (col.telemetry[-1].w1, col.telemetry[-1].w2)
    put(op, "g1", type="weights", id="a", w1=2.0, w2=0.2)
    put(op, "g1", type="weights", id="b", w1=3.0, w2=0.3)
    put(op, "g1", type="manual", id="m", u_m=0.001)
    put(op, "g1", type="controller", id="c", enabled=False)
    put(op, "g1", type="estimator", id="e", order=2, forgetting=0.98)  # 5 commands: this step's budget
    assert wait_for(lambda: len(col.acks()) == 5) and fleet.scheduler.ticks == 3
    acks = {a.cmd_id: a for a in col.acks()}
    assert all(a.ok and a.t_s == pytest.approx(0.3) for a in acks.values())
    assert acks["a"].changes["w1"] == schema.Change(old=w0[0], new=2.0)
    assert acks["b"].changes == {"w1": schema.Change(old=2.0, new=3.0), "w2": schema.Change(old=0.2, new=0.3)}
    assert acks["m"].changes == {"manual_u_m": schema.Change(old=0.0, new=0.001),
                                 "mode": schema.Change(old="auto", new="manual")}
    assert acks["c"].changes == {"mode": schema.Change(old="manual", new="off")}
    assert acks["e"].changes == {"estimator.order": schema.Change(old=5, new=2),
                                 "estimator.forgetting": schema.Change(old=1.0, new=0.98)}
    cfg = bus.query_config(op, "g1")
    assert cfg is not None and (cfg.w1, cfg.w2, cfg.mode, cfg.manual_u_m) == (3.0, 0.3, "off", 0.001)
    assert (cfg.estimator.order, cfg.estimator.forgetting) == (2, 0.98)
    clock.release(1)
    assert wait_for(lambda: len(col.telemetry) == 4)
    rec = col.telemetry[3]
    assert (rec.w1, rec.w2, rec.mode, rec.estimate.order) == (3.0, 0.3, "off", 2)  # all applied, in order
    pilot = fleet.vehicles[0].pilot
    assert (pilot.manual_u_m, pilot.forgetting) == (0.001, 0.98)


def test_a_refusal_is_judged_against_the_pending_settings_and_changes_nothing(gated) -> None:
    _, clock, op, col = gated
    put(op, "g1", type="weights", id="ok", w1=4.0, w2=0.4)
    put(op, "g1", type="weights", id="zero", w1=0, w2=0)  # the schema refuses both zero
    put(op, "g1", type="weights", id="after", w1=5.0, w2=0.5)
    assert wait_for(lambda: len(col.acks()) == 3)
    acks = {a.cmd_id: a for a in col.acks()}
    assert acks["ok"].ok and not acks["zero"].ok and "cannot both be 0" in acks["zero"].error
    assert acks["after"].changes["w1"] == schema.Change(old=4.0, new=5.0)  # the refusal left pending as it was
    clock.release(1)
    assert wait_for(lambda: len(col.telemetry) == 4)
    c = col.telemetry[3].counters
    assert (col.telemetry[3].w1, c.cmds_ok, c.cmds_rejected) == (5.0, 2, 1)


def test_a_flood_is_answered_within_the_budget_and_counted_exactly(gated) -> None:
    fleet, clock, op, col = gated
    v = fleet.vehicles[0]
    for i in range(5):  # parked before step 3: these use up this step's budget of 5 answers
        op.put(schema.cmd_key("g1"), b"first %d" % i)
    assert wait_for(lambda: v.counts.cmds_rejected == 5)
    for i in range(300):
        op.put(schema.cmd_key("g1"), b"garbage %d" % i)
    # nothing more is answered before the next step: 20 queued, the rest dropped unread
    assert wait_for(lambda: v.counts.cmds_rejected + len(v.inbox) + v.inbox.dropped == 305)
    assert (v.counts.cmds_rejected, len(v.inbox), v.inbox.dropped) == (5, 20, 280)
    for k in range(3, 9):
        clock.release(1)
        assert clock.wait_parked(k + 2)
        assert wait_for(lambda k=k: v.counts.cmds_rejected == min(5 * (k - 1), 25))
    assert wait_for(lambda: len(col.telemetry) == 9 and len(col.acks()) == 25)
    assert [r.counters.cmds_rejected for r in col.telemetry[3:]] == [5, 10, 15, 20, 25, 25]
    assert {r.counters.cmds_dropped for r in col.telemetry[3:]} == {280}
    assert all(not a.ok for a in col.acks()) and [r.seq for r in col.telemetry] == list(range(9))
    notices = [e for e in col.of_type(schema.NoticeEvent) if e.type == "error"]
    assert len(notices) == 1 and "280 commands dropped" in notices[0].detail


class RefusingPilot(Autopilot):
    """An autopilot whose weights setter refuses what its validation accepts: the case that cannot happen."""

    def set_weights(self, w1: float, w2: float) -> None:
        raise RuntimeError("weights setter broken")


def test_an_accepted_command_that_fails_when_applied_is_reported_not_fatal(sessions) -> None:  # noqa: F811
    veh_session, op = sessions
    col = Collector(op)
    v = make_vehicle(veh_session, "brk")
    v.pilot = RefusingPilot(v.pilot.config)
    wait_ready(veh_session, op, "brk")
    fleet = Fleet([v], speed=0.0)  # the vehicle's own desk answers; the fleet only steps it
    try:
        put(op, "brk", type="weights", id="w", w1=2.0, w2=0.2)
        put(op, "brk", type="reference", id="r", yaw_rad=0.4)
        assert wait_for(lambda: len(col.acks()) == 2)
        fleet.start()
        assert wait_for(lambda: any(e.type == "error" and "accepted command w not applied" in e.detail
                                    for e in col.of_type(schema.NoticeEvent)))
        assert wait_for(lambda: len(col.telemetry) >= 20)
        cfg = bus.query_config(op, "brk")  # the pending view was resynchronised with what the autopilot has
        assert cfg is not None and (cfg.w1, cfg.ref_yaw_rad) == (1.0, pytest.approx(0.4))
    finally:
        fleet.stop()
    assert v.counts.cmds_failed == 1
    recs = col.telemetry
    assert [r.seq for r in recs] == list(range(len(recs)))  # it kept stepping
    assert recs[-1].ref_yaw_rad == pytest.approx(0.4) and recs[-1].w1 == 1.0  # the next command still applied


def test_pilot_settings_run_the_setters_checks() -> None:
    config = AutopilotConfig(u_max_m=0.002)  # tighter than the schema's 5 mm
    st = PilotSettings.of(Autopilot(config))
    manual = schema.COMMAND.validate_python({"type": "manual", "id": "m", "u_m": 0.003})
    with pytest.raises(ValueError, match="manual command must satisfy"):
        st.after(manual, config)
    new, changes = st.after(schema.COMMAND.validate_python({"type": "reference", "id": "r", "yaw_rad": 4.0}),
                            config)
    assert new.ref_yaw_rad == pytest.approx(4.0 - 2 * math.pi) and new.weights == MpcWeights()
    assert changes == {"ref_yaw_rad": schema.Change(old=0.0, new=new.ref_yaw_rad)}
    reset = schema.COMMAND.validate_python({"type": "estimator", "id": "e", "reset": True})
    assert st.after(reset, config) == (st, {"estimator.reset": schema.Change(old=False, new=True)})
