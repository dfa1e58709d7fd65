"""server.vehicle.scheduler.Scheduler on an injected clock: ten minutes of deadlines in well under a second."""
from __future__ import annotations

import threading

import numpy as np
import pytest
from support import wait_for

from server.vehicle.scheduler import MonotonicClock, Scheduler

pytestmark = pytest.mark.timeout(60)

PERIOD_S = 0.1


class FakeClock:
    """Virtual monotonic time: sleeping jumps to the deadline plus a wake-up latency; work costs what it says."""

    def __init__(self, wake_latency=lambda: 0.0) -> None:
        self.t = 5000.0
        self.sleeps = 0
        self._wake_latency = wake_latency

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        self.sleeps += 1
        self.t = max(self.t, t) + self._wake_latency()

    def spend(self, dt_s: float) -> None:
        self.t += dt_s


def run_ticks(clock: FakeClock, n: int, work=lambda k: 0.0, **kw) -> tuple[Scheduler, list[float], float]:
    """Run n ticks; each tick costs ``work(k)`` s and then 'publishes' (its time is recorded)."""
    put_times: list[float] = []

    def tick(k: int, missed: bool) -> None:
        clock.spend(work(k))
        put_times.append(clock.now())

    t0 = clock.now()
    sched = Scheduler(tick, period_s=PERIOD_S, clock=clock, **kw)
    sched.run(max_ticks=n)
    return sched, put_times, t0


def test_ten_minutes_at_10_hz_do_not_drift() -> None:
    rng = np.random.default_rng(1)
    clock = FakeClock(wake_latency=lambda: rng.uniform(0.0, 0.002))
    work = rng.uniform(0.0, 0.03, size=6000)
    sched, put, t0 = run_ticks(clock, 6000, work=lambda k: work[k])
    assert len(put) == 6000
    deadlines = t0 + PERIOD_S * np.arange(6000)
    lag = np.asarray(put) - deadlines
    # the 6,000th record (and every other one) is within one interval of its deadline
    assert 0.0 <= lag[-1] < PERIOD_S
    assert np.all((lag >= 0.0) & (lag < PERIOD_S))
    assert sched.misses == 0 and sched.resyncs == 0
    # the test has teeth: sleeping one period after each tick would have drifted by ~100 intervals
    assert np.sum(work) + 6000 * 0.001 > 50 * PERIOD_S


def test_an_overrun_is_caught_up_and_counted() -> None:
    clock = FakeClock()
    sched, put, t0 = run_ticks(clock, 120, work=lambda k: 0.35 if k == 100 else 0.0)
    lag = np.asarray(put) - (t0 + PERIOD_S * np.arange(120))
    # ticks 101 and 102 start 0.25 s and 0.15 s late (missed), 103 only 0.05 s late: back on schedule
    assert sched.misses == 2
    assert lag[101] == pytest.approx(0.25) and lag[102] == pytest.approx(0.15)
    assert lag[103] == pytest.approx(0.05) and lag[104] == pytest.approx(0.0)
    assert sched.resyncs == 0


def test_a_long_stall_reanchors_instead_of_bursting() -> None:
    clock = FakeClock()
    sched, put, _ = run_ticks(clock, 30, work=lambda k: 5.0 if k == 10 else 0.0)
    assert sched.resyncs == 1
    gaps = np.diff(put)
    # after the stall, ticks are spaced by the period again (no burst of 50 ticks)
    assert np.allclose(gaps[12:], PERIOD_S)
    assert sched.misses == 1


def test_speed_scales_the_period_and_zero_never_sleeps() -> None:
    clock = FakeClock()
    ticks: list[float] = []
    sched = Scheduler(lambda k, m: ticks.append(clock.now()), period_s=PERIOD_S / 10, clock=clock)
    sched.run(max_ticks=11)
    assert ticks[-1] - ticks[0] == pytest.approx(0.1)
    clock = FakeClock()
    sched = Scheduler(lambda k, m: None, period_s=0.0, clock=clock)
    sched.run(max_ticks=1000)
    assert clock.sleeps == 0 and sched.ticks == 1000 and sched.misses == 0


def test_bad_period_is_refused() -> None:
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            Scheduler(lambda k, m: None, period_s=bad)


def test_stop_interrupts_a_sleep() -> None:
    """A period of an hour: stop() returns (within a generous wait) only if it wakes the sleeping thread."""
    ticks: list[int] = []
    sched = Scheduler(lambda k, m: ticks.append(k), period_s=3600.0, clock=MonotonicClock())
    sched.start()
    wait_for(lambda: ticks, 10.0, "the first tick")
    stopper = threading.Thread(target=sched.stop)
    stopper.start()
    wait_for(lambda: not stopper.is_alive(), 30.0, "stop() to return")
    assert ticks == [0]
