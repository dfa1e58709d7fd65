"""``glider router``: a Zenoh router (router mode of the Python API) joining vehicles and operators."""
from __future__ import annotations

import argparse

HELP = "run a Zenoh router for fleets across processes and machines (default listen tcp/127.0.0.1:7447)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments

    add_zenoh_arguments(parser, with_mode=False)


def run(args: argparse.Namespace) -> int:
    from server.bus import zenoh_options_from_args
    from server.cli import open_bus, stop_on_signals

    try:
        opts = zenoh_options_from_args(args, mode="router")
    except ValueError as exc:
        print(f"glider router: {exc}")
        return 2
    stop = stop_on_signals()
    session = open_bus("router", opts)
    if session is None:
        return 2
    with session:
        listen = ", ".join(opts.listen) or "loopback only (tcp/127.0.0.1:7447; --zenoh-listen for other machines)"
        print(f"glider router: {session.zid()} listening on {listen}", flush=True)
        stop.wait()
    return 0
