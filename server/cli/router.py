"""``glider router``: a Zenoh router (router mode of the Python API) joining vehicles and operators."""
from __future__ import annotations

import argparse

HELP = "run a Zenoh router for fleets across processes and machines (default listen tcp/[::]:7447)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments

    add_zenoh_arguments(parser, with_mode=False)


def run(args: argparse.Namespace) -> int:
    import signal
    import threading

    import zenoh

    from server.bus import open_session, zenoh_options_from_args

    try:
        opts = zenoh_options_from_args(args, mode="router")
    except ValueError as exc:
        print(f"glider router: {exc}")
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = open_session(opts)
    except zenoh.ZError as exc:  # e.g. the listen port is taken
        print(f"glider router: zenoh: {exc}")
        return 2
    with session:
        listen = ", ".join(opts.listen) or "Zenoh's default (tcp/[::]:7447)"
        print(f"glider router: {session.zid()} listening on {listen}", flush=True)
        stop.wait()
    return 0
