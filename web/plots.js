// Live strip charts (uPlot) of one glider's telemetry; degrees and millimetres at this edge only.
import uPlot from "/vendor/uplot/uPlot.esm.js";
import { tickOptions, yScaleRange } from "./axes.js";

export const DEG = 180 / Math.PI;
const WINDOW_S = 60;
const U_MAX_MM = 5; // hardware limit of y_G, Eq. (33) (server.schema.U_MAX_M), until the vehicle's config says

export const C = {
  yaw: "#4cc3ff", ref: "#ffb347", horizon: "#c792ea", roll: "#7ee787", pitch: "#79c0ff", depth: "#56d4dd",
  u: "#4cc3ff", limit: "#ff6b6b", buoy: "#d2a8ff", err: "#ffa657", solve: "#7ee787",
  est: ["#4cc3ff", "#79c0ff", "#56d4dd", "#7ee787", "#a5d6ff", "#ffb347", "#ffa657", "#ff7b72", "#d2a8ff", "#f2cc60"],
};

export const axis = (label, extra = {}) => ({
  label, stroke: "#8b9bb0", size: 56, labelSize: 16, font: "11px system-ui", labelFont: "11px system-ui",
  grid: { stroke: "rgba(120,140,160,0.14)", width: 1 }, ticks: { stroke: "rgba(120,140,160,0.25)", width: 1 },
  ...extra,
});

export const line = (label, stroke, extra = {}) => ({ label, stroke, width: 1.6, points: { show: false }, ...extra });

/** A chart's pixel size in its card: full width, taller for the `tall` ones. */
export const sizeOf = (box, spec) => ({ width: Math.max(200, box.clientWidth - 16), height: spec.tall ? 220 : 150 });

/** The y scale and axis of a chart spec (web/axes.js: a range that fits the data with the unit's minimum span,
 * 1-2-5 ticks whose labels differ); the y_G chart keeps its fixed span of the limits. */
export function yOptions(spec, uMaxMm) {
  const scale = { auto: true, dir: spec.dir || 1,
    range: spec.range === "uLimit" ? () => [-uMaxMm() * 1.15, uMaxMm() * 1.15] : yScaleRange(spec.y, spec.minSpan) };
  return { scale, axis: axis(spec.y, { ...tickOptions(30), size: yAxisSize }) };
}

/** A y axis wide enough for its longest tick label (11 px font), so that "0.00012" does not run into the unit. */
function yAxisSize(u, values) {
  const longest = values ? Math.max(0, ...values.map((v) => String(v ?? "").length)) : 4;
  return Math.max(40, Math.ceil(longest * 6.5) + 18);
}

/** Unwrap `deg` so that it stays within 180° of `near` (plots of angles would jump at ±180° otherwise). */
const unwrapNear = (deg, near) => deg - 360 * Math.round((deg - near) / 360);

/** Chart specs: title, y label, series (after x), and how to pull values from the buffer. */
export function specs(order) {
  const est = [];
  for (let i = 0; i < order; i++) est.push(line(`a${i + 1}`, C.est[i % 10]));
  for (let i = 0; i < order; i++) est.push(line(`b${i + 1}`, C.est[(i + 5) % 10], { dash: [4, 3] }));
  return [
    { id: "yaw", title: "Yaw ψ, reference and MPC prediction", y: "deg", wide: true, tall: true,
      series: [line("yaw", C.yaw), line("ref", C.ref, { dash: [6, 4] }), line("MPC horizon", C.horizon, { width: 2.2 })] },
    { id: "u", title: "y_G command and limits", y: "mm",
      series: [line("y_G", C.u), line("+limit", C.limit, { dash: [3, 3], width: 1 }), line("−limit", C.limit, { dash: [3, 3], width: 1 })],
      range: "uLimit" },
    { id: "roll", title: "Roll φ", y: "deg", series: [line("roll", C.roll)] },
    { id: "pitch", title: "Pitch θ", y: "deg", series: [line("pitch", C.pitch)] },
    { id: "depth", title: "Depth", y: "m", series: [line("depth", C.depth)], dir: -1 },
    { id: "buoy", title: "Net buoyancy", y: "N", series: [line("buoyancy", C.buoy)] },
    { id: "est", title: "Parameter estimates θ̂ = [a, b]", y: "", series: est, wide: true },
    // small by nature: its own minimum span (1e-4 deg), so that 1e-3 deg errors are drawn, not flattened
    { id: "err", title: "Prediction error y − ŷ", y: "deg", minSpan: 1e-4, series: [line("error", C.err)] },
    { id: "solve", title: "QP solve time", y: "µs", wide: true, series: [line("solve", C.solve, { points: { show: true, size: 3 } })] },
  ];
}

