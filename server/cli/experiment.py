"""``glider experiment NAME|all --out DIR``: the paper's experiments (Secs. 5-6), reproduced.

Each experiment writes ``DIR/NAME/``: ``telemetry.csv`` (the columns of a recorded dive, one ``glider`` per
run), ``summary.json`` (its metrics), the figures (PNG, the paper's figure numbers in the titles) and
``recording.rrd`` (Rerun, with the default blueprint). ``all`` also writes ``DIR/report.md``.

The runs are pure (:mod:`sim.experiments`); this module schedules them on up to ``--workers`` processes
(runs that supply start parameters first), then writes each experiment's files, also in parallel.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sim.experiments import RunSpec, Trace

HELP = "reproduce the paper's experiments (Secs. 5-6): telemetry.csv, summary.json, figures, recording.rrd"
# Kept in step with sim.experiments.NAMES (a test checks it); spelled here so that --help stays fast.
NAMES = ("estimator", "buoyancy-steps", "weight-sweep", "order", "disturbance", "lake")
log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=[*NAMES, "all"], help="the experiment, or all of them and a report")
    parser.add_argument("--out", required=True, type=Path, help="output directory (DIR/NAME/ per experiment)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the excitation and noise (default 0)")
    parser.add_argument("--quick", action="store_true", help="shortened runs (every time divided by 4), for tests")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2; 1 = in-process)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--docs", type=Path, default=None,
                        help="with 'all': also write DOCS/results.md and DOCS/results/*.png (relative links)")


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        print("glider experiment: --workers must be >= 1", file=sys.stderr)
        return 2
    if args.seed < 0:
        print("glider experiment: --seed must be >= 0", file=sys.stderr)
        return 2
    names = list(NAMES) if args.name == "all" else [args.name]
    t0 = time.perf_counter()
    summaries = run_experiments(names, args.out, seed=args.seed, quick=args.quick, workers=args.workers,
                                progress=not args.no_progress, report=args.name == "all",
                                docs=args.docs if args.name == "all" else None)
    wall = time.perf_counter() - t0
    for name in names:
        print(f"{name}: {args.out / name}")
    if args.name == "all":
        print(f"report: {args.out / 'report.md'}")
    quick = ", quick" if args.quick else ""
    print(f"done in {wall:.1f} s ({len(summaries)} experiment(s), seed {args.seed}{quick})")
    return 0


def run_experiments(names: Iterable[str], out: Path, *, seed: int = 0, quick: bool = False, workers: int = 2,
                    progress: bool = True, report: bool = False,
                    docs: Path | None = None) -> dict[str, dict[str, Any]]:
    """Run the named experiments and write their files; returns each one's summary (as in summary.json)."""
    from sim import experiments as ex

    _warm_up()
    names = list(names)
    table = ex.experiments(quick)
    pre = ex.providers(quick)
    wanted: dict[str, RunSpec] = {}
    for name in names:
        for spec in table[name]:
            wanted[spec.key] = spec
            if spec.start in pre:
                wanted.setdefault(pre[spec.start].key, pre[spec.start])
    t_start = time.perf_counter()
    epoch = time.time()
    with _Pool(workers) as pool, _bar(sum(s.steps for s in wanted.values()), progress) as bar:
        traces = _execute(pool, list(wanted.values()), pre, seed, bar)
        run_wall_s = time.perf_counter() - t_start
        providing = {k: traces[s.key] for k, s in pre.items() if s.key in traces}
        jobs = {name: pool.submit(write_experiment, name, [traces[s.key] for s in table[name]],
                                  providing, out / name, seed, quick, epoch) for name in names}
        summaries = {name: job.result() for name, job in jobs.items()}
    total_wall_s = time.perf_counter() - t_start
    if report:
        from server.report import write_docs, write_report

        timing = {"runs_wall_s": run_wall_s, "total_wall_s": total_wall_s, "workers": workers,
                  "steps": sum(s.steps for s in wanted.values())}
        write_report(out, summaries, seed=seed, quick=quick, timing=timing)
        if docs is not None:
            write_docs(docs, out, summaries, seed=seed, quick=quick, timing=timing)
    return summaries


def _warm_up() -> None:
    """Import the writers and load the compiled plant kernel once, before the workers are forked."""
    import rerun  # noqa: F401

    import server.report
    import server.telemetry_csv
    import server.viz  # noqa: F401
    from sim.plant import SimulatedGlider

    SimulatedGlider().step(0.0)


