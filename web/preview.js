// What-if preview (POST /api/gliders/<id>/preview): candidates drawn over the setting in force, their figures,
// "apply" on a row, and the trade-off curve (RMS heading error against energy, Table 5) with the current setting
// marked. Also the measured cost of the setting in force (telemetry `cost`) beside the weights.
import uPlot from "/vendor/uplot/uPlot.esm.js";
import { getJSON, gliderPath, send } from "./api.js";
import { DEG } from "./plots.js";

const $ = (id) => document.getElementById(id);
const COLORS = ["#7ee787", "#c792ea", "#ffa657", "#79c0ff", "#f2cc60", "#ff7b72", "#56d4dd", "#d2a8ff"];
const CURRENT = "#e6edf3";
const fmt = (v, digits = 3) => (v == null ? "—" : String(Number(v.toPrecision(digits))));
const mj = (j) => (j == null ? "—" : `${fmt(j * 1e3)} mJ`);
const deg = (rad) => (rad == null ? "—" : `${fmt(rad * DEG)}°`);
const sec = (s) => (s == null ? "never" : `${s.toFixed(1)} s`);
const wrap180 = (d) => ((d % 360) + 540) % 360 - 180;

/** Numbers out of "0.05, 0.1 0.3" (empty: none). */
export const parseList = (text) => text.split(/[\s,;]+/).filter(Boolean).map(Number);

/** The request body of the form's values: a candidate for every (w1, w2) of the two lists (the sweep). */
export function previewBody({ w1, w2, headingDeg, spanS, sixdof }) {
  const candidates = w1.flatMap((a) => w2.map((b) => ({ w1: a, w2: b })));
  const body = { candidates, span_s: spanS, sixdof };
  if (headingDeg !== null && headingDeg !== "" && !Number.isNaN(Number(headingDeg))) body.heading_deg = Number(headingDeg);
  return body;
}

const axis = (label) => ({
  label, stroke: "#8b9bb0", size: 50, labelSize: 16, font: "11px system-ui", labelFont: "11px system-ui",
  grid: { stroke: "rgba(120,140,160,0.14)", width: 1 }, ticks: { stroke: "rgba(120,140,160,0.25)", width: 1 },
});

/** The label of a row, as in the table and the legends. */
const nameOf = (row) => `${row.current ? "now " : ""}w1 ${fmt(row.w1)} w2 ${fmt(row.w2)}`;
const HEALTH_MS = 2000; // model health is polled this often (GET .../model-health)

/** "p = 50 ahead 0.8° (persistence 1.2°) · free run 2.1° (persistence 3.0°)", and the warning if any. */
export function describeHealth(h) {
  const pair = (m, p) => `${deg(m)} (persistence ${deg(p)})`;
  const parts = [];
  if (h.horizon != null) parts.push(`${h.horizon} steps ahead ${pair(h.pred_p_rms_rad, h.pred_p_persist_rms_rad)}`);
  parts.push(`free run ${pair(h.free_run_rms_rad, h.free_run_persist_rms_rad)}`);
  const text = `model health over ${(h.samples / 10).toFixed(0)} s: ${parts.join(" · ")}`;
  return h.warning ? `⚠ ${h.warning} — ${text}` : text;
}

/** A setting's measured cost (telemetry `cost`, or a history record's `setting_cost`) in a few words. */
export const describeCost = (c) => `${mj(c.energy_j)} (last 60 s ${mj(c.energy_60s_j)}) · RMS error `
  + `${deg(c.rms_err_rad)} · at limit ${c.limit_s.toFixed(1)} s`;

export class Preview {
  constructor() {
    this.glider = null;
    this.result = null;
    this.charts = [];
    $("pv-run").addEventListener("click", () => this.run());
    setInterval(() => this.pollHealth(), HEALTH_MS);
  }

  async pollHealth() {
    const glider = this.glider;
    if (!glider) return;
    try {
      const h = await getJSON(gliderPath(glider, "model-health"));
      if (glider === this.glider) this.showHealth(h);
    } catch { /* no telemetry yet, or the service is away: the pills say so */ }
  }

