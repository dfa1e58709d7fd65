"""The vehicle's control alarms: raised by the party that knows, once, and cleared as soon as the cause ends.

:class:`AlarmMonitor` is stepped once per control step with what the step did (the autopilot's command and
status, the measured yaw and depth) and returns the transitions: an alarm raised (``active=True``) or cleared.
It holds only timers and counters, no clock: time is the step's ``t_s``. The thresholds are the glider's
:class:`server.schema.AlarmThresholds`, changed by an ``alarms`` command at a step boundary.

=================  ========  ====================================================================================
alarm              level     raised when
=================  ========  ====================================================================================
``solver_hold``    warning   the MPC held its last command ``solver_hold_steps`` steps in a row
``input_saturated`` warning  |y_G| at its limit (Eq. 33) for ``saturated_s``
``heading_error``  warning   in auto mode, |yaw - reference| beyond ``heading_error_deg`` for ``heading_error_s``
``depth_limit``    critical  the depth beyond the dive's maximum depth
``estimator_reset`` warning  the estimator reset a non-finite θ̂ to θ(0); cleared ``estimator_reset_s`` after
                             the last reset (the diverged estimate was repaired then: the alarm says it happened)
``link_degraded``  critical  a hardware bridge's serial link: the port closed, the autopilot on hold for stale
                             data, or at least ``LINK_ERRORS`` link errors (bad checksums, garbage, command
                             timeouts, naks, unsent sentences) within ``LINK_WINDOW_S``
=================  ========  ====================================================================================
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from control.angles import wrap_pi
from server import schema

LINK_ERRORS = 5  # link errors within LINK_WINDOW_S that make a link degraded
LINK_WINDOW_S = 10.0
SATURATION_TOL_M = 1e-9  # |u| this close to the limit counts as at the limit (the MPC returns the bound itself)


@dataclass(frozen=True, slots=True)
class AlarmChange:
    """One transition: ``alarm`` raised (``active``) or cleared, with a sentence for the operator."""

    alarm: schema.AlarmId
    level: schema.AlarmLevel
    active: bool
    detail: str


class AlarmMonitor:
    """Timers of the control alarms of one vehicle (control thread only).

    Parameters
    ----------
    thresholds
        When each alarm is raised.
    u_max_m
        The limit of |y_G|, m (Eq. 33).
    max_depth_m
        The dive's maximum depth, m.
    """

    def __init__(self, thresholds: schema.AlarmThresholds, *, u_max_m: float, max_depth_m: float) -> None:
        self.thresholds = thresholds
        self.u_max_m = u_max_m
        self.max_depth_m = max_depth_m
        self.active: dict[schema.AlarmId, str] = {}  # alarm -> the detail it was raised with
        self._held_steps = 0
        self._saturated_since: float | None = None
        self._off_heading_since: float | None = None
        self._resets = 0
        self._last_reset_s: float | None = None
        self._link_errors: deque[tuple[float, int]] = deque()  # (t_s, running error count) over the window

    def step(self, *, t_s: float, u_m: float, mode: schema.Mode, mpc_status: str, yaw_rad: float,
             ref_yaw_rad: float, depth_m: float | None, estimate_resets: int = 0) -> list[AlarmChange]:
        """Update every timer with control step ``t_s`` and return the alarms raised or cleared by it.

        ``estimate_resets`` is the vehicle's running count of automatic θ̂ resets (``Counters.estimate_resets``).
        """
        th = self.thresholds
        if estimate_resets > self._resets:
            self._last_reset_s = t_s
        self._resets = estimate_resets
        self._held_steps = self._held_steps + 1 if mpc_status == "held" else 0
        saturated = abs(u_m) >= self.u_max_m - SATURATION_TOL_M
        self._saturated_since = (self._saturated_since if self._saturated_since is not None else t_s) \
            if saturated else None
        err_deg = math.degrees(abs(wrap_pi(yaw_rad - ref_yaw_rad)))
        off = mode == "auto" and err_deg > th.heading_error_deg
        self._off_heading_since = (self._off_heading_since if self._off_heading_since is not None else t_s) \
            if off else None
        causes: dict[schema.AlarmId, str | None] = {
            "solver_hold": f"the MPC held its last command {self._held_steps} steps in a row"
            if self._held_steps >= th.solver_hold_steps else None,
            "input_saturated": f"y_G at its limit ({u_m * 1e3:+.2f} mm) for {t_s - self._saturated_since:.1f} s"
            if self._saturated_since is not None and t_s - self._saturated_since >= th.saturated_s else None,
            "heading_error": f"heading {err_deg:.1f}° off the reference for {t_s - self._off_heading_since:.1f} s"
            if self._off_heading_since is not None and t_s - self._off_heading_since >= th.heading_error_s
            else None,
            "depth_limit": f"depth {depth_m:.1f} m beyond the maximum {self.max_depth_m:.1f} m"
            if depth_m is not None and depth_m > self.max_depth_m else None,
            "estimator_reset": f"the estimate θ̂ was not finite and was reset to θ(0) ({estimate_resets} so far)"
            if self._last_reset_s is not None and t_s - self._last_reset_s < th.estimator_reset_s else None,
        }
        return [change for alarm, cause in causes.items() if (change := self._transition(alarm, cause))]

    def link(self, *, t_s: float, link: schema.Link | None, on_hold: bool) -> list[AlarmChange]:
        """Step the ``link_degraded`` alarm (every step, also those on hold; nothing without a link)."""
        if link is None:
            return []
        errors = link.bad_checksums + link.garbage + link.timeouts + link.naks + link.unsent
        window = self._link_errors
        window.append((t_s, errors))
        while window and window[0][0] < t_s - LINK_WINDOW_S:
            window.popleft()
        recent = errors - window[0][1]
        causes = ([] if link.connected else ["the port is closed"]) + (
            ["the autopilot is on hold: no fresh measurement"] if on_hold else []) + (
            [f"{recent} link errors in {LINK_WINDOW_S:g} s"] if recent >= LINK_ERRORS else [])
        change = self._transition("link_degraded", "; ".join(causes) if causes else None)
        return [change] if change else []

    def _transition(self, alarm: schema.AlarmId, cause: str | None) -> AlarmChange | None:
        was = alarm in self.active
        if cause is not None and not was:
            self.active[alarm] = cause
            return AlarmChange(alarm, schema.ALARM_LEVELS[alarm], True, cause)
        if cause is None and was:
            raised = self.active.pop(alarm)
            return AlarmChange(alarm, schema.ALARM_LEVELS[alarm], False, f"cleared (raised: {raised})")
        return None
