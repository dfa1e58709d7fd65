// The dive view: the recorded dives (GET /api/dives) and, for one dive, the live view's plots over the whole dive
// on one time axis, with a cursor played back in the browser over the fetched data (no bus needed).
// Plots are drawn from GET /api/dives/{dive}/series (min/max per pixel column, re-requested on zoom), the values
// and configuration at the cursor come from GET .../at (the row at or before the cursor), the change history
// and events from GET .../marks. Keys: Space play/pause, +/- speed, ←/→ step 0.1 s (Shift: 1 s).
import uPlot from "/vendor/uplot/uPlot.esm.js";
import { formatClock, parseClock, timeTickOptions } from "./axes.js";
import { getJSON, send } from "./api.js";
import { describeChanges, headingOf } from "./controls.js";
import { C, DEG, axis, line, sizeOf, yOptions } from "./plots.js";
import { ONE, chartSignals, diveSpecs, seriesToData } from "./dive_plots.js";

const $ = (id) => document.getElementById(id);
export const SPEEDS = [0.25, 0.5, 1, 2, 5, 10, 20, 50, 100];
const AT_MIN_MS = 100; // while playing, the values at the cursor are asked at most this often
const FOLLOW_MS = 2000; // a dive still recording is asked again this often (the service reads only what was added)
const divePath = (dive, rest = "") => `/api/dives/${encodeURIComponent(dive)}${rest ? `/${rest}` : ""}`;
const fmt = (v, digits = 4) => (v == null ? "—" : String(Number(v.toPrecision(digits))));

/** The readout rows at the cursor: label, signal, and how it is shown. */
const READOUT = [
  ["t_s", "t_s", (v) => `${fmt(v, 8)} s`], ["seq", "seq", (v) => String(v)],
  ["heading", "yaw_rad", (v) => `${headingOf(v).toFixed(2)}°`], ["reference", "ref_yaw_rad", (v) => `${headingOf(v).toFixed(2)}°`],
  ["y_G", "u_m", (v) => `${fmt(v * 1e3)} mm`], ["roll", "roll_rad", (v) => `${fmt(v * DEG)}°`],
  ["pitch", "pitch_rad", (v) => `${fmt(v * DEG)}°`], ["depth", "depth_m", (v) => `${fmt(v)} m`],
  ["buoyancy", "buoyancy_n", (v) => `${fmt(v)} N`], ["mode", "mode", String], ["MPC", "mpc.status", String],
  ["solve", "mpc.solve_us", (v) => `${fmt(v)} µs`], ["pred. error", "estimate.err_rad", (v) => `${fmt(v * DEG)}°`],
  ["w1", "w1", (v) => fmt(v)], ["w2", "w2", (v) => fmt(v)],
];

export class DiveView {
  constructor() {
    this.dive = null;
    this.span = null;
    this.view = null; // [from_s, to_s] on the plots
    this.cursor = 0;
    this.playing = false;
    this.speed = 1;
    this.loop = null; // [from_s, to_s] while looping
    this.marks = [];
    this.charts = new Map();
    this.available = [];
    this.seq = 0; // ignores answers of superseded requests
    this.at = { inFlight: false, lastMs: 0, shownT: null };
    window.diveView = this; // for the browser tests and the console
    this.wire();
    new ResizeObserver(() => this.resize()).observe($("dv-plots"));
  }

  wire() {
    $("dv-play").addEventListener("click", () => this.togglePlay());
    $("dv-slower").addEventListener("click", () => this.changeSpeed(-1));
    $("dv-faster").addEventListener("click", () => this.changeSpeed(1));
    $("dv-scrub").addEventListener("input", (ev) => this.seek(Number(ev.target.value)));
    $("dv-time").addEventListener("keydown", (ev) => {
      if (ev.key !== "Enter") return;
      ev.preventDefault();
      this.jump($("dv-time").value);
    });
    $("dv-go").addEventListener("click", () => this.jump($("dv-time").value));
    $("dv-loop").addEventListener("change", (ev) => this.setLoop(ev.target.checked));
    $("dv-zoom-all").addEventListener("click", () => this.zoom(this.span.t0_s, this.span.t1_s));
    $("dv-replay").addEventListener("click", () => this.replayOnBus());
    document.addEventListener("keydown", (ev) => this.onKey(ev));
    // Space on a focused button (play, after a click) would click it too on key-up: Space is the view's key.
    document.addEventListener("keyup", (ev) => {
      if (ev.key === " " && ev.target?.tagName === "BUTTON" && !$("dive-view").hidden) ev.preventDefault();
    });
  }