def _execute(pool: _Pool, specs: list[RunSpec], pre: dict[str, RunSpec], seed: int,
             bar: Any) -> dict[str, Trace]:
    """Run the providers of start parameters first, then the rest (longest first), on the pool."""
    from sim import experiments as ex

    traces: dict[str, Trace] = {}
    provider_keys = {s.key for s in pre.values()}
    first = [s for s in specs if s.key in provider_keys]
    rest = sorted((s for s in specs if s.key not in provider_keys), key=lambda s: -s.steps)
    # Runs that need no provider's estimate can start with the providers.
    independent = [s for s in rest if s.start not in pre]
    dependent = [s for s in rest if s.start in pre]
    for spec, trace in pool.map_runs([*first, *independent], {}, seed, bar):
        traces[spec.key] = trace
    finals = {name: ex.final_estimates(traces[p.key]) for name, p in pre.items() if p.key in traces}
    for spec, trace in pool.map_runs(dependent, finals, seed, bar):
        traces[spec.key] = trace
    return traces


def execute_run(spec: RunSpec, finals: dict[str, Any], seed: int) -> Trace:
    """One run in a worker: its own generator from (seed, run key), θ(0) from ``finals``."""
    from sim import experiments as ex
    from sim.params import GliderParams

    return ex.run(spec, GliderParams(), ex.rng_for(seed, spec), ex.start_theta(spec, finals))


class _Pool:
    """``workers`` forked processes, or in-process when ``workers == 1`` (same results: each run has its own
    generator)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._exec: ProcessPoolExecutor | None = None
        if workers > 1:
            import multiprocessing

            self._exec = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"),
                                             initializer=_quiet_worker)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        if self._exec is not None:
            return self._exec.submit(fn, *args)
        fut: Future[Any] = Future()
        fut.set_result(fn(*args))
        return fut

    def map_runs(self, specs: list[RunSpec], finals: dict[str, Any], seed: int,
                 bar: Any) -> Iterable[tuple[RunSpec, Trace]]:
        if self._exec is None:
            from sim import experiments as ex
            from sim.params import GliderParams

            for spec in specs:
                yield spec, ex.run(spec, GliderParams(), ex.rng_for(seed, spec), ex.start_theta(spec, finals),
                                   progress=bar.update)
            return
        futures = [(spec, self._exec.submit(execute_run, spec, finals, seed)) for spec in specs]
        for spec, fut in futures:
            trace = fut.result()
            bar.update(spec.steps)
            yield spec, trace

    def __enter__(self) -> _Pool:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._exec is not None:
            self._exec.shutdown(wait=True, cancel_futures=True)


def _quiet_worker() -> None:
    """A worker has nothing to say on stdout; the QP solver's C library prints notices there."""
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)


def _bar(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="step", file=sys.stderr, disable=not enabled, desc="experiments",
                mininterval=0.5)


