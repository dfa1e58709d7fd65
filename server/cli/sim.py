"""``glider sim``: simulated gliders on the bus, in real time, faster, or as fast as possible."""
from __future__ import annotations

import argparse

HELP = "run simulated gliders that publish telemetry over Zenoh and obey operator commands"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments

    parser.add_argument("--id", required=True, dest="glider_id", metavar="ID",
                        help="glider id ([a-z0-9_-]{1,32}); with --count N > 1 the ids are ID-0 .. ID-<N-1>")
    parser.add_argument("--count", type=int, default=1, metavar="N", help="gliders in this process (default 1)")
    parser.add_argument("--scenario", default="calm",
                        help="calm (default), buoyancy-steps, disturbance or lake (sim.environment.SCENARIOS)")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="simulated seconds per wall second (default 1: real time; 0: as fast as possible)")
    parser.add_argument("--fast", action="store_true", help="as fast as possible (same as --speed 0)")
    parser.add_argument("--pilot", choices=("recommended", "paper"), default="recommended",
                        help="autopilot: control's recommended preset (default) or the paper's p = 5 MPC")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    parser.add_argument("--max-depth", type=float, default=200.0, metavar="M",
                        help="a dive ends at this depth and the next starts at the surface (default 200 m)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S wall seconds (default: run until Ctrl-C / SIGTERM)")
    add_zenoh_arguments(parser)


def fleet_ids(glider_id: str, count: int) -> list[str]:
    """``[ID]`` for one glider, else ``ID-0 .. ID-<count-1>``; ``ValueError`` if any is not a valid id."""
    from server.schema import GLIDER_ID_RE, is_glider_id

    if count < 1:
        raise ValueError(f"--count must be >= 1, got {count}")
    ids = [glider_id] if count == 1 else [f"{glider_id}-{i}" for i in range(count)]
    bad = [g for g in ids if not is_glider_id(g)]
    if bad:
        raise ValueError(f"invalid glider id {bad[0]!r}: ids must match {GLIDER_ID_RE}")
    return ids


def run(args: argparse.Namespace) -> int:
    import gc

    from server.bus import zenoh_options_from_args
    from server.cli import open_bus, stop_on_signals
    from server.vehicle.runtime import VehicleOptions, start_fleet

    try:
        ids = fleet_ids(args.glider_id, args.count)
        options = VehicleOptions(max_depth_m=args.max_depth)
        speed = 0.0 if args.fast else args.speed
        zopts = zenoh_options_from_args(args)
    except ValueError as exc:
        print(f"glider sim: {exc}")
        return 2
    stop = stop_on_signals()
    session = open_bus("sim", zopts)
    if session is None:
        return 2
    with session:
        try:
            fleet = start_fleet(session, ids, scenario=args.scenario, speed=speed, seed=args.seed, options=options,
                                pilot=args.pilot)
        except ValueError as exc:
            print(f"glider sim: {exc}")
            return 2
        # Everything allocated so far (modules, the QPs, the plants) lives as long as the process: keep it out of
        # the cyclic GC, whose full collections would otherwise stall a 100-glider tick by tens of ms.
        gc.freeze()
        span = ids[0] if len(ids) == 1 else f"{ids[0]}..{ids[-1]}"
        print(f"glider sim: {len(ids)} glider(s) {span}, scenario {args.scenario}, "
              f"speed {speed if speed > 0 else 'max'}, zenoh {session.zid()}", flush=True)
        try:
            stop.wait(args.duration)
        finally:
            fleet.stop()
    return 0
