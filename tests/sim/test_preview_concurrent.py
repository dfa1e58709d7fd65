"""sim.preview_kernel's compiled QP is DAQP's answer bit for bit, and concurrent previews are the serial ones."""
from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import daqp
import numpy as np
import pytest

from control.arx import ArxPlant, paper_fs_zoh
from control.autopilot import Autopilot, AutopilotConfig
from control.mpc import Mpc, MpcWeights
from control.mpc_law import FrozenLaw
from control.mpc_solvers import DAQP_SETTINGS
from sim.preview import Candidate, Prediction, PreviewStart, preview, preview_many
from sim.preview_kernel import NEEDS_QP, Packed, arx_loop, solve_compiled_qp

DEG = math.pi / 180.0
EXACT = paper_fs_zoh()
THETA = tuple(EXACT.theta.tolist())


@pytest.fixture(scope="module")
def start() -> tuple[AutopilotConfig, PreviewStart]:
    """A glider mid-turn on the exact model (the recommended preset): the history a preview starts from."""
    cfg = AutopilotConfig.recommended(theta0=THETA, adapting=False)
    pilot, plant = Autopilot(cfg, ref_yaw_rad=20 * DEG), ArxPlant(EXACT)
    ys, us = [], []
    for _ in range(150):
        ys.append(plant.yaw_rad)
        us.append(pilot.step(plant.yaw_rad).u_m)
        plant.step(us[-1])
    return cfg, PreviewStart(THETA, tuple(ys), tuple(us), 20 * DEG, cfg.weights)


