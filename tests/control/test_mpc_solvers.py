"""control.mpc_solvers on their own: each backend's ``solve`` judged by the brute-force oracle of test_qp.py.

Before, the backends were reached only through ``Mpc``, whose exact fallback (``control.qp.active_set``) hides
a backend that fails or answers wrongly-but-ok. Here a backend gets a ``QpShape`` built in the test (the
certificate's scaled rows and centres by the definition in ``QpShape``'s docstring) and its answers, its
refusals and its reasons are checked one by one.
"""

from __future__ import annotations

import types

import numpy as np
import osqp
import pytest
from test_qp import brute_force

from control.mpc_solvers import (
    FEAS_TOL_MM,
    OSQP_CORE_API,
    OSQP_SETTINGS,
    DaqpBackend,
    OsqpBackend,
    QpShape,
    _osqp_core,
)
from control.qp import kkt_polish

BACKENDS = (OsqpBackend, DaqpBackend)


class Fixture:
    """A backend for the rows ``A`` whose bounds have the half-widths of ``lo``, ``hi`` (as in ``Mpc``: the
    widths are constant, the centres move with every call)."""

    def __init__(self, cls: type, A: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        self.A = np.asfortranarray(A, dtype=float)
        self.half = 0.5 * (hi - lo) + FEAS_TOL_MM
        self.shape = QpShape(A.shape[1], self.A, np.asfortranarray(self.A / self.half[:, None]),
                             np.zeros(A.shape[0]))
        self.backend = cls(self.shape)

    def solve(self, H: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple:
        self.shape.c_cert[:] = 0.5 * (hi + lo) / self.half
        return self.backend.solve(np.asfortranarray(H, dtype=float), np.array(f, dtype=float), lo, hi)


def _mpc_rows(m: int) -> np.ndarray:
    return np.vstack([np.eye(m), np.eye(m) - np.eye(m, k=-1)])


def _bounds(m: int, u_prev: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (33)-(34) in solver units: |u| <= 5 mm, |Δu| <= 1 mm around u(k-1)."""
    lo = np.r_[np.full(m, -5.0), u_prev - 1.0, np.full(m - 1, -1.0)]
    hi = np.r_[np.full(m, 5.0), u_prev + 1.0, np.full(m - 1, 1.0)]
    return lo, hi


@pytest.mark.parametrize("cls", BACKENDS)
def test_each_answer_is_the_oracles_optimum_step_after_step(cls: type) -> None:
    """One warm-started backend over 40 random steps (free and bound optima, u(k-1) anywhere in the box)."""
    rng = np.random.default_rng(5)
    m = 3
    A = _mpc_rows(m)
    fx = Fixture(cls, A, *_bounds(m, 0.0))
    for _ in range(40):
        M = rng.normal(size=(m, m))
        H = M @ M.T + 0.1 * np.eye(m)
        H *= m / np.trace(H)                                  # solver units: mean diag H = 1
        f = rng.normal(0.0, float(rng.choice([0.3, 3.0, 30.0])), m)
        lo, hi = _bounds(m, float(rng.uniform(-5.0, 5.0)))
        ok, x, iters, us, why = fx.solve(H, f, lo, hi)
        assert ok and why is None and iters >= 1 and us > 0.0
        np.testing.assert_allclose(x, brute_force(H, f, A, lo, hi), rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("cls", BACKENDS)
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_free_optimum_just_outside_an_off_centre_bound_is_not_taken(cls: type, side: float) -> None:
    """The free optimum lies 1e-6 beyond a bound of [100, 300] (centre 200, not 0) with a multiplier of 1e-8 ·
    max|f|, below GUESS_TOL: OSQP's multipliers say "nothing active", and only the certificate
    |A_c x - c_c| <= 1 can refuse the free point. The answer is the bound, as the oracle's."""
    A = np.eye(1)
    lo, hi = np.array([100.0]), np.array([300.0])
    fx = Fixture(cls, A, lo, hi)
    edge = 100.0 if side < 0 else 300.0
    f = np.array([-(edge + side * 1e-6)])
    want = brute_force(np.eye(1), f, A, lo, hi)
    np.testing.assert_allclose(want, [edge], atol=1e-13)
    ok, x, *_ = fx.solve(np.eye(1), f, lo, hi)
    assert ok
    np.testing.assert_allclose(x, want, rtol=0.0, atol=FEAS_TOL_MM)


@pytest.mark.parametrize("cls", BACKENDS)
def test_an_infeasible_problem_is_refused_with_the_solvers_reason(cls: type) -> None:
    """u_1 in [1, 2] and, by a second row, in [-1, 0]: no point. Not ok, no x, the reason says infeasible."""
    A = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    lo, hi = np.array([1.0, -1.0, -1.0]), np.array([2.0, 0.0, 1.0])
    ok, x, _, _, why = Fixture(cls, A, lo, hi).solve(np.eye(2), np.zeros(2), lo, hi)
    assert not ok and x is None
    want = "osqp: OSQP_PRIMAL_INFEASIBLE" if cls is OsqpBackend else "daqp: exit flag -1"
    assert why == want


@pytest.mark.parametrize("cls", BACKENDS)
def test_bounds_the_wrong_way_round_are_refused_by_the_update(cls: type, capfd: pytest.CaptureFixture) -> None:
    """lo > hi: the solver's data update refuses them (OSQP prints its own error line: osqp's C code)."""
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    fx = Fixture(cls, A, lo, hi)
    ok, x, iters, us, why = fx.solve(np.eye(2), np.zeros(2), hi, lo)
    assert (ok, x, iters, us) == (False, None, None, None)
    assert why == ("osqp: data update rejected" if cls is OsqpBackend else "daqp: update failed (-1)")
    capfd.readouterr()
    ok, x, *_ = fx.solve(np.eye(2), np.array([0.5, -3.0]), lo, hi)       # and the backend goes on
    assert ok
    np.testing.assert_allclose(x, [-0.5, 1.0], rtol=0.0, atol=1e-12)


def test_daqp_refuses_a_hessian_that_is_not_positive_definite() -> None:
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    ok, x, iters, us, why = Fixture(DaqpBackend, A, lo, hi).solve(-np.eye(2), np.zeros(2), lo, hi)
    assert (ok, x, iters, us) == (False, None, None, None) and why is not None
    assert why.startswith("daqp: update failed (")


def test_osqp_without_a_certified_answer_retries_once_tighter_and_reports_both_runs() -> None:
    """H = 0, f = 0 (an MPC with no input effect and no move weight): OSQP "solves" it, but no active set
    certifies (the KKT systems are singular). The backend retries once with tighter tolerances, then refuses;
    its iterations and solve time are the sums of both runs (the last run's are OSQP's own), and the retry's
    tolerances are undone: the next step runs with OSQP_SETTINGS again."""
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    fx = Fixture(OsqpBackend, A, lo, hi)
    ok, x, iters, us, why = fx.solve(np.zeros((2, 2)), np.zeros(2), lo, hi)
    assert (ok, x) == (False, None)
    assert why == "osqp: OSQP_SOLVED, no certified active set"
    info = fx.backend._info                                   # the binding's view of the last run
    assert iters > info.iter >= 1
    assert us > info.run_time * 1e6 > 0.0
    settings = fx.backend._core.get_settings()
    assert (settings.eps_abs, settings.eps_rel) == (OSQP_SETTINGS["eps_abs"], OSQP_SETTINGS["eps_rel"])


def test_osqp_reports_its_own_iterations_and_time_in_microseconds() -> None:
    """A step certified at the first run: iterations and µs are those OSQP reports (run_time is in seconds)."""
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    fx = Fixture(OsqpBackend, A, lo, hi)
    ok, _, iters, us, _ = fx.solve(np.eye(2), np.array([0.5, -3.0]), lo, hi)
    info = fx.backend._info
    assert ok and iters == info.iter
    assert us == info.run_time * 1e6


class _NotedRuns:
    """The backend's own OSQP solver object (``OsqpBackend._core``), unchanged, with the figures of each run
    noted as it ends: OSQP's info holds the last run's only, and a retried step makes two."""

    def __init__(self, core: object, info: object) -> None:
        self._core, self._info = core, info
        self.run_s: list[float] = []
        self.iters: list[int] = []

    def solve(self) -> None:
        self._core.solve()                                    # type: ignore[attr-defined]
        self.run_s.append(self._info.run_time)                # type: ignore[attr-defined]
        self.iters.append(self._info.iter)                    # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> object:
        return getattr(self._core, name)


def _noted(fx: Fixture) -> _NotedRuns:
    noted = _NotedRuns(fx.backend._core, fx.backend._info)
    fx.backend._core = noted
    return noted


def test_a_retried_step_reports_the_sum_of_both_runs_in_microseconds() -> None:
    """The step of H = 0 above, each of OSQP's two runs noted: the step's iterations are their sum, its µs the
    sum of OSQP's own run times (s) times 1e6, exactly; a refused status reports its one run the same way."""
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    fx = Fixture(OsqpBackend, A, lo, hi)
    runs = _noted(fx)
    ok, _, iters, us, _ = fx.solve(np.zeros((2, 2)), np.zeros(2), lo, hi)
    assert not ok and len(runs.run_s) == 2 and min(runs.run_s) > 0.0
    assert iters == sum(runs.iters) and us == (runs.run_s[0] + runs.run_s[1]) * 1e6
    A = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])                     # the infeasible rows above
    lo, hi = np.array([1.0, -1.0, -1.0]), np.array([2.0, 0.0, 1.0])
    fx = Fixture(OsqpBackend, A, lo, hi)
    runs = _noted(fx)
    ok, _, iters, us, why = fx.solve(np.eye(2), np.zeros(2), lo, hi)
    assert (ok, why, len(runs.run_s)) == (False, "osqp: OSQP_PRIMAL_INFEASIBLE", 1)
    assert iters == runs.iters[0] and us == runs.run_s[0] * 1e6


def test_a_run_that_ends_solved_inaccurate_is_polished_like_a_solved_one() -> None:
    """Status 2 ("solved inaccurate": stopped at the iteration limit, its residuals within OSQP's relaxed
    tolerances) is accepted: its point and multipliers name the active set, and the answer is the oracle's."""
    H, f, lo, hi = _mpc_like(1)
    fx = Fixture(OsqpBackend, _mpc_rows(3), *_bounds(3, 0.0))
    fx.backend._wrapper.update_settings(max_iter=22, check_termination=1)
    ok, x, iters, _, why = fx.solve(H, f, lo, hi)
    assert fx.backend._info.status_val == osqp.SolverStatus.OSQP_SOLVED_INACCURATE
    assert ok and why is None and iters == 22
    np.testing.assert_allclose(x, brute_force(H, f, fx.A, lo, hi), rtol=0.0, atol=1e-12)


class _NotedSolves:
    """The backend's own DAQP model (``DaqpBackend._model``), unchanged, with the info of each solve noted."""

    def __init__(self, model: object) -> None:
        self._model = model
        self.infos: list[dict] = []

    def solve(self) -> tuple:
        out = self._model.solve()                             # type: ignore[attr-defined]
        self.infos.append(out[3])
        return out                                            # type: ignore[no-any-return]

    def __getattr__(self, name: str) -> object:
        return getattr(self._model, name)


def test_daqp_reports_its_own_iterations_and_time_in_microseconds() -> None:
    """DAQP's solve time is in seconds: a solved step and a refused one report its figure times 1e6."""
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    fx = Fixture(DaqpBackend, A, lo, hi)
    fx.backend._model = noted = _NotedSolves(fx.backend._model)
    ok, _, iters, us, _ = fx.solve(np.eye(2), np.array([0.5, -3.0]), lo, hi)
    info = noted.infos[-1]
    assert ok and iters == info["iterations"] and us == float(info["solve_time"]) * 1e6
    A = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])                     # the infeasible rows above
    lo, hi = np.array([1.0, -1.0, -1.0]), np.array([2.0, 0.0, 1.0])
    fx = Fixture(DaqpBackend, A, lo, hi)
    fx.backend._model = noted = _NotedSolves(fx.backend._model)
    ok, _, iters, us, why = fx.solve(np.eye(2), np.zeros(2), lo, hi)
    info = noted.infos[-1]
    assert (ok, why) == (False, "daqp: exit flag -1")
    assert iters == info["iterations"] and us == float(info["solve_time"]) * 1e6


