"""Tests written against survivors of mutmut on control/mpc_law.py (docs/testing.md, run E).

Each judges ``FrozenLaw`` by something it does not compute itself: ``Mpc.solve`` or ``Mpc.unconstrained`` of
another ``Mpc`` on the same state, the documented reason of a hold, or a command worked out by hand.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from control.arx import paper_fs_zoh
from control.mpc import Mpc, MpcSettings, MpcWeights
from control.mpc_law import FrozenLaw
from control.mpc_solvers import FEAS_TOL_MM

THETA5 = np.array(paper_fs_zoh().theta)
U_MAX, DU_MAX = 0.005, 1e-4                              # MpcSettings' defaults, m


def _theta(order: int) -> np.ndarray:
    """The paper's θ cut to ``order`` (a, then b): a stable model is not needed, only a finite one."""
    return np.r_[THETA5[:order], THETA5[5:5 + order]]


def _states(order: int, count: int, seed: int) -> list[np.ndarray]:
    """States ``[y(k) … y(k-n+1), u(k-1) … u(k-n+1), r]``: every other one quiet (near rest, a reference up to
    1 mrad away: mostly free steps), the rest a turn (mm of command, rates up to the bound of Eq. (34), a
    reference up to 0.4 rad away: mostly bound steps)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        if i % 2 == 0:
            y, u = rng.uniform(-1e-7, 1e-7, order), rng.uniform(-1e-7, 1e-7, order - 1)
            r = rng.uniform(-1e-3, 1e-3)
        else:
            y = rng.uniform(-1.0, 1.0) + np.cumsum(rng.uniform(-0.01, 0.01, order))
            u = np.clip(rng.uniform(-U_MAX, U_MAX) + np.cumsum(rng.uniform(-DU_MAX, DU_MAX, order - 1)),
                        -U_MAX, U_MAX)
            r = y[0] + rng.uniform(-0.4, 0.4)
        out.append(np.r_[y, u, r])
    return out


def _solve(mpc: Mpc, theta: np.ndarray, s: np.ndarray):
    """``Mpc.solve`` on state ``s`` (u(k-n) is not part of the state: the MPC does not read it)."""
    n = mpc.order
    return mpc.solve(theta, float(s[0]), np.r_[s[1:n], 0.0], np.r_[s[n:2 * n - 1], 0.0], float(s[2 * n - 1]))


@pytest.mark.parametrize(("order", "horizon", "blocks", "w2"), [
    (2, 5, None, 0.1), (2, 5, (1, 2, 2), 0.1), (5, 1, None, 3e-3), (5, 1, (1,), 3e-3), (3, 4, (4,), 0.1),
    (5, 5, (1, 1, 3), 0.1)])
def test_the_law_is_mpc_solve_for_other_orders_horizons_and_blocks(
        order: int, horizon: int, blocks: tuple[int, ...] | None, w2: float) -> None:
    """Order 2 (u(k-1) is the only past input), a horizon of 1 (one decision: a small w2 lets it reach a
    bound), one block: the law's command is another ``Mpc``'s ``solve`` on the same state, where no bound binds
    and where one does."""
    settings = MpcSettings(horizon=horizon, blocks=blocks)
    theta = _theta(order)
    law = FrozenLaw(Mpc(order, settings, MpcWeights(1.0, w2)), theta)
    oracle = Mpc(order, settings, MpcWeights(1.0, w2))
    free = bound = 0
    for s in _states(order, 120, seed=order * 10 + horizon):
        want = _solve(oracle, theta, s)
        assert want.status == "solved"
        got = law.command(s)
        assert got is not None
        assert got == pytest.approx(want.u_m, abs=1e-12)
        ok = law.unconstrained_ok(s)
        free, bound = free + ok, bound + (not ok)
    assert free >= 5 and bound >= 5, (free, bound)


@pytest.mark.parametrize(("order", "blocks"), [(5, None), (2, None), (5, (1, 2, 2))])
def test_unconstrained_ok_is_whether_the_free_optimum_meets_every_bound(
        order: int, blocks: tuple[int, ...] | None) -> None:
    """Judged by another ``Mpc``: Eq. (43)'s ``x*`` (``Mpc.unconstrained``) against Eqs. (33)-(34) at the
    state's own u(k-1) (``Mpc.lo``, ``Mpc.hi``); states within 1e-12 m of an edge are left out."""
    settings = MpcSettings(blocks=blocks)
    theta = _theta(order)
    law = FrozenLaw(Mpc(order, settings, MpcWeights(1.0, 0.1)), theta)
    oracle = Mpc(order, settings, MpcWeights(1.0, 0.1))
    n, seen = order, {True: 0, False: 0}
    for s in _states(order, 200, seed=7 + order):
        oracle.build(theta, float(s[0]), np.r_[s[1:n], 0.0], np.r_[s[n:2 * n - 1], 0.0], float(s[-1]))
        ax = oracle.A_con @ oracle.unconstrained()
        margin = float(min(np.min(ax - oracle.lo), np.min(oracle.hi - ax)))
        if abs(margin) < 1e-12:
            continue
        assert law.unconstrained_ok(s) == (margin > 0.0), margin
        seen[margin > 0.0] += 1
    assert seen[True] >= 10 and seen[False] >= 10, seen


