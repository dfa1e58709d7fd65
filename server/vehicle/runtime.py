"""The vehicle runtime: plant + autopilot + bus, stepped on a deadline schedule.

One :class:`server.vehicle.scheduler.Scheduler` thread per process steps every vehicle of the process once per tick
(one thread rather than one per vehicle: under the GIL, a hundred threads only add switching). Each control step
of a vehicle is (STYLE.md §7):

1. apply, in order, the commands accepted since the last step,
2. measure the plant, step the autopilot on the measured yaw, apply its command y_G to the plant (a plant
   with no fresh reading holds the autopilot: no step, no record, a ``stale`` event on hold and on resuming;
   the hardware bridge, docs/bridge.md),
3. publish one Telemetry record (``seq`` counts records, without gaps).

Commands are acknowledged on receipt (:mod:`server.vehicle.command_desk`): the Zenoh callback only copies the bytes
into a bounded :class:`server.bus.Inbox` (a flood is dropped past the bound, and counted) and rings the
process's :class:`CommandDesk`, whose thread parses and validates each command against the vehicle's *pending*
settings (the current ones with every accepted, not yet applied command applied) and puts the ack with its
``old -> new`` changes at once. The control thread applies the accepted commands at its next step, in order;
the two share only a short lock around the pending view. At most ``cmds_per_step`` commands are answered per
control step, so a flood costs a vehicle a bounded amount of parsing. The vehicle does not depend on any
operator being reachable: it keeps steering on its last settings.

Dives: a dive starts when the vehicle is at the surface (depth <= ``surface_m``, or depth unknown) and ends when
the depth reaches ``max_depth_m``; the plant is then asked to restart from the surface (the simulator jumps back
up; hardware climbs on its own) and the next dive gets a new id ``<glider>-<UTC start>-<n>``. Both ends are
``dive`` events; telemetry carries the dive id (``null`` between dives). See docs/interfaces.md.
"""
from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, Literal

import numpy as np
import zenoh
from pydantic import ValidationError

from control.angles import wrap_pi
from control.arx import TABLE4_THETA
from control.autopilot import Autopilot, AutopilotConfig, PilotStep, paper_sec52_config
from control.cost_meter import CostMeter
from server import bus, schema
from server.vehicle.alarms import AlarmChange, AlarmMonitor
from server.vehicle.command_desk import CommandDesk, PilotSettings, apply_command
from server.vehicle.plant import Plant, PlantSample, SimPlant, glide_state_for
from server.vehicle.scheduler import Clock, Scheduler
from sim.params import GliderParams

# In a fleet's publish burst, the control thread yields the CPU after every YIELD_EVERY records, so that on one
# core Zenoh's sender thread sends what is queued instead of waiting for the whole burst (100 gliders pinned
# to one core, measured: latency p50 2.0 -> 0.3 ms, p99 4.4-6.6 -> 2.4-4.1 ms; docs/interfaces.md).
YIELD_EVERY = 10
_yield_cpu = getattr(os, "sched_yield", lambda: None)
NoticeKind = Literal["solver", "estimator", "error"]

log = logging.getLogger(__name__)
_bad_input = bus.RateLimitedLog(log, interval_s=5.0)


# --- one vehicle ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleOptions:
    """Runtime bounds of a vehicle (not control tuning: that is the autopilot's ``AutopilotConfig``).

    Parameters
    ----------
    max_depth_m
        A dive ends when the depth reaches this, m.
    surface_m
        A new dive starts once the depth is at most this, m.
    cmd_queue
        Commands waiting beyond this many are dropped unread (and counted).
    cmds_per_step
        At most this many commands are answered per control step; the rest wait in the queue until the next
        step renews the budget.
    notice_interval_s
        Solver/estimator/error notices of one kind are published at most once per this wall time, s.
    """

    max_depth_m: float = 200.0
    surface_m: float = 1.0
    cmd_queue: int = 64
    cmds_per_step: int = 16
    notice_interval_s: float = 1.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.surface_m < self.max_depth_m):
            raise ValueError(f"need 0 <= surface_m < max_depth_m, got {self.surface_m}, {self.max_depth_m}")
        if self.cmd_queue < 1 or self.cmds_per_step < 1:
            raise ValueError("cmd_queue and cmds_per_step must be >= 1")


