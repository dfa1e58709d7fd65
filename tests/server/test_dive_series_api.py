"""``GET /api/dives/{dive}/series``, ``/at`` and ``/marks`` over a dive the real recorder wrote (real app)."""
from __future__ import annotations

import io
from collections.abc import Iterator
from typing import Any

import pytest
from dive_fixture import W2_NEW, W2_OLD, record_dive, yaw_at
from fastapi.testclient import TestClient
from support import wait_for

from server.bus import ZenohOptions, open_session
from server.records.archive import DiveArchive
from server.records.telemetry_csv import read_telemetry_csv
from server.service.app import create_app
from server.service.routes.dives import router_for
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(90)


@pytest.fixture(scope="module")
def dive(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    rec = record_dive(tmp_path_factory.mktemp("data"))
    with open_session(ZenohOptions(listen=())) as session:
        app = create_app(Settings(token="dive-series-token"), session, rec.history,  # type: ignore[arg-type]
                         routers=[router_for(DiveArchive(rec.data, rec.catalog), rec.history)])
        with TestClient(app, base_url="http://127.0.0.1") as client:
            csv_text = client.get(f"/api/dives/{rec.dive}/telemetry.csv").text
            yield {"client": client, "rec": rec, "rows": list(read_telemetry_csv(io.StringIO(csv_text)))}


def test_series_of_the_whole_dive_decimated(dive: dict[str, Any]) -> None:
    c, rec, rows = dive["client"], dive["rec"], dive["rows"]
    body = c.get(f"/api/dives/{rec.dive}/series", params={"buckets": 50, "signals": "yaw_rad,depth_m,w2"}).json()
    assert body["span"] == {"t0_s": 0.0, "t1_s": rows[-1].t_s, "rows": rec.rows}
    assert body["decimated"] and body["buckets"] == 50 and len(body["t_s"]) == 50 and body["rows"] == rec.rows
    assert set(body["signals"]) == {"yaw_rad", "depth_m", "w2"} and body["error"] is None
    yaw = body["signals"]["yaw_rad"]
    assert max(yaw["max"]) == max(r.yaw_rad for r in rows) and min(yaw["min"]) == min(r.yaw_rad for r in rows)
    assert body["signals"]["depth_m"]["max"][-1] == rows[-1].depth_m
    assert {W2_OLD, W2_NEW} <= set(body["signals"]["w2"]["max"])
    assert "estimate.err_rad" in body["available"] and "roll_rad" in body["available"]


def test_series_of_a_window_gives_its_rows(dive: dict[str, Any]) -> None:
    c, rec, rows = dive["client"], dive["rec"], dive["rows"]
    body = c.get(f"/api/dives/{rec.dive}/series", params={"from_s": 10.0, "to_s": 12.0, "buckets": 4000,
                                                          "signals": "yaw_rad"}).json()
    want = [r for r in rows if 10.0 <= r.t_s <= 12.0]
    assert not body["decimated"] and body["rows"] == len(want) == 21
    assert body["t_s"] == [r.t_s for r in want]
    assert body["signals"]["yaw_rad"]["min"] == [r.yaw_rad for r in want]
    outside = c.get(f"/api/dives/{rec.dive}/series", params={"from_s": 1000.0, "to_s": 2000.0}).json()
    assert outside["rows"] == 0 and outside["t_s"] == []


def test_at_gives_the_row_at_or_before_and_the_configuration_in_force(dive: dict[str, Any]) -> None:
    c, rec, rows = dive["client"], dive["rec"], dive["rows"]
    for t in (0.0, 3.33, 25.0, rec.change_t_s - 0.01, 59.9, 1e6):
        body = c.get(f"/api/dives/{rec.dive}/at", params={"t_s": t}).json()
        want = [r for r in rows if r.t_s <= t][-1]
        v = body["values"]
        assert v["t_s"] == want.t_s and v["seq"] == want.seq and v["yaw_rad"] == want.yaw_rad == yaw_at(want.seq)
        assert v["depth_m"] == want.depth_m and v["mode"] == want.mode and v["w2"] == want.w2
        assert v["estimate.err_rad"] == want.estimate.err_rad
        assert body["config"]["w2"] == want.w2 and body["config"]["dt_s"] == 0.1
        assert body["config"]["estimator"]["forgetting"] == 1.0
    before = c.get(f"/api/dives/{rec.dive}/at", params={"t_s": -1.0}).json()
    assert before["values"] is None and before["config"]["w2"] == W2_OLD, "the configuration of the dive's start"


def test_marks_place_the_weight_change_at_its_step(dive: dict[str, Any]) -> None:
    c, rec = dive["client"], dive["rec"]
    marks = c.get(f"/api/dives/{rec.dive}/marks").json()["marks"]
    change = [m for m in marks if m["kind"] == "change"]
    assert len(change) == 1 and change[0]["t_s"] == rec.change_t_s and change[0]["type"] == "weights"
    assert change[0]["changes"]["w2"] == {"old": W2_OLD, "new": W2_NEW}
    assert change[0]["client"] == "127.0.0.1:5 (panel)"
    dives = [m["text"] for m in marks if m["type"] == "dive"]
    assert dives == [f"dive start: {rec.dive}", f"dive end: {rec.dive}"]


def test_listing_the_dives_starts_reading_the_newest(dive: dict[str, Any]) -> None:
    rec = dive["rec"]
    router = router_for(DiveArchive(rec.data, rec.catalog), rec.history)
    with open_session(ZenohOptions(listen=())) as session:
        app = create_app(Settings(token="dive-series-token"), session, rec.history,  # type: ignore[arg-type]
                         routers=[router])
        with TestClient(app, base_url="http://127.0.0.1") as client:
            cache = router.dive_reads.cache  # type: ignore[attr-defined]
            assert cache.loads["copy"] == cache.loads["full"] == 0
            assert client.get("/api/dives").json()[0]["dive"] == rec.dive
            wait_for(lambda: cache.loads["copy"] == 1, 20.0, "the newest dive read in the background")
            client.get(f"/api/dives/{rec.dive}/series", params={"buckets": 10})
            assert cache.loads == {"full": 0, "appended": 0, "cached": 1, "copy": 1, "copy_stale": 0,
                                   "copy_errors": 0}, "the open finds it in memory, read from its series.arrow"


@pytest.mark.parametrize(("path", "params", "field"), [
    ("series", {"buckets": 0}, "buckets"),
    ("series", {"buckets": 4001}, "buckets"),
    ("series", {"buckets": "many"}, "buckets"),
    ("series", {"from_s": 5, "to_s": 1}, "from_s"),
    ("series", {"from_s": "nan"}, "from_s"),
    ("series", {"signals": "yaw_rad,heading_deg"}, "signals"),
    ("at", {}, "t_s"),
    ("at", {"t_s": "inf"}, "t_s"),
    ("at", {"t_s": "soon"}, "t_s"),
])
def test_bad_parameters_are_422_naming_the_field(dive: dict[str, Any], path: str, params: dict[str, Any],
                                                 field: str) -> None:
    r = dive["client"].get(f"/api/dives/{dive['rec'].dive}/{path}", params=params)
    assert r.status_code == 422, r.text
    assert any(e["loc"][-1] == field for e in r.json()["detail"]), r.json()


@pytest.mark.parametrize("path", ["/api/dives/nope-1/series", "/api/dives/nope-1/at?t_s=1",
                                  "/api/dives/nope-1/marks", "/api/dives/a..b/series"])
def test_unknown_dives_are_404(dive: dict[str, Any], path: str) -> None:
    assert dive["client"].get(path).status_code == 404