  onKey(ev) {
    if ($("dive-view").hidden || !this.dive || !this.span?.rows) return;
    const tag = ev.target?.tagName;
    if ((tag === "INPUT" && ev.target.type !== "range" && ev.target.type !== "checkbox") || tag === "SELECT"
        || tag === "TEXTAREA") return;
    if (ev.key === " ") { ev.preventDefault(); this.togglePlay(); }
    else if (ev.key === "+" || ev.key === "=") { ev.preventDefault(); this.changeSpeed(1); }
    else if (ev.key === "-" || ev.key === "_") { ev.preventDefault(); this.changeSpeed(-1); }
    else if (ev.key === "ArrowRight" || ev.key === "ArrowLeft") {
      ev.preventDefault();
      const step = (ev.shiftKey ? 1 : 0.1) * (ev.key === "ArrowRight" ? 1 : -1);
      this.seek(Math.round((this.cursor + step) * 1e6) / 1e6);
    }
  }

  // --- the list ------------------------------------------------------------------------------------------
  async showList() {
    this.close();
    $("dive-list-box").hidden = false;
    $("dive-box").hidden = true;
    let rows;
    try { rows = await getJSON("/api/dives"); } catch (err) {
      $("dive-list-status").textContent = err.message === "Not Found"
        ? "This service records no dives (it runs without a data folder: --no-record)." : `no dives: ${err.message}`;
      return;
    }
    $("dive-list-status").textContent = rows.length ? "" : "No dive recorded yet.";
    $("dive-list").replaceChildren(...rows.map((d) => {
      const tr = document.createElement("tr");
      tr.dataset.dive = d.dive;
      const dur = d.end_wall != null && d.start_wall != null ? formatClock(d.end_wall - d.start_wall, 0) : "—";
      const start = d.start_wall != null ? new Date(d.start_wall * 1000).toLocaleString() : "—";
      for (const c of [d.glider, d.dive, start, dur, d.source ?? "—", d.state, d.rows]) {
        const td = document.createElement("td");
        td.textContent = c;
        tr.append(td);
      }
      tr.addEventListener("click", () => { window.location.hash = `#dive/${encodeURIComponent(d.dive)}`; });
      // A pointer resting on a row: the service starts reading that dive (a 6-hour CSV takes 0.4-1 s to parse),
      // so that the click's first draw finds it in memory. One tiny answer; nothing else happens.
      let dwell = null;
      tr.addEventListener("mouseenter", () => {
        dwell = setTimeout(() => fetch(`${divePath(d.dive, "series")}?buckets=1&signals=seq`).catch(() => null), 150);
      });
      tr.addEventListener("mouseleave", () => clearTimeout(dwell));
      return tr;
    }));
  }

