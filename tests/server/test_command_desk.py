"""The command desk's pure part and its thread, in process (server.vehicle.command_desk).

``PilotSettings.after`` is the transition the vehicle acks from; ``apply_command`` is what the control thread
does with an accepted command; ``CommandDesk`` is the thread that serves the vehicles it is rung for. All run
here on a real ``Autopilot``, fast enough for every mutant of the desk (docs/testing.md, Mutation testing): the
same paths over Zenoh are in test_vehicle_commands.py.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
from typing import Any

import pytest
from support import wait_for

from control.autopilot import Autopilot, AutopilotConfig
from control.mpc import MpcWeights
from server import schema
from server.vehicle.command_desk import MAX_ORDER, CommandDesk, PilotSettings, apply_command

CONFIG = AutopilotConfig(u_max_m=0.002, order=5, forgetting=1.0)  # the manual limit tighter than the schema's


def cmd(**fields: Any) -> schema.Command:
    return schema.COMMAND.validate_python({"id": "c1", **fields})


def change(old: Any, new: Any) -> schema.Change:
    return schema.Change(old=old, new=new)


@pytest.fixture
def start() -> PilotSettings:
    return PilotSettings(mode="auto", weights=MpcWeights(1.0, 0.1), ref_yaw_rad=0.5, manual_u_m=0.0, order=5,
                         forgetting=1.0)


# --- PilotSettings.of -----------------------------------------------------------------------------------------
def test_the_settings_of_an_autopilot_are_its_own() -> None:
    pilot = Autopilot(CONFIG, ref_yaw_rad=3 * math.pi / 2)       # wrapped on the way in: -pi/2
    pilot.set_weights(2.0, 0.3)
    pilot.set_manual(-0.001)
    pilot.configure_estimator(order=2, forgetting=0.97)
    st = PilotSettings.of(pilot)
    assert st == PilotSettings(mode="manual", weights=MpcWeights(2.0, 0.3), manual_u_m=-0.001, order=2,
                               forgetting=0.97, ref_yaw_rad=pytest.approx(-math.pi / 2),
                               alarms=schema.AlarmThresholds())
    alarms = schema.AlarmThresholds(stale_s=9.0)
    assert PilotSettings.of(pilot, alarms).alarms is alarms


# --- PilotSettings.after: one case per command type ------------------------------------------------------------
def test_weights_set_both_and_report_both_even_unchanged(start: PilotSettings) -> None:
    new, changes = start.after(cmd(type="weights", w1=1.0, w2=0.4), CONFIG)
    assert new == dataclasses.replace(start, weights=MpcWeights(1.0, 0.4))
    assert changes == {"w1": change(1.0, 1.0), "w2": change(0.1, 0.4)}


def test_a_reference_is_wrapped_to_the_half_open_circle(start: PilotSettings) -> None:
    for yaw, wrapped in ((4.0, 4.0 - 2 * math.pi), (-math.pi, math.pi), (math.pi, math.pi), (0.25, 0.25)):
        new, changes = start.after(cmd(type="reference", yaw_rad=yaw), CONFIG)
        assert new == dataclasses.replace(start, ref_yaw_rad=pytest.approx(wrapped))
        assert changes == {"ref_yaw_rad": change(0.5, new.ref_yaw_rad)}


@pytest.mark.parametrize("yaw", [math.nan, math.inf, True])
def test_a_non_finite_reference_built_past_the_schema_is_refused(start: PilotSettings, yaw: Any) -> None:
    """The schema refuses these; a command built without it (``model_construct``) meets the setter's check."""
    bad = schema.ReferenceCmd.model_construct(type="reference", id="c1", glider=None, yaw_rad=yaw)
    with pytest.raises(ValueError, match=r"^reference must be a finite angle in rad, got "):
        start.after(bad, CONFIG)


@pytest.mark.parametrize(("enabled", "mode"), [(True, "auto"), (False, "off")])
def test_the_controller_switch_sets_auto_or_off(start: PilotSettings, enabled: bool, mode: str) -> None:
    manual = dataclasses.replace(start, mode="manual")
    new, changes = manual.after(cmd(type="controller", enabled=enabled), CONFIG)
    assert new == dataclasses.replace(start, mode=mode)
    assert changes == {"mode": change("manual", mode)}


