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
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sim.experiments import RunSpec, Trace

HELP = "reproduce the paper's experiments (Secs. 5-6): telemetry.csv, summary.json, figures, recording.rrd"
# Kept in step with sim.experiments.NAMES (a test checks it); spelled here so that --help stays fast.
NAMES = ("estimator", "buoyancy-steps", "weight-sweep", "order", "disturbance", "lake")
log = logging.getLogger(__name__)
VALIDATE_STRIDE = 50


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=[*NAMES, "all"], help="the experiment, or all of them and a report")
    parser.add_argument("--out", required=True, type=Path, help="output directory (DIR/NAME/ per experiment)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the excitation and noise (default 0)")
    parser.add_argument("--quick", action="store_true", help="shortened runs (every time divided by 4), for tests")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2; 1 = in-process)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--paper-start", action="store_true",
                        help="start the MPC runs from the printed Tables 4/6 instead of our own estimates")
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
                                docs=args.docs if args.name == "all" else None, paper_start=args.paper_start)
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
                    docs: Path | None = None, paper_start: bool = False) -> dict[str, dict[str, Any]]:
    """Run the named experiments and write their files; returns each one's summary (as in summary.json)."""
    t_start = time.perf_counter()  # the imports and the warm-up count too
    from sim import experiments as ex

    _warm_up()
    names = list(names)
    table = ex.experiments(quick, paper_start=paper_start)
    pre = ex.providers(quick)
    wanted: dict[str, RunSpec] = {}
    for name in names:
        for spec in table[name]:
            wanted[spec.key] = spec
            if spec.start in pre:
                wanted.setdefault(pre[spec.start].key, pre[spec.start])
    epoch = time.time()
    with _Pool(workers) as pool, _bar(sum(s.steps for s in wanted.values()), progress) as bar:
        summaries, run_wall_s = _pipeline(pool, names, table, pre, list(wanted.values()), seed, bar,
                                          (out, quick, epoch))
        run_wall_s -= t_start
    total_wall_s = time.perf_counter() - t_start
    if report:
        from server.experiments.report import write_docs, write_report

        timing = {"runs_wall_s": run_wall_s, "total_wall_s": total_wall_s, "workers": workers,
                  "steps": sum(s.steps for s in wanted.values()), "paper_start": paper_start}
        write_report(out, summaries, seed=seed, quick=quick, timing=timing)
        if docs is not None:
            write_docs(docs, out, summaries, seed=seed, quick=quick, timing=timing)
    return summaries


def _warm_up() -> None:
    """Import the writers and load the compiled plant kernel once, before the workers are forked."""
    import rerun  # noqa: F401

    import server.experiments.figures
    import server.experiments.report
    import server.records.rerun_sink
    import server.records.telemetry_csv  # noqa: F401
    from sim.plant import SimulatedGlider

    SimulatedGlider().step(0.0)


def _pipeline(pool: _Pool, names: list[str], table: dict[str, tuple[RunSpec, ...]], pre: dict[str, RunSpec],
              specs: list[RunSpec], seed: int, bar: Any,
              write_args: tuple[Path, bool, float]) -> tuple[dict[str, dict[str, Any]], float]:
    """Schedule the runs and the writers on the pool as their inputs become ready.

    The providers of start parameters (and runs that need none) go first; the dependent runs follow as soon
    as the providers are done, longest first; each experiment's files are written as soon as its runs are
    done. Returns the summaries and the time (``perf_counter``) when the last run finished.
    """
    from sim import experiments as ex

    out, quick, epoch = write_args
    traces: dict[str, Trace] = {}
    provider_keys = {p.key for p in pre.values()}
    first = [s for s in specs if s.key in provider_keys or s.start not in pre]
    later = [s for s in specs if s not in first]
    running: dict[Future[Any], RunSpec] = {}
    writing: dict[str, Future[Any]] = {}

    def launch(batch: list[RunSpec], finals: dict[str, Any]) -> None:
        for spec in sorted(batch, key=lambda s: -s.steps):
            running[pool.run(spec, finals, seed, bar)] = spec

    launch(first, {})
    last_run = time.perf_counter()
    while running:
        done, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for fut in done:
            spec = running.pop(fut)
            traces[spec.key] = fut.result()
            pool.finished(spec, bar)
        last_run = time.perf_counter()
        if later and {pre[s.start].key for s in later} <= traces.keys():
            finals = {n: ex.final_estimates(traces[p.key]) for n, p in pre.items() if p.key in traces}
            launch(later, finals)
            later = []
        for name in names:
            if name not in writing and all(s.key in traces for s in table[name]):
                providing = {k: traces[p.key] for k, p in pre.items() if p.key in traces}
                writing[name] = pool.submit(write_experiment, name, [traces[s.key] for s in table[name]],
                                            providing, out / name, seed, quick, epoch)
    return {name: writing[name].result() for name in names}, last_run