  // --- one dive ------------------------------------------------------------------------------------------
  async open(dive) {
    this.close();
    this.dive = dive;
    const seq = ++this.seq;
    $("dive-list-box").hidden = true;
    $("dive-box").hidden = false;
    $("dv-name").textContent = dive;
    $("dv-status").textContent = "loading…";
    $("dv-plots").dataset.drawn = "0";
    performance.mark("dive-open");
    const width = Math.max(200, $("dv-plots").clientWidth - 80);
    let body;
    try {
      body = await getJSON(`${divePath(dive, "series")}?buckets=${Math.min(4000, Math.round(width))}`);
    } catch (err) {
      $("dv-status").textContent = `cannot load ${dive}: ${err.message}`;
      return;
    }
    if (seq !== this.seq) return;
    performance.mark("dive-series");
    this.span = body.span;
    this.available = body.available;
    const order = Math.max(1, ...body.available.map((s) => Number(/^estimate\.a\[(\d+)\]$/.exec(s)?.[1] ?? 0)));
    this.view = [body.from_s, body.to_s];
    this.build(order);
    this.cursor = body.span.t0_s ?? 0;
    this.draw(body);
    this.drawProfile(body);
    // Drawn once the frame with the charts is painted (uPlot commits its canvases before the next frame).
    requestAnimationFrame(() => requestAnimationFrame(() => {
      if (seq !== this.seq) return;
      performance.mark("dive-drawn");
      $("dv-plots").dataset.drawn = "1";
    }));
    $("dv-status").textContent = body.error ? `the file stops at a corrupt line: ${body.error}` : "";
    this.setupScrub();
    this.renderSpeed();
    this.details(dive, seq);
    this.fetchAt(true);
  }

  async details(dive, seq) {
    const [detail, marks, rerun] = await Promise.all([getJSON(divePath(dive)).catch(() => null),
      getJSON(divePath(dive, "marks")).catch(() => ({ marks: [] })), getJSON("/api/rerun").catch(() => null)]);
    if (seq !== this.seq) return;
    this.marks = marks.marks;
    if (detail) {
      const d = detail.dive;
      $("dv-info").textContent = `${d.glider} · ${d.source ?? "—"} · ${d.state} · ${d.rows} rows`
        + (d.lost ? ` · ${d.lost} lost in ${d.gaps} gaps` : "");
    }
    this.renderMarks();
    this.rerunLink(dive, rerun, detail);
    if (detail?.dive.state === "recording" && !this.follow) this.follow = setInterval(() => this.refresh(), FOLLOW_MS);
    else if (detail && detail.dive.state !== "recording" && this.follow) { clearInterval(this.follow); this.follow = null; }
  }

  /** A dive still recording: its new rows drawn (the view follows the end if it showed the end), its marks. */
  async refresh() {
    if (!this.dive || !this.span) return;
    const seq = this.seq;
    const atEnd = this.view[1] >= this.span.t1_s - 1e-9;
    const width = Math.round(this.charts.get("yaw")?.plot.bbox.width / devicePixelRatio || 1000);
    const q = new URLSearchParams({ from_s: this.view[0], buckets: Math.min(4000, Math.max(1, width)) });
    if (!atEnd) q.set("to_s", this.view[1]);
    const [body, whole] = await Promise.all([getJSON(`${divePath(this.dive, "series")}?${q}`),
      getJSON(`${divePath(this.dive, "series")}?signals=depth_m&buckets=${Math.min(4000, Math.max(1, width))}`)])
      .catch(() => [null, null]);
    if (!body || seq !== this.seq) return;
    this.span = body.span;
    this.view = [body.from_s, body.to_s];
    this.draw(body);
    this.profile?.setData(seriesToData(whole, [["depth_m", ONE]]));
    this.placeProfileWindow();
    this.setupScrub();
    this.details(this.dive, seq);
  }

  /** The .rrd in the Rerun web viewer the service serves (GET /api/rerun), else the .rrd download. */
  rerunLink(dive, rerun, detail) {
    const link = $("dv-rerun");
    const rrd = `${window.location.origin}${divePath(dive, "recording.rrd")}`;
    const hasRrd = !detail || "recording.rrd" in (detail.files || {});
    link.hidden = !hasRrd;
    if (rerun?.viewer_url && rerun.running) {
      link.href = `${rerun.viewer_url.split("?")[0]}?url=${encodeURIComponent(rrd)}`;
      link.textContent = "open in Rerun ↗";
      link.removeAttribute("download");
    } else {
      link.href = rrd;
      link.textContent = "recording.rrd ↓";
      link.title = "no Rerun web viewer is served (glider up serves one): download the .rrd for `rerun FILE`";
      link.setAttribute("download", `${dive}.rrd`);
    }
  }

