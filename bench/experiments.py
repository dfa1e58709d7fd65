"""Benchmark of ``glider experiment all`` (full length): wall time on one worker and on two, in the same run.

Measured:
- ``one_worker_s``: every experiment run and written in-process (the baseline);
- ``two_workers_s``: the same on two forked worker processes (the CLI's default);
- ``speedup``: their ratio; ``cpu_free``: an estimate of the cores this machine gave us during the run (two
  pure-Python loops in two processes against one), since other work shares the cores.

Both include writing every file (telemetry.csv, recording.rrd, figures, summary.json, report.md). The last line
printed is one JSON object. Target: two_workers_s <= 10 s on a quiet 2-core machine.
"""
from __future__ import annotations

import json
import pathlib
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

# Run as ``python bench/experiments.py``, this folder comes first on sys.path and ``bench/sim.py`` would
# shadow the ``sim`` package: drop the folder before importing.
_HERE = pathlib.Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if pathlib.Path(p or ".").resolve() != _HERE]

from server.cli.experiment import NAMES, run_experiments  # noqa: E402


def _burn(n: int) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - t0


def cores_available(n: int = 5_000_000) -> float:
    """How many cores two CPU-bound processes got, relative to one (2.0 on an idle 2-core machine)."""
    one = _burn(n)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(2) as pool:
        list(pool.map(_burn, [n, n]))
    return round(2 * one / (time.perf_counter() - t0), 2)


def timed(workers: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_experiments(NAMES, pathlib.Path(tmp), seed=0, workers=workers, progress=False, report=True)
        return time.perf_counter() - t0


def main() -> None:
    timed(2)  # warm the numba cache and the imports
    cores = cores_available()
    one = timed(1)
    two = timed(2)
    result = {"bench": "experiments_all", "one_worker_s": round(one, 2), "two_workers_s": round(two, 2),
              "speedup": round(one / two, 2), "cpu_free": cores}
    print(f"glider experiment all: {one:.1f} s on one worker, {two:.1f} s on two ({cores} cores free)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