@pytest.mark.parametrize("blocks", [None, (1, 2, 2)])
@pytest.mark.parametrize("u_prev", [U_MAX, -U_MAX])
def test_a_free_optimum_on_a_bound_meets_it(blocks: tuple[int, ...] | None, u_prev: float) -> None:
    """w1 = 0: only the moves cost (Eq. 32), so the optimum holds u(k-1), by hand; at u(k-1) = ±u_max it lies
    on Eq. (33)'s bound (to round-off of Eq. 43), which it meets: the free optimum is the QP's, the command
    u(k-1)."""
    law = FrozenLaw(Mpc(5, MpcSettings(blocks=blocks), MpcWeights(0.0, 1.0)), THETA5)
    s = np.r_[0.2, 0.2, 0.2, 0.2, 0.2, [u_prev] * 4, 0.5]
    assert law.unconstrained_ok(s)
    assert law.command(s) == pytest.approx(u_prev, abs=1e-15)


def _edge_state(law: FrozenLaw, row: int, target: float) -> np.ndarray | None:
    """A state (w1 = 0: cert_c = 0, so the certificate's value of ``row`` is ``cert_u[row] u(k-1)``, one
    rounding) whose value of ``row`` is ``target`` exactly; None if no u(k-1) near ``target / cert_u`` hits
    it."""
    c = float(law.cert_u[row])
    u = target / c
    for _ in range(8):
        if c * u == target:
            return np.r_[np.zeros(5), [u] * 4, 0.0]
        u = float(np.nextafter(u, math.inf if c * u < target else -math.inf))
    return None


@pytest.mark.parametrize("side", ["lo", "hi"])
def test_the_certificates_tolerance_is_inclusive(side: str) -> None:
    """``FEAS_TOL_MM`` beyond a bound still counts as meeting it (the module docstring; the OSQP backend's
    certificate is the same): a free optimum exactly that far out is Eq. (43)'s, one step further is not."""
    law = FrozenLaw(Mpc(5, MpcSettings(), MpcWeights(0.0, 1.0)), THETA5)
    assert not np.any(law.cert_c)                        # w1 = 0: the tracking error plays no part
    box = range(5)                                       # no move blocking: rows 0-4 bound u(k) … u(k+4)
    if side == "lo":                                     # u(k-1) < 0: the row with the largest factor is lowest
        row = max(box, key=lambda i: float(law.cert_u[i]))
        edge = float(law.lo0[row]) - FEAS_TOL_MM
    else:
        row = max(box, key=lambda i: float(law.cert_u[i]))
        edge = float(law.hi0[row]) + FEAS_TOL_MM
    s = _edge_state(law, row, edge)
    assert s is not None
    assert law.unconstrained_ok(s)
    beyond = s.copy()
    beyond[5:9] = np.nextafter(s[5], -math.inf if side == "lo" else math.inf)
    assert float(law.cert_u[row]) * beyond[5] != edge
    assert not law.unconstrained_ok(beyond)


@pytest.mark.parametrize("blocks", [None, (1, 2, 2)])
def test_a_step_with_no_feasible_point_is_none_where_mpc_solve_holds(blocks: tuple[int, ...] | None) -> None:
    """u(k-1) more than du_max beyond u_max: Eqs. (33) and (34) exclude each other. ``Mpc.solve`` holds (no
    feasible point, nor for its fallback); the law answers None, its documented "use Mpc.solve instead"."""
    settings = MpcSettings(blocks=blocks)
    law = FrozenLaw(Mpc(5, settings, MpcWeights(1.0, 0.1)), THETA5)
    s = np.r_[0.1, 0.1, 0.1, 0.1, 0.1, [U_MAX + 3 * DU_MAX] * 4, 0.3]
    want = _solve(Mpc(5, settings, MpcWeights(1.0, 0.1)), THETA5, s)
    assert want.status == "held"
    assert not law.unconstrained_ok(s)
    assert law.command(s) is None


