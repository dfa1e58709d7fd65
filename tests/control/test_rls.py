"""RLS estimator, Eqs. (25)-(28), and its guards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.arx import TABLE4_THETA, ArxHistory, ArxModel, paper_fs_zoh
from control.rls import RlsEstimator, RlsSettings


def _excited_run(model: ArxModel, n: int, seed: int, amp_m: float = 1.5e-3) -> tuple[np.ndarray, np.ndarray]:
    """Sec. 5.1 excitation: u uniform on ±1.5 mm each step; noise-free outputs of ``model``."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-amp_m, amp_m, n)
    return u, model.simulate(u)


def _identify(model: ArxModel, est: RlsEstimator, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    hist = ArxHistory(model.order)
    errs = np.empty(u.size)
    for k in range(u.size):
        est.update(hist.psi, y[k])
        errs[k] = est.err if est.err is not None else np.nan
        hist.push(y[k], u[k])
    return errs


def test_identifies_exact_zoh_of_fs_to_round_off() -> None:
    """Noise-free data from the exact ZOH of F(s), Sec. 5.1 excitation: the a-priori prediction error falls
    to round-off. P(0) must be large: the regressors are nearly collinear (the smallest singular value of the
    data matrix is ~3e-8), so P(0) = 1000 I keeps a prior bias for a long time (see test below)."""
    plant = paper_fs_zoh()
    u, y = _excited_run(plant, 4000, seed=1)
    est = RlsEstimator(RlsSettings(order=5, p0=1e24))
    errs = _identify(plant, est, u, y)
    scale = float(np.max(np.abs(y)))
    assert np.max(np.abs(errs[-1000:])) < 1e-13 * scale
    assert np.max(np.abs(errs[:20])) > 1e-6 * scale           # it did have to learn
    np.testing.assert_allclose(est.theta, plant.theta, rtol=0, atol=1e-6)
    assert est.skipped == 0 and est.resets == 0


def test_paper_prior_learns_slowly_in_si_units() -> None:
    """θ(0) = 0, P(0) = 1000 I (the paper): the prediction error does fall, but stays far above round-off
    after 400 s, because u ~ 1e-3 m makes the prior dominate the b coefficients. Pins the default."""
    plant = paper_fs_zoh()
    u, y = _excited_run(plant, 4000, seed=1)
    est = RlsEstimator()
    assert est.settings.p0 == 1000.0 and not np.any(est.theta)
    errs = _identify(plant, est, u, y)
    rms_first = float(np.sqrt(np.mean(errs[5:200] ** 2)))
    rms_last = float(np.sqrt(np.mean(errs[-1000:] ** 2)))
    assert 1e-7 < rms_last < rms_first


def test_second_order_structure_identified() -> None:
    plant = ArxModel(a=(-1.6, 0.64), b=(0.05, 0.03))
    u, y = _excited_run(plant, 600, seed=3)
    est = RlsEstimator(RlsSettings(order=2, p0=1e24))
    errs = _identify(plant, est, u, y)
    assert np.max(np.abs(errs[-100:])) < 1e-12 * np.max(np.abs(y))
    np.testing.assert_allclose(est.theta, plant.theta, atol=1e-8)


def test_square_root_update_equals_eqs_27_28() -> None:
    """Potter's square-root update is Eqs. (25)-(28) (with λ): compare with the literal covariance form."""
    rng = np.random.default_rng(7)
    for lam in (1.0, 0.95):
        est = RlsEstimator(RlsSettings(order=2, p0=10.0, forgetting=lam))
        theta = np.zeros(4)
        P = 10.0 * np.eye(4)
        for _ in range(30):
            psi = rng.normal(size=4)
            y = float(rng.normal())
            yhat = psi @ theta                                       # Eq. (26)
            K = P @ psi / (lam + psi @ P @ psi)                      # Eq. (27)
            theta = theta + K * (y - yhat)                           # Eq. (25)
            P = (np.eye(4) - np.outer(K, psi)) @ P / lam             # Eq. (28)
            est.update(psi, y)
            assert est.pred == pytest.approx(yhat, rel=1e-10, abs=1e-12)
        np.testing.assert_allclose(est.theta, theta, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(est.P, P, rtol=1e-8, atol=1e-10)
        assert est.cov_trace == pytest.approx(np.trace(P), rel=1e-9)
        np.testing.assert_array_equal(est.P, est.P.T)                # symmetric by construction


def test_start_parameters_and_reset() -> None:
    est = RlsEstimator(RlsSettings(order=5, theta0=TABLE4_THETA))
    np.testing.assert_array_equal(est.theta, TABLE4_THETA)
    assert est.cov_trace == pytest.approx(10 * 1000.0)
    est.update(np.full(10, 0.1), 1.0)
    assert not np.array_equal(est.theta, TABLE4_THETA)
    est.reset()
    np.testing.assert_array_equal(est.theta, TABLE4_THETA)
    np.testing.assert_allclose(est.P, 1000.0 * np.eye(10))
    with pytest.raises(ValueError):
        RlsSettings(order=2, theta0=TABLE4_THETA)
    with pytest.raises(ValueError):
        RlsSettings(forgetting=0.0)
    with pytest.raises(ValueError):
        RlsSettings(forgetting=1.01)
    with pytest.raises(ValueError):                           # was never checked (dead code after a return)
        RlsSettings(check_every=0)


def test_non_finite_samples_are_skipped_and_counted() -> None:
    est = RlsEstimator(RlsSettings(order=2))
    est.update(np.array([0.1, 0.2, 0.01, 0.02]), 0.5)
    theta, tr = est.theta.copy(), est.cov_trace
    est.update(np.array([0.1, 0.2, 0.01, 0.02]), math.nan)
    est.update(np.array([math.inf, 0.2, 0.01, 0.02]), 0.3)
    assert est.skipped == 2
    assert est.notice is not None and "non-finite" in est.notice
    np.testing.assert_array_equal(est.theta, theta)
    assert est.cov_trace == tr


def test_adaptation_off_predicts_without_learning() -> None:
    est = RlsEstimator(RlsSettings(order=2, theta0=(0.5, 0.0, 1.0, 0.0)), adapting=False)
    psi = np.array([1.0, 0.0, 0.2, 0.0])
    est.update(psi, 2.0)
    assert est.pred == pytest.approx(0.7)
    assert est.err == pytest.approx(1.3)
    np.testing.assert_array_equal(est.theta, (0.5, 0.0, 1.0, 0.0))


def test_covariance_windup_without_excitation_is_reset_and_reported() -> None:
    """λ < 1 without excitation divides P by λ each step: past the trace limit, with the last regressors
    spanning too few directions, it is reset to p0 I. Zero regressors, and a constant command on the plant."""
    est = RlsEstimator(RlsSettings(order=2, p0=1.0, forgetting=0.5))
    zero = np.zeros(4)
    notices = []
    for _ in range(400):
        est.update(zero, 0.0)
        if est.notice:
            notices.append(est.notice)
    assert est.resets >= 1
    assert notices and notices[0].startswith("covariance reset: trace") and "without excitation" in notices[0]
    plant = paper_fs_zoh()
    u = np.full(3000, 1e-3)                                  # a steady turn: y ramps, Ψ spans two directions
    y = plant.simulate(u)
    est = RlsEstimator(RlsSettings(order=5, forgetting=0.95))
    hist = ArxHistory(5)
    peak = 0.0
    for k in range(u.size):
        est.update(hist.psi, y[k])
        peak = max(peak, est.cov_trace)
        hist.push(y[k], u[k])
    limit = est.settings.trace_limit
    assert est.resets >= 5
    assert peak <= limit / 0.95 ** est.settings.check_every   # at most one window's growth past the limit


def test_well_excited_large_covariance_is_kept() -> None:
    """λ = 0.95 under the Sec. 5.1 excitation: trace(P) legitimately passes the limit by orders of magnitude
    (nearly collinear regressors), and is not reset; the predictions reach round-off. A guard on the trace
    alone (emulated by an excitation test no data can pass) resets it over and over and predicts far worse."""
    plant = paper_fs_zoh()
    u, y = _excited_run(plant, 4000, seed=1)
    tails, resets, peaks = {}, {}, {}
    for name, tol in (("guard", 1e-12), ("trace only", 1.0 - 1e-12)):
        est = RlsEstimator(RlsSettings(order=5, forgetting=0.95, excitation_tol=tol))
        hist = ArxHistory(5)
        errs, peak = [], 0.0
        for k in range(u.size):
            est.update(hist.psi, y[k])
            errs.append(est.err)
            peak = max(peak, est.cov_trace)
            hist.push(y[k], u[k])
        tails[name] = float(np.sqrt(np.mean(np.square(errs[-1000:]))))
        resets[name], peaks[name] = est.resets, peak
    scale = float(np.max(np.abs(y)))
    assert resets["guard"] == 0 and peaks["guard"] > 1e4 * RlsSettings(order=5).trace_limit
    assert tails["guard"] < 1e-12 * scale
    assert resets["trace only"] >= 10 and tails["trace only"] > 1e4 * tails["guard"]


def test_non_finite_estimate_is_reset_to_theta0() -> None:
    est = RlsEstimator(RlsSettings(order=2, theta0=(0.5, 0.1, 0.2, 0.1)))
    psi = np.array([0.1, 0.2, 0.01, 0.02])
    est.update(psi, 0.5)
    est.theta[1] = math.inf                                   # however it came about
    est.update(psi, 0.4)
    assert est.theta_resets == 1 and est.notice is not None and "θ(0)" in est.notice
    assert est.skipped == 0 and est.resets == 0 and est.err is not None
    assert np.all(np.isfinite(est.theta))
    assert est.cov_trace <= 4 * 1000.0                        # P restarted from P(0) (then one update)
    est.update(psi, 0.4)
    assert est.theta_resets == 1 and est.notice is None


def test_forgetting_tracks_a_changed_plant() -> None:
    before, after = ArxModel(a=(-1.5, 0.56), b=(0.1, 0.05)), ArxModel(a=(-1.2, 0.35), b=(0.2, -0.05))
    rng = np.random.default_rng(5)
    u = rng.uniform(-1.0, 1.0, 1200)
    y = np.r_[before.simulate(u[:600]), np.zeros(600)]
    # continue with the new plant from the old one's last samples
    y[600:] = after.simulate(u[600:], y0_rad=y[599:597:-1], u0_m=u[599:597:-1])
    tails = {}
    for lam in (1.0, 0.97):
        est = RlsEstimator(RlsSettings(order=2, p0=1e6, forgetting=lam))
        errs = _identify(before, est, u, y)
        tails[lam] = float(np.sqrt(np.mean(errs[700:800] ** 2)))
    assert tails[0.97] < 0.1 * tails[1.0]


@pytest.mark.parametrize("forgetting", [1.0, 0.98])
def test_zero_prediction_error_moves_p_but_not_theta(forgetting: float) -> None:
    """Eq. (25) adds K e / α: with e = 0 exactly θ̂ stays bit for bit while P (Eq. 28) changes, and the wind-up
    guard (λ < 1, a steady turn: Ψ spans two directions) resets P only. This is why a preview on θ̂'s own model
    may freeze θ̂ (sim/preview.py): the data it generates fit θ̂ exactly."""
    theta = np.array(paper_fs_zoh().theta)
    est = RlsEstimator(RlsSettings(order=5, p0=1e9, theta0=tuple(theta.tolist()), forgetting=forgetting))
    hist = ArxHistory(5)
    traces = set()
    for _ in range(1500):
        y = est.predict(hist.psi)                            # the sample Eq. (26) predicts: e = 0 exactly
        est.update(hist.psi, y)
        assert est.err == 0.0
        traces.add(est.cov_trace)
        hist.push(y, 1e-3)
    np.testing.assert_array_equal(est.theta, theta)
    assert len(traces) > 100                                 # P moved all along
    assert (est.resets >= 1) == (forgetting < 1.0)           # the guard acted (λ < 1) and left θ̂ alone
