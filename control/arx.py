"""ARX structure of the yaw dynamics, Eqs. (23)-(24) and (26).

The model of order ``n`` (``na = nb = n``) is Eq. (23)::

    y(k) = Σ_{i=1..n} b_i u(k-i) - Σ_{i=1..n} a_i y(k-i)

with the parameter vector ``θ = [-a_1 … -a_n, b_1 … b_n]`` (Sec. 2.3, θ = [-Aᵀ, Bᵀ]ᵀ) and the regression vector
of Eq. (26), ``Ψ(k) = [y(k-1) … y(k-n), u(k-1) … u(k-n)]``, so that ``ŷ(k) = Ψᵀ(k) θ``.
``y`` is unwrapped yaw in rad and ``u`` the moving-mass offset ``y_G`` in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import signal

__all__ = [
    "FS_DEN",
    "FS_NUM",
    "PRINTED_FZ_THETA",
    "TABLE4_THETA",
    "TABLE6_THETA",
    "ArxHistory",
    "ArxModel",
    "ArxPlant",
    "paper_fs_zoh",
    "regression_vector",
]

FloatArray = npt.NDArray[np.float64]

#: Numerator of the paper's F(s), Eq. (21): yaw (rad) over y_G (m).
FS_NUM: tuple[float, ...] = (-25.38, -253.2, -140.6, -2.998)
#: Denominator of the paper's F(s), Eq. (21).
FS_DEN: tuple[float, ...] = (1.0, 12.55, 27.34, 13.69, 1.194, 0.0)

#: θ of the printed, rounded F(z) of Eq. (22)/(23). Do not use it as a plant: it has a spurious double pole at 1.
PRINTED_FZ_THETA: tuple[float, ...] = (
    4.128, -6.677, 5.255, -1.991, 0.285,
    -0.117, 0.1655, 0.05169, -0.13991, 0.03964,
)
#: θ from Table 4 (Sec. 5.1, processor-in-loop), the start of the paper's Sec. 5.2 runs.
#: Table 4 labels its input coefficients b0…b4; they are read as b1…b5 (Eq. 23 has no b0).
TABLE4_THETA: tuple[float, ...] = (
    0.58, 0.37, 0.18, 0.0095, -0.16,
    -0.080, -0.17, -0.17, -0.13, -0.093,
)
#: θ from Table 6 (Sec. 6, lake calibration), the start of the lake steering run.
TABLE6_THETA: tuple[float, ...] = (
    0.29, 0.25, 0.20, 0.15, 0.11,
    -0.067, -0.067, -0.066, -0.065, -0.064,
)


@dataclass(frozen=True, slots=True)
class ArxModel:
    """ARX model of Eq. (23) with ``na = nb = order``.

    Parameters
    ----------
    a : tuple of float
        Output coefficients ``a_1 … a_n`` (dimensionless).
    b : tuple of float
        Input coefficients ``b_1 … b_n``, rad/m.
    """

    a: tuple[float, ...]
    b: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.a) != len(self.b) or len(self.a) < 1:
            raise ValueError(f"need na = nb >= 1, got {len(self.a)} and {len(self.b)}")
        if not all(math.isfinite(v) for v in (*self.a, *self.b)):
            raise ValueError("ARX coefficients must be finite")

    @property
    def order(self) -> int:
        """Model order ``n``."""
        return len(self.a)

    @property
    def theta(self) -> FloatArray:
        """Parameter vector ``θ = [-a, b]`` of Sec. 2.3, a new array."""
        return np.concatenate([-np.asarray(self.a, dtype=float), np.asarray(self.b, dtype=float)])

    @classmethod
    def from_theta(cls, theta: npt.ArrayLike) -> ArxModel:
        """Build from ``θ = [-a_1 … -a_n, b_1 … b_n]`` (length ``2n``)."""
        t = np.asarray(theta, dtype=float).ravel()
        if t.size % 2 or t.size == 0:
            raise ValueError(f"θ must have even length 2n, got {t.size}")
        n = t.size // 2
        return cls(a=tuple(float(-v) for v in t[:n]), b=tuple(float(v) for v in t[n:]))

    def simulate(self, u_m: npt.ArrayLike, y0_rad: npt.ArrayLike | None = None,
                 u0_m: npt.ArrayLike | None = None) -> FloatArray:
        """Run Eq. (23) forward over a given input sequence, a plain reference loop (tests use it).

        Parameters
        ----------
        u_m : array_like
            Inputs ``u(0) … u(N-1)``, m.
        y0_rad, u0_m : array_like, optional
            Past values ``[y(-1), …, y(-n)]`` and ``[u(-1), …, u(-n)]`` (most recent first); zero by default.

        Returns
        -------
        ndarray
            Outputs ``y(0) … y(N-1)``, rad; ``y(k)`` depends on ``u(k-1)`` and earlier.
        """
        n = self.order
        u = np.asarray(u_m, dtype=float)
        yp = list(np.zeros(n) if y0_rad is None else np.asarray(y0_rad, dtype=float))
        up = list(np.zeros(n) if u0_m is None else np.asarray(u0_m, dtype=float))
        out = np.empty(u.size)
        for k in range(u.size):
            y = sum(self.b[i] * up[i] for i in range(n)) - sum(self.a[i] * yp[i] for i in range(n))
            out[k] = y
            yp = [y, *yp[:-1]]
            up = [float(u[k]), *up[:-1]]
        return out


class ArxPlant:
    """Eq. (23) as a plant advanced one interval at a time: the linear test plant of the tests and benches.

    Parameters
    ----------
    model : ArxModel
        The plant (e.g. ``paper_fs_zoh()``).
    y0_rad : float
        Output at rest before the first step, rad (all past outputs; past inputs are zero).
    """

    __slots__ = ("_uh", "_yh", "model")

    def __init__(self, model: ArxModel, y0_rad: float = 0.0) -> None:
        self.model = model
        self._yh = [float(y0_rad)] * model.order   # y(k), y(k-1), … most recent first
        self._uh = [0.0] * model.order             # u(k-1), u(k-2), …

    @property
    def yaw_rad(self) -> float:
        """The current output y(k), rad."""
        return self._yh[0]

    def step(self, u_m: float) -> None:
        """Hold ``u(k) = u_m`` (m) over the interval; afterwards ``yaw_rad`` is y(k+1) of Eq. (23)."""
        a, b, n = self.model.a, self.model.b, self.model.order
        self._uh = [u_m, *self._uh[:-1]]
        y = sum(b[j] * self._uh[j] for j in range(n)) - sum(a[j] * self._yh[j] for j in range(n))
        self._yh = [y, *self._yh[:-1]]


def regression_vector(y_past_rad: npt.ArrayLike, u_past_m: npt.ArrayLike) -> FloatArray:
    """Regression vector of Eq. (26), ``Ψ(k) = [y(k-1) … y(k-n), u(k-1) … u(k-n)]``.

    Parameters
    ----------
    y_past_rad : array_like
        ``[y(k-1), …, y(k-n)]``, rad, most recent first.
    u_past_m : array_like
        ``[u(k-1), …, u(k-n)]``, m, most recent first.
    """
    y = np.asarray(y_past_rad, dtype=float).ravel()
    u = np.asarray(u_past_m, dtype=float).ravel()
    if y.size != u.size:
        raise ValueError(f"need as many past outputs as inputs, got {y.size} and {u.size}")
    return np.concatenate([y, u])


class ArxHistory:
    """Past outputs and inputs, most recent first, kept in place for the regression vector of Eq. (26).

    ``psi`` is a view of length ``2n`` laid out exactly as Ψ of Eq. (26); ``push`` shifts it in place (no
    allocation), so the estimator and the MPC can read it every step.

    Parameters
    ----------
    order : int
        ``n``.
    """

    __slots__ = ("_buf", "_dst", "_src", "order", "psi", "u_past", "y_past")

    def __init__(self, order: int) -> None:
        if order < 1:
            raise ValueError(f"order must be >= 1, got {order}")
        self.order = order
        self._buf = np.zeros(2 * order)
        self.psi: FloatArray = self._buf
        self.y_past: FloatArray = self._buf[:order]   # y(k-1) … y(k-n) before the push of y(k)
        self.u_past: FloatArray = self._buf[order:]   # u(k-1) … u(k-n)
        self._dst, self._src = self._buf[1:], self._buf[:-1]   # the shift's views, made once

    def push(self, y_rad: float, u_m: float) -> None:
        """Shift in the newest pair: after ``push(y(k), u(k))`` ``psi`` is Ψ(k+1)."""
        buf = self._buf
        self._dst[...] = self._src  # shifts both halves (overlap-safe); y(k-n) lands in the u(k-1) slot, set next
        buf[0] = y_rad
        buf[self.order] = u_m

    def fill(self, y_past_rad: npt.ArrayLike, u_past_m: npt.ArrayLike) -> None:
        """Set the whole history (most recent first); shorter sequences are padded with their last value."""
        n = self.order
        for dst, src in ((self.y_past, y_past_rad), (self.u_past, u_past_m)):
            s = np.asarray(src, dtype=float).ravel()
            if s.size == 0:
                dst[:] = 0.0
            else:
                m = min(n, s.size)
                dst[:m] = s[:m]
                dst[m:] = s[m - 1]


def paper_fs_zoh(dt_s: float = 0.1) -> ArxModel:
    """Exact zero-order-hold discretization of the paper's F(s), Eq. (21), as an ARX model of order 5.

    This is the linear test plant and the reference for the estimator tests. It reproduces the printed F(z)
    of Eq. (22) to its four digits but keeps the pole pair at 1 and ≈0.989 apart (the rounded print merges
    them into a double pole at 1).

    Parameters
    ----------
    dt_s : float
        Sample time Ts, s (the paper: 0.1 s).
    """
    num, den, _ = signal.cont2discrete((list(FS_NUM), list(FS_DEN)), dt_s, method="zoh")
    num = np.ravel(num)
    if abs(num[0]) > 1e-12 * float(np.max(np.abs(num))):
        raise ArithmeticError("ZOH of a strictly proper F(s) must have no direct term")
    den = np.ravel(den) / den[0]
    return ArxModel(a=tuple(float(v) for v in den[1:]), b=tuple(float(v) for v in num[1:]))
