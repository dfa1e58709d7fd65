"""``glider findings --out DIR [--docs DOCS] [--quick]``: the studies behind ``docs/findings.md`` (issue 15).

Runs :mod:`server.experiments.studies` in this process, one run after another (about a minute at full length
on one core; ``--quick`` divides every time by 4), and writes ``DIR/findings.md``, ``DIR/findings.json`` and the
figures ``DIR/findings-*.png``; with ``--docs``, also ``DOCS/findings.md`` and ``DOCS/results/findings-*.png``.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

HELP = "the studies of the paper's findings that results.md does not reproduce (docs/findings.md)"
STUDIES = ("order", "convergence", "energy", "table6", "limit_cycle", "equilibrium")
CYCLE_FIGURE = ("paper (p = 5, |Δu| ≤ 0.1 mm)", "p = 20", "no rate bound", "PIL delay 1 step")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--docs", type=Path, default=None, help="also write DOCS/findings.md and DOCS/results/")
    parser.add_argument("--quick", action="store_true", help="every time divided by 4 (for tests)")
    parser.add_argument("--seeds", default="0,1,2,3", help="comma-separated seeds (default 0,1,2,3)")
    parser.add_argument("--only", default=",".join(STUDIES), help=f"comma-separated studies of {STUDIES}")


def _parse(args: argparse.Namespace) -> tuple[list[int], list[str]] | str:
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        return f"--seeds must be comma-separated integers, got {args.seeds!r}"
    if not seeds or min(seeds) < 0:
        return "--seeds must name at least one seed >= 0"
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in only if s not in STUDIES]
    if bad or not only:
        return f"--only: unknown study {bad} (choose from {', '.join(STUDIES)})"
    return seeds, only


def run(args: argparse.Namespace) -> int:
    parsed = _parse(args)
    if isinstance(parsed, str):
        print(f"glider findings: {parsed}", file=sys.stderr)
        return 2
    seeds, only = parsed
    t0 = time.perf_counter()
    results, traces = run_studies(seeds, args.quick, only)
    paths = write_findings(args.out, results, traces, quick=args.quick, seeds=seeds, docs=args.docs)
    print(f"findings: {paths[0]} ({time.perf_counter() - t0:.1f} s)")
    return 0


def run_studies(seeds: list[int], quick: bool, only: list[str] | tuple[str, ...] = STUDIES,
                progress: bool = True) -> tuple[dict[str, Any], dict[Any, Any]]:
    """The studies' results (plain data) and the traces their figures draw."""
    from server.experiments import studies as st

    t0 = time.perf_counter()

    def tell(msg: str) -> None:
        if progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    results: dict[str, Any] = {}
    traces: dict[Any, Any] = {}
    starts = st.sec51_starts(seeds, quick) if {"order", "energy", "limit_cycle"} & set(only) else {}
    if "order" in only:
        res = st.order_study(starts, quick, tell)
        traces.update({("order", *k): tr for k, tr in res.pop("traces").items()})
        results["order"] = res
    if "convergence" in only:
        results["convergence"] = st.convergence_study(seeds, quick, tell)
    if "energy" in only:
        results["energy"] = st.energy_study(seeds[0], starts[seeds[0]], quick, tell)
    if "table6" in only:
        results["table6"] = st.table6_study(seeds, quick, tell)
    if "limit_cycle" in only:
        res = st.limit_cycle_study(starts, quick, tell)
        traces.update({("cycle", k): tr for k, tr in res.pop("traces").items() if k in CYCLE_FIGURE})
        results["limit_cycle"] = res
    if "equilibrium" in only:
        results["equilibrium"] = st.equilibrium_study()
        tell("equilibrium study")
    return results, traces


def write_findings(out: Path, results: dict[str, Any], traces: dict[Any, Any], *, quick: bool, seeds: list[int],
                   docs: Path | None = None) -> list[Path]:
    """findings.md, findings.json and the figures into ``out`` (and ``docs``); returns the paths in ``out``."""
    from server.cli.experiment import _jsonable
    from server.experiments.findings import findings_figures, findings_markdown

    out.mkdir(parents=True, exist_ok=True)
    text = findings_markdown(results, quick=quick, seeds=seeds)
    figs = findings_figures(results, traces, out)
    md = out / "findings.md"
    md.write_text(text.replace("](results/", "]("))   # the figures sit beside it in DIR
    (out / "findings.json").write_text(json.dumps(_jsonable({"quick": quick, "seeds": seeds, **results}),
                                                  indent=1, allow_nan=False) + "\n")
    if docs is not None:
        (docs / "results").mkdir(parents=True, exist_ok=True)
        for fig in figs:
            shutil.copyfile(fig, docs / "results" / fig.name)
        (docs / "findings.md").write_text(text)
    return [md, out / "findings.json", *figs]
