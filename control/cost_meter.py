"""The measured cost of one setting, live: what the weights in force have cost since they took effect.

Per control step the meter takes the heading error and the command and keeps

* the work moving the inner mass, Eq. (44) with F_i and Δu_i of Eqs. (45)-(46) (``control.energy``), since
  the setting began and over a trailing window (60 s by default);
* the RMS heading error since the setting began;
* the time spent at the input bound (Eq. 33) or the rate bound (Eq. 34).

Eq. (44)'s term i needs u_i, u_{i+1}, u_{i+2}; it is counted at the step of u_{i+2}, so the first term of a
new setting is the first one whose last command the new weights chose (its older two commands are kept across
a restart). Summed over a command history the terms are exactly ``inner_mass_work_j`` of it. Pure: no clock.
"""
from __future__ import annotations

import math
from collections import deque

from control.energy import INNER_MASS_KG

__all__ = ["CostMeter"]

LIMIT_REL = 1e-9   # within this (relative) of a bound counts as at it


class CostMeter:
    """Running figures of the setting in force; :meth:`step` once per control step, :meth:`restart` when the
    setting changes.

    Parameters
    ----------
    dt_s : float
        Control interval Ts, s.
    u_max_m, du_max_m : float
        Bounds of Eqs. (33)-(34), m.
    window_s : float
        The trailing window of ``energy_window_j``, s.
    glider_mass_kg, inner_mass_kg : float
        m and m_l of Eqs. (45)-(46), kg.
    """

    __slots__ = ("_coef", "_du_lim", "_err2", "_k", "_n", "_since", "_terms", "_u1", "_u2", "_u_lim", "_win",
                 "_win_sum", "dt_s", "energy_j", "limit_steps")

    def __init__(self, dt_s: float, u_max_m: float, du_max_m: float, window_s: float = 60.0,
                 glider_mass_kg: float = 49.193, inner_mass_kg: float = INNER_MASS_KG) -> None:
        if not (dt_s > 0 and u_max_m > 0 and du_max_m > 0 and window_s > 0 and glider_mass_kg > 0
                and inner_mass_kg > 0):
            raise ValueError("dt_s, bounds, window and masses must be > 0")
        ratio = glider_mass_kg / inner_mass_kg
        self._coef = ratio * inner_mass_kg * ratio / dt_s ** 2   # F_i · Δu_i = coef · (second diff) · (first diff)
        self.dt_s = dt_s
        self._u_lim, self._du_lim = u_max_m * (1 - LIMIT_REL), du_max_m * (1 - LIMIT_REL)
        self._win = max(1, round(window_s / dt_s))
        self._terms: deque[float] = deque(maxlen=self._win)
        self._u1: float | None = None   # u_{k-1}
        self._u2: float | None = None   # u_{k-2}
        self.restart(0.0)

    def restart(self, t_s: float) -> None:
        """A new setting takes effect at the step of ``t_s`` (s): every figure starts again."""
        self._since = float(t_s)
        self.energy_j = 0.0
        self._terms.clear()
        self._win_sum = 0.0
        self._k = 0
        self._err2 = 0.0
        self._n = 0
        self.limit_steps = 0

    def step(self, err_rad: float, u_m: float) -> None:
        """One control step: heading error wrap(y - r) (rad; NaN is not counted) and the command u(k) (m)."""
        u1, u2 = self._u1, self._u2
        if u1 is not None and u2 is not None:
            term = abs(self._coef * (u_m - 2.0 * u1 + u2) * (u1 - u2))    # Eqs. (44)-(46)
            self.energy_j += term
            if len(self._terms) == self._win:
                self._win_sum -= self._terms[0]
            self._terms.append(term)
            self._win_sum += term
            self._k += 1
            if self._k % self._win == 0:       # re-sum now and then: no drift from the running subtraction
                self._win_sum = math.fsum(self._terms)
        if math.isfinite(err_rad):
            self._err2 += err_rad * err_rad
            self._n += 1
        if abs(u_m) >= self._u_lim or (u1 is not None and abs(u_m - u1) >= self._du_lim):
            self.limit_steps += 1
        self._u2, self._u1 = u1, u_m

    @property
    def since_t_s(self) -> float:
        """When the setting began, s."""
        return self._since

    @property
    def energy_window_j(self) -> float:
        """Eq. (44) over the trailing window (or since the setting began, if that is later), J.

        A running sum, re-summed exactly (``math.fsum``) at every ``window``-th term of the setting: the
        round-off a large term leaves when it drops out of the window lasts fewer than ``window`` steps."""
        return max(0.0, self._win_sum)

    @property
    def rms_err_rad(self) -> float | None:
        """RMS heading error since the setting began, rad (None before the first finite sample)."""
        return math.sqrt(self._err2 / self._n) if self._n else None

    @property
    def limit_s(self) -> float:
        """Time at the input or rate bound since the setting began, s."""
        return self.limit_steps * self.dt_s
