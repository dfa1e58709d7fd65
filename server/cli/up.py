"""``glider up``: the whole embedded system in one process (bus, N simulated gliders, the service, the recorder
with Rerun live)."""
from __future__ import annotations

import argparse

from server.cli.serve import add_service_arguments

HELP = "start everything: in-process Zenoh, simulated gliders and the operator service with its dashboard"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments

    parser.add_argument("--gliders", type=int, default=1, help="number of simulated gliders (default 1)")
    parser.add_argument("--scenario", default="calm", help="simulation scenario of the vehicles (default calm)")
    parser.add_argument("--speed", type=float, default=1.0, help="simulated time per wall second (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the simulated environment")
    from server.cli.record import add_record_arguments

    add_service_arguments(parser)
    add_record_arguments(parser, default_rerun="serve")
    add_zenoh_arguments(parser)


def glider_ids(n: int) -> list[str]:
    """``sg-001``, ``sg-002``, ... (valid ids of ``server.schema.GLIDER_ID_RE``)."""
    return [f"sg-{i:03d}" for i in range(1, n + 1)]


def run(args: argparse.Namespace) -> int:
    import gc

    from server.bus import open_session, zenoh_options_from_args
    from server.cli.record import recording
    from server.cli.serve import recorded_app, serve_app, settings_from_args
    from server.vehicle.runtime import start_fleet

    if not 1 <= args.gliders <= 1000:
        raise SystemExit("--gliders must be within 1..1000")
    settings = settings_from_args(args)
    # One session shared by the vehicles and the service: they still talk only over the bus (local delivery),
    # so splitting them into `glider sim` and `glider serve` processes changes no code.
    try:
        zopts = zenoh_options_from_args(args)
    except ValueError as exc:
        print(f"glider up: {exc}")
        return 2
    # The recorder starts first and stops last: it sees every dive from its first record to its end event.
    with open_session(zopts) as session, recording(session, settings, args.default_rerun) as rec:
        fleet = start_fleet(session, glider_ids(args.gliders), scenario=args.scenario, speed=args.speed,
                            seed=args.seed)
        # As in `glider sim`: what is allocated so far (modules, the QPs, the plants) lives as long as the
        # process; keep it out of the cyclic GC, whose full collections stalled a 100-glider tick by ~45 ms.
        gc.freeze()
        try:
            return serve_app(recorded_app(session, settings, rec), settings, args.tls_cert, args.tls_key)
        finally:
            fleet.stop()