def _qps_of_a_turn(cfg: AutopilotConfig) -> tuple[FrozenLaw, Packed, list[tuple[np.ndarray, ...]]]:
    """The QPs of the constrained steps of a 60° turn, stopped at each by the kernel without a compiled QP and
    solved by the MPC's backend (as ``sim.preview`` does without one)."""
    mpc = Mpc(len(THETA) // 2, cfg.mpc_settings(), MpcWeights(1.0, 0.05))
    law = FrozenLaw(mpc, np.asarray(THETA))
    n = law.order
    pk = Packed(law, 60 * DEG, 1e-9, 1e-12, np.zeros(n), np.zeros(n))   # no compiled QP: it stops for each
    q = pk.qp
    yaw, u, calm = np.empty(600), np.empty(600), np.zeros(1, dtype=np.int64)
    qps, i, pending = [], 0, math.nan
    while True:
        code, i = arx_loop(pk.law, pk.dims, pk.st, yaw, u, calm, i, pending, q.prob, q.res, q.settings, q.x,
                           q.sense)
        if code != NEEDS_QP:
            break
        u_prev = float(pk.s[n])
        qps.append((pk.qp_f.copy(), pk.qp_lo.copy(), pk.qp_hi.copy()))
        pending = law.clip(law.solve_qp(pk.qp_f, pk.qp_lo, pk.qp_hi, u_prev), u_prev)
    return law, pk, qps


def test_the_compiled_qp_is_daqps_answer_bit_for_bit(start: tuple[AutopilotConfig, PreviewStart]) -> None:
    """``solve_compiled_qp`` (DAQP's C entry point called in the kernel) against ``daqp.solve`` (the same function
    from Python) with the backend's tolerances, on every constrained step of a turn: the same solution, bit for
    bit, and the same optimum as the vehicle's backend to round-off."""
    law, _, qps = _qps_of_a_turn(start[0])
    assert len(qps) >= 20                                   # a turn that binds the bounds for a while
    A = np.ascontiguousarray(law.mpc.A_con)
    own = Packed(law, 0.0, 1e-9, 1e-12, np.zeros(law.order), np.zeros(law.order), compiled_qp=True)
    q = own.qp
    for f, lo, hi in qps:
        own.qp_f[:], own.qp_lo[:], own.qp_hi[:] = f, lo, hi
        assert solve_compiled_qp(q.prob, q.res, q.settings, q.sense)
        x, _, flag, _ = daqp.solve(np.array(law.H), f, A, hi, lo, np.zeros(lo.size, dtype=np.intc),
                                   **DAQP_SETTINGS)
        assert flag == 1
        np.testing.assert_array_equal(q.x, x)
        ok, xi, _, _, _ = law.mpc.solve_scaled(law.H, f, lo, hi)       # the vehicle's backend, warm-started
        assert ok
        np.testing.assert_allclose(q.x, xi, rtol=0, atol=1e-9)


def test_an_infeasible_qp_is_reported_not_answered(start: tuple[AutopilotConfig, PreviewStart]) -> None:
    law, _, _ = _qps_of_a_turn(start[0])
    own = Packed(law, 0.0, 1e-9, 1e-12, np.zeros(law.order), np.zeros(law.order), compiled_qp=True)
    own.qp_lo[:], own.qp_hi[:] = 1.0, -1.0                  # lo > hi: no point satisfies the bounds
    assert not solve_compiled_qp(own.qp.prob, own.qp.res, own.qp.settings, own.qp.sense)


class _CountingPool(ThreadPoolExecutor):
    """A real thread pool that records the threads its tasks ran on."""

    def __init__(self) -> None:
        super().__init__(max_workers=1)
        self.threads: set[int] = set()

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        def noted() -> Any:
            self.threads.add(threading.get_ident())
            return fn(*args, **kwargs)
        return super().submit(noted)


@pytest.fixture()
def pool() -> Iterator[_CountingPool]:
    with _CountingPool() as p:
        yield p


def _same(a: list[Prediction], b: list[Prediction]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.candidate, x.steps_solved, x.primed, x.ref_yaw_rad) == (y.candidate, y.steps_solved, y.primed,
                                                                          y.ref_yaw_rad)
        np.testing.assert_array_equal(x.yaw_rad, y.yaw_rad)
        np.testing.assert_array_equal(x.u_m, y.u_m)
        np.testing.assert_array_equal(dataclasses.astuple(x.figures), dataclasses.astuple(y.figures))  # NaN == NaN


def test_concurrent_preview_is_the_serial_one_bit_for_bit(start: tuple[AutopilotConfig, PreviewStart],
                                                          pool: _CountingPool) -> None:
    """A sweep (with repeats of a ratio, saturating turns both ways) run half on another thread, each thread on
    its own MPC: every prediction is the serial one bit for bit, and each is what the candidate alone gives
    (no candidate depends on the others of its request)."""
    cfg, st = start
    cands = [Candidate(w1, w2, ref) for ref in (60 * DEG, -40 * DEG) for w1, w2 in
             ((1.0, 0.01), (1.0, 0.1), (2.0, 0.2), (0.5, 1.0), (1.0, 0.5))] + [Candidate(1.0, 0.3)]
    serial = preview_many(cfg, st, cands, 120.0)
    concurrent = preview_many(cfg, st, cands, 120.0, executor=pool)
    assert pool.threads and threading.get_ident() not in pool.threads     # the other half did run elsewhere
    _same(serial, concurrent)
    assert max(p.figures.limit_s for p in serial) >= 10.0                 # the QP solved for seconds on end
    assert [p.steps_solved for p in serial].count(0) == 2                 # (2, 0.2) repeats (1, 0.1)
    alone = [preview(cfg, st, c, 120.0) for c in cands]
    for a, s in zip(alone, serial, strict=True):
        np.testing.assert_array_equal(a.yaw_rad, s.yaw_rad)
        np.testing.assert_array_equal(a.u_m, s.u_m)


def test_one_candidate_runs_its_loop_beside_the_setting_in_force(start: tuple[AutopilotConfig, PreviewStart],
                                                                 pool: _CountingPool) -> None:
    """The service's "one candidate": two closed loops, one on each thread, the serial answer."""
    cfg, st = start
    cands = [Candidate(cfg.weights.w1, cfg.weights.w2, 50 * DEG), Candidate(1.0, 0.5, 50 * DEG)]
    _same(preview_many(cfg, st, cands, 120.0), preview_many(cfg, st, cands, 120.0, executor=pool))
    assert pool.threads