@pytest.mark.parametrize("u_m", [0.002, -0.002, 0.0005])
def test_a_manual_command_within_the_vehicles_limit_sets_manual_mode(start: PilotSettings, u_m: float) -> None:
    new, changes = start.after(cmd(type="manual", u_m=u_m), CONFIG)
    assert new == dataclasses.replace(start, mode="manual", manual_u_m=u_m)
    assert changes == {"manual_u_m": change(0.0, u_m), "mode": change("auto", "manual")}
    assert type(new.manual_u_m) is float
    new, _ = start.after(cmd(type="manual", u_m=0), CONFIG)      # an int is read as a float
    assert type(new.manual_u_m) is float


@pytest.mark.parametrize("u_m", [0.0021, -0.0021, 0.005])
def test_a_manual_command_past_the_vehicles_limit_is_refused(start: PilotSettings, u_m: float) -> None:
    with pytest.raises(ValueError, match=r"^manual command must satisfy \|u\| <= 0\.002 m, got "):
        start.after(cmd(type="manual", u_m=u_m), CONFIG)
    bad = schema.ManualCmd.model_construct(type="manual", id="c1", glider=None, u_m=math.nan)
    with pytest.raises(ValueError, match="manual command must satisfy"):
        start.after(bad, CONFIG)


def test_alarm_thresholds_change_only_the_fields_given(start: PilotSettings) -> None:
    new, changes = start.after(cmd(type="alarms", stale_s=9.0, solver_hold_steps=10), CONFIG)
    assert new == dataclasses.replace(start, alarms=schema.AlarmThresholds(stale_s=9.0))
    assert changes == {"alarms.stale_s": change(5.0, 9.0), "alarms.solver_hold_steps": change(10, 10)}


def test_the_estimator_reports_what_the_command_addresses(start: PilotSettings) -> None:
    assert start.after(cmd(type="estimator", reset=True), CONFIG) == (
        start, {"estimator.reset": change(False, True)})
    assert start.after(cmd(type="estimator"), CONFIG) == (start, {})
    new, changes = start.after(cmd(type="estimator", order=2), CONFIG)
    assert new == dataclasses.replace(start, order=2) and changes == {"estimator.order": change(5, 2)}
    new, changes = start.after(cmd(type="estimator", forgetting=0.95), CONFIG)
    assert new == dataclasses.replace(start, forgetting=0.95)
    assert changes == {"estimator.forgetting": change(1.0, 0.95)}
    new, changes = start.after(cmd(type="estimator", reset=True, order=5, forgetting=1), CONFIG)
    assert new == start and type(new.forgetting) is float
    assert changes == {"estimator.reset": change(False, True), "estimator.order": change(5, 5),
                       "estimator.forgetting": change(1.0, 1.0)}


def test_an_estimator_past_what_the_autopilot_builds_is_refused(start: PilotSettings) -> None:
    """Orders past ``MAX_ORDER`` (the autopilot's limit), or a λ that RlsSettings refuses, built past the schema
    (which allows only orders 2 and 5 and λ in (0, 1])."""
    def est(**fields: Any) -> schema.EstimatorCmd:
        return schema.EstimatorCmd.model_construct(**{"type": "estimator", "id": "c1", "glider": None,
                                                      "reset": False, "order": None, "forgetting": None, **fields})

    assert MAX_ORDER == 10
    assert start.after(est(order=10), CONFIG)[0].order == 10   # the limit itself is built
    with pytest.raises(ValueError, match=r"^order must be <= 10, got 11$"):
        start.after(est(order=11), CONFIG)
    with pytest.raises(ValueError, match=r"^forgetting factor must lie in \(0, 1\]"):
        start.after(est(forgetting=1.5), CONFIG)
    with pytest.raises(ValueError, match=r"^order must be an int >= 1"):
        start.after(est(order=0), CONFIG)
    high = dataclasses.replace(start, order=11)                # an order kept from before is checked too
    with pytest.raises(ValueError, match="order must be <= 10"):
        high.after(est(forgetting=0.9), CONFIG)


# --- apply_command: the control thread's side ---------------------------------------------------------------
def test_each_accepted_command_is_applied_to_the_autopilot_as_acked() -> None:
    pilot = Autopilot(CONFIG, ref_yaw_rad=0.0)
    st = PilotSettings.of(pilot)
    for c in (cmd(type="weights", w1=2.0, w2=0.5), cmd(type="reference", yaw_rad=4.0),
              cmd(type="manual", u_m=-0.0015), cmd(type="controller", enabled=False),
              cmd(type="estimator", order=2, forgetting=0.9), cmd(type="alarms", stale_s=7.0),
              cmd(type="controller", enabled=True), cmd(type="manual", u_m=0.001)):
        st, _ = st.after(c, CONFIG)
        apply_command(pilot, c)
        assert PilotSettings.of(pilot, st.alarms) == st, c
    assert (pilot.mode, pilot.manual_u_m, pilot.order, pilot.forgetting) == ("manual", 0.001, 2, 0.9)
    assert pilot.ref_yaw_rad == pytest.approx(4.0 - 2 * math.pi) and pilot.weights == MpcWeights(2.0, 0.5)