def test_clip_is_mpc_solves_last_guard() -> None:
    """Into |u| <= u_max and |u - u(k-1)| <= du_max (Eqs. 33-34 on the first move), by hand."""
    law = FrozenLaw(Mpc(5, MpcSettings(), MpcWeights(1.0, 0.1)), THETA5)
    assert law.clip(1.0, 0.0) == DU_MAX
    assert law.clip(-1.0, 0.0) == -DU_MAX
    assert law.clip(1.0, 0.00495) == U_MAX
    assert law.clip(-1.0, -0.00495) == -U_MAX
    assert law.clip(0.004, 0.00395) == 0.004
    assert law.clip(0.0, 0.0) == 0.0


def test_a_theta_of_the_wrong_size_is_refused_naming_the_size() -> None:
    for order in (5, 3):
        mpc = Mpc(order, MpcSettings(), MpcWeights(1.0, 0.1))
        with pytest.raises(ValueError, match=rf"^theta must be {2 * order} finite numbers$"):
            FrozenLaw(mpc, _theta(order)[:-1])


def test_an_overflowing_theta_is_refused_as_non_finite_qp_data_without_a_warning() -> None:
    """a scaled by 1e100 is finite, but G of Eq. (29) overflows: ``Mpc.solve`` holds with "non-finite QP data",
    and the law refuses with its message (here H is finite, Gᵀ and so Q are not), quietly: no numpy warning
    escapes its construction."""
    theta = THETA5.copy()
    theta[:5] *= 1e100
    held = _solve(Mpc(5, MpcSettings(), MpcWeights(1.0, 0.1)), theta, np.r_[[0.1] * 5, [0.0] * 4, 0.2])
    assert (held.status, held.notice) == ("held", "non-finite QP data")
    mpc = Mpc(5, MpcSettings(), MpcWeights(1.0, 0.1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"^non-finite QP data \(no input effect and w2 = 0\?\)$"):
            FrozenLaw(mpc, theta)


@pytest.mark.parametrize("dtype", [np.float32, np.int64])
def test_theta_is_held_as_float64_whatever_array_it_comes_in(dtype: type) -> None:
    """A θ̂ handed over as float32 or as integers is the law of the same numbers in float64: its ``theta`` (which
    ``sim.preview_kernel`` packs) and its command equal those of the float64 θ."""
    theta = np.round(THETA5 * 100.0).astype(dtype)
    law = FrozenLaw(Mpc(5, MpcSettings(), MpcWeights(1.0, 0.1)), theta)
    same = FrozenLaw(Mpc(5, MpcSettings(), MpcWeights(1.0, 0.1)), theta.astype(np.float64))
    assert law.theta.dtype == np.float64
    np.testing.assert_array_equal(law.theta, theta.astype(np.float64))
    s = np.r_[[0.1] * 5, [1e-3] * 4, 0.2]
    assert law.command(s) == same.command(s)


def test_order_one_is_declined_naming_the_order() -> None:
    """At order 1 the state ``[y(k), r]`` holds no u(k-1), which the bounds of Eqs. (33)-(34) shift with: the
    law declines with a ValueError (``sim.preview`` then steps the autopilot), where it used to fail its own
    consistency check with an AssertionError that escaped the preview."""
    with pytest.raises(ValueError, match=r"^the frozen law needs order >= 2, got 1: at order 1 its state has no "
                                         r"u\(k-1\)$"):
        FrozenLaw(Mpc(1, MpcSettings(), MpcWeights(1.0, 0.1)), _theta(1))


@pytest.mark.parametrize(("u_max", "du_max", "blocks"), [
    (1.3756658904315002, 0.0002852297479905831, (1, 2, 2)), (0.0005257727379727929, 0.49192249507583224, None)])
def test_bounds_whose_shift_rounds_apart_are_declined(u_max: float, du_max: float,
                                                      blocks: tuple[int, ...] | None) -> None:
    """Bounds of centimetres or more (two of 275 of 1800 random settings that fail, found by a sweep of u_max
    0.1 mm-10 m, du_max 1 µm-1 m): ``lo - lo0`` and ``hi - hi0`` differ in their last bits, so no one shift
    reproduces both; the law declines with a ValueError instead of an AssertionError."""
    mpc = Mpc(5, MpcSettings(u_max_m=u_max, du_max_m=du_max, blocks=blocks), MpcWeights(1.0, 0.1))
    with pytest.raises(ValueError, match=r"^the bounds do not shift alike with u\(k-1\) in floating point at "
                                         r"these bounds$"):
        FrozenLaw(mpc, THETA5)
