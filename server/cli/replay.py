"""``glider replay DIVE``: a recorded dive back on the bus as glider ``replay-<glider>`` (or in a Rerun viewer)."""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

HELP = "play a recorded dive back onto the bus as glider replay-<glider> (or open it in Rerun with --rerun)"
PROGRESS_PERIOD_S = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments

    parser.add_argument("dive", metavar="DIVE", help="a dive id of the data folder, or the path of a dive folder")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="dive seconds per second, 0.25 .. 1000 (default 1)")
    parser.add_argument("--from", dest="from_s", type=float, default=None, metavar="S",
                        help="start at this t_s of the dive, s (default: its first record)")
    parser.add_argument("--to", dest="to_s", type=float, default=None, metavar="S",
                        help="end at this t_s, s (default: its last record)")
    parser.add_argument("--loop", action="store_true", help="start again at --from after --to, until Ctrl-C")
    parser.add_argument("--as", dest="as_id", default=None, metavar="ID",
                        help="the replay's glider id (default replay-<the dive's glider>)")
    parser.add_argument("--rerun", action="store_true",
                        help="open the dive in a local Rerun viewer instead of putting it on the bus")
    parser.add_argument("--data", default=None, metavar="DIR",
                        help="data folder holding dives/ (default ./glider-data, env GLIDER_DATA)")
    add_zenoh_arguments(parser)


def dive_folder(dive: str, data: str | None) -> Path:
    """A dive folder given by path (it holds a telemetry.csv) or by id in the data folder; ``ValueError`` if
    neither."""
    import os

    from server.records.dive_files import TELEMETRY_CSV, dive_dir, is_dive_id

    path = Path(dive)
    if (path / TELEMETRY_CSV).is_file():
        return path
    root = Path(data or os.environ.get("GLIDER_DATA") or "glider-data")
    if is_dive_id(dive) and (dive_dir(root, dive) / TELEMETRY_CSV).is_file():
        return dive_dir(root, dive)
    raise ValueError(f"no dive {dive!r}: neither a dive folder nor a dive of {root / 'dives'}")


def progress_line(status: dict[str, Any]) -> str:
    """One line of progress: position in the window, records, and the schedule's lateness."""
    span = status["to_s"] - status["from_s"]
    done = 100.0 * (status["t_s"] - status["from_s"]) / span if span > 0 else 100.0
    late = status.get("lateness_p99_s")
    late_txt = f", late p99 {late * 1e3:.0f} ms" if late is not None and math.isfinite(late) else ""
    loops = f", loop {status['loops'] + 1}" if status.get("loop") else ""
    return (f"t_s {status['t_s']:.1f} / {status['to_s']:.1f} s ({done:.0f}%){loops}, {status['records']} records, "
            f"{status['events']} events, x{status['speed']:g}{late_txt}")


def run(args: argparse.Namespace) -> int:
    from server.bus import zenoh_options_from_args
    from server.cli import open_bus, stop_on_signals
    from server.records.dive_files import DiveFileError
    from server.records.replay import check_speed
    from server.records.replay_bus import BusReplay
    from server.records.replay_dive import ReplayDive

    try:
        check_speed(args.speed)
        dive = ReplayDive(dive_folder(args.dive, args.data))
        print(f"glider replay: dive {dive.dive} of {dive.glider}: {len(dive.index)} records, t_s "
              f"{dive.t_first:g} .. {dive.t_last:g} s (indexed in {dive.index.build_s * 1e3:.0f} ms)", flush=True)
        if dive.index.damage is not None:
            print(f"glider replay: {dive.index.damage.sentence()}", flush=True)
        if args.rerun:
            return _rerun(dive, args)
        zopts = zenoh_options_from_args(args)
    except (ValueError, DiveFileError) as exc:
        print(f"glider replay: {exc}")
        return 2
    stop = stop_on_signals()
    session = open_bus("replay", zopts)
    if session is None:
        return 2
    with session:
        try:
            rep = BusReplay(session, dive, glider=args.as_id, speed=args.speed, from_s=args.from_s,
                            to_s=args.to_s, loop=args.loop)
        except ValueError as exc:
            print(f"glider replay: {exc}")
            return 2
        told, state = False, "playing"
        rep.start()
        print(f"glider replay: as glider {rep.glider} (source replay), t_s {rep.replay.start_s:g} .. "
              f"{rep.replay.end_s:g} s at x{rep.replay.speed:g}{', loop' if args.loop else ''}", flush=True)
        try:
            while not stop.wait(PROGRESS_PERIOD_S):
                status = rep.status()
                print(f"glider replay: {progress_line(status)}", flush=True)
                if rep.damage is not None and not told:
                    told = True
                    print(f"glider replay: {rep.damage.sentence()}", flush=True)
                state = status["state"]
                if state in ("finished", "stopped"):
                    break
        finally:
            rep.close()
        status = rep.status()
        print(f"glider replay: done: {status['records']} records, {status['events']} events, "
              f"{status['commands_refused']} commands refused"
              + (f"; stopped at {status['stopped_at']['file']} line {status['stopped_at']['line']}"
                 if status["stopped_at"] else ""), flush=True)
        return 1 if state == "stopped" else 0  # stopped by itself: a failure (logged)


def _rerun(dive: Any, args: argparse.Namespace) -> int:
    from server.records.replay_rerun import open_in_viewer, viewer_command

    lo = dive.t_first if args.from_s is None else args.from_s
    hi = dive.t_last if args.to_s is None else args.to_s
    has_rrd = viewer_command(dive.folder) is not None
    how = "its recording.rrd" if has_rrd else "its rows (it has no recording.rrd)"
    print(f"glider replay: opening dive {dive.dive} in a Rerun viewer from {how}", flush=True)
    if has_rrd and (args.from_s is not None or args.to_s is not None or args.speed != 1.0):
        print("glider replay: the whole recording opens; set the speed and the range in the viewer's time panel",
              flush=True)
    viewer = open_in_viewer(dive, lo, hi, args.speed)
    if viewer is not None:
        viewer.wait()
    else:
        time.sleep(0.5)  # the spawned viewer has what was logged; it runs on its own
    return 0