  close() {
    this.pause();
    if (this.follow) { clearInterval(this.follow); this.follow = null; }
    this.seq++;
    this.dive = null;
    this.marks = [];
    for (const { plot } of this.charts.values()) plot.destroy();
    this.charts.clear();
    if (this.profile) { this.profile.destroy(); this.profile = null; }
    $("dv-plots").replaceChildren();
    $("dv-profile").replaceChildren();
    $("dv-timeline").replaceChildren();
    $("dv-loop").checked = false;
    this.loop = null;
  }

  build(order) {
    const root = $("dv-plots");
    root.replaceChildren();
    this.charts.clear();
    for (const s of diveSpecs(order)) {
      const box = document.createElement("div");
      box.className = "plot card" + (s.wide ? " wide" : "");
      box.id = `dv-plot-${s.id}`;
      const h = document.createElement("h4");
      h.textContent = s.title;
      box.append(h);
      root.append(box);
      const signals = chartSignals(s.id, order);
      const y = yOptions(s, () => 5);
      const plot = new uPlot({
        ...sizeOf(box, s),
        legend: { show: true, live: false },
        cursor: { drag: { x: true, y: false, setScale: false }, bind: { dblclick: () => null } },
        scales: { x: { time: false, auto: false, range: () => this.view || [0, 1] }, y: y.scale },
        axes: [axis("t", timeTickOptions()), y.axis],
        series: [{ label: "t" }, ...s.series.slice(0, signals.length)],
        hooks: { setSelect: [(u) => this.onSelect(u)], setScale: [(u, key) => key === "x" && this.place(u)],
          setSize: [(u) => this.place(u)] },
      }, [[], ...signals.map(() => [])], box);
      this.overlay(plot);
      this.charts.set(s.id, { box, plot, spec: s, signals });
    }
  }

  /** The cursor line and the marks' lines, as elements over a chart's plotting area (kept placed by place()). */
  overlay(plot) {
    const layer = document.createElement("div");
    layer.className = "dv-layer";
    const cur = document.createElement("div");
    cur.className = "dv-cursor";
    layer.append(cur);
    plot.over.append(layer);
    plot.over.addEventListener("mousedown", (ev) => { plot._downX = ev.offsetX; });
    plot.over.addEventListener("mouseup", (ev) => {
      if (plot._downX != null && Math.abs(ev.offsetX - plot._downX) < 3) this.seek(plot.posToVal(ev.offsetX, "x"));
      plot._downX = null;
    });
    plot.over.addEventListener("dblclick", () => this.zoom(this.span.t0_s, this.span.t1_s));
  }

  place(plot) {
    const layer = plot.over.querySelector(".dv-layer");
    if (!layer || !this.view) return;
    const x = (t) => plot.valToPos(t, "x");
    const inView = (t) => t >= plot.scales.x.min && t <= plot.scales.x.max;
    const cur = layer.querySelector(".dv-cursor");
    cur.style.left = `${x(this.cursor)}px`;
    cur.hidden = !inView(this.cursor);
    let labelEnd = -Infinity; // right edge (px) of the last label shown: a label that would overlap it is hidden
    for (const el of layer.querySelectorAll(".dv-mark-line")) {
      const t = Number(el.dataset.t);
      el.style.left = `${x(t)}px`;
      el.hidden = !inView(t);
      const label = el.querySelector("span");
      if (!label || el.hidden) continue;
      label.hidden = x(t) < labelEnd;
      if (!label.hidden) labelEnd = x(t) + 4 + label.offsetWidth;
    }
  }

  onSelect(u) {
    const { left, width } = u.select;
    if (width < 3) return;
    const from = u.posToVal(left, "x"), to = u.posToVal(left + width, "x");
    u.setSelect({ left: 0, width: 0, top: 0, height: 0 }, false);
    this.zoom(from, to);
  }

