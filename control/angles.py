"""Heading arithmetic: wrapping and the reference rule of the autopilot.

The controller works on *unwrapped* yaw (a continuous angle that may leave (-π, π]); the compass and the
telemetry give wrapped yaw. The two functions here are the only place where angles are wrapped.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["nearest_equivalent", "unwrap_next", "wrap_pi", "wrap_pi_array"]

_TAU = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to the half-open interval (-π, π].

    Parameters
    ----------
    angle_rad : float
        Any finite angle, rad.

    Returns
    -------
    float
        The equivalent angle in (-π, π], rad. Exactly -π maps to +π. Non-finite input is returned unchanged
        (NaN stays NaN) so that callers can detect it.
    """
    if not math.isfinite(angle_rad):
        return angle_rad
    r = math.remainder(angle_rad, _TAU)  # in [-π, π], exact for |angle| < 2**52 · 2π
    if r <= -math.pi:
        return math.pi
    return r


def wrap_pi_array(angle_rad: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """:func:`wrap_pi` of every element (a new array), equal to it bit for bit.

    ``fmod`` is exact, and so is the one correction into [-π, π] (a subtraction within a factor of two,
    Sterbenz); -π maps to +π, non-finite elements are returned unchanged.
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        r = np.fmod(a, _TAU)
    r = np.where(r > math.pi, r - _TAU, r)
    r = np.where(r < -math.pi, r + _TAU, r)
    r = np.where(r <= -math.pi, math.pi, r)
    return np.where(np.isfinite(a), r, a)


def nearest_equivalent(target_rad: float, current_rad: float) -> float:
    """The angle equivalent to ``target_rad`` (mod 2π) that is nearest to ``current_rad``.

    This is the autopilot's reference rule: a heading from 10° to 350° is a 20° turn, not a 340° one.
    When the two directions are exactly opposite (the difference wraps to exactly π) the rule turns toward
    *increasing* yaw: the result is ``current_rad + π``. That follows from ``wrap_pi`` mapping to (-π, π].

    Parameters
    ----------
    target_rad : float
        Desired heading, rad, wrapped or not.
    current_rad : float
        Current unwrapped yaw, rad.

    Returns
    -------
    float
        ``current_rad + wrap_pi(target_rad - current_rad)``, rad, in (current - π, current + π].
    """
    return current_rad + wrap_pi(target_rad - current_rad)


def unwrap_next(measured_rad: float, previous_unwrapped_rad: float) -> float:
    """Unwrap one new yaw sample against the previous unwrapped value.

    Parameters
    ----------
    measured_rad : float
        New sample, rad (wrapped or not).
    previous_unwrapped_rad : float
        Previous unwrapped yaw, rad.

    Returns
    -------
    float
        The equivalent of ``measured_rad`` nearest to ``previous_unwrapped_rad`` (a jump of more than π between
        two samples, 0.1 s apart, is read as the shorter way round).
    """
    return previous_unwrapped_rad + wrap_pi(measured_rad - previous_unwrapped_rad)   # = nearest_equivalent
