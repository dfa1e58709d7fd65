"""The ``glider`` console script: one subcommand per module in this package.

Each subcommand module exposes ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``, and
keeps its heavy imports inside ``run`` so that ``glider --help`` stays fast.
"""
from __future__ import annotations

import os

# Before anything imports numpy: one OpenBLAS thread. Its worker threads spin for ~0.1 s after a larger BLAS
# call and compete with the vehicles' control step on a small machine (measured); the control problems here are
# far too small for threaded BLAS to pay. A value set in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# Rerun's default batcher tick for streams created without a batcher config of their own (read when a stream is
# created; set here, before any thread runs). The ones that matter are the blueprint streams Rerun makes for
# every dive's default blueprint: nothing is logged to them after it, yet each one's batcher woke five times a
# second for the life of the process (measured: 100 dives' 0.014 cores). The streams that log live (a dive's)
# have their own config (server/records/rerun_live.py); the others are flushed when they end.
os.environ.setdefault("RERUN_FLUSH_TICK_SECS", "10")

import argparse
import importlib
import logging
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import zenoh

    from server.bus import ZenohOptions

# subcommand -> module under server.cli (a module per command keeps each one small and owned).
COMMANDS: dict[str, str] = {
    "up": "up",
    "sim": "sim",
    "bridge": "bridge",
    "board": "board",
    "serve": "serve",
    "record": "record",
    "replay": "replay",
    "router": "router",
    "user": "user",
    "linearize": "linearize",
    "experiment": "experiment",
    "findings": "findings",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="glider", description="Steering control and telemetry for underwater gliders."
    )
    parser.add_argument("--log-level", default="INFO", help="logging level (DEBUG, INFO, WARNING, ...)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        try:
            module = importlib.import_module(f"server.cli.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"server.cli.{module_name}":
                raise
            continue  # a command not built yet is simply not offered
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return int(args._run(args))


# --- shared by the long-running subcommands (sim, router) ------------------------------------------------------
def stop_on_signals() -> threading.Event:
    """An event that SIGINT or SIGTERM sets, so that the subcommand shuts down in order instead of dying."""
    import signal

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def open_bus(command: str, opts: ZenohOptions) -> zenoh.Session | None:
    """``server.bus.open_session(opts)``, or ``None`` after printing why not (e.g. the listen port is taken)."""
    import zenoh

    from server.bus import open_session

    try:
        return open_session(opts)
    except zenoh.ZError as exc:
        print(f"glider {command}: zenoh: {exc}")
        return None



FULL_COLLECTION_EVERY = 100  # second-generation collections per full one (Python's default: 10)


def tune_garbage_collector() -> int:
    """Collect, then move every object alive now out of the garbage collector's sight (``gc.freeze``), and make
    full collections ten times rarer; the number of objects frozen.

    Why: a long-running service's heap is mostly what start-up made (modules, FastAPI, pydantic, Rerun, numpy:
    hundreds of thousands of objects), and the records a fleet streams through it (1000 a second for 100
    gliders, some held seconds for Rerun) trigger a full collection every ~3 s, each walking all of it:
    150-1100 ms with the GIL held, measured in ``glider serve`` with the recorder at 100 gliders (every thread
    stopped meanwhile: the recorder's flush, the event loop). Frozen, a full collection walks only what was made
    since (15-100 ms measured); rarer, it comes about every half minute instead. Start-up objects that become
    garbage later are not reclaimed (they are few; the heap is collected first), and cyclic garbage that
    outlives two young collections waits longer for its full one.
    """
    import gc

    gc.collect()
    gc.freeze()
    young, middle, _ = gc.get_threshold()
    gc.set_threshold(young, middle, FULL_COLLECTION_EVERY)
    return gc.get_freeze_count()
