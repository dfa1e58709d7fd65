"""The dive view on a 6-hour dive: series load, ``/series`` and ``/at`` answers, first draw in Chromium.

A dive of 216,000 rows (6 h at 10 Hz) is written into a fresh data folder with the project's own writer
(``TelemetryCsvWriter.write_columns``, horizon p = 5: 86 MB), with its ``meta.json``, an ``events.jsonl``
holding one weights change, and its catalog row. Then:

* **series load, cold**: ``dive_series.load_series`` with the CSV dropped from the page cache first
  (``fsync`` + ``posix_fadvise(DONTNEED)``): the first look at a dive that is on disk only;
* **series load, warm**: the same, the file in the page cache (a second parse); and ``SeriesCache.get`` of
  an unchanged file (what every later request of the dive costs);
* **baseline** of the same run: the ``csv`` module parsing the same columns of the first 10% of the rows,
  scaled to the whole file (what a pure-Python reader would cost); ``load_speedup`` = baseline / warm load;
* **/series** (1,400 buckets: a plot's pixel columns, every signal) and **/at** (a seek), answered by the real
  app under uvicorn on loopback, client-side time: the first ``/series`` (which loads the dive) and the median
  of later ones;
* **first draw in Chromium**: navigation to ``/#dive/<id>`` until every plot is drawn, from the page's
  navigation start to the frame that paints them (the page's ``dive-drawn`` mark), on a fresh service that has
  not read the dive yet (``first_draw_cold``) and again (``first_draw_warm``: the service has the dive in
  memory); ``*_disk``: the CSV out of the page cache first (a dive of last week), ``*_recent``: in it (a dive
  just recorded: the usual look after a dive). The browser has loaded the panel once before (``/``, the live
  view), so its own start is not counted. ``*_series_ms``: the ``/series`` request's part.
  ``click_to_draw_ms_via_list``: the operator's path on a fresh service: the dive list (whose answer starts
  reading the newest dive in the background), 1.5 s to read it, a click on the dive, until its plots are
  painted. Target (issue 16): 1 s.
* **the columnar copy**: the dive's ``series.arrow`` written as the recorder writes it when a dive closes
  (``copy_write_s``, ``copy_mb``), read back memory-mapped from a cold disk and warm (``copy_load_*_s``;
  ``copy_load_speedup`` = the CSV's warm load / the copy's), then the direct link on a fresh service again with
  the copy present (``first_draw_*_disk_copy``: CSV and copy out of the page cache, ``*_recent_copy``: in it).
  ``first_read_<phase>`` says what the service read the dive from (``copy`` or ``csv``).

Run: ``.venv/bin/python bench/dive_view.py [--rows 216000]``; the last line is one JSON object (``loadavg``
included). :func:`measure` returns the same dict (for ``bench/replay.py``).
"""
from __future__ import annotations

import argparse
import asyncio
import csv
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from server.records.dive_series import SIGNALS, SeriesCache, copy_path, load_series, read_copy, write_copy  # noqa: E402
from server.records.telemetry_csv import TelemetryCsvWriter, flatten  # noqa: E402

DIVE = "bench-20261215T000000Z-001"
GLIDER = "bench"
CHROMIUM = "/usr/bin/chromium"