def test_an_estimator_reset_is_applied_and_the_rest_kept() -> None:
    """Six control steps on a turning yaw move θ̂ off θ(0) = 0; the reset puts it back, λ kept."""
    pilot = Autopilot(CONFIG, ref_yaw_rad=0.3)
    pilot.configure_estimator(forgetting=0.9)
    for k in range(6):
        pilot.step(0.01 * k * k)
    assert any(pilot.theta)
    apply_command(pilot, cmd(type="estimator", forgetting=0.95))   # no reset asked: θ̂ kept
    assert any(pilot.theta) and pilot.forgetting == 0.95
    apply_command(pilot, cmd(type="estimator", reset=True))
    assert (pilot.order, pilot.forgetting, pilot.theta) == (5, 0.95, (0.0,) * 10)


# --- CommandDesk: the thread ----------------------------------------------------------------------------------
class Counter:
    """A vehicle as the desk sees it (the ``Served`` protocol): counts how often it was served, on which thread,
    and fails when told to."""

    def __init__(self, glider: str, fail: bool = False) -> None:
        self.glider, self.fail = glider, fail
        self.served: list[str] = []

    def serve_commands(self) -> None:
        self.served.append(threading.current_thread().name)
        if self.fail:
            raise RuntimeError("a bug answering commands")


def test_the_desk_serves_each_ring_on_its_own_thread_and_survives_a_failing_vehicle(
        caplog: pytest.LogCaptureFixture) -> None:
    bad, good = Counter("gbad", fail=True), Counter("ggood")
    desk = CommandDesk(name="desk-test")
    for v in (bad, good, good):                                  # rung before it starts: they wait
        desk.ring(v)
    with caplog.at_level(logging.ERROR, logger="server.vehicle.command_desk"):
        desk.start()
        try:
            wait_for(lambda: len(good.served) == 2, 10.0, "the good vehicle served twice")
            desk.ring(good)                                      # and a ring after a drain wakes it again
            wait_for(lambda: len(good.served) == 3, 10.0, "a third time")
        finally:
            desk.stop()
    assert bad.served == ["desk-test"] and good.served == ["desk-test"] * 3
    assert [r.getMessage() for r in caplog.records] == ["gbad: answering commands failed"]
    assert not threads("desk-test")


def threads(name: str) -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == name]


def test_a_stopped_desk_serves_no_more() -> None:
    desk = CommandDesk().start()
    (thread,) = threads("glider-desk")
    assert thread.daemon  # it never keeps a process alive
    desk.stop()
    assert not thread.is_alive()
    late = Counter("glate")
    desk.ring(late)
    assert late.served == []  # no thread left to serve it (the ring itself never blocks)


def test_a_desk_never_started_stops_at_once() -> None:
    desk = CommandDesk(name="desk-idle")
    desk.stop()                                   # nothing to join
    desk.ring(Counter("gidle"))
    assert not threads("desk-idle")


def test_stop_from_the_desk_thread_itself_does_not_wait_for_itself() -> None:
    done = threading.Event()

    class Stopper:
        glider = "gstop"

        def serve_commands(self) -> None:
            desk.stop(timeout_s=30.0)  # joining itself would raise RuntimeError, logged, and never set done
            done.set()

    desk = CommandDesk(name="desk-self").start()
    (thread,) = threads("desk-self")
    desk.ring(Stopper())
    assert done.wait(10.0)
    thread.join(10.0)
    assert not thread.is_alive()


def test_a_desk_that_does_not_stop_in_time_says_so(caplog: pytest.LogCaptureFixture) -> None:
    taken, release = threading.Event(), threading.Event()

    class Slow:
        glider = "gslow"

        def serve_commands(self) -> None:
            taken.set()
            release.wait(30.0)

    desk = CommandDesk(name="desk-slow").start()
    (thread,) = threads("desk-slow")
    desk.ring(Slow())
    assert taken.wait(10.0)
    try:
        with caplog.at_level(logging.ERROR, logger="server.vehicle.command_desk"):
            desk.stop(timeout_s=0.2)
        assert [r.getMessage() for r in caplog.records] == ["command desk thread did not stop within 0.2 s"]
    finally:
        release.set()
        thread.join(10.0)
    assert not thread.is_alive()