export class Plots {
  constructor(root) {
    this.root = root;
    this.order = 0;
    this.dtS = 0.1; // the vehicle's control period (config.dt_s): spacing of the MPC horizon ahead of now
    this.uMaxMm = U_MAX_MM; // the vehicle's |y_G| limit (config.limits.u_max_m), mm
    this.charts = new Map();
    this.build(2);
    this.reset();
    this.pending = false;
    new ResizeObserver(() => this.resize()).observe(root);
  }

  /** Forget the buffered telemetry (a new glider was chosen). */
  reset() {
    this.b = { t: [], yaw: [], ref: [], u: [], roll: [], pitch: [], depth: [], buoy: [], err: [], solve: [], est: [] };
    this.horizon = [];
    this.count = 0;
    this.draw();
  }

  build(order) {
    this.order = order;
    this.root.replaceChildren();
    this.charts.clear();
    for (const s of specs(order)) {
      const box = document.createElement("div");
      box.className = "plot card" + (s.wide ? " wide" : "");
      box.id = `plot-${s.id}`;
      box.dataset.points = "0";
      const h = document.createElement("h4");
      h.textContent = s.title;
      box.append(h);
      this.root.append(box);
      const y = yOptions(s, () => this.uMaxMm);
      const opts = {
        ...sizeOf(box, s),
        legend: { show: true, live: false }, cursor: { drag: { x: false, y: false } },
        scales: { x: { time: false }, y: y.scale },
        axes: [axis("t (s)"), y.axis],
        series: [{ label: "t" }, ...s.series],
      };
      const data = [[], ...s.series.map(() => [])];
      this.charts.set(s.id, { box, plot: new uPlot(opts, data, box), spec: s });
    }
  }

  resize() {
    for (const { box, plot, spec } of this.charts.values()) {
      plot.setSize(sizeOf(box, spec));
    }
  }

  /** Append one Telemetry record (SI) and schedule a redraw. */
  push(tel) {
    const order = tel.estimate.a.length;
    if (order !== this.order) { this.build(order); }
    const b = this.b;
    const yawDeg = tel.yaw_rad * DEG;
    const prevYaw = b.yaw.length ? b.yaw[b.yaw.length - 1] : yawDeg;
    const yaw = unwrapNear(yawDeg, prevYaw);
    b.t.push(tel.t_s);
    b.yaw.push(yaw);
    b.ref.push(unwrapNear(tel.ref_yaw_rad * DEG, yaw));
    b.u.push(tel.u_m * 1e3);
    b.roll.push(tel.roll_rad == null ? null : tel.roll_rad * DEG);
    b.pitch.push(tel.pitch_rad == null ? null : tel.pitch_rad * DEG);
    b.depth.push(tel.depth_m);
    b.buoy.push(tel.buoyancy_n);
    b.err.push(tel.estimate.err_rad == null ? null : tel.estimate.err_rad * DEG);
    b.solve.push(tel.mpc.solve_us);
    b.est.push([...tel.estimate.a, ...tel.estimate.b]);
    let prev = yaw;
    this.horizon = (tel.mpc.horizon_yaw_rad || []).map((y) => (prev = unwrapNear(y * DEG, prev)));
    const t0 = tel.t_s - WINDOW_S;
    let cut = 0;
    while (cut < b.t.length && b.t[cut] < t0) cut++;
    if (cut > 0) for (const k of Object.keys(b)) b[k].splice(0, cut);
    this.count++;
    if (!this.pending) {
      this.pending = true;
      requestAnimationFrame(() => { this.pending = false; this.draw(); });
    }
  }

  draw() {
    const b = this.b;
    const n = b.t.length;
    for (const [id, { box, plot }] of this.charts) {
      let data;
      if (id === "yaw") {
        // The prediction y(k+1..k+p) of Eq. (29), drawn ahead of now; past samples have no prediction.
        const tNow = n ? b.t[n - 1] : 0;
        const p = this.horizon.length;
        const tf = Array.from({ length: p }, (_, i) => tNow + (i + 1) * this.dtS);
        const nulls = (k) => new Array(k).fill(null);
        const hz = n ? [...nulls(n - 1), b.yaw[n - 1], ...this.horizon] : [];
        const refNow = n ? b.ref[n - 1] : null;
        data = [[...b.t, ...tf], [...b.yaw, ...nulls(p)], [...b.ref, ...new Array(p).fill(refNow)], hz];
      } else if (id === "u") {
        data = [b.t, b.u, b.t.map(() => this.uMaxMm), b.t.map(() => -this.uMaxMm)];
      } else if (id === "est") {
        data = [b.t];
        for (let i = 0; i < 2 * this.order; i++) data.push(b.est.map((v) => v[i] ?? null));
      } else {
        data = [b.t, b[id]];
      }
      plot.setData(data);
      box.dataset.points = String(n);
    }
  }
}