def test_an_osqp_run_stopped_by_its_iteration_limit_is_still_polished() -> None:
    """Status 7 (maximum iterations) is accepted like "solved": OSQP only has to find the active set. Stopped
    after 10 iterations, its point and multipliers still name the bound; the answer is the oracle's."""
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    fx = Fixture(OsqpBackend, A, lo, hi)
    fx.backend._wrapper.update_settings(max_iter=10, check_termination=0)
    H, f = np.eye(2), np.array([0.5, -3.0])
    ok, x, iters, _, why = fx.solve(H, f, lo, hi)
    assert fx.backend._info.status_val == osqp.SolverStatus.OSQP_MAX_ITER_REACHED
    assert ok and why is None and iters == 10
    np.testing.assert_allclose(x, brute_force(H, f, A, lo, hi), rtol=0.0, atol=1e-12)


def _mpc_like(seed: int, m: int = 3) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(m, m))
    H = M @ M.T + 0.1 * np.eye(m)
    H *= m / np.trace(H)
    f = rng.normal(0.0, 3.0, m)
    return H, f, *_bounds(m, float(rng.uniform(-4.0, 4.0)))


def _stopped(k: int, m: int = 3) -> Fixture:
    """An OSQP backend whose every run stops after k iterations (so that the runs can be counted)."""
    fx = Fixture(OsqpBackend, _mpc_rows(m), *_bounds(m, 0.0))
    fx.backend._wrapper.update_settings(max_iter=k, check_termination=0)
    return fx


