"""Commands acknowledged on receipt: the pending settings of a vehicle and the desk thread that answers them.

A command on ``glider/<id>/cmd`` is validated and answered (an ack with ``old -> new``) as soon as it arrives,
and applied to the autopilot by the control thread at the next control step, in order. Two pieces:

* :class:`PilotSettings`: the operator-settable part of an autopilot's state as one frozen value.
  :meth:`PilotSettings.after` is the pure transition ``settings, command -> new settings, changes``; it runs
  every check the autopilot's setters run (it builds the same frozen values they build: ``MpcWeights``,
  ``RlsSettings``), so a command it accepts cannot be refused when it is applied.
* :class:`CommandDesk`: one thread per process (per fleet) that reads the commands the Zenoh callbacks queued
  (the callbacks only copy the bytes into the vehicle's bounded inbox and ring the desk) and hands each to its
  vehicle (``Vehicle.serve_commands``), which parses it, updates its pending settings under a short lock and
  puts the ack. The desk never touches the autopilot; the control thread never waits for the desk beyond that
  lock.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import threading
from dataclasses import dataclass
from typing import Any, Protocol

from control.angles import wrap_pi
from control.autopilot import Autopilot, AutopilotConfig
from control.mpc import MpcWeights
from server import schema

log = logging.getLogger(__name__)

MAX_ORDER = 10  # Autopilot.configure_estimator refuses larger orders
Changes = dict[str, schema.Change]  # VehicleConfig field path -> old, new
DEFAULT_ALARMS = schema.AlarmThresholds()


def _change(old: Any, new: Any) -> schema.Change:
    return schema.Change(old=old, new=new)


@dataclass(frozen=True, slots=True)
class PilotSettings:
    """What operator commands set on an autopilot: mode, weights (Eqs. 30-31), reference, manual y_G, estimator.

    Parameters
    ----------
    mode
        ``"auto"``, ``"manual"`` or ``"off"``.
    weights
        ``w1``, ``w2`` of Eqs. (30)-(31), dimensionless.
    ref_yaw_rad
        Reference heading, wrapped to (-pi, pi], rad.
    manual_u_m
        Target y_G of manual mode, m.
    order
        ARX order of the estimator (Eq. 23: 5, Eq. 24: 2).
    forgetting
        RLS forgetting factor lambda in (0, 1] (Eq. 27).
    alarms
        The vehicle's alarm thresholds (not the autopilot's: the vehicle applies them to its alarm monitor).
    """

    mode: schema.Mode
    weights: MpcWeights
    ref_yaw_rad: float
    manual_u_m: float
    order: int
    forgetting: float
    alarms: schema.AlarmThresholds = DEFAULT_ALARMS

    @classmethod
    def of(cls, pilot: Autopilot, alarms: schema.AlarmThresholds | None = None) -> PilotSettings:
        """The settings an autopilot has now (and the vehicle's alarm thresholds, default if not given)."""
        return cls(mode=pilot.mode, weights=pilot.weights, ref_yaw_rad=wrap_pi(pilot.ref_yaw_rad),
                   manual_u_m=pilot.manual_u_m, order=pilot.order, forgetting=pilot.forgetting,
                   alarms=alarms if alarms is not None else DEFAULT_ALARMS)

    def after(self, cmd: schema.Command, config: AutopilotConfig) -> tuple[PilotSettings, Changes]:
        """The settings once ``cmd`` is applied, and its ``changes`` keyed by ``VehicleConfig`` field paths.

        Every field the command addresses is in ``changes``, also when its value does not change.

        Raises
        ------
        ValueError
            Where the autopilot's setter would refuse the value (e.g. a manual y_G beyond ``config.u_max_m``,
            which may be tighter than the schema's 5 mm), with the setter's message.
        """
        rep = dataclasses.replace
        if isinstance(cmd, schema.WeightsCmd):
            weights = MpcWeights(cmd.w1, cmd.w2)  # what Autopilot.set_weights builds (and validates)
            return rep(self, weights=weights), {"w1": _change(self.weights.w1, weights.w1),
                                                "w2": _change(self.weights.w2, weights.w2)}
        if isinstance(cmd, schema.ReferenceCmd):
            if isinstance(cmd.yaw_rad, bool) or not math.isfinite(cmd.yaw_rad):
                raise ValueError(f"reference must be a finite angle in rad, got {cmd.yaw_rad!r}")
            ref = wrap_pi(float(cmd.yaw_rad))
            return rep(self, ref_yaw_rad=ref), {"ref_yaw_rad": _change(self.ref_yaw_rad, ref)}
        if isinstance(cmd, schema.ControllerCmd):
            mode: schema.Mode = "auto" if cmd.enabled else "off"
            return rep(self, mode=mode), {"mode": _change(self.mode, mode)}
        if isinstance(cmd, schema.ManualCmd):
            if not (math.isfinite(cmd.u_m) and abs(cmd.u_m) <= config.u_max_m):
                raise ValueError(f"manual command must satisfy |u| <= {config.u_max_m} m, got {cmd.u_m!r}")
            u = float(cmd.u_m)
            return rep(self, manual_u_m=u, mode="manual"), {"manual_u_m": _change(self.manual_u_m, u),
                                                            "mode": _change(self.mode, "manual")}
        if isinstance(cmd, schema.AlarmsCmd):
            new_th = cmd.thresholds()
            alarms = self.alarms.model_copy(update=new_th)
            return rep(self, alarms=alarms), {f"alarms.{k}": _change(getattr(self.alarms, k), v)
                                              for k, v in new_th.items()}
        return self._after_estimator(cmd, config)

    def _after_estimator(self, cmd: schema.EstimatorCmd, config: AutopilotConfig) -> tuple[PilotSettings, Changes]:
        order = self.order if cmd.order is None else cmd.order
        forgetting = self.forgetting if cmd.forgetting is None else float(cmd.forgetting)
        if order > MAX_ORDER:
            raise ValueError(f"order must be <= {MAX_ORDER}, got {order}")
        # The estimator the autopilot would build: RlsSettings checks the order and lambda in (0, 1].
        dataclasses.replace(config.rls_settings(order), forgetting=forgetting)
        changes: dict[str, schema.Change] = {}
        if cmd.reset:
            changes["estimator.reset"] = _change(False, True)
        if cmd.order is not None:
            changes["estimator.order"] = _change(self.order, order)
        if cmd.forgetting is not None:
            changes["estimator.forgetting"] = _change(self.forgetting, forgetting)
        return dataclasses.replace(self, order=order, forgetting=forgetting), changes


def apply_command(pilot: Autopilot, cmd: schema.Command) -> None:
    """Apply an accepted command to the autopilot (control thread, at the start of a step)."""
    if isinstance(cmd, schema.WeightsCmd):
        pilot.set_weights(cmd.w1, cmd.w2)
    elif isinstance(cmd, schema.ReferenceCmd):
        pilot.set_reference(wrap_pi(cmd.yaw_rad))
    elif isinstance(cmd, schema.ControllerCmd):
        pilot.set_mode("auto" if cmd.enabled else "off")
    elif isinstance(cmd, schema.ManualCmd):
        pilot.set_manual(cmd.u_m)
        pilot.set_mode("manual")
    elif isinstance(cmd, schema.EstimatorCmd):
        pilot.configure_estimator(reset=cmd.reset, order=cmd.order, forgetting=cmd.forgetting)
    # an AlarmsCmd sets nothing on the autopilot: the vehicle applies it to its alarm monitor


class Served(Protocol):
    """What the desk serves: a vehicle that answers the commands queued in its inbox."""

    glider: str

    def serve_commands(self) -> None:
        """Parse, validate and answer the queued commands this step's budget allows."""
        ...


class CommandDesk:
    """One thread that answers every vehicle's commands as they arrive (one desk per process, or per fleet).

    :meth:`ring` is called by a Zenoh callback after it queued a command (or by the control thread when a new
    step renews a vehicle's budget and commands are waiting): it only appends to a deque and sets an event.
    """

    def __init__(self, name: str = "glider-desk") -> None:
        self.name = name
        self._ready: collections.deque[Served] = collections.deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def ring(self, vehicle: Served) -> None:
        """Ask the desk to serve ``vehicle`` (any thread; cheap: a deque append and an event)."""
        self._ready.append(vehicle)
        self._wake.set()

    def start(self) -> CommandDesk:
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("command desk thread did not stop within %.1f s", timeout_s)

    def _run(self) -> None:
        ready, wake = self._ready, self._wake
        while not self._stop.is_set():
            wake.wait()
            wake.clear()  # before draining: a ring during the drain either is drained or wakes the next round
            while ready and not self._stop.is_set():
                vehicle = ready.popleft()
                try:
                    vehicle.serve_commands()
                except Exception:  # a bug answering one vehicle must not stop the desk for the others
                    log.exception("%s: answering commands failed", vehicle.glider)
