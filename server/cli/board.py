"""``glider board``: the six-DOF simulator behind a serial port, as a stand-in glider board (docs/bridge.md)."""
from __future__ import annotations

import argparse

HELP = "simulate a glider's board on a serial port (hardware/processor-in-the-loop for glider bridge)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--serial", required=True, metavar="PORT",
                        help="the port to serve: /dev/ttyS0, a pty, socket://host:port, rfc2217://host:port")
    parser.add_argument("--baud", type=int, default=115200, metavar="B", help="line rate, bit/s (default 115200)")
    parser.add_argument("--scenario", default="calm",
                        help="calm (default), buoyancy-steps, disturbance or lake (sim.environment.SCENARIOS)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="board seconds per wall second (default 1: real time)")
    parser.add_argument("--max-depth", type=float, default=200.0, metavar="M",
                        help="the simulated glider climbs back to the surface at this depth (default 200 m)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S wall seconds (default: run until Ctrl-C / SIGTERM)")


def run(args: argparse.Namespace) -> int:
    from server.cli import stop_on_signals
    from server.vehicle.board import Board

    stop = stop_on_signals()
    try:
        board = Board(args.serial, baud=args.baud, scenario=args.scenario, seed=args.seed, speed=args.speed,
                      max_depth_m=args.max_depth)
    except ValueError as exc:
        print(f"glider board: {exc}")
        return 2
    board.start()
    print(f"glider board: {args.serial} at {args.baud} baud, scenario {args.scenario}, speed {args.speed}",
          flush=True)
    try:
        stop.wait(args.duration)
    finally:
        board.stop()
    print(f"glider board: {board.commands} commands, {board.naks} refused, "
          f"{board.neutralised} time-to-live expiries; link {board.link.counts}", flush=True)
    return 0
