"""Recorded dives for the replay tests, written with the recorder's own files (``DiveFiles``)."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from server.records.dive_files import DiveFiles, dive_dir
from server.schema import AckEvent, Change, NoticeEvent, Telemetry, VehicleConfig

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "telemetry.json"
GLIDER = "sg-042"
DT_S = 0.1


def row(k: int, dive: str, n: int) -> Telemetry:
    """Record k of an n-record dive: yaw a slow sine, w2 0.1 in the first half and 0.4 after."""
    doc = json.loads(FIXTURE.read_text())
    doc.update(glider=GLIDER, dive=dive, seq=k, t_s=round(k * DT_S, 6), wall_time=1.7e9 + k * DT_S,
               yaw_rad=math.sin(0.01 * k), depth_m=0.5 * k * DT_S, w2=0.1 if k < n // 2 else 0.4)
    return Telemetry.model_validate(doc)


def write_dive(data: Path, dive: str, n: int, **meta: Any) -> Path:
    """A dive of ``n`` records at 10 Hz with one weights change (w2 0.1 -> 0.4 at record n // 2) and a notice."""
    folder = dive_dir(data, dive)
    config = VehicleConfig(glider=GLIDER, source="sim", dt_s=DT_S, horizon=5, mode="auto", w1=1.0, w2=0.1,
                           ref_yaw_rad=1.5707963267948966, manual_u_m=0.0,
                           estimator={"order": 2, "forgetting": 0.995, "adapting": True}, max_depth_m=200.0)
    files = DiveFiles(folder, {"dive": dive, "glider": GLIDER, "source": "sim", "start_wall": 1.7e9,
                               "state": "ended", "config": config.model_dump(), **meta})
    for start in range(0, n, 5000):
        files.write_rows([row(k, dive, n) for k in range(start, min(n, start + 5000))])
    half = round((n // 2) * DT_S, 6)
    files.write_event(json.dumps({"type": "dive", "glider": GLIDER, "t_s": 0.0, "wall_time": 1.7e9,
                                  "phase": "start", "dive": dive, "source": "sim"}))
    files.write_event(AckEvent(glider=GLIDER, t_s=half, wall_time=1.7e9 + half, cmd_id="c-1", ok=True,
                               changes={"w2": Change(old=0.1, new=0.4)}).model_dump_json())
    files.write_event(json.dumps({"type": "change", "cmd_type": "weights", "glider": GLIDER, "seq": 1}))
    files.write_event(NoticeEvent(type="solver", glider=GLIDER, t_s=round(half + 0.05, 6),
                                  wall_time=1.7e9 + half, detail="held").model_dump_json())
    files.write_meta()
    files.close()
    return folder