  showHealth(h) {
    const el = $("pv-health");
    el.textContent = describeHealth(h);
    el.className = `health${h.no_better_than_persistence ? " warn" : ""}`;
    el.dataset.warn = String(!!h.no_better_than_persistence);
  }

  select(glider) {
    this.glider = glider;
    this.result = null;
    this.setStatus("", "");
    $("pv-body").replaceChildren();
    for (const c of this.charts) c.destroy();
    this.charts = [];
    $("pv-plots").dataset.rows = "0";
    $("weights-cost").textContent = "";
    $("pv-health").textContent = "";
    $("pv-health").className = "health";
    this.pollHealth();
  }

  setStatus(cls, text) {
    const el = $("pv-status");
    el.className = `status ${cls}`;
    el.textContent = text;
  }

  /** The measured cost of the setting in force, from the vehicle's telemetry. */
  update(tel) {
    const c = tel.cost;
    if (!c) return;
    $("weights-cost").textContent = `this setting since t ${c.since_t_s.toFixed(1)} s: ${describeCost(c)}`;
  }

  async run() {
    if (!this.glider) return;
    const body = previewBody({
      w1: parseList($("pv-w1").value), w2: parseList($("pv-w2").value), headingDeg: $("pv-heading").value,
      spanS: Number($("pv-span").value), sixdof: $("pv-sixdof").checked,
    });
    this.setStatus("pending", "simulating…");
    const glider = this.glider;
    const r = await send("POST", gliderPath(glider, "preview"), body);
    if (glider !== this.glider) return;
    if (!r.ok) { this.setStatus("bad", `refused (${r.status || "offline"}): ${r.reason}`); return; }
    this.result = r.body;
    this.showHealth(r.body.health);
    this.setStatus("ok", `${r.body.candidates.length} candidates over ${r.body.span_s} s beside the setting in force`
      + ` (${r.body.elapsed_ms.toFixed(0)} ms)`);
    this.render(r.body);
  }

  render(res) {
    const rows = [res.current, ...res.candidates];
    this.renderTable(rows, res);
    this.renderPlots(rows, res);
  }

