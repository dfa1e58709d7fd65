"""The panel's dive view in headless Chromium over a dive the real recorder wrote, served by real uvicorn; the
axis rules of the shared plot code; the live view read-only for a replayed glider."""
from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest
from dive_fixture import W2_NEW, W2_OLD, record_dive
from playwright.sync_api import Page, expect
from support import ServiceThread, free_port

from server.bus import ZenohOptions, open_session
from server.records.archive import DiveArchive
from server.records.telemetry_csv import read_telemetry_csv
from server.service.app import create_app
from server.service.routes.dives import router_for
from server.service.settings import Settings

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]
TOKEN = "dive-view-token-0123"
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


@pytest.fixture(scope="module")
def dive_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """A data folder with one recorded dive (60 s, a weights change at 25 s) and the service over it (its
    replays play the dives of that folder)."""
    rec = record_dive(tmp_path_factory.mktemp("data"))
    with open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as bus:
        app = create_app(Settings(token=TOKEN, data=rec.data), bus, rec.history,  # type: ignore[arg-type]
                         routers=[router_for(DiveArchive(rec.data, rec.catalog), rec.history)])
        with ServiceThread(app) as svc:
            rows = list(read_telemetry_csv(rec.data / "dives" / rec.dive / "telemetry.csv"))
            yield {"url": svc.url, "rec": rec, "rows": rows}


def _errors(page: Page) -> list[str]:
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda r: None if r.url.startswith(("http://127.0.0.1:", "ws://127.0.0.1:", "data:"))
            else errors.append(f"external request {r.url}"))
    return errors


def _cursor(page: Page) -> float:
    return float(page.evaluate("window.diveView.cursor"))