  /** Show [from, to] on every plot: the series is asked again for that window at the plots' pixel width. */
  async zoom(from, to) {
    if (!this.dive || !(to > from)) return;
    const seq = this.seq;
    const width = this.charts.get("yaw")?.plot.bbox.width / devicePixelRatio || 1000;
    const q = new URLSearchParams({ from_s: from, to_s: to, buckets: Math.min(4000, Math.max(1, Math.round(width))) });
    this.pendingView = [from, to];
    let body;
    try { body = await getJSON(`${divePath(this.dive, "series")}?${q}`); } finally {
      if (this.pendingView?.[0] === from && this.pendingView?.[1] === to) this.pendingView = null;
    }
    if (seq !== this.seq) return;
    this.view = [from, to];
    this.draw(body);
  }

  draw(body) {
    this.lastBody = body;
    for (const { plot, signals } of this.charts.values()) {
      plot.setData(seriesToData(body, signals), false);
      plot.setScale("x", { min: this.view[0], max: this.view[1] });
      this.place(plot);
    }
    $("dv-plots").dataset.points = String(body.t_s.length);
    $("dv-plots").dataset.decimated = String(body.decimated);
    $("dv-view").textContent = `${formatClock(this.view[0])} – ${formatClock(this.view[1])} · ${body.rows} rows`
      + (body.decimated ? ` in ${body.buckets} columns (min/max)` : "");
    const q = new URLSearchParams({ from_s: this.view[0], to_s: this.view[1] });
    $("dv-export").href = `${divePath(this.dive, "telemetry.csv")}?${q}`;
    $("dv-export").setAttribute("download", `${this.dive}_${this.view[0].toFixed(1)}-${this.view[1].toFixed(1)}.csv`);
    this.placeProfileWindow();
  }

  /** The depth profile of the whole dive (not zoomed), with the view's window and the cursor on it. */
  drawProfile(body) {
    const box = $("dv-profile");
    const spec = { tall: false };
    this.profile = new uPlot({
      ...sizeOf(box, spec), height: 120,
      legend: { show: false }, cursor: { show: false },
      scales: { x: { time: false, auto: false, range: () => [this.span.t0_s, this.span.t1_s] },
        y: yOptions({ y: "m", dir: -1 }, () => 5).scale },
      axes: [axis("t", timeTickOptions()), yOptions({ y: "m" }, () => 5).axis],
      series: [{}, line("depth", C.depth, { fill: "rgba(86,212,221,0.12)" })],
    }, seriesToData(body, [["depth_m", ONE]]), box);
    const layer = document.createElement("div");
    layer.className = "dv-layer";
    layer.innerHTML = '<div class="dv-window"></div><div class="dv-cursor"></div>';
    this.profile.over.append(layer);
    this.profile.over.addEventListener("click", (ev) => this.seek(this.profile.posToVal(ev.offsetX, "x")));
    this.placeProfileWindow();
  }

  placeProfileWindow() {
    const p = this.profile;
    if (!p || !this.view) return;
    const a = p.valToPos(this.view[0], "x"), b = p.valToPos(this.view[1], "x");
    const win = p.over.querySelector(".dv-window");
    win.style.left = `${a}px`;
    win.style.width = `${Math.max(1, b - a)}px`;
    p.over.querySelector(".dv-cursor").style.left = `${p.valToPos(this.cursor, "x")}px`;
  }

  resize() {
    for (const { box, plot, spec } of this.charts.values()) {
      const size = sizeOf(box, spec);
      if (size.width !== plot.width || size.height !== plot.height) plot.setSize(size);
    }
    if (this.profile) { this.profile.setSize({ ...sizeOf($("dv-profile"), {}), height: 120 }); this.placeProfileWindow(); }
  }

