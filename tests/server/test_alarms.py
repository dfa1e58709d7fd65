"""The vehicle's control alarms: the monitor's rules, and a real vehicle raising and clearing one on the bus."""
from __future__ import annotations

import math

import pytest
from test_vehicle import Collector, sessions, wait_for  # noqa: F401 (fixture)
from test_vehicle_commands import GateClock, ack_of, put

from server import bus, schema
from server.vehicle.alarms import AlarmMonitor
from server.vehicle.runtime import VehicleOptions, start_fleet

pytestmark = pytest.mark.timeout(90)

U_MAX = schema.U_MAX_M
DT = 0.1


def monitor(**thresholds: float) -> AlarmMonitor:
    return AlarmMonitor(schema.AlarmThresholds(**thresholds), u_max_m=U_MAX, max_depth_m=100.0)


def run(mon: AlarmMonitor, steps: range, **step: object) -> list:
    """Step the monitor over ``steps`` (index k: t = k * DT) with the same facts; every transition."""
    facts = {"u_m": 0.0, "mode": "auto", "mpc_status": "solved", "yaw_rad": 0.0, "ref_yaw_rad": 0.0,
             "depth_m": 10.0, **step}
    return [(k, ch) for k in steps for ch in mon.step(t_s=k * DT, **facts)]  # type: ignore[arg-type]


def test_solver_hold_is_raised_after_n_held_steps_once_and_cleared_by_a_solved_step() -> None:
    mon = monitor(solver_hold_steps=5)
    raised = run(mon, range(0, 20), mpc_status="held")
    assert [(k, ch.alarm, ch.active, ch.level) for k, ch in raised] == [(4, "solver_hold", True, "warning")]
    assert "5 steps in a row" in raised[0][1].detail
    assert list(mon.active) == ["solver_hold"]
    cleared = run(mon, range(20, 22))
    assert [(k, ch.alarm, ch.active) for k, ch in cleared] == [(20, "solver_hold", False)]
    assert mon.active == {}


def test_a_held_run_shorter_than_the_threshold_raises_nothing() -> None:
    mon = monitor(solver_hold_steps=5)
    for start in range(0, 40, 5):  # 4 held steps, then one solved, again and again
        assert run(mon, range(start, start + 4), mpc_status="held") == []
        assert run(mon, range(start + 4, start + 5)) == []


@pytest.mark.parametrize("u", [U_MAX, -U_MAX])
def test_input_saturated_after_its_time_at_either_limit(u: float) -> None:
    mon = monitor(saturated_s=1.0)
    changes = run(mon, range(0, 30), u_m=u)
    assert [(k, ch.alarm, ch.active) for k, ch in changes] == [(10, "input_saturated", True)]
    assert run(mon, range(30, 31), u_m=0.9 * u)[0][1].active is False


def test_heading_error_counts_only_in_auto_mode_and_beyond_the_bound() -> None:
    off = math.radians(12.0)
    mon = monitor(heading_error_deg=10.0, heading_error_s=2.0)
    assert run(mon, range(0, 50), mode="manual", yaw_rad=off) == [], "manual mode: the operator steers"
    assert run(mon, range(50, 100), yaw_rad=math.radians(9.0)) == [], "within the bound"
    changes = run(mon, range(100, 130), yaw_rad=off)
    assert [(k, ch.alarm, ch.active) for k, ch in changes] == [(120, "heading_error", True)]
    assert "12.0° off" in changes[0][1].detail
    assert [ch.active for _, ch in run(mon, range(130, 131), mode="off", yaw_rad=off)] == [False]


def test_heading_error_takes_the_short_way_round() -> None:
    """179° and -179° are 2° apart, not 358°."""
    mon = monitor(heading_error_deg=10.0, heading_error_s=0.5)
    assert run(mon, range(0, 30), yaw_rad=math.radians(179.0), ref_yaw_rad=math.radians(-179.0)) == []


def test_depth_beyond_the_maximum_is_critical() -> None:
    mon = monitor()
    changes = run(mon, range(0, 3), depth_m=100.5)
    assert [(k, ch.alarm, ch.level, ch.active) for k, ch in changes] == [(0, "depth_limit", "critical", True)]
    assert run(mon, range(3, 4), depth_m=None)[0][1].active is False, "no depth reading: no evidence"


def test_an_estimator_reset_is_raised_at_once_and_cleared_after_its_time() -> None:
    mon = monitor(estimator_reset_s=2.0)
    assert run(mon, range(0, 10), estimate_resets=0) == []
    raised = run(mon, range(10, 11), estimate_resets=1)
    assert [(k, ch.alarm, ch.active) for k, ch in raised] == [(10, "estimator_reset", True)]
    assert run(mon, range(11, 25), estimate_resets=1) == []
    assert run(mon, range(25, 26), estimate_resets=2) == [], "still raised: the second reset restarts the time"
    cleared = run(mon, range(26, 60), estimate_resets=2)
    assert [(k, ch.active) for k, ch in cleared] == [(45, False)]


