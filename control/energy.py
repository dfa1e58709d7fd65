"""Work done moving the inner mass, Eqs. (44)-(46) of Sec. 5.2."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["INNER_MASS_KG", "inner_mass_work_j"]

#: Mass of the inner movable mass m_l, kg (Sec. 5.2 / Sec. 6: "about 5 kg").
INNER_MASS_KG = 5.0


def inner_mass_work_j(u_m: npt.ArrayLike, glider_mass_kg: float = 49.193, dt_s: float = 0.1,
                      inner_mass_kg: float = INNER_MASS_KG) -> float:
    """Total work of the inner mass for a command history, Eqs. (44)-(46).

    ``W = Σ_i |F_i · Δu_i|`` (Eq. 44) with ``F_i = (m/m_l) · m_l · (u_{i+2} - 2u_{i+1} + u_i) / Ts²`` (Eq. 45;
    the paper's 0.01 is Ts² for Ts = 0.1 s) and ``Δu_i = (m/m_l) · (u_{i+1} - u_i)`` (Eq. 46). The sum runs over
    every ``i`` for which ``u_{i+2}`` exists: N - 2 terms for N samples (the paper's 3998 for 4000).

    Parameters
    ----------
    u_m : array_like
        Command history y_G(t_i), m, one sample per ``dt_s``.
    glider_mass_kg : float
        Total glider mass m, kg (49.193 kg, Sec. 6).
    dt_s : float
        Sample time Ts, s.
    inner_mass_kg : float
        Inner movable mass m_l, kg.

    Returns
    -------
    float
        W_total, J.
    """
    u = np.asarray(u_m, dtype=float).ravel()
    if not (math.isfinite(glider_mass_kg) and glider_mass_kg > 0 and math.isfinite(inner_mass_kg)
            and inner_mass_kg > 0 and math.isfinite(dt_s) and dt_s > 0):
        raise ValueError("masses and dt_s must be finite and > 0")
    if not np.all(np.isfinite(u)):
        raise ValueError("command history must be finite")
    if u.size < 3:
        return 0.0
    ratio = glider_mass_kg / inner_mass_kg
    force_n = ratio * inner_mass_kg * (u[2:] - 2.0 * u[1:-1] + u[:-2]) / dt_s**2   # Eq. (45)
    disp_m = ratio * (u[1:-1] - u[:-2])                                              # Eq. (46)
    return float(np.sum(np.abs(force_n * disp_m)))                                   # Eq. (44)
