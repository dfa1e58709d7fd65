"""``glider replay DIVE --rerun``: a recorded dive opened in a local Rerun viewer instead of the bus.

A dive with a ``recording.rrd`` opens as it is: the viewer binary of the rerun-sdk wheel is started on the file
(:func:`viewer_command`; its own time panel plays, pauses, loops and steps). A dive without one (recorded with
Rerun unavailable, or its ``.rrd`` lost) is logged from its CSV and events into a new stream
(:func:`log_dive`, the same entities and blueprint as the recorder's), sent to a spawned viewer, with the
window's rows only and the speed preset in its time panel.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from server.records.dive_files import RECORDING_RRD
from server.records.replay_dive import CHUNK_ROWS, ReplayDive
from server.records.rerun_live import APP_ID, rerun_binary
from server.records.rerun_sink import SIM_TIME, RerunSink, blueprint


def viewer_command(folder: Path) -> list[str] | None:
    """The command that opens the dive's ``recording.rrd`` in a native viewer (``None`` if it has none)."""
    rrd = Path(folder) / RECORDING_RRD
    return [str(rerun_binary()), str(rrd)] if rrd.is_file() and rrd.stat().st_size > 0 else None


def replay_blueprint(glider: str, speed: float) -> rrb.Blueprint:
    """The recorder's layout for ``glider``, its time panel playing at ``speed``."""
    panel = rrb.TimePanel(timeline=SIM_TIME, playback_speed=speed, play_state="playing")
    return rrb.Blueprint(blueprint([glider]).root_container, panel, collapse_panels=True)


def log_dive(rec: rr.RecordingStream, dive: ReplayDive, from_s: float | None = None,
             to_s: float | None = None) -> int:
    """Log the dive's records (``from_s <= t_s <= to_s``) and events into ``rec``; the number of records.

    Stops where the file is damaged (:class:`~server.records.replay_dive.Damage`), as the bus replay does.
    """
    sink = RerunSink(rec)
    idx = dive.index
    lo = 0 if from_s is None else max(idx.last_at_or_before(from_s), 0)
    hi = len(idx) if to_s is None else idx.first_after(to_s)
    n = 0
    for start in range(lo, hi, CHUNK_ROWS * 16):
        recs, damage = idx.records(start, min(hi, start + CHUNK_ROWS * 16))
        if recs:
            sink.log_telemetry_batch(recs)
            n += len(recs)
        if damage is not None:
            sink.log_text(dive.glider, recs[-1].t_s if recs else dive.t_first, 0.0, damage.sentence(), "ERROR")
            break
    t_lo = float(idx.t_s[lo]) if len(idx) else dive.t_first
    t_hi = float(idx.t_s[hi - 1]) if hi > 0 else dive.t_last
    for t, ev in zip(dive.events.t_s, dive.events.events, strict=True):
        if t_lo <= t <= t_hi:
            sink.log_event(ev)
    return n


def open_in_viewer(dive: ReplayDive, from_s: float, to_s: float, speed: float) -> subprocess.Popen[bytes] | None:
    """Open the dive in a native viewer: its ``.rrd`` if it has one (the viewer process), else logged rows to a
    spawned viewer (``None``: the viewer runs on its own)."""
    cmd = viewer_command(dive.folder)
    if cmd is not None:
        return subprocess.Popen(cmd)
    rec = rr.RecordingStream(APP_ID, recording_id=f"replay-{dive.dive}")
    rec.spawn(default_blueprint=replay_blueprint(dive.glider, speed))
    log_dive(rec, dive, from_s, to_s)
    rec.flush(timeout_sec=30.0)
    return None