def execute_run(spec: RunSpec, finals: dict[str, Any], seed: int,
                progress: Callable[[int], None] | None = None) -> Trace:
    """One run (in a worker or in-process): its own generator from (seed, run key), θ(0) from ``finals``."""
    from sim import experiments as ex

    return ex.run(spec, ex.paper_params(), ex.rng_for(seed, spec), ex.start_theta(spec, finals), progress=progress)


class _Pool:
    """``workers`` forked processes, or in-process when ``workers == 1`` (same results: each run has its own
    generator)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._exec: ProcessPoolExecutor | None = None
        if workers > 1:
            import multiprocessing

            self._exec = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"))

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        if self._exec is not None:
            return self._exec.submit(fn, *args)
        fut: Future[Any] = Future()
        fut.set_result(fn(*args))
        return fut

    def run(self, spec: RunSpec, finals: dict[str, Any], seed: int, bar: Any) -> Future[Any]:
        """Start one run; in-process runs report their progress step by step."""
        if self._exec is not None:
            return self._exec.submit(execute_run, spec, finals, seed)
        return self.submit(execute_run, spec, finals, seed, bar.update)

    def finished(self, spec: RunSpec, bar: Any) -> None:
        """A run done on a worker advances the bar by its steps (in-process runs already did)."""
        if self._exec is not None:
            bar.update(spec.steps)

    def __enter__(self) -> _Pool:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._exec is not None:
            self._exec.shutdown(wait=True, cancel_futures=True)


def _bar(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="step", file=sys.stderr, disable=not enabled, desc="experiments",
                mininterval=0.5)


# --- writing one experiment's files ----------------------------------------------------------------------------
def write_experiment(name: str, own: list[Trace], providing: dict[str, Trace], out_dir: Path, seed: int,
                     quick: bool, epoch: float) -> dict[str, Any]:
    """telemetry.csv, recording.rrd, figures and summary.json of one experiment; returns the summary."""
    from server.experiments.figures import figures
    from server.experiments.summary import summarize
    from server.records.telemetry_csv import TelemetryCsvWriter, read_telemetry_csv

    out_dir.mkdir(parents=True, exist_ok=True)
    with TelemetryCsvWriter(out_dir / "telemetry.csv") as writer:
        for tr in own:
            writer.write_columns(trace_columns(tr, name, epoch))
    # Every 50th row through the schema's validation (the first, the last of a run ...): a cheap guard.
    checked = sum(1 for _ in read_telemetry_csv(out_dir / "telemetry.csv", stride=VALIDATE_STRIDE))
    log.debug("%s: %d telemetry rows validated", name, checked)
    write_recording(out_dir / "recording.rrd", name, own, seed, epoch)
    summary = summarize(name, own, providing)
    summary["figures"] = [p.name for p in figures(name, own, summary, out_dir)]
    summary["seed"], summary["quick"] = seed, quick
    summary["runs"] = [describe_run(tr.spec) for tr in own]
    (out_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n")
    return summary


def trace_columns(tr: Trace, experiment: str, epoch: float) -> dict[str, list[Any]]:
    """The telemetry.csv columns of a run: what its vehicle would have published at each step, with
    ``wall_time`` = epoch + t (a simulated dive at real time). Every column of the header is filled."""
    import numpy as np

    from server.records.telemetry_csv import MAX_ORDER, telemetry_columns
    from sim.experiments import HORIZON, wrapped

    spec, n, size = tr.spec, tr.order, tr.t_s.size

    def cells(arr: Any) -> list[Any]:
        return [None if v != v else v for v in np.asarray(arr, dtype=np.float64).tolist()]  # NaN -> empty

    def const(v: Any) -> list[Any]:
        return [v] * size

    nan = np.full(size, np.nan)
    cols: dict[str, list[Any]] = {
        "glider": const(spec.glider), "source": const("sim"), "seq": list(range(size)), "t_s": cells(tr.t_s),
        "wall_time": cells(epoch + tr.t_s), "dive": const(f"{experiment}-{spec.key}"),
        "yaw_rad": cells(tr.yaw_rad),
        "roll_rad": cells(tr.roll_rad), "pitch_rad": cells(tr.pitch_rad), "depth_m": cells(tr.depth_m),
        "x_m": cells(tr.x_m), "y_m": cells(tr.y_m), "speed_m_s": cells(tr.speed_m_s),
        "buoyancy_n": cells(tr.buoyancy_n), "ref_yaw_rad": cells(wrapped(tr.ref_yaw_rad)), "u_m": cells(tr.u_m),
        "mode": list(tr.mode), "w1": const(spec.w1), "w2": const(spec.w2), "estimate.order": const(n),
        "estimate.pred_yaw_rad": cells(wrapped(tr.pred_yaw_rad)), "estimate.err_rad": cells(tr.err_rad),
        "estimate.cov_trace": cells(tr.cov_trace), "mpc.status": list(tr.mpc_status),
        "mpc.solve_us": cells(tr.solve_us), "mpc.cost": cells(tr.cost),
        "mpc.iters": [None if v != v else int(v) for v in tr.iters.tolist()],
    }
    for i in range(MAX_ORDER):
        cols[f"estimate.a[{i + 1}]"] = cells(-tr.theta[:, i] if i < n else nan)
        cols[f"estimate.b[{i + 1}]"] = cells(tr.theta[:, n + i] if i < n else nan)
    for i in range(HORIZON):
        cols[f"mpc.horizon_u_m[{i + 1}]"] = cells(tr.horizon_u_m[:, i])
        cols[f"mpc.horizon_yaw_rad[{i + 1}]"] = cells(wrapped(tr.horizon_yaw_rad[:, i]))
    cols.update(cost_columns(tr))
    for c in telemetry_columns():
        cols.setdefault(c, const(0) if c.startswith("counters.") else const(None))  # nothing to count offline
    return cols


def cost_columns(tr: Trace) -> dict[str, list[Any]]:
    """The ``cost.*`` columns of a run: the vehicle's measured cost of its setting (control.cost_meter), one
    setting per run (its weights are constant), metered step by step as the vehicle would."""
    from control.angles import wrap_pi
    from control.autopilot import AutopilotConfig
    from control.cost_meter import CostMeter
    from sim.experiments import DT_S

    meter = CostMeter(DT_S, AutopilotConfig().u_max_m, tr.spec.du_max_m)
    out: dict[str, list[Any]] = {f"cost.{k}": [] for k in ("since_t_s", "energy_j", "energy_60s_j", "rms_err_rad",
                                                             "limit_s")}
    for y, r, u in zip(tr.yaw_rad.tolist(), tr.ref_yaw_rad.tolist(), tr.u_m.tolist(), strict=True):
        meter.step(wrap_pi(y - r) if math.isfinite(y) else math.nan, u)
        for key, value in (("since_t_s", meter.since_t_s), ("energy_j", meter.energy_j),
                           ("energy_60s_j", meter.energy_window_j), ("rms_err_rad", meter.rms_err_rad),
                           ("limit_s", meter.limit_s)):
            out[f"cost.{key}"].append(value)
    return out


def trace_signals(tr: Trace) -> tuple[dict[str, Any], dict[str, Any]]:
    """The Rerun signals of a run (the entities of :class:`server.records.rerun_sink.RerunSink`), as arrays."""
    from sim.experiments import wrapped

    n = tr.order
    scalars = {
        "yaw_rad": tr.yaw_rad, "ref_yaw_rad": wrapped(tr.ref_yaw_rad),
        "estimate/pred_yaw_rad": wrapped(tr.pred_yaw_rad), "estimate/err_rad": tr.err_rad,
        "estimate/cov_trace": tr.cov_trace, "u_m": tr.u_m, "roll_rad": tr.roll_rad,
        "pitch_rad": tr.pitch_rad, "depth_m": tr.depth_m, "buoyancy_n": tr.buoyancy_n, "speed_m_s": tr.speed_m_s,
        "x_m": tr.x_m, "y_m": tr.y_m, "mpc/solve_us": tr.solve_us, "mpc/cost": tr.cost,
    }
    return scalars, {"estimate/a": -tr.theta[:, :n], "estimate/b": tr.theta[:, n:]}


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


def write_recording(path: Path, name: str, own: list[Trace], seed: int, epoch: float) -> None:
    import rerun as rr

    from server.records.rerun_sink import RerunSink, blueprint

    rec = rr.RecordingStream("glider_steering", recording_id=f"experiment-{name}-seed{seed}")
    rec.save(path, default_blueprint=blueprint([tr.spec.glider for tr in own]))
    sink = RerunSink(rec)
    for tr in own:
        sink.log_columns(tr.spec.glider, tr.t_s, epoch + tr.t_s, *trace_signals(tr))
        notes = schedule_notes(tr.spec)
        sink.log_texts_batch(tr.spec.glider, [t for t, _ in notes], [epoch + t for t, _ in notes],
                             [s for _, s in notes], ["INFO"] * len(notes))
    rec.flush()
    rec.disconnect()


def describe_run(spec: RunSpec) -> dict[str, Any]:
    return {
        "key": spec.key, "glider": spec.glider, "duration_s": spec.duration_s, "drive": spec.drive,
        "order": spec.order, "w1": spec.w1, "w2": spec.w2, "start": spec.start, "pilot": spec.pilot,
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