# --- writing one experiment's files ----------------------------------------------------------------------------
def write_experiment(name: str, own: list[Trace], providing: dict[str, Trace], out_dir: Path, seed: int,
                     quick: bool, epoch: float) -> dict[str, Any]:
    """telemetry.csv, recording.rrd, figures and summary.json of one experiment; returns the summary."""
    from server.report import figures, summarize

    out_dir.mkdir(parents=True, exist_ok=True)
    records = [r for tr in own for r in trace_records(tr, name, epoch)]
    from server.telemetry_csv import TelemetryCsvWriter

    with TelemetryCsvWriter(out_dir / "telemetry.csv") as writer:
        writer.write_many(records)
    write_recording(out_dir / "recording.rrd", name, own, records, seed, epoch)
    summary = summarize(name, own, providing)
    summary["figures"] = [p.name for p in figures(name, own, summary, out_dir)]
    summary["seed"], summary["quick"] = seed, quick
    summary["runs"] = [describe_run(tr.spec) for tr in own]
    (out_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n")
    return summary


def trace_records(tr: Trace, experiment: str, epoch: float) -> list[Any]:
    """The Telemetry records of a run (what a vehicle would have published), ``wall_time`` = epoch + t."""
    import numpy as np

    from control.angles import wrap_pi
    from server.schema import Estimate, MpcInfo, Telemetry

    spec, n = tr.spec, tr.order
    out = []

    def opt(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    for k in range(tr.t_s.size):
        hu, hy = tr.horizon_u_m[k], tr.horizon_yaw_rad[k]
        out.append(Telemetry(
            glider=spec.glider, source="sim", seq=k, t_s=float(tr.t_s[k]), wall_time=epoch + float(tr.t_s[k]),
            dive=f"{experiment}-{spec.key}", yaw_rad=float(tr.yaw_rad[k]), roll_rad=float(tr.roll_rad[k]),
            pitch_rad=float(tr.pitch_rad[k]), depth_m=float(tr.depth_m[k]), x_m=float(tr.x_m[k]),
            y_m=float(tr.y_m[k]), speed_m_s=float(tr.speed_m_s[k]), buoyancy_n=float(tr.buoyancy_n[k]),
            ref_yaw_rad=wrap_pi(float(tr.ref_yaw_rad[k])), u_m=float(tr.u_m[k]), mode=tr.mode[k],
            w1=spec.w1, w2=spec.w2,
            estimate=Estimate(order=n, a=[float(-v) for v in tr.theta[k, :n]],
                              b=[float(v) for v in tr.theta[k, n:]],
                              pred_yaw_rad=opt(tr.pred_yaw_rad[k]), err_rad=opt(tr.err_rad[k]),
                              cov_trace=opt(tr.cov_trace[k])),
            mpc=MpcInfo(status=tr.mpc_status[k], solve_us=opt(tr.solve_us[k]),
                        iters=None if not np.isfinite(tr.iters[k]) else int(tr.iters[k]), cost=opt(tr.cost[k]),
                        horizon_u_m=[float(v) for v in hu if np.isfinite(v)],
                        horizon_yaw_rad=[float(v) for v in hy if np.isfinite(v)]),
        ))
    return out


def schedule_notes(spec: RunSpec) -> list[tuple[float, str]]:
    """The scheduled changes of a run as (t_s, text): reference steps, buoyancy, disturbance, activation."""
    notes = [(t, f"reference -> {math.degrees(v):.1f} deg") for t, v in spec.reference.steps]
    notes += [(t, f"net buoyancy step {d:+.2f} N") for t, d in spec.env.buoyancy_steps]
    for t, d, a in spec.env.yaw_impulses:
        notes += [(t, f"yaw disturbance {a:+.3f} rad on"), (t + d, "yaw disturbance off")]
    if spec.active_from_s > 0:
        notes.append((spec.active_from_s, "estimator" + (" and MPC" if spec.drive == "mpc" else "") + " on"))
    if spec.env.buoyancy_rate_n_s:
        notes.append((spec.env.ramp_start_s, f"pump on: {spec.env.buoyancy_rate_n_s:.4f} N/s"))
    return sorted(n for n in notes if n[0] < spec.duration_s)


def write_recording(path: Path, name: str, own: list[Trace], records: list[Any], seed: int, epoch: float) -> None:
    import rerun as rr

    from server.viz import RerunSink, blueprint

    rec = rr.RecordingStream("glider_steering", recording_id=f"experiment-{name}-seed{seed}")
    rec.save(path, default_blueprint=blueprint([tr.spec.glider for tr in own]))
    sink = RerunSink(rec)
    sink.log_telemetry_batch(records)
    for tr in own:
        notes = schedule_notes(tr.spec)
        sink.log_texts_batch(tr.spec.glider, [t for t, _ in notes], [epoch + t for t, _ in notes],
                             [s for _, s in notes], ["INFO"] * len(notes))
    rec.flush()
    rec.disconnect()


def describe_run(spec: RunSpec) -> dict[str, Any]:
    return {
        "key": spec.key, "glider": spec.glider, "duration_s": spec.duration_s, "drive": spec.drive,
        "order": spec.order, "w1": spec.w1, "w2": spec.w2, "start": spec.start,
        "active_from_s": spec.active_from_s,
        "reference_deg": [[0.0, math.degrees(spec.reference.initial)],
                          *[[t, math.degrees(v)] for t, v in spec.reference.steps]],
        "buoyancy0_n": spec.env.buoyancy0_n, "buoyancy_steps": [list(s) for s in spec.env.buoyancy_steps],
        "buoyancy_rate_n_s": spec.env.buoyancy_rate_n_s, "yaw_impulses": [list(s) for s in spec.env.yaw_impulses],
    }


def _jsonable(obj: Any) -> Any:
    """Plain JSON: numpy scalars to Python, NaN/inf to null (summary.json is strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
