"""A dive recorded by the real recorder from messages put on a real Zenoh session (tests of the dive view).

The "vehicle" here is the test: it answers ``glider/<id>/config`` with the golden configuration, puts a dive
start, ``n`` telemetry records at 10 Hz of vehicle time (yaw a slow sine, depth a ramp), one accepted weights
change (its ack at ``change_t_s``, w2 0.1 -> 0.4 in the rows from then on) and the dive end. The service's
change history gets the matching change record, as the service would append it.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from support import free_port, wait_for

from server import bus as zbus
from server.bus import ZenohOptions, open_session, put_json
from server.records.catalog import Catalog
from server.records.recorder import Recorder, RecorderOptions
from server.records.rerun_live import RerunLive, RerunOptions
from server.schema import AckEvent, Change, DiveEvent, Telemetry, config_key, event_key, telemetry_key
from server.service.history import ChangeHistory

FIXTURES = Path(__file__).resolve().parent / "fixtures"
W2_OLD, W2_NEW = 0.1, 0.4


@dataclass
class RecordedDive:
    data: Path
    catalog: Catalog
    history: ChangeHistory
    dive: str
    glider: str
    rows: int
    change_t_s: float


def yaw_at(seq: int) -> float:
    return 0.6 * math.sin(0.02 * seq)


def record_dive(data: Path, glider: str = "dv", dive: str = "dv-1", n: int = 600,
                change_seq: int = 250) -> RecordedDive:
    """Record one ended dive into ``data`` (a new data folder) and leave the catalog open for a service."""
    config = {**json.loads((FIXTURES / "config.json").read_text()), "glider": glider}
    doc = json.loads((FIXTURES / "telemetry.json").read_text())
    change_t_s = round(0.1 * change_seq, 10)
    with open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as session:
        answer = json.dumps(config)
        queryable = session.declare_queryable(
            config_key(glider), lambda q: q.reply(config_key(glider), answer, encoding=zbus.JSON))
        catalog = Catalog(data / "catalog.sqlite")
        recorder = Recorder(session, data, catalog, RerunLive(RerunOptions(mode="off")),
                            RecorderOptions(end_grace_s=0.0)).start()
        history = ChangeHistory(catalog)
        history.add_listener(lambda r: recorder.note_change(r.model_dump(mode="json")))
        wall0 = time.time() - 0.1 * n
        put_json(session, event_key(glider), DiveEvent(glider=glider, t_s=0.0, wall_time=wall0, phase="start",
                                                       dive=dive, source="sim"))
        for seq in range(n):
            if seq == change_seq:
                put_json(session, event_key(glider), AckEvent(
                    glider=glider, t_s=change_t_s, wall_time=wall0 + change_t_s - 0.05, cmd_id="w-1", ok=True,
                    changes={"w1": Change(old=1.0, new=1.0), "w2": Change(old=W2_OLD, new=W2_NEW)}))
            put_json(session, telemetry_key(glider), Telemetry.model_validate({
                **doc, "glider": glider, "dive": dive, "seq": seq, "t_s": round(0.1 * seq, 10),
                "wall_time": wall0 + 0.1 * seq, "yaw_rad": yaw_at(seq), "depth_m": 0.05 * seq,
                "w2": W2_NEW if seq >= change_seq else W2_OLD,
                "estimate": {**doc["estimate"], "err_rad": 1e-5 * math.sin(seq)}}))
        wait_for(lambda: recorder.counts["written"] >= n, 30.0, "every row written")
        history.append(wall_time=wall0 + change_t_s - 0.04, glider=glider, dive=dive, cmd_id="w-1",
                       type="weights", request={"w1": 1.0, "w2": W2_NEW},
                       changes={"w1": {"old": 1.0, "new": 1.0}, "w2": {"old": W2_OLD, "new": W2_NEW}},
                       client="127.0.0.1:5 (panel)", ack_ms=3.0)
        put_json(session, event_key(glider), DiveEvent(glider=glider, t_s=0.1 * n, wall_time=wall0 + 0.1 * n,
                                                       phase="end", dive=dive, source="sim"))
        wait_for(lambda: (catalog.dive(dive) or {}).get("state") == "ended", 30.0, "the dive to end")
        wait_for(lambda: (_meta(data, dive).get("config") or {}).get("dt_s") == 0.1, 10.0, "the config in meta")
        recorder.stop()
        queryable.undeclare()
    return RecordedDive(data, catalog, history, dive, glider, n, change_t_s)


def _meta(data: Path, dive: str) -> dict[str, Any]:
    try:
        return json.loads((data / "dives" / dive / "meta.json").read_text())  # type: ignore[no-any-return]
    except (OSError, ValueError):
        return {}