def test_a_link_is_degraded_when_closed_on_hold_or_noisy_and_clears_when_well() -> None:
    mon = monitor()
    well = schema.Link(connected=True, sentences=100)
    assert mon.link(t_s=0.0, link=None, on_hold=True) == [], "no link, no link alarm"
    assert mon.link(t_s=0.1, link=well, on_hold=False) == []
    closed = mon.link(t_s=0.2, link=well.model_copy(update={"connected": False}), on_hold=False)
    assert [(c.alarm, c.level, c.active) for c in closed] == [("link_degraded", "critical", True)]
    assert "port is closed" in closed[0].detail
    assert [c.active for c in mon.link(t_s=0.3, link=well, on_hold=False)] == [False]
    assert [c.active for c in mon.link(t_s=0.4, link=well, on_hold=True)] == [True]
    assert [c.active for c in mon.link(t_s=0.5, link=well, on_hold=False)] == [False]
    noisy = [mon.link(t_s=1.0 + k, link=well.model_copy(update={"bad_checksums": k}), on_hold=False)
             for k in range(0, 8)]
    assert [k for k, ch in enumerate(noisy) if ch] == [5], "5 errors within 10 s"
    quiet = [mon.link(t_s=9.0 + k, link=well.model_copy(update={"bad_checksums": 7}), on_hold=False)
             for k in range(0, 20)]
    # at t = 14 s the window starts at t = 4 s (3 errors then): 4 errors within it, under the bound
    assert [(k, ch[0].active) for k, ch in enumerate(quiet) if ch] == [(5, False)], "the window empties"


def test_a_threshold_change_applies_from_the_next_step() -> None:
    mon = monitor(saturated_s=30.0)
    assert run(mon, range(0, 20), u_m=U_MAX) == []
    mon.thresholds = mon.thresholds.model_copy(update={"saturated_s": 1.0})
    assert [(k, ch.active) for k, ch in run(mon, range(20, 21), u_m=U_MAX)] == [(20, True)], \
        "the timer kept running: 2 s at the limit already"


def test_thresholds_are_bounded() -> None:
    for bad in ({"solver_hold_steps": 0}, {"saturated_s": 0.0}, {"heading_error_deg": 181.0},
                {"stale_s": math.inf}, {"heading_error_s": -1.0}):
        with pytest.raises(ValueError):
            schema.AlarmThresholds(**bad)
    with pytest.raises(ValueError, match="at least one"):
        schema.AlarmsBody()


# --- a real vehicle on the bus -------------------------------------------------------------------------------
def test_a_vehicle_raises_and_clears_an_alarm_set_by_command(sessions) -> None:  # noqa: F811
    veh_session, op = sessions
    col = Collector(op)
    clock = GateClock()
    fleet = start_fleet(veh_session, ["g1"], clock=clock, options=VehicleOptions())
    try:
        clock.release(2)
        assert wait_for(lambda: len(col.telemetry) == 2)
        put(op, "g1", type="alarms", id="th", saturated_s=0.5)
        assert wait_for(lambda: ack_of(col, "th") is not None)
        ack = ack_of(col, "th")
        assert ack.ok and ack.changes == {"alarms.saturated_s": schema.Change(old=30.0, new=0.5)}
        cfg = bus.query_config(op, "g1")
        assert cfg is not None and cfg.alarms.saturated_s == 0.5 and cfg.alarms.stale_s == 5.0

        put(op, "g1", type="manual", id="pin", u_m=U_MAX)  # slewed at 0.1 mm per step: 50 steps to the limit
        assert wait_for(lambda: ack_of(col, "pin") is not None)
        clock.release(70)
        raised = wait_for(lambda: next((e for e in col.of_type(schema.AlarmEvent) if e.active), None), 20.0)
        assert raised.alarm == "input_saturated" and raised.level == "warning"
        # the event and the record of a step travel on different keys: the record may arrive after the event
        at_limit = wait_for(lambda: next((t.t_s for t in col.telemetry if abs(t.u_m) >= U_MAX - 1e-12), None),
                            20.0)
        assert raised.t_s == pytest.approx(at_limit + 0.5), "raised once the limit had lasted 0.5 s"
        assert wait_for(lambda: len(col.telemetry) >= 72, 20.0)
        assert all(t.alarms == ["input_saturated"] for t in col.telemetry if t.t_s >= raised.t_s)
        assert all(t.alarms == [] for t in col.telemetry if t.t_s < raised.t_s)

        put(op, "g1", type="manual", id="free", u_m=0.0)
        assert wait_for(lambda: ack_of(col, "free") is not None)
        clock.release(3)
        cleared = wait_for(lambda: next((e for e in col.of_type(schema.AlarmEvent) if not e.active), None), 20.0)
        assert cleared.alarm == "input_saturated" and "cleared" in cleared.detail
        assert len(col.of_type(schema.AlarmEvent)) == 2, "raised once, cleared once"
        assert wait_for(lambda: col.telemetry[-1].t_s > cleared.t_s and col.telemetry[-1].alarms == [], 20.0)
    finally:
        clock.release(1000)
        fleet.stop()


def test_an_invalid_threshold_is_refused_with_its_field(sessions) -> None:  # noqa: F811
    veh_session, op = sessions
    col = Collector(op)
    fleet = start_fleet(veh_session, ["g2"], speed=0.0)
    try:
        put(op, "g2", type="alarms", id="bad", heading_error_deg=0.0)
        ack = wait_for(lambda: ack_of(col, "bad"))
        assert not ack.ok and "heading_error_deg" in (ack.error or "")
    finally:
        fleet.stop()


def test_the_history_knows_every_command_type() -> None:
    from typing import get_args

    union = get_args(get_args(schema.Command)[0])
    assert set(get_args(schema.CommandType)) == {get_args(c.model_fields["type"].annotation)[0] for c in union}
