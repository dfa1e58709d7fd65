"""Recursive least squares estimator of the ARX parameters, Eqs. (25)-(28).

Implements, with a forgetting factor λ ∈ (0, 1] (λ = 1 is the paper)::

    ŷ(k) = Ψᵀ(k) θ̂(k-1)                                   (26)
    K(k) = P(k-1) Ψ(k) / (λ + Ψᵀ(k) P(k-1) Ψ(k))          (27)
    θ̂(k) = θ̂(k-1) + K(k) [y(k) - ŷ(k)]                     (25)
    P(k) = [I - K(k) Ψᵀ(k)] P(k-1) / λ                    (28)

Eq. (28) is printed as ``[1 - Kᵀ(k)Ψ(k)] P(k-1)``, a scalar times P; that is not RLS (it would shrink P
uniformly). We implement the matrix form above, which is what Eq. (27) requires.

Numerics: P is carried as a square-root factor ``P = S Sᵀ`` and updated by Potter's algorithm::

    φ = Sᵀ Ψ,   α = λ + φᵀφ,   K = S φ / α,   S ← (S - K φᵀ / (1 + sqrt(λ/α))) / sqrt(λ)

which is algebraically Eqs. (27)-(28) (expand ``S (I - c φφᵀ)² Sᵀ`` with ``c = 1/(α + sqrt(λα))``) but keeps P
symmetric and positive semi-definite by construction and keeps full precision with a large P(0). With this
plant the standard form cannot: the ARX(5,5) regressors are nearly collinear (poles and zeros of F(z) almost
cancel), so identifying it to round-off needs a P(0) of order 1e20 or more, where ``P - PΨΨᵀP/α`` cancels
catastrophically (see docs/control.md).

Guards (counted in ``skipped``/``resets``/``theta_resets`` and reported through ``notice``):

* a sample with a non-finite ``y`` or Ψ is skipped;
* a non-finite θ̂ (however it came about) is reset to θ(0) with P = ``p0 I`` at the next update (counted in
  ``theta_resets``, notice "estimate reset to θ(0)"): it would otherwise make every prediction non-finite, every
  sample skipped, and the MPC hold until an operator reset it;
* a non-finite factor, or a numerically rank-deficient one (checked every ``check_every`` updates), resets P;
* covariance wind-up: with λ < 1, P grows by 1/λ per step in every direction the regressors do not excite. On
  this plant a *well-excited* P is also huge (trace 1e14-1e17 at λ = 0.95: the ARX(5,5) regressors are nearly
  collinear), so a bound on trace(P) alone cannot tell the two apart (it reset 13 times in 400 s of Sec. 5.1
  excitation, each reset costing prediction accuracy). The guard therefore resets P only when trace(P) exceeds
  ``trace_max`` *and* the last ``check_every`` regressors carry no information in some direction: their
  smallest singular value is below ``excitation_tol`` times their largest (excited data of this plant: 5e-9;
  a constant command: 3e-45; docs/control.md, *Estimator guards*).

Symmetry cannot be lost: P is only ever formed as ``S Sᵀ``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import blas

__all__ = ["RlsEstimator", "RlsSettings"]

_ddot, _dgemv, _daxpy, _dger, _dscal = blas.ddot, blas.dgemv, blas.daxpy, blas.dger, blas.dscal

FloatArray = npt.NDArray[np.float64]


def _check_forgetting(forgetting: float) -> None:
    """Raise ValueError unless the forgetting factor λ lies in (0, 1]."""
    if not (0.0 < forgetting <= 1.0):
        raise ValueError(f"forgetting factor must lie in (0, 1], got {forgetting}")


@dataclass(frozen=True, slots=True)
class RlsSettings:
    """Settings of the estimator.

    Parameters
    ----------
    order : int
        ARX order ``n`` (``2n`` parameters).
    p0 : float
        Initial covariance ``P(0) = p0 I`` (the paper: 1000), also the value a reset returns to.
    theta0 : tuple of float or None
        Initial ``θ = [-a, b]`` (length ``2n``); ``None`` is the paper's zero vector.
    forgetting : float
        λ ∈ (0, 1]; 1 is the paper (no forgetting).
    trace_max : float or None
        Above this trace(P) the covariance is reset if the recent regressors do not excite every direction
        (wind-up); None means ``1e6 · 2n · p0``.
    check_every : int
        Run the rank test of the factor every this many updates; also the length of the regressor window of
        the wind-up test.
    excitation_tol : float
        The recent regressors excite every direction when their smallest singular value is at least this
        fraction of their largest.
    """

    order: int = 5
    p0: float = 1000.0
    theta0: tuple[float, ...] | None = None
    forgetting: float = 1.0
    trace_max: float | None = None
    check_every: int = 100
    excitation_tol: float = 1e-12

    def __post_init__(self) -> None:
        if not (isinstance(self.order, int) and self.order >= 1):
            raise ValueError(f"order must be an int >= 1, got {self.order!r}")
        if not (math.isfinite(self.p0) and self.p0 > 0.0):
            raise ValueError(f"p0 must be finite and > 0, got {self.p0}")
        _check_forgetting(self.forgetting)
        if self.theta0 is not None:
            if len(self.theta0) != 2 * self.order:
                raise ValueError(f"theta0 needs {2 * self.order} values for order {self.order}, "
                                 f"got {len(self.theta0)}")
            if not all(math.isfinite(v) for v in self.theta0):
                raise ValueError("theta0 must be finite")
        if self.trace_max is not None and not (
                math.isfinite(self.trace_max) and self.trace_max > 2 * self.order * self.p0):
            raise ValueError(f"trace_max must exceed the initial trace {2 * self.order * self.p0}")
        if not (isinstance(self.check_every, int) and self.check_every >= 1):
            raise ValueError(f"check_every must be an int >= 1, got {self.check_every!r}")
        if not (0.0 < self.excitation_tol < 1.0):
            raise ValueError(f"excitation_tol must lie in (0, 1), got {self.excitation_tol}")

    @property
    def trace_limit(self) -> float:
        """The effective wind-up limit on trace(P)."""
        return self.trace_max if self.trace_max is not None else 1e6 * 2 * self.order * self.p0


class RlsEstimator:
    """Online estimator of ``θ = [-a, b]`` (Eqs. 25-28); ``update`` is the only mutator of the estimate.

    Attributes (read them, do not assign)
    ----------
    theta : ndarray
        Current estimate θ̂(k), length ``2n``.
    pred : float or None
        A-priori prediction ŷ(k) of the last sample (Eq. 26), rad.
    err : float or None
        Prediction error ``y(k) - ŷ(k)`` of the last sample, rad.
    skipped : int
        Samples skipped because ``y`` or Ψ was not finite.
    resets : int
        Covariance resets so far (guards only, not ``reset()`` calls).
    theta_resets : int
        Automatic resets of a non-finite θ̂ to θ(0) so far (each also resets P; not counted in ``resets``).
    notice : str or None
        What the guards did in the last update, else None.
    """

    __slots__ = ("_S", "_n_window", "_s_flat", "_since_check", "_trace", "_trace_limit", "_window", "adapting",
                 "err", "forgetting", "notice", "pred", "resets", "settings", "skipped", "theta", "theta_resets")

    def __init__(self, settings: RlsSettings | None = None, *, adapting: bool = True) -> None:
        self.settings = settings if settings is not None else RlsSettings()
        m = 2 * self.settings.order
        self.theta: FloatArray = np.zeros(m)
        self._S: FloatArray = np.zeros((m, m), order="F")
        self._s_flat = self._S.reshape(-1, order="F")          # a view: ‖S‖²_F and scaling in one call
        self._trace_limit = self.settings.trace_limit
        self._trace = 0.0
        self.forgetting = self.settings.forgetting
        self.adapting = adapting
        self.skipped = 0
        self.resets = 0
        self.theta_resets = 0
        self._window = np.zeros((self.settings.check_every, m))   # the last regressors, a ring
        self._n_window = 0                                      # regressors in it since the last reset
        self.pred: float | None = None
        self.err: float | None = None
        self.notice: str | None = None
        self._since_check = 0
        self.reset()

    @property
    def order(self) -> int:
        """ARX order ``n``."""
        return self.settings.order

    @property
    def P(self) -> FloatArray:
        """Covariance P(k) = S Sᵀ, a new array."""
        return self._S @ self._S.T

    @property
    def cov_trace(self) -> float:
        """trace(P(k)) = ‖S‖²_F."""
        return self._trace

    def reset(self) -> None:
        """Return θ̂ to ``theta0`` (or 0) and P to ``p0 I``; counters are kept."""
        self._reset_theta()
        self._reset_cov()

    def set_forgetting(self, forgetting: float) -> None:
        """Change λ ∈ (0, 1]; applies at the next update."""
        _check_forgetting(forgetting)
        self.forgetting = float(forgetting)

    def predict(self, psi: FloatArray) -> float:
        """``Ψᵀ θ̂``, Eq. (26)."""
        return float(psi @ self.theta)

    def observe(self, psi: FloatArray, y: float) -> None:
        """Compute the prediction and its error for ``y(k)`` without learning from it (not counted)."""
        self.notice = None
        pred = self.predict(psi)
        self.pred = pred if math.isfinite(pred) else None
        self.err = y - pred if (math.isfinite(pred) and math.isfinite(y)) else None

    def update(self, psi: FloatArray, y: float) -> None:
        """Process one sample ``y(k)`` with its regression vector ``Ψ(k)`` (Eqs. 25-28).

        The prediction and its error are computed even when adaptation is off; θ̂ and P change only when
        ``adapting``. Non-finite data are skipped (counted in ``skipped``) and leave the estimate untouched.
        """
        self.notice = None
        pred = _ddot(psi, self.theta)                         # Eq. (26)
        if not math.isfinite(pred) and not math.isfinite(_ddot(self.theta, self.theta)):
            self._repair_theta()
            pred = _ddot(psi, self.theta)
        if not (math.isfinite(pred) and math.isfinite(y)):
            self.pred = pred if math.isfinite(pred) else None
            self.err = None
            self.skipped += 1
            self.notice = "skipped non-finite sample"
            return
        self.pred = pred
        err = y - pred
        self.err = err
        if not self.adapting:
            return
        lam = self.forgetting
        if lam != 1.0:                                        # wind-up needs forgetting: only then the window
            self._window[self._n_window % self._window.shape[0]] = psi
            self._n_window += 1
        S = self._S                                           # Fortran-ordered: BLAS updates it in place
        phi = _dgemv(1.0, S, psi, 0.0, None, 0, 1, 0, 1, 1)  # φ = Sᵀ Ψ (positional: keywords cost 0.3 µs)
        alpha = lam + _ddot(phi, phi)                         # λ + Ψᵀ P Ψ
        K = _dgemv(1.0, S, phi)                               # P Ψ; Eq. (27): K = P Ψ / α
        theta = self.theta
        if _daxpy(K, theta, K.shape[0], err / alpha) is not theta:   # Eq. (25), θ += K e / α in place
            raise AssertionError("daxpy did not update θ in place")
        # Eq. (28) in square-root form: S ← S - K φᵀ / (α + sqrt(λα)), a rank-one update in place
        if _dger(-1.0 / (alpha + math.sqrt(lam * alpha)), K, phi, 1, 1, S, 0, 0, 1) is not S:   # overwrite_a
            raise AssertionError("dger did not update S in place")
        sf = self._s_flat
        if lam != 1.0:
            _dscal(1.0 / math.sqrt(lam), sf)
        # guards (inline: this runs every step)
        tr = _ddot(sf, sf)                                    # trace(P) = ‖S‖²_F
        self._trace = tr
        if tr <= self._trace_limit and math.isfinite(_ddot(theta, theta)) and \
                self._since_check < self.settings.check_every - 1:
            self._since_check += 1
            return
        self._guard(tr)

    def _guard(self, tr: float) -> None:
        if not math.isfinite(_ddot(self.theta, self.theta)):
            self._repair_theta()
            return
        if not math.isfinite(tr):
            self._reset_cov("covariance reset: non-finite")
            return
        if tr > self._trace_limit and self._n_window >= self._window.shape[0] and \
                self._since_check % self._window.shape[0] == 0:
            sv = np.linalg.svd(self._window, compute_uv=False)
            if not (sv[0] > 0.0 and sv[-1] >= self.settings.excitation_tol * sv[0]):
                self._reset_cov(f"covariance reset: trace {tr:.3g} > {self._trace_limit:.3g} without "
                                f"excitation (regressor σ_min/σ_max {sv[-1] / max(sv[0], 1e-300):.2g})")
                return
        self._since_check += 1
        if self._since_check >= self.settings.check_every:
            self._since_check = 0
            sv = np.linalg.svd(self._S, compute_uv=False)
            if not sv[-1] > 1e-15 * sv[0]:
                self._reset_cov(f"covariance reset: not positive definite (cond(S) {sv[0] / sv[-1]:.3g})")

    def _repair_theta(self) -> None:
        """θ̂ is not finite: back to θ(0) and P(0), counted and reported."""
        self._reset_theta()
        self._reset_cov()
        self.theta_resets += 1
        self.notice = "estimate reset to θ(0): θ̂ was not finite"

    def _reset_theta(self) -> None:
        s = self.settings
        self.theta[:] = 0.0 if s.theta0 is None else s.theta0

    def _reset_cov(self, notice: str | None = None) -> None:
        m = self._S.shape[0]
        self._S[:] = 0.0
        self._S[np.arange(m), np.arange(m)] = math.sqrt(self.settings.p0)
        self._trace = float(np.vdot(self._S, self._S))
        self._since_check = 0
        self._n_window = 0
        if notice is not None:
            self.resets += 1
            self.notice = notice