  /** The changes and events: on the timeline under the scrub bar, and as lines on every plot. */
  renderMarks() {
    const { t0_s: t0, t1_s: t1 } = this.span;
    const pct = (t) => (t1 > t0 ? ((t - t0) / (t1 - t0)) * 100 : 0);
    const items = [];
    for (const m of this.marks) {
      const el = document.createElement("div");
      el.className = `dv-mark ${m.kind} t-${m.type}`;
      el.dataset.t = String(m.t_s);
      el.style.left = `${pct(m.t_s)}%`;
      const text = m.kind === "change" ? `${m.type}: ${describeChanges(m.changes)}` : m.text;
      el.title = `${formatClock(m.t_s)}  ${text}${m.client ? ` (${m.client})` : ""}`;
      const label = document.createElement("span");
      label.textContent = m.kind === "change" ? describeChanges(m.changes) : m.type;
      el.append(label);
      el.addEventListener("click", () => this.seek(m.t_s));
      items.push(el);
    }
    $("dv-timeline").replaceChildren(...items);
    for (const { plot } of this.charts.values()) {
      const layer = plot.over.querySelector(".dv-layer");
      for (const old of layer.querySelectorAll(".dv-mark-line")) old.remove();
      for (const m of this.marks) {
        if (m.kind !== "change" && m.type === "dive") continue;
        const el = document.createElement("div");
        el.className = `dv-mark-line ${m.kind}`;
        el.dataset.t = String(m.t_s);
        if (m.kind === "change") {
          const label = document.createElement("span");
          label.textContent = describeChanges(m.changes);
          el.append(label);
        }
        layer.append(el);
      }
      this.place(plot);
    }
  }

  // --- the cursor ----------------------------------------------------------------------------------------
  setupScrub() {
    const s = $("dv-scrub");
    s.min = String(this.span.t0_s ?? 0);
    s.max = String(this.span.t1_s ?? 0);
    s.step = "0.1";
    s.value = String(this.cursor);
  }

  jump(text) {
    const t = parseClock(text);
    if (Number.isNaN(t)) { $("dv-status").textContent = `not a time: "${text}" (s, m:ss or h:mm:ss)`; return; }
    $("dv-status").textContent = "";
    this.seek(t);
  }

  /** Put the cursor at t (clamped to the dive) and show the values at or before it. */
  seek(t) {
    if (!this.span?.rows) return;
    this.cursor = Math.min(Math.max(t, this.span.t0_s), this.span.t1_s);
    this.afterMove(true);
  }

  afterMove(exact) {
    const [a, b] = this.pendingView || this.view; // a window asked for and not answered yet counts
    if (this.cursor < a || this.cursor > b) { // keep the cursor in sight: the window follows it
      const w = b - a;
      const from = Math.max(this.span.t0_s, Math.min(this.cursor - 0.1 * w, this.span.t1_s - w));
      this.zoom(from, from + w);
    }
    for (const { plot } of this.charts.values()) this.place(plot);
    this.placeProfileWindow();
    $("dv-scrub").value = String(this.cursor);
    $("dv-clock").textContent = `${formatClock(this.cursor)}  (t = ${this.cursor.toFixed(1)} s)`;
    if (document.activeElement !== $("dv-time")) $("dv-time").value = this.cursor.toFixed(1);
    this.fetchAt(exact);
  }

  /** GET .../at for the cursor; while playing at most every AT_MIN_MS and one at a time. */
  async fetchAt(exact) {
    const now = performance.now();
    if (this.at.inFlight || (!exact && now - this.at.lastMs < AT_MIN_MS)) { this.at.pending = true; return; }
    this.at.inFlight = true;
    this.at.lastMs = now;
    this.at.pending = false;
    const t = this.cursor, dive = this.dive, seq = this.seq;
    try {
      const body = await getJSON(`${divePath(dive, "at")}?t_s=${encodeURIComponent(t)}`);
      if (seq === this.seq) this.showAt(body);
    } catch { /* the service is away: the status pills of the live view say so */ }
    this.at.inFlight = false;
    if (this.at.pending || (seq === this.seq && this.cursor !== t && !this.playing)) this.fetchAt(!this.playing);
  }