class _Counts:
    """The running counts published as ``Telemetry.counters``."""

    __slots__ = ("cmds_failed", "cmds_ok", "cmds_rejected", "deadline_misses", "estimate_resets",
                 "samples_skipped", "solver_holds")

    def __init__(self) -> None:
        self.cmds_ok = self.cmds_rejected = self.deadline_misses = self.solver_holds = self.samples_skipped = 0
        self.estimate_resets = 0
        self.cmds_failed = 0  # accepted (acked ok) but refused when applied: impossible by construction


class Vehicle:
    """One glider on the bus: declares its publishers, command subscriber, config queryable and liveliness
    token on ``session``. Only the control thread calls :meth:`prepare` / :meth:`publish` (or :meth:`step`,
    both at once); only the desk thread calls :meth:`serve_commands`; the Zenoh callbacks only enqueue commands
    and answer queries from a snapshot.

    ``desk`` is the process's command desk (a fleet passes its own); without one the vehicle starts a desk
    of its own and stops it in :meth:`close`.
    """

    def __init__(self, session: zenoh.Session, glider: str, plant: Plant, pilot: Autopilot, *,
                 options: VehicleOptions | None = None, scenario: str | None = None,
                 desk: CommandDesk | None = None) -> None:
        if not schema.is_glider_id(glider):
            raise ValueError(f"invalid glider id {glider!r}: must match {schema.GLIDER_ID_RE}")
        self.glider = glider
        self.plant = plant
        self.pilot = pilot
        self.options = options if options is not None else VehicleOptions()
        self.scenario = scenario
        self.dt_s = float(pilot.config.dt_s)
        self.seq = 0
        self.t_s = 0.0
        self.counts = _Counts()
        self.dive: str | None = None
        self._dives = 0
        self._last_notice: dict[str, float] = {}
        self._dropped_reported = 0
        self._est_skipped = 0
        self._est_theta_resets = 0
        self._held_since: float | None = None  # t_s at which the plant stopped giving fresh readings
        self._outbox: list[Callable[[], None]] = []
        cfg = pilot.config
        self.cost = CostMeter(self.dt_s, cfg.u_max_m, cfg.du_max_m)  # the weights in force (docs/interfaces.md)
        self._cost_weights = pilot.weights
        self.inbox: bus.Inbox[bytes] = bus.Inbox(self.options.cmd_queue)
        # The pending view, shared by the desk (accepts) and the control thread (applies) under _lock.
        self._lock = threading.Lock()
        self.alarms = AlarmMonitor(schema.AlarmThresholds(), u_max_m=pilot.config.u_max_m,
                                   max_depth_m=self.options.max_depth_m)
        self._pending = PilotSettings.of(pilot, self.alarms.thresholds)
        self._accepted: list[schema.Command] = []
        self._next_k = 0  # the step that applies what is accepted now
        self._budget = self.options.cmds_per_step  # commands the desk may still answer before the next step
        self._config_json = self._config(self._pending).model_dump_json()
        self._own_desk = desk is None
        self._desk = desk if desk is not None else CommandDesk(name=f"desk-{glider}").start()
        self._closed = False
        self._telemetry = bus.declare_json_publisher(session, schema.telemetry_key(glider))
        self._events = session.declare_publisher(schema.event_key(glider), encoding=bus.JSON,
                                                 priority=zenoh.Priority.DATA_HIGH)
        self._cmds = session.declare_subscriber(schema.cmd_key(glider), self._on_cmd)
        self._queryable = session.declare_queryable(schema.config_key(glider), self._on_query)
        self._token = session.liveliness().declare_token(schema.alive_key(glider))

    # Zenoh callbacks (Zenoh threads): enqueue or answer from an immutable snapshot, nothing else.
    def _on_cmd(self, sample: zenoh.Sample) -> None:
        # Copied only if the queue has room; longer than the limit, only the head is kept: it is refused anyway.
        if self.inbox.offer_from(lambda: bytes(sample.payload.to_bytes()[: schema.MAX_COMMAND_BYTES + 1])):
            self._desk.ring(self)

    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(schema.config_key(self.glider), self._config_json, encoding=bus.JSON)

    # --- the control step ---------------------------------------------------------------------------------
    def step(self, k: int, missed: bool = False) -> None:
        """Control step ``k`` (t = k * dt_s): commands, measure, autopilot, apply, publish."""
        self.prepare(k, missed)
        self.publish()

    def publish(self) -> None:
        """Put what the last :meth:`prepare` produced (notices, dive events, the record), in order; acks are
        not among them (the desk puts those on receipt)."""
        out, self._outbox = self._outbox, []
        for put in out:
            put()

    def prepare(self, k: int, missed: bool = False) -> None:
        """Control step ``k`` up to, not including, the puts: a fleet computes (and validates) all its vehicles'
        records first, then publishes them all in a short burst, so that on one core Zenoh's sender runs while
        the control thread sleeps instead of competing with the rest of the tick's computation (100 gliders on
        one core, measured: p99 put -> subscriber latency 24 ms when each vehicle put its own record as it went;
        docs/interfaces.md).
        """
        self.t_s = k * self.dt_s
        self.counts.deadline_misses += missed
        try:
            self._compute(k)
        finally:  # the desk may answer the next cmds_per_step commands (after this step's record was built)
            self._renew_budget()

    def _compute(self, k: int) -> None:
        """Apply the accepted commands, measure, step the autopilot, build the record (see :meth:`prepare`)."""
        self._apply_accepted(k)
        self._report_drops()
        sample = self.plant.measure()
        if sample is None:  # no fresh reading: hold the last command, publish nothing (no seq gap)
            self.counts.samples_skipped += 1
            self._hold(True)
            self._check_link()
            self.plant.apply(self.pilot.u_m)
            return
        self._hold(False)
        self._check_link()
        if self.dive is None and (sample.depth_m is None or sample.depth_m <= self.options.surface_m):
            self._start_dive()
        pilot_step = self.pilot.step(sample.yaw_rad)
        self.plant.apply(pilot_step.u_m)
        self._note(pilot_step)
        self._check_alarms(sample, pilot_step)
        self._meter(sample.yaw_rad, pilot_step)
        try:
            rec = self._telemetry_record(sample, pilot_step)
        except ValidationError as exc:  # e.g. a non-finite reading: say so, keep steering
            self._notice("error", f"telemetry record {self.seq} not published: {exc.errors()[0]['msg']}")
        else:
            self.seq += 1
            self._outbox.append(partial(self._put_record, rec))
        if self.dive is not None and sample.depth_m is not None and sample.depth_m >= self.options.max_depth_m:
            self._end_dive()
            self.plant.restart_dive()

    def _hold(self, stale: bool) -> None:
        """A ``stale`` event when the plant stops giving fresh readings (the autopilot holds) and when it resumes.

        Not rate-limited: going on hold takes a reading older than the plant's staleness bound (0.5 s for the
        bridge), so a flapping link raises at most a few events per second."""
        if stale == (self._held_since is not None):
            return
        if stale:
            self._held_since = self.t_s
            detail = "no fresh measurement: autopilot on hold (the last command, then the plant's neutral)"
        else:
            held_s = self.t_s - (self._held_since or 0.0)
            detail = f"fresh measurement: control resumes after {held_s:.1f} s on hold"
            self._held_since = None
        link = self.plant.link_status()
        if link is not None:
            parts = ([] if link.connected else ["port closed"]) + (
                ["no measurement"] if link.age_s is None else [f"measurement age {link.age_s:.2f} s"])
            detail += "; " + ", ".join(parts)
        self._event(schema.NoticeEvent(type="stale", glider=self.glider, t_s=self.t_s, wall_time=time.time(),
                                       detail=detail))

    def _meter(self, yaw_rad: float, st: PilotStep) -> None:
        """The measured cost of the weights in force: a weight change starts a new setting at this step."""
        w = self.pilot.weights
        if w != self._cost_weights:
            self._cost_weights = w
            self.cost.restart(self.t_s)
        err = wrap_pi(yaw_rad - st.ref_yaw_rad) if math.isfinite(yaw_rad) else math.nan
        self.cost.step(err, st.u_m)

    def _put_record(self, rec: schema.Telemetry) -> None:
        """Stamp ``wall_time`` (the put time, for latency) and put; the record was validated in prepare."""
        self._telemetry.put(rec.model_copy(update={"wall_time": time.time()}).model_dump_json())

    def _telemetry_record(self, m: PlantSample, st: PilotStep) -> schema.Telemetry:
        """The validated record of this step; ``wall_time`` is a placeholder until :meth:`_put_record`."""
        est, mpc, c, w, cost = st.estimate, st.mpc, self.counts, self.pilot.weights, self.cost
        return schema.Telemetry(
            glider=self.glider, source=self.plant.source, seq=self.seq, t_s=self.t_s, wall_time=0.0,
            dive=self.dive, yaw_rad=m.yaw_rad, roll_rad=m.roll_rad, pitch_rad=m.pitch_rad, depth_m=m.depth_m,
            x_m=m.x_m, y_m=m.y_m, speed_m_s=m.speed_m_s, buoyancy_n=m.buoyancy_n,
            ref_yaw_rad=wrap_pi(st.ref_yaw_rad), u_m=st.u_m, mode=st.mode, w1=w.w1, w2=w.w2,
            estimate=schema.Estimate(order=est.order, a=_floats(est.a), b=_floats(est.b),
                                     pred_yaw_rad=est.pred_yaw_rad, err_rad=est.err_rad, cov_trace=est.cov_trace),
            mpc=schema.MpcInfo(status=mpc.status, solve_us=mpc.solve_us, iters=mpc.iters, cost=mpc.cost,
                               horizon_u_m=_floats(mpc.horizon_u_m), horizon_yaw_rad=_floats(mpc.horizon_yaw_rad)),
            counters=schema.Counters(cmds_ok=c.cmds_ok, cmds_rejected=c.cmds_rejected,
                                     cmds_dropped=self.inbox.dropped, deadline_misses=c.deadline_misses,
                                     solver_holds=c.solver_holds, samples_skipped=c.samples_skipped,
                                     estimate_resets=c.estimate_resets),
            alarms=list(self.alarms.active),
            link=self.plant.link_status(),
            cost=schema.SettingCost(since_t_s=cost.since_t_s, energy_j=cost.energy_j,
                                    energy_60s_j=cost.energy_window_j, rms_err_rad=cost.rms_err_rad,
                                    limit_s=cost.limit_s),
        )

    def _check_alarms(self, m: PlantSample, st: PilotStep) -> None:
        """Step the alarm monitor; each alarm raised or cleared is an event (docs/operations.md)."""
        self._alarm_events(self.alarms.step(t_s=self.t_s, u_m=st.u_m, mode=st.mode, mpc_status=st.mpc.status,
                                            yaw_rad=m.yaw_rad, ref_yaw_rad=st.ref_yaw_rad, depth_m=m.depth_m,
                                            estimate_resets=self.counts.estimate_resets))

    def _check_link(self) -> None:
        link = self.plant.link_status()
        self._alarm_events(self.alarms.link(t_s=self.t_s, link=link, on_hold=self._held_since is not None))

    def _alarm_events(self, changes: list[AlarmChange]) -> None:
        for ch in changes:
            self._event(schema.AlarmEvent(glider=self.glider, t_s=self.t_s, wall_time=time.time(),
                                          alarm=ch.alarm, level=ch.level, active=ch.active, detail=ch.detail))

    def _note(self, st: PilotStep) -> None:
        """Count solver holds, skipped samples and estimate resets; pass the autopilot's notices on (rate-limited).
        """
        self.counts.solver_holds += st.mpc.status == "held"
        skipped = st.estimate.skipped  # the estimator's own running count; a new estimator restarts it at 0
        self.counts.samples_skipped += skipped - self._est_skipped if skipped >= self._est_skipped else skipped
        self._est_skipped = skipped
        resets = st.estimate.theta_resets  # likewise
        self.counts.estimate_resets += resets - self._est_theta_resets if resets >= self._est_theta_resets \
            else resets
        self._est_theta_resets = resets
        if st.mpc.notice:
            self._notice("solver", st.mpc.notice)
        if st.estimate.notice:
            self._notice("estimator", st.estimate.notice)

    # --- commands: answered by the desk thread on receipt, applied by the control thread ------------------
    def serve_commands(self) -> None:
        """Answer the queued commands this step's budget allows (desk thread; see server.vehicle.command_desk)."""
        with self._lock:
            raws = self.inbox.drain(self._budget)
            self._budget -= len(raws)
        for raw in raws:
            self._answer(raw)

    def _answer(self, raw: bytes) -> None:
        """Parse, validate against the pending settings, accept and ack one command (desk thread)."""
        try:
            cmd = schema.parse_command(raw, self.glider)
        except schema.CommandError as exc:
            self._reject(exc.cmd_id, exc.reason)
            return
        with self._lock:
            t_s = self._next_k * self.dt_s
            try:
                pending, changes = self._pending.after(cmd, self.pilot.config)
            except ValueError as exc:  # a value the schema lets through but the autopilot would refuse
                reason: str | None = str(exc)
            else:
                reason = None
                self._pending = pending
                self._accepted.append(cmd)
                self.counts.cmds_ok += 1
                # Before the ack goes out: a config query right after the ack sees the acknowledged settings.
                self._config_json = self._config(pending).model_dump_json()
        if reason is not None:
            self._reject(cmd.id, reason)
            return
        self._put_event(schema.AckEvent(glider=self.glider, t_s=t_s, wall_time=time.time(), cmd_id=cmd.id,
                                        ok=True, changes=changes))

    def _reject(self, cmd_id: str | None, reason: str) -> None:
        self.counts.cmds_rejected += 1
        _bad_input.warning(f"{self.glider}:cmd", "%s: command %s refused: %s", self.glider, cmd_id, reason)
        self._put_event(schema.AckEvent(glider=self.glider, t_s=self._next_k * self.dt_s, wall_time=time.time(),
                                        cmd_id=cmd_id, ok=False, error=reason))

    def _put_event(self, ev: schema.AckEvent) -> None:
        """Put an event now (desk thread): acks do not wait for the control step's publish burst."""
        try:
            self._events.put(ev.model_dump_json())
        except zenoh.ZError as exc:  # the vehicle is closing
            log.debug("%s: ack not put: %s", self.glider, exc)

    def _apply_accepted(self, k: int) -> None:
        """Apply the commands accepted since the last step, in order (control thread, start of step k)."""
        with self._lock:
            batch, self._accepted = self._accepted, []
            self._next_k = k + 1
        failed = False
        for cmd in batch:
            try:
                if isinstance(cmd, schema.AlarmsCmd):
                    self.alarms.thresholds = self.alarms.thresholds.model_copy(update=cmd.thresholds())
                else:
                    apply_command(self.pilot, cmd)
            except Exception as exc:  # accepted, so it cannot fail; if it does, say so and keep steering
                failed = True
                self.counts.cmds_failed += 1
                _bad_input.warning(f"{self.glider}:apply", "%s: accepted command %s failed: %r", self.glider,
                                   cmd.id, exc)
                self._event(schema.NoticeEvent(type="error", glider=self.glider, t_s=self.t_s,
                                               wall_time=time.time(),
                                               detail=f"accepted command {cmd.id} not applied: {exc!r}"[:500]))
        if failed:
            self._resync_pending()

    def _resync_pending(self) -> None:
        """After a failed application: pending = the autopilot's settings plus the commands accepted since."""
        with self._lock:
            pending = PilotSettings.of(self.pilot, self.alarms.thresholds)
            for cmd in self._accepted:
                try:
                    pending, _ = pending.after(cmd, self.pilot.config)
                except ValueError:  # it will fail again when applied, and be reported then
                    pass
            self._pending = pending
            self._config_json = self._config(pending).model_dump_json()

    def _renew_budget(self) -> None:
        with self._lock:
            self._budget = self.options.cmds_per_step
        if len(self.inbox):
            self._desk.ring(self)

    def _report_drops(self) -> None:
        dropped = self.inbox.dropped
        if dropped > self._dropped_reported and self._notice(
                "error", f"command queue full ({self.options.cmd_queue}): {dropped} commands dropped so far"):
            _bad_input.warning(f"{self.glider}:drop", "%s: command flood, %d dropped", self.glider, dropped)
            self._dropped_reported = dropped

    # --- events, dives, config ----------------------------------------------------------------------------
    def _event(self, ev: schema.DiveEvent | schema.NoticeEvent | schema.AlarmEvent) -> None:
        self._outbox.append(partial(self._events.put, ev.model_dump_json()))

    def _notice(self, kind: NoticeKind, detail: str) -> bool:
        """Publish a notice unless one of this kind went out less than ``notice_interval_s`` ago."""
        now = time.monotonic()
        if now - self._last_notice.get(kind, -math.inf) < self.options.notice_interval_s:
            return False
        self._last_notice[kind] = now
        self._event(schema.NoticeEvent(type=kind, glider=self.glider, t_s=self.t_s, wall_time=time.time(),
                                       detail=detail[:500]))
        return True

    def _start_dive(self) -> None:
        self._dives += 1
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.dive = f"{self.glider}-{stamp}-{self._dives:03d}"
        self._dive_event("start")

    def _end_dive(self) -> None:
        self._dive_event("end")
        self.dive = None

    def _dive_event(self, phase: Literal["start", "end"]) -> None:
        assert self.dive is not None
        self._event(schema.DiveEvent(glider=self.glider, t_s=self.t_s, wall_time=time.time(), phase=phase,
                                     dive=self.dive, source=self.plant.source))

    def _config(self, st: PilotSettings) -> schema.VehicleConfig:
        """The configuration the queryable answers: the pending (acknowledged) settings ``st``."""
        p = self.pilot
        return schema.VehicleConfig(
            glider=self.glider, source=self.plant.source, dt_s=self.dt_s, horizon=p.config.horizon, mode=st.mode,
            w1=st.weights.w1, w2=st.weights.w2, ref_yaw_rad=st.ref_yaw_rad, manual_u_m=st.manual_u_m,
            estimator=schema.EstimatorConfig(order=st.order, forgetting=st.forgetting, adapting=p.adapting),
            scenario=self.scenario, max_depth_m=self.options.max_depth_m, alarms=st.alarms,
            mpc=schema.MpcStructure(s1_rad=p.config.s1_rad, s2_m=p.config.s2_m,
                                    blocks=list(p.config.blocks) if p.config.blocks else None,
                                    terminal_weight=p.config.terminal_weight, backend=p.config.backend))

    def close(self) -> None:
        """End the current dive and withdraw from the bus (the liveliness token goes last)."""
        if self._closed:
            return
        self._closed = True
        if self._own_desk:
            self._desk.stop()
        try:
            if self.dive is not None:
                self._end_dive()
            self.publish()
            for entity in (self._cmds, self._queryable, self._telemetry, self._events, self._token):
                entity.undeclare()  # type: ignore[no-untyped-call]
        except zenoh.ZError as exc:  # the session may already be closed
            log.debug("%s: undeclare after session close: %s", self.glider, exc)
        self.plant.close()