def test_list_open_play_seek_marks_and_export(page: Page, dive_service: dict[str, Any]) -> None:
    rec, rows = dive_service["rec"], dive_service["rows"]
    errors = _errors(page)
    page.goto(dive_service["url"] + f"/#token={TOKEN}")
    page.locator("#nav-dives").click()
    row = page.locator(f'#dive-list tr[data-dive="{rec.dive}"]')
    expect(row).to_be_visible(timeout=10_000)
    cells = row.locator("td").all_inner_texts()
    assert cells[0] == rec.glider and cells[1] == rec.dive and cells[4:] == ["sim", "ended", str(rec.rows)]
    row.click()
    expect(page.locator("#dv-plots")).to_have_attribute("data-drawn", "1", timeout=10_000)
    assert page.locator("#dv-plots .plot canvas").count() == 10, "the live view's 9 plots and the weights"
    expect(page.locator("#dv-info")).to_contain_text(f"{rec.rows} rows")

    # play, then pause: the cursor moves while playing and stays while paused
    page.keyboard.press("+")  # 2x
    expect(page.locator("#dv-speed")).to_have_text("2×")
    page.keyboard.press("Space")
    expect(page.locator("#dv-play")).to_have_attribute("data-playing", "1")
    page.wait_for_function("window.diveView.cursor > 0.5", timeout=10_000)
    page.keyboard.press("Space")
    expect(page.locator("#dv-play")).to_have_attribute("data-playing", "0")
    held = _cursor(page)
    page.wait_for_timeout(300)
    assert _cursor(page) == held
    page.locator("#dv-play").click()  # the button plays too, and Space with it focused pauses once
    expect(page.locator("#dv-play")).to_have_attribute("data-playing", "1")
    page.keyboard.press("Space")
    expect(page.locator("#dv-play")).to_have_attribute("data-playing", "0")
    page.wait_for_timeout(200)
    expect(page.locator("#dv-play")).to_have_attribute("data-playing", "0")

    # seek to a typed time: every value shown is the CSV row at or before it
    for typed, t in (("25.05", 25.05), ("0:24.93", 24.93), ("0:00:40.04", 40.04)):
        page.locator("#dv-time").fill(typed)
        page.locator("#dv-time").press("Enter")
        expect(page.locator("#dv-values")).to_have_attribute("data-t", str(t), timeout=5_000)
        want = [r for r in rows if r.t_s <= t][-1]
        shown = {k: page.locator(f'#dv-values tr[data-signal="{k}"]').get_attribute("data-si")
                 for k in ("t_s", "seq", "yaw_rad", "depth_m", "w2", "estimate.err_rad", "mode")}
        assert float(shown["t_s"]) == want.t_s and int(float(shown["seq"])) == want.seq
        assert float(shown["yaw_rad"]) == want.yaw_rad and float(shown["depth_m"]) == want.depth_m
        assert float(shown["estimate.err_rad"]) == want.estimate.err_rad and shown["mode"] == want.mode
        heading = page.locator('#dv-values tr[data-signal="yaw_rad"] td').inner_text()
        assert heading == f"{math.degrees(want.yaw_rad) % 360:.2f}°"
        w2 = page.locator('#dv-config tr[data-key="w2"] td')
        expect(w2).to_have_text(str(W2_NEW if t >= rec.change_t_s else W2_OLD))

    # step with the arrows (0.1 s, Shift 1 s)
    page.locator("#dv-time").fill("10")
    page.locator("#dv-time").press("Enter")
    page.locator("#dv-plots").click(position={"x": 5, "y": 5})  # focus off the input (no seek: not a plot)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("Shift+ArrowRight")
    assert abs(_cursor(page) - 11.1) < 1e-9
    expect(page.locator("#dv-values")).to_have_attribute("data-t", "11.1", timeout=5_000)
    page.keyboard.press("ArrowLeft")
    assert abs(_cursor(page) - 11.0) < 1e-9

    # the weights change: on the timeline at its time, and a line on every plot where it happened, old -> new
    mark = page.locator("#dv-timeline .dv-mark.change")
    expect(mark).to_have_count(1)
    expect(mark).to_contain_text(f"w2 {W2_OLD} → {W2_NEW}")
    assert float(mark.get_attribute("data-t") or "nan") == rec.change_t_s
    left = float((mark.get_attribute("style") or "").split("left:")[1].split("%")[0])
    span = rows[-1].t_s - rows[0].t_s
    assert abs(left - 100 * (rec.change_t_s - rows[0].t_s) / span) < 1e-3  # CSS keeps 4 decimals
    line = page.locator("#dv-plot-yaw .dv-mark-line.change")
    expect(line).to_contain_text(f"w2 {W2_OLD} → {W2_NEW}")
    want_px = page.evaluate(f"window.diveView.charts.get('yaw').plot.valToPos({rec.change_t_s}, 'x')")
    assert abs(float(line.evaluate("e => parseFloat(e.style.left)")) - want_px) < 0.5
    assert page.locator(".dv-mark-line.change").count() == 10

    # no Rerun viewer served here: the link downloads the dive's .rrd; with one, it opens it in the viewer
    rrd = page.locator("#dv-rerun")
    assert (rrd.get_attribute("href") or "").endswith(f"/api/dives/{rec.dive}/recording.rrd")
    assert rrd.get_attribute("download") == f"{rec.dive}.rrd"
    assert page.evaluate("async (u) => (await fetch(u)).status", rrd.get_attribute("href")) == 200
    viewer = "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    page.evaluate("(v) => window.diveView.rerunLink('dv-1', { viewer_url: v, running: true }, null)", viewer)
    want = f"{dive_service['url']}/api/dives/{rec.dive}/recording.rrd"
    assert rrd.get_attribute("href") == f"http://127.0.0.1:9090/?url={quote(want, safe='')}"
    assert rrd.get_attribute("download") is None and rrd.inner_text() == "open in Rerun ↗"

    # zoom by dragging on a plot, then export the visible range: exactly the rows in it
    over = page.locator("#dv-plot-depth .u-over")
    box = over.bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] * 0.2, box["y"] + 20)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + 20, steps=5)
    page.mouse.up()
    page.wait_for_function("window.diveView.view[1] - window.diveView.view[0] < 30", timeout=5_000)
    lo, hi = page.evaluate("window.diveView.view")
    expect(page.locator("#dv-plots")).to_have_attribute("data-decimated", "false")  # 180 rows: drawn as rows
    with page.expect_download() as dl:
        page.locator("#dv-export").click()
    got = list(read_telemetry_csv(Path(dl.value.path())))
    assert [r.seq for r in got] == [r.seq for r in rows if lo <= r.t_s <= hi] and len(got) > 100
    assert not errors, errors


def test_a_long_dive_is_drawn_decimated_keeping_its_extremes(page: Page, dive_service: dict[str, Any]) -> None:
    rec, rows = dive_service["rec"], dive_service["rows"]
    page.goto(dive_service["url"] + f"/#dive/{rec.dive}")
    expect(page.locator("#dv-plots")).to_have_attribute("data-drawn", "1", timeout=10_000)
    page.evaluate("window.diveView.zoom(0, 59.9)")
    out = page.evaluate("""async () => {
        const r = await fetch('/api/dives/dv-1/series?buckets=40&signals=yaw_rad');
        const body = await r.json();
        const { seriesToData } = await import('/dive_plots.js');
        const data = seriesToData(body, [['yaw_rad', (v) => v]]);
        return { n: data[0].length, max: Math.max(...data[1]), min: Math.min(...data[1]), dec: body.decimated };
    }""")
    yaws = [r.yaw_rad for r in rows]
    assert out["dec"] and out["n"] == 80, "two points (min, max) per bucket"
    assert out["max"] == max(yaws) and out["min"] == min(yaws)


