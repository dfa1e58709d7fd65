"""``glider bridge``: a vehicle whose plant is the glider's board on a serial line (docs/bridge.md)."""
from __future__ import annotations

import argparse

HELP = "steer a glider's board over a serial line: the vehicle runtime with the serial link as its plant"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments

    parser.add_argument("--serial", required=True, metavar="PORT",
                        help="the board's port: /dev/ttyUSB0, a pty, socket://host:port, rfc2217://host:port")
    parser.add_argument("--baud", type=int, default=115200, metavar="B",
                        help="line rate, bit/s (default 115200; 38400 is the least that works, docs/bridge.md)")
    parser.add_argument("--id", required=True, dest="glider_id", metavar="ID", help="glider id ([a-z0-9_-]{1,32})")
    parser.add_argument("--pilot", choices=("recommended", "paper"), default="recommended",
                        help="autopilot: control's recommended preset (default) or the paper's p = 5 MPC")
    parser.add_argument("--ttl", type=float, default=1.0, metavar="S",
                        help="time-to-live of each command on the board, s (default 1); then it centres the mass")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="board seconds per wall second: only for a simulated board run with the same --speed")
    parser.add_argument("--max-depth", type=float, default=200.0, metavar="M",
                        help="a dive ends at this depth (default 200 m)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S wall seconds (default: run until Ctrl-C / SIGTERM)")
    add_zenoh_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from server.bus import zenoh_options_from_args
    from server.cli import open_bus, stop_on_signals
    from server.schema import GLIDER_ID_RE, is_glider_id
    from server.vehicle.runtime import VehicleOptions, start_vehicle
    from server.vehicle.serial_plant import SerialPlant

    try:
        if not is_glider_id(args.glider_id):
            raise ValueError(f"invalid glider id {args.glider_id!r}: must match {GLIDER_ID_RE}")
        if not (args.speed > 0.0 and args.baud > 0):
            raise ValueError("--speed and --baud must be > 0")
        if not 0.0 < args.ttl <= 60.0:
            raise ValueError(f"--ttl must be in (0, 60] s, got {args.ttl}")
        options = VehicleOptions(max_depth_m=args.max_depth)
        zopts = zenoh_options_from_args(args)
    except ValueError as exc:
        print(f"glider bridge: {exc}")
        return 2
    stop = stop_on_signals()
    session = open_bus("bridge", zopts)
    if session is None:
        return 2
    with session:
        try:
            plant = SerialPlant(args.serial, baud=args.baud, ttl_s=args.ttl, time_scale=args.speed)
        except ValueError as exc:
            print(f"glider bridge: {exc}")
            return 2
        fleet = start_vehicle(session, args.glider_id, plant, pilot=args.pilot, options=options, speed=args.speed)
        print(f"glider bridge: {args.glider_id} on {args.serial} at {args.baud} baud, zenoh {session.zid()}",
              flush=True)
        try:
            stop.wait(args.duration)
        finally:
            fleet.stop()
    return 0