def _floats(values: Any) -> list[float]:
    out: list[float] = np.asarray(values, dtype=np.float64).ravel().tolist()
    return out


# --- a fleet of vehicles in one process -----------------------------------------------------------------------
def pilot_config(name: str) -> AutopilotConfig:
    """The autopilot configuration of a simulated vehicle: ``"paper"`` or ``"recommended"``.

    Both start the estimator from Table 4's ARX(5,5) estimate (the paper's Sec. 5.2 start): from theta(0) = 0
    and no excitation the MPC sees no effect of its input and never moves, so a reference change would do
    nothing until the estimator had learnt. ``"recommended"`` (the default of :func:`start_fleet`) is control's
    longer, move-blocked horizon, which brakes a turn in time; ``"paper"`` is the paper's p = 5 MPC.
    """
    if name == "paper":
        return paper_sec52_config()
    if name == "recommended":
        return AutopilotConfig.recommended(theta0=TABLE4_THETA)
    raise ValueError(f"unknown pilot {name!r}: choose one of {PILOTS}")


PILOTS = ("paper", "recommended")


class Fleet:
    """Vehicles stepped together by one scheduler thread and answered by one command desk (``desk``, which the
    fleet starts and stops; pass the one the vehicles were built with); :meth:`stop` ends their dives and
    undeclares them.
    """

    def __init__(self, vehicles: Sequence[Vehicle], *, speed: float, clock: Clock | None = None,
                 desk: CommandDesk | None = None) -> None:
        if not vehicles:
            raise ValueError("a fleet needs at least one vehicle")
        self.vehicles = tuple(vehicles)
        self.desk = desk
        self.ids: tuple[str, ...] = tuple(v.glider for v in self.vehicles)
        dt_s = self.vehicles[0].dt_s
        self.scheduler = Scheduler(self._tick, period_s=dt_s / speed if speed > 0 else 0.0, clock=clock)
        self._stopped = False

    def _tick(self, k: int, missed: bool) -> None:
        """Compute every vehicle's step, then publish them all (see :meth:`Vehicle.prepare`)."""
        for v in self.vehicles:
            try:
                v.prepare(k, missed)
            except Exception as exc:  # one vehicle's fault must not stop the others
                _bad_input.warning(f"{v.glider}:step", "%s: step %d failed: %r", v.glider, k, exc)
                v._notice("error", f"control step {k} failed: {exc!r}")
        for i, v in enumerate(self.vehicles):
            if i and i % YIELD_EVERY == 0:
                _yield_cpu()
            try:
                v.publish()
            except zenoh.ZError as exc:
                _bad_input.warning(f"{v.glider}:put", "%s: put failed: %s", v.glider, exc)

    def start(self) -> Fleet:
        if self.desk is not None:
            self.desk.start()
        self.scheduler.start(name=f"fleet-{self.ids[0]}")
        return self

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self.scheduler.stop()
        if self.desk is not None:
            self.desk.stop()
        for v in self.vehicles:
            v.close()

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_fleet(session: zenoh.Session, ids: Sequence[str], *, scenario: str = "calm", speed: float = 1.0,
                seed: int = 0, options: VehicleOptions | None = None, pilot: str | AutopilotConfig = "recommended",
                clock: Clock | None = None) -> Fleet:
    """Start simulated gliders ``ids`` on ``session``, stepped in real time x ``speed`` (0: as fast as possible).

    Each glider gets its own sensor-noise stream, spawned from ``seed``; all start in the scenario's steady
    glide at the surface, heading north (yaw 0, reference 0), with the autopilot ``pilot`` (a name of
    :func:`pilot_config` or a configuration).
    """
    ids = tuple(ids)
    bad = [g for g in ids if not schema.is_glider_id(g)]
    if bad or not ids or len(set(ids)) != len(ids):
        raise ValueError(f"glider ids must be unique and match {schema.GLIDER_ID_RE}, got {list(ids)}")
    if not (math.isfinite(speed) and speed >= 0.0):
        raise ValueError(f"speed must be finite and >= 0, got {speed!r}")
    config = pilot_config(pilot) if isinstance(pilot, str) else pilot
    params = GliderParams()
    glide = glide_state_for(scenario, params)  # solved once for the fleet
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(ids))]
    vehicles: list[Vehicle] = []
    desk = CommandDesk(name=f"desk-{ids[0]}")  # one for the fleet; commands that arrive before it starts wait
    try:
        for glider, rng in zip(ids, rngs, strict=True):
            plant = SimPlant(scenario, rng=rng, dt_s=config.dt_s, params=params, glide_state=glide)
            autopilot = Autopilot(config, ref_yaw_rad=0.0)
            vehicles.append(Vehicle(session, glider, plant, autopilot, options=options, scenario=scenario,
                                    desk=desk))
    except Exception:
        for v in vehicles:
            v.close()
        raise
    log.info("fleet of %d simulated gliders (%s, scenario %s, speed %s)", len(ids), ids[0] if len(ids) == 1
             else f"{ids[0]}..{ids[-1]}", scenario, speed if speed > 0 else "max")
    return Fleet(vehicles, speed=speed, clock=clock, desk=desk).start()


def start_vehicle(session: zenoh.Session, glider: str, plant: Plant, *,
                  pilot: str | AutopilotConfig = "recommended", ref_yaw_rad: float = 0.0,
                  options: VehicleOptions | None = None, speed: float = 1.0, clock: Clock | None = None) -> Fleet:
    """Start one vehicle steering ``plant`` (e.g. the bridge's :class:`~server.vehicle.serial_plant.SerialPlant`)
    on ``session``: the same runtime, autopilot and telemetry as a simulated glider, with the plant's source.

    On failure the plant is closed before the error propagates.
    """
    config = pilot_config(pilot) if isinstance(pilot, str) else pilot
    desk = CommandDesk(name=f"desk-{glider}")
    try:
        vehicle = Vehicle(session, glider, plant, Autopilot(config, ref_yaw_rad=ref_yaw_rad), options=options,
                          desk=desk)
    except Exception:
        plant.close()
        raise
    log.info("vehicle %s on a %s plant (speed %s)", glider, plant.source, speed)
    return Fleet([vehicle], speed=speed, clock=clock, desk=desk).start()