def test_axes_fit_flat_and_small_signals_with_ticks_that_differ(page: Page, dive_service: dict[str, Any]) -> None:
    errors = _errors(page)
    page.goto(dive_service["url"] + "/")
    tel = json.loads((FIXTURES / "telemetry.json").read_text())
    out = page.evaluate("""async (tel) => {
        const ax = await import('/axes.js');
        const { Plots } = await import('/plots.js');
        const box = document.createElement('div');
        box.style.width = '900px';
        document.body.append(box);
        const plots = new Plots(box);
        for (let k = 0; k < 30; k++) {  // yaw flat at 0 deg; prediction error about 1e-3 deg
          plots.push({ ...tel, seq: k, t_s: 0.1 * k, yaw_rad: 0, ref_yaw_rad: 0,
            mpc: { ...tel.mpc, horizon_yaw_rad: [0, 0, 0, 0, 0] },
            estimate: { ...tel.estimate, err_rad: (1e-3 * Math.sin(k)) * Math.PI / 180 } });
        }
        plots.draw();
        await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
        const ticksOf = (id) => { const u = plots.charts.get(id).plot; return { labels: u.axes[1]._values,
            min: u.scales.y.min, max: u.scales.y.max }; };
        return { yaw: ticksOf('yaw'), err: ticksOf('err'), depth: ticksOf('depth'),
          fit0: ax.fitRange(0, 0, 1), fitNull: ax.fitRange(null, null, 0.1), step: ax.niceStep(0.004, 4),
          fmt: [ax.formatTick(-0.0000001, 0.0005), ax.formatTick(-0.0005, 0.0005), ax.formatTick(2, 0.5)],
          span: [ax.minSpanOf('deg'), ax.minSpanOf('', 2), ax.minSpanOf('', 0)],
          short: ax.ticks(1.85, 2.15, ax.axisStep(1.85, 2.15, 2)), smaller: [0.5, 0.2, 0.1].map(ax.smallerStep),
          clock: [ax.formatClock(3723.45), ax.formatClock(59.96), ax.parseClock('1:02:03.5'),
                  ax.parseClock('x')] };
    }""", tel)
    yaw, err = out["yaw"], out["err"]
    assert -1 <= yaw["min"] < 0 < yaw["max"] <= 1 and yaw["max"] - yaw["min"] >= 1, yaw  # not 0..100
    for axis in (yaw, err, out["depth"]):
        labels = axis["labels"]
        assert len(labels) >= 3 and len(set(labels)) == len(labels), labels
        assert not any(lb.startswith("-0") and float(lb) == 0 for lb in labels), labels
    assert err["max"] - err["min"] < 0.01 and "0" in err["labels"], err  # the 1e-3 deg error fills its axis
    assert out["fit0"] == [-0.5, 0.5] and out["fitNull"] == [-0.05, 0.05] and out["step"] == 0.001
    assert out["fmt"] == ["0", "-0.0005", "2.0"]
    assert out["span"] == [1, 0.2, 1]
    assert out["short"] == [1.9, 2, 2.1] and out["smaller"] == [0.2, 0.1, 0.05], "a short axis gets 3 ticks"
    assert out["clock"][:3] == ["1:02:03.5", "1:00.0", 3723.5] and math.isnan(out["clock"][3])
    assert not errors, errors


def test_replay_on_bus_and_the_replayed_glider_shown_read_only(page: Page, dive_service: dict[str, Any]) -> None:
    """The dive view's *replay on bus* starts the service's replay (replay-dv, source replay); the live view then
    shows that glider as a replay with every command control disabled and the reason."""
    import httpx2 as httpx

    rec = dive_service["rec"]
    errors = _errors(page)
    page.goto(dive_service["url"] + f"/#token={TOKEN}")
    page.goto(dive_service["url"] + f"/#dive/{rec.dive}")
    expect(page.locator("#dv-plots")).to_have_attribute("data-drawn", "1", timeout=10_000)
    page.locator("#dv-time").fill("5")
    page.locator("#dv-time").press("Enter")
    page.locator("#dv-replay").click()
    expect(page.locator("#dv-replay-status")).to_contain_text("on the bus as replay-dv", timeout=10_000)
    try:
        page.locator("#nav-live").click()
        expect(page.locator("#glider-name")).to_have_text("replay-dv", timeout=15_000)
        banner = page.locator("#replay-banner")
        expect(banner).to_be_visible(timeout=10_000)
        expect(banner).to_contain_text("replay of a recorded dive: it takes no commands")
        expect(page.locator("#b-source")).to_have_text("source replay (a recorded dive)")
        for sel in ("#w1", "#w2", "#w1-range", "#heading", "#ctl-on", "#ctl-off", "#manual", "#est-apply",
                    "#pv-run"):
            expect(page.locator(sel)).to_be_disabled()
            assert "read-only" in (page.locator(sel).get_attribute("title") or "")
        assert not errors, errors
    finally:
        with httpx.Client(base_url=dive_service["url"], headers={"Authorization": f"Bearer {TOKEN}"}) as http:
            for r in http.get("/api/replays").json():
                http.delete(f"/api/replays/{r['id']}")