def write_dive(data: Path, rows: int = 216_000, horizon: int = 5) -> Path:
    """A dive of ``rows`` records at 10 Hz in ``data`` (catalog row, meta.json, events.jsonl, telemetry.csv)."""
    from server.records.catalog import Catalog
    from server.records.dive_files import catalog_fields, dive_dir, write_json_atomic
    from server.schema import Telemetry

    doc = json.loads((ROOT / "tests" / "fixtures" / "telemetry.json").read_text())
    config = json.loads((ROOT / "tests" / "fixtures" / "config.json").read_text())
    folder = dive_dir(data, DIVE)
    folder.mkdir(parents=True)
    wall0 = 1.7815e9
    rec = Telemetry.model_validate({**doc, "glider": GLIDER, "dive": DIVE})
    rng = np.random.default_rng(16)
    with TelemetryCsvWriter(folder / "telemetry.csv", horizon) as w:
        base = dict(zip(w.columns, flatten(rec, horizon), strict=True))
        for start in range(0, rows, 20_000):
            k = np.arange(start, min(rows, start + 20_000))
            t = k * 0.1
            cols: dict[str, Any] = {c: [v] * len(k) for c, v in base.items()}
            cols["seq"] = k.tolist()
            cols["t_s"] = np.round(t, 6).tolist()
            cols["wall_time"] = (wall0 + t).tolist()
            yaw = 0.4 * np.sin(t / 90.0) + 0.01 * rng.standard_normal(len(k))
            cols["yaw_rad"] = np.angle(np.exp(1j * yaw)).tolist()
            cols["depth_m"] = (100.0 * np.abs(np.sin(t / 1200.0))).tolist()
            cols["pitch_rad"] = (0.4 * np.sign(np.cos(t / 1200.0))).tolist()
            cols["u_m"] = np.clip(0.002 * np.sin(t / 7.0), -0.005, 0.005).tolist()
            cols["estimate.err_rad"] = (1e-4 * rng.standard_normal(len(k))).tolist()
            cols["w2"] = np.where(t >= 7200.0, 0.4, 0.1).tolist()
            w.write_columns(cols)
    t1 = round(0.1 * (rows - 1), 6)
    events = [{"type": "dive", "glider": GLIDER, "t_s": 0.0, "wall_time": wall0, "phase": "start", "dive": DIVE,
               "source": "sim"},
              {"type": "ack", "glider": GLIDER, "t_s": 7200.0, "wall_time": wall0 + 7200.0, "cmd_id": "w-1",
               "ok": True, "error": None, "changes": {"w2": {"old": 0.1, "new": 0.4}}},
              {"type": "dive", "glider": GLIDER, "t_s": t1, "wall_time": wall0 + t1, "phase": "end", "dive": DIVE,
               "source": "sim"}]
    (folder / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    meta = {"dive": DIVE, "glider": GLIDER, "source": "sim", "start_wall": wall0, "end_wall": wall0 + t1,
            "state": "ended", "rows": rows, "seq_first": 0, "seq_last": rows - 1, "config": config}
    write_json_atomic(folder / "meta.json", meta)
    catalog = Catalog(data / "catalog.sqlite")
    catalog.upsert_dive(DIVE, **catalog_fields(meta))
    catalog.close()
    return folder / "telemetry.csv"


def _drop_page_cache(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    finally:
        os.close(fd)


def _csv_module_s(path: Path, fraction: float = 0.1) -> float:
    """The csv module reading the same columns of the first ``fraction`` of the rows, scaled to the file."""
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader)
        idx = [header.index(c) for c in ("t_s", *SIGNALS) if c in header]
        total = sum(1 for _ in f)
    n = int(total * fraction)
    t0 = time.perf_counter()
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        next(reader)
        cols: list[list[float]] = [[] for _ in idx]
        for k, row in enumerate(reader):
            if k >= n:
                break
            for col, i in zip(cols, idx, strict=True):
                col.append(float(row[i]) if row[i] else float("nan"))
        np.array(cols)
    return (time.perf_counter() - t0) / fraction


class _Server:
    def __init__(self, app: Any, port: int) -> None:
        import uvicorn

        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        self.thread = threading.Thread(target=lambda: asyncio.run(self.server.serve()), daemon=True)

    def __enter__(self) -> _Server:
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(10)


def _service(data: Path) -> tuple[Any, Any, SeriesCache]:
    from server.bus import ZenohOptions, open_session
    from server.records.archive import DiveArchive
    from server.records.catalog import Catalog
    from server.service.app import create_app
    from server.service.history import ChangeHistory
    from server.service.routes.dives import router_for
    from server.service.settings import Settings

    session = open_session(ZenohOptions(listen=()))
    catalog = Catalog(data / "catalog.sqlite")
    history = ChangeHistory(catalog)
    router = router_for(DiveArchive(data, catalog), history)
    app = create_app(Settings(token="bench-dive-view-token"), session, history,  # type: ignore[arg-type]
                     routers=[router])
    return app, session, router.dive_reads.cache  # type: ignore[attr-defined]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _api(url: str, repeats: int) -> dict[str, Any]:
    import httpx2 as httpx

    out: dict[str, Any] = {}
    with httpx.Client(base_url=url, timeout=60.0) as http:
        q = {"buckets": 1400}
        t0 = time.perf_counter()
        r = http.get(f"/api/dives/{DIVE}/series", params=q)
        out["series_first_ms"] = round((time.perf_counter() - t0) * 1e3, 1)
        r.raise_for_status()
        out["series_bytes"] = len(r.content)
        out["series_signals"] = len(r.json()["signals"])
        warm = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            http.get(f"/api/dives/{DIVE}/series", params=q).raise_for_status()
            warm.append((time.perf_counter() - t0) * 1e3)
        out["series_warm_ms_median"] = round(statistics.median(warm), 1)
        zoom = []
        for k in range(repeats):
            t0 = time.perf_counter()
            window = {"from_s": 3600.0 + 60 * k, "to_s": 3660.0 + 60 * k, "buckets": 1400}
            http.get(f"/api/dives/{DIVE}/series", params=window).raise_for_status()
            zoom.append((time.perf_counter() - t0) * 1e3)
        out["series_zoom_60s_ms_median"] = round(statistics.median(zoom), 1)
        seeks = []
        for k in range(max(repeats, 20)):
            t0 = time.perf_counter()
            http.get(f"/api/dives/{DIVE}/at", params={"t_s": 1000.0 * k + 0.05}).raise_for_status()
            seeks.append((time.perf_counter() - t0) * 1e3)
        out["at_ms_median"] = round(statistics.median(seeks), 1)
        out["at_ms_max"] = round(max(seeks), 1)
    return out


def _first_draw(url: str, via_list: bool = False) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    out: dict[str, Any] = {}
    drawn = "performance.getEntriesByName('dive-drawn').at(-1).startTime"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"])
        page = browser.new_page(viewport={"width": 1500, "height": 1250})
        page.goto(f"{url}/")  # the browser's own first start and the modules (the live view reads no dive)
        if via_list:  # the operator's path: the list (which starts the newest dive's read), a look, a click
            page.goto(f"{url}/#dives")
            row = page.locator(f'#dive-list tr[data-dive="{DIVE}"]')
            row.wait_for(timeout=60_000)
            page.wait_for_timeout(1500)
            t_click = float(page.evaluate("performance.now()"))
            row.click()
            page.wait_for_selector('#dv-plots[data-drawn="1"]', timeout=60_000)
            out["click_to_draw_ms"] = round(float(page.evaluate(drawn)) - t_click, 1)
            browser.close()
            return out
        for name in ("cold", "warm"):
            page.goto("about:blank")
            page.goto(f"{url}/#dive/{DIVE}")
            page.wait_for_selector('#dv-plots[data-drawn="1"]', timeout=60_000)
            out[f"first_draw_{name}_ms"] = round(float(page.evaluate(drawn)), 1)
            out[f"first_draw_{name}_series_ms"] = round(float(page.evaluate(
                "performance.getEntriesByType('resource').find((e) => e.name.includes('/series')).duration")), 1)
        out["first_draw_points"] = int(page.locator("#dv-plots").get_attribute("data-points") or 0)
        browser.close()
    return out


def measure(rows: int = 216_000, repeats: int = 5, browser: bool = True) -> dict[str, Any]:
    """Write the dive, time the loads, the API and (``browser``) the first draw; the figures as one dict."""
    out: dict[str, Any] = {"bench": "dive_view", "rows": rows, "loadavg_start": list(os.getloadavg())}
    with tempfile.TemporaryDirectory(prefix="dive-view-") as tmp:
        data = Path(tmp)
        t0 = time.perf_counter()
        path = write_dive(data, rows)
        out["write_s"] = round(time.perf_counter() - t0, 2)
        out["csv_mb"] = round(path.stat().st_size / 1e6, 1)
        _drop_page_cache(path)
        t0 = time.perf_counter()
        series = load_series(path)
        out["load_cold_s"] = round(time.perf_counter() - t0, 3)
        assert series.rows == rows and series.error is None, series.error
        t0 = time.perf_counter()
        load_series(path)
        out["load_warm_s"] = round(time.perf_counter() - t0, 3)
        cache = SeriesCache()
        cache.get(path)
        t0 = time.perf_counter()
        cache.get(path)
        out["cache_hit_ms"] = round((time.perf_counter() - t0) * 1e3, 3)
        t0 = time.perf_counter()
        series.decimate(float(series.t_s[0]), float(series.t_s[-1]), 1400, series.signals())
        out["decimate_1400_ms"] = round((time.perf_counter() - t0) * 1e3, 1)
        out["baseline_csv_module_s"] = round(_csv_module_s(path), 2)
        out["load_speedup"] = round(out["baseline_csv_module_s"] / out["load_warm_s"], 1)
        del series, cache
        # A fresh service for each: its first read of the dive is in the figures. "disk": the CSV out of the page
        # cache (a dive of last week); "recent": in it (a dive just recorded, the usual look after a dive). Then
        # the same with the dive's columnar copy (series.arrow, as the recorder writes it when a dive closes).
        phases = [("api", True), ("disk", True), ("recent", False), ("list", False), ("copy", None),
                  ("disk_copy", True), ("recent_copy", False)]
        for phase, drop in phases:
            if phase == "copy":
                out.update(_copy_figures(path, out["load_warm_s"]))
                continue
            if phase != "api" and not (browser and Path(CHROMIUM).exists()):
                continue
            if drop:
                _drop_page_cache(path)
                if copy_path(path).exists():
                    _drop_page_cache(copy_path(path))
            app, session, reads = _service(data)
            port = _free_port()
            try:
                with _Server(app, port):
                    url = f"http://127.0.0.1:{port}"
                    if phase == "api":
                        out.update(_api(url, repeats))
                    elif phase == "list":
                        out.update({f"{k}_via_list": v for k, v in _first_draw(url, via_list=True).items()})
                    else:
                        out.update({f"{k}_{phase}": v for k, v in _first_draw(url).items()})
                        out[f"first_read_{phase}"] = "copy" if reads.loads["copy"] else "csv"
            finally:
                session.close()
    out["target_first_draw_ms"] = 1000
    out["loadavg_end"] = list(os.getloadavg())
    return out


def _copy_figures(path: Path, csv_warm_s: float) -> dict[str, Any]:
    """Write the dive's ``series.arrow`` (what the recorder does when the dive closes) and time its reads."""
    out: dict[str, Any] = {}
    t0 = time.perf_counter()
    write_copy(path)
    out["copy_write_s"] = round(time.perf_counter() - t0, 3)
    out["copy_mb"] = round(copy_path(path).stat().st_size / 1e6, 1)
    _drop_page_cache(copy_path(path))
    t0 = time.perf_counter()
    copy = read_copy(path)
    out["copy_load_cold_s"] = round(time.perf_counter() - t0, 3)
    assert copy is not None and copy.rows == load_series(path).rows
    t0 = time.perf_counter()
    read_copy(path)
    out["copy_load_warm_s"] = round(time.perf_counter() - t0, 3)
    out["copy_load_speedup"] = round(csv_warm_s / out["copy_load_warm_s"], 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=216_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-browser", action="store_true")
    args = parser.parse_args()
    print(json.dumps(measure(args.rows, args.repeats, not args.no_browser)))


if __name__ == "__main__":
    main()