  renderTable(rows, res) {
    const body = $("pv-body");
    const six = rows.some((r) => r.sixdof);
    $("pv-six-head").hidden = !six;
    body.replaceChildren(...rows.map((row, i) => {
      const f = row.arx.figures;
      const tr = document.createElement("tr");
      tr.className = row.current ? "current" : "";
      const cells = [nameOf(row), `${fmt(((row.ref_yaw_rad * DEG) % 360 + 360) % 360, 4)}°`, deg(f.rms_err_rad),
        deg(f.rms_err_after_rad), sec(f.settle_s), deg(f.overshoot_rad), mj(f.energy_j), `${f.limit_s.toFixed(1)} s`];
      if (six) cells.push(row.sixdof ? `${deg(row.sixdof.figures.rms_err_rad)} · ${mj(row.sixdof.figures.energy_j)}` : "—");
      for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.append(td); }
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      swatch.style.background = row.current ? CURRENT : COLORS[(i - 1) % COLORS.length];
      tr.firstChild.prepend(swatch);
      const td = document.createElement("td");
      if (!row.current) {
        const b = document.createElement("button");
        b.type = "button";
        b.textContent = "apply";
        b.className = "pv-apply";
        b.addEventListener("click", () => this.apply(row, res));
        td.append(b);
      }
      tr.append(td);
      return tr;
    }));
  }

  /** Send a row's setting as the weights card would (and its heading, if the preview asked for one). */
  async apply(row, res) {
    const status = $("weights-status");
    status.className = "status pending";
    status.textContent = `w1 ${fmt(row.w1)}, w2 ${fmt(row.w2)} from the preview — pending…`;
    const r = await send("PUT", gliderPath(this.glider, "weights"), { w1: row.w1, w2: row.w2 });
    status.className = `status ${r.ok ? "ok" : "bad"}`;
    status.textContent = r.ok ? `acknowledged (preview row): ${Object.keys(r.body.changes).length ? "" : "unchanged "}`
      + `w1 ${fmt(row.w1)}, w2 ${fmt(row.w2)}` : `refused (${r.status || "offline"}): ${r.reason}`;
    if (r.ok && Math.abs(wrap180((row.ref_yaw_rad - res.start.ref_yaw_rad) * DEG)) > 1e-6) {
      const h = ((row.ref_yaw_rad * DEG) % 360 + 360) % 360;
      const rr = await send("PUT", gliderPath(this.glider, "reference"), { heading_deg: Number(h.toFixed(6)) % 360 });
      const hs = $("heading-status");
      hs.className = `status ${rr.ok ? "ok" : "bad"}`;
      hs.textContent = rr.ok ? `acknowledged (preview row): heading ${fmt(h, 4)}°` : `refused (${rr.status}): ${rr.reason}`;
    }
  }

  renderPlots(rows, res) {
    for (const c of this.charts) c.destroy();
    this.charts = [];
    const box = $("pv-plots");
    box.replaceChildren();
    const width = Math.max(260, Math.floor((box.clientWidth - 24) / 3));
    const t = res.t_s;
    const stroke = (i) => (i === 0 ? CURRENT : COLORS[(i - 1) % COLORS.length]);
    const series = rows.map((row, i) => ({ label: nameOf(row), stroke: stroke(i), width: i === 0 ? 2.4 : 1.5,
      dash: i === 0 ? [6, 4] : undefined, points: { show: false } }));
    const mk = (id, title, yLabel, seriesList, data, xLabel = "t ahead (s)") => {
      const card = document.createElement("div");
      card.className = "pv-plot";
      card.id = id;
      const h = document.createElement("h4");
      h.textContent = title;
      card.append(h);
      box.append(card);
      const plot = new uPlot({ width, height: 190, legend: { show: false }, cursor: { drag: { x: false, y: false } },
        scales: { x: { time: false } }, axes: [axis(xLabel), axis(yLabel)], series: [{ label: "x" }, ...seriesList] },
      data, card);
      card.dataset.series = String(seriesList.length);
      this.charts.push(plot);
    };
    // yaw_rad is continuous from the current yaw and ref_yaw_rad is in its frame: degrees without a jump
    const ref = rows[0].ref_yaw_rad * DEG;
    // with six-DOF traces (a simulated glider, on request): dotted, in each candidate's colour
    const six = rows.filter((r) => r.sixdof);
    const sixSeries = rows.flatMap((r, i) => (r.sixdof ? [{ label: `${nameOf(r)} six-DOF`, stroke: stroke(i),
      width: 1.2, dash: [1, 3], points: { show: false } }] : []));
    mk("pv-heading-plot", `Predicted heading (identified model${six.length ? "; dotted: six-DOF" : ""})`, "deg",
      [...series, ...sixSeries, { label: "ref", stroke: "#ffb347", dash: [3, 3], width: 1 }],
      [t, ...rows.map((r) => r.arx.yaw_rad.map((y) => y * DEG)), ...six.map((r) => r.sixdof.yaw_rad.map((y) => y * DEG)),
        t.map(() => ref)]);
    mk("pv-u-plot", "Predicted y_G command", "mm", series, [t, ...rows.map((r) => r.arx.u_m.map((u) => u * 1e3))]);
    // the trade-off: x energy (mJ, sorted), y RMS heading error (deg); the current setting marked on its own
    const pts = res.curve.filter((p) => p.energy_j != null && p.rms_err_rad != null);
    const x = pts.map((p) => p.energy_j * 1e3);
    mk("pv-curve-plot", "Trade-off: RMS heading error vs energy", "deg", [
      { label: "candidates", stroke: "#4cc3ff", width: 1, points: { show: true, size: 6 } },
      { label: "now", stroke: CURRENT, width: 0, points: { show: true, size: 11, fill: "#ffb347" } },
    ], [x, pts.map((p) => p.rms_err_rad * DEG), pts.map((p) => (p.current ? p.rms_err_rad * DEG : null))], "energy (mJ)");
    box.dataset.rows = String(rows.length);
    box.dataset.current = String(pts.findIndex((p) => p.current));
  }
}