  showAt(body) {
    const v = body.values || {};
    $("dv-values").replaceChildren(...READOUT.map(([label, key, show]) => {
      const tr = document.createElement("tr");
      tr.dataset.signal = key;
      const val = v[key];
      tr.dataset.si = val == null ? "" : String(val);
      tr.innerHTML = "<th></th><td></td>";
      tr.firstChild.textContent = label;
      tr.lastChild.textContent = val == null ? "—" : show(val);
      return tr;
    }));
    $("dv-values").dataset.t = String(body.t_s);
    const c = body.config || {};
    const est = c.estimator || {}, lim = c.limits || {};
    const rows = [["mode", c.mode], ["w1", fmt(c.w1)], ["w2", fmt(c.w2)],
      ["reference", c.ref_yaw_rad != null ? `${headingOf(c.ref_yaw_rad).toFixed(1)}°` : null],
      ["estimator", est.order != null ? `order ${est.order}, λ ${fmt(est.forgetting)}` : null],
      ["dt", c.dt_s != null ? `${c.dt_s} s` : null], ["horizon", c.horizon],
      ["|y_G| ≤", lim.u_max_m != null ? `${fmt(lim.u_max_m * 1e3)} mm` : null]];
    $("dv-config").replaceChildren(...rows.map(([k, val]) => {
      const tr = document.createElement("tr");
      tr.dataset.key = k;
      tr.innerHTML = "<th></th><td></td>";
      tr.firstChild.textContent = k;
      tr.lastChild.textContent = val ?? "—";
      return tr;
    }));
  }

  // --- playback ------------------------------------------------------------------------------------------
  togglePlay() { if (this.playing) this.pause(); else this.play(); }

  play() {
    if (!this.span?.rows || this.playing) return;
    if (this.cursor >= (this.loop ? this.loop[1] : this.span.t1_s)) this.cursor = this.loop ? this.loop[0] : this.span.t0_s;
    this.playing = true;
    $("dv-play").textContent = "❚❚ pause";
    $("dv-play").dataset.playing = "1";
    let last = performance.now();
    const tick = (now) => {
      if (!this.playing) return;
      const end = this.loop ? this.loop[1] : this.span.t1_s;
      this.cursor += ((now - last) / 1000) * this.speed;
      last = now;
      if (this.cursor >= end) {
        if (this.loop) this.cursor = this.loop[0];
        else { this.cursor = end; this.afterMove(true); this.pause(); return; }
      }
      this.afterMove(false);
      this.raf = requestAnimationFrame(tick);
    };
    this.raf = requestAnimationFrame(tick);
  }

  pause() {
    if (!this.playing) return;
    this.playing = false;
    cancelAnimationFrame(this.raf);
    $("dv-play").textContent = "▶ play";
    $("dv-play").dataset.playing = "0";
    this.fetchAt(true);
  }

  changeSpeed(dir) {
    const i = SPEEDS.indexOf(this.speed);
    this.speed = SPEEDS[Math.min(SPEEDS.length - 1, Math.max(0, i + dir))];
    this.renderSpeed();
  }

  renderSpeed() { $("dv-speed").textContent = `${this.speed}×`; }

  /** Loop the visible range (zoom to the range first: drag on a plot). */
  setLoop(on) {
    this.loop = on ? [...this.view] : null;
    $("dv-loop-range").textContent = on ? `${formatClock(this.loop[0])} – ${formatClock(this.loop[1])}` : "";
    if (on && (this.cursor < this.loop[0] || this.cursor > this.loop[1])) this.seek(this.loop[0]);
  }

  /** POST /api/dives/{dive}/replays from the cursor: the dive back on the bus as glider replay-<glider>. */
  async replayOnBus() {
    const body = { speed: this.speed, from_s: this.cursor, to_s: this.loop ? this.loop[1] : this.span.t1_s,
      loop: !!this.loop };
    const r = await send("POST", divePath(this.dive, "replays"), body);
    const el = $("dv-replay-status");
    if (r.ok) el.textContent = `on the bus as ${r.body.glider} (replay ${r.body.id})`;
    else if (r.status === 404 || r.status === 405) el.textContent = "this service does not replay dives on the bus";
    else el.textContent = `refused (${r.status || "offline"}): ${r.reason}`;
  }
}