def test_a_dive_still_recording_grows_in_the_view(page: Page, dive_service: dict[str, Any]) -> None:
    """Rows appended to a recording dive's CSV (as the recorder appends them) appear without a reload."""
    from server.records.dive_files import catalog_fields, dive_dir, write_json_atomic
    from server.records.telemetry_csv import TelemetryCsvWriter

    rec, rows = dive_service["rec"], dive_service["rows"]
    folder = dive_dir(rec.data, "dv-live")
    folder.mkdir(parents=True)
    recs = [r.model_copy(update={"dive": "dv-live"}) for r in rows[:100]]
    with TelemetryCsvWriter(folder / "telemetry.csv") as w:
        w.write_many(recs)
    meta = {"dive": "dv-live", "glider": rec.glider, "source": "sim", "start_wall": recs[0].wall_time,
            "state": "recording", "rows": 100}
    write_json_atomic(folder / "meta.json", meta)
    rec.catalog.upsert_dive("dv-live", **catalog_fields(meta))
    errors = _errors(page)
    page.goto(dive_service["url"] + "/#dive/dv-live")
    expect(page.locator("#dv-plots")).to_have_attribute("data-drawn", "1", timeout=10_000)
    assert page.evaluate("window.diveView.span.rows") == 100
    with TelemetryCsvWriter(folder / "telemetry.csv", append=True) as w:
        w.write_many([r.model_copy(update={"dive": "dv-live"}) for r in rows[100:300]])
    page.wait_for_function("window.diveView.span.rows === 300", timeout=15_000)
    assert page.evaluate("window.diveView.view[1]") == rows[299].t_s, "the view follows the end"
    assert float(page.locator("#dv-scrub").get_attribute("max") or 0) == rows[299].t_s
    assert not errors, errors


def test_playback_keeps_the_cursor_in_sight_and_loops(page: Page, dive_service: dict[str, Any]) -> None:
    rec = dive_service["rec"]
    errors = _errors(page)
    page.goto(dive_service["url"] + f"/#dive/{rec.dive}")
    expect(page.locator("#dv-plots")).to_have_attribute("data-drawn", "1", timeout=10_000)
    page.evaluate("window.diveView.zoom(0, 5)")
    page.wait_for_function("window.diveView.view[1] === 5")
    series: list[str] = []
    page.on("request", lambda r: series.append(r.url) if "/series" in r.url else None)
    for _ in range(4):
        page.keyboard.press("+")  # 1 -> 2 -> 5 -> 10 -> 20
    expect(page.locator("#dv-speed")).to_have_text("20×")
    page.keyboard.press("Space")
    page.wait_for_function("window.diveView.cursor > 20", timeout=10_000)
    page.keyboard.press("Space")
    page.wait_for_function("(d => d.view[0] <= d.cursor && d.cursor <= d.view[1])(window.diveView)",
                           timeout=5_000)  # the last window asked for has come
    cursor, (lo, hi) = page.evaluate("[window.diveView.cursor, window.diveView.view]")
    assert lo <= cursor <= hi and abs(hi - lo - 5) < 1e-9, "the window followed the cursor, its width kept"
    assert 3 <= len(series) <= 12, f"one request per shift of the window, not per frame: {len(series)}"
    # loop the visible range: the cursor stays inside it
    page.locator("#dv-loop").check()
    lo, hi = page.evaluate("window.diveView.loop")
    page.keyboard.press("Space")
    page.wait_for_timeout(1200)  # 24 s of dive at 20x: several turns of the 5 s loop
    cursor = page.evaluate("window.diveView.cursor")
    page.keyboard.press("Space")
    assert lo <= cursor <= hi
    assert not errors, errors