def test_the_multipliers_name_the_active_set_where_the_point_alone_does_not() -> None:
    """Five iterations: OSQP's point is too rough for the primal guess (shown), its multipliers are not; the
    first run is certified (5 iterations: no retry) and the answer is the oracle's."""
    H, f, lo, hi = _mpc_like(9)
    fx = _stopped(5)
    ok, x, iters, _, _ = fx.solve(H, f, lo, hi)
    assert ok and iters == 5
    assert kkt_polish(H, f, fx.A, lo, hi, fx.backend._solution.x) is None
    np.testing.assert_allclose(x, brute_force(H, f, fx.A, lo, hi), rtol=0.0, atol=1e-9)


def test_the_retry_stopped_by_the_iteration_limit_is_polished_too() -> None:
    """Five iterations do not certify this step, five more (the tighter retry, also stopped: status 7) do:
    10 iterations in all, the oracle's answer."""
    H, f, lo, hi = _mpc_like(3)
    fx = _stopped(5)
    ok, x, iters, _, why = fx.solve(H, f, lo, hi)
    assert fx.backend._info.status_val == osqp.SolverStatus.OSQP_MAX_ITER_REACHED
    assert ok and why is None and iters == 10
    np.testing.assert_allclose(x, brute_force(H, f, fx.A, lo, hi), rtol=0.0, atol=1e-9)


def test_osqp_prints_nothing(capfd: pytest.CaptureFixture) -> None:
    """Set-up and solves, free and bound optima: nothing on stdout or stderr (the service's console is the
    operator's; OSQP's defaults are verbose)."""
    capfd.readouterr()
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    fx = Fixture(OsqpBackend, A, lo, hi)
    for f in (np.array([0.1, -0.2]), np.array([0.5, -3.0])):
        assert fx.solve(np.eye(2), f, lo, hi)[0]
    assert capfd.readouterr() == ("", "")


class _Stand:
    """An object with only the given attributes: osqp's solver object as a changed osqp might make it (the
    real osqp 1.1 has them all, test_mpc.py::test_osqp_core_api_is_what_the_backend_uses)."""

    def __init__(self, **attrs: object) -> None:
        self.__dict__.update(attrs)


def _core(*, drop: str = "", info: object | None = None, solution: object | None = None) -> _Stand:
    attrs = {name: object() for name in OSQP_CORE_API if name != drop}
    if "info" in attrs:
        attrs["info"] = info if info is not None else types.SimpleNamespace(status_val=1)
    if "solution" in attrs:
        attrs["solution"] = solution if solution is not None else types.SimpleNamespace(y=None)
    return _Stand(**attrs)


def test_the_osqp_core_check_names_what_is_missing() -> None:
    prefix = f"osqp {osqp.__version__}: the internal solver API this backend calls has changed (missing: "
    suffix = "); see control/mpc_solvers.py::OsqpBackend"
    assert _osqp_core(_Stand(_solver=_core())) is not None
    for name in OSQP_CORE_API:
        with pytest.raises(RuntimeError) as err:
            _osqp_core(_Stand(_solver=_core(drop=name)))
        assert str(err.value) == f"{prefix}{[name]}{suffix}"
    with pytest.raises(RuntimeError) as err:
        _osqp_core(_Stand())
    assert str(err.value) == f"{prefix}{list(OSQP_CORE_API)}{suffix}"
    for core in (_core(info=types.SimpleNamespace(iter=0)), _core(solution=types.SimpleNamespace(x=None))):
        with pytest.raises(RuntimeError) as err:
            _osqp_core(_Stand(_solver=core))
        assert str(err.value) == f"{prefix}info/solution fields{suffix}"
