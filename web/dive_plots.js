// The dive view's charts: the live view's chart specs (plots.js) drawn from a dive's columns (GET .../series).
import { C, DEG, line, specs } from "./plots.js";

// How each chart of the live view (plots.js specs) is drawn from the dive's columns: signal and SI -> UI factor.
const DEG_OF = (v) => v * DEG;
const MM_OF = (v) => v * 1e3;
export const ONE = (v) => v;
export function chartSignals(id, order) {
  switch (id) {
    case "yaw": return [["yaw_rad", DEG_OF], ["ref_yaw_rad", DEG_OF]];
    case "u": return [["u_m", MM_OF]];
    case "roll": return [["roll_rad", DEG_OF]];
    case "pitch": return [["pitch_rad", DEG_OF]];
    case "depth": return [["depth_m", ONE]];
    case "buoy": return [["buoyancy_n", ONE]];
    case "err": return [["estimate.err_rad", DEG_OF]];
    case "solve": return [["mpc.solve_us", ONE]];
    case "weights": return [["w1", ONE], ["w2", ONE]];
    case "est": {
      const out = [];
      for (const ab of ["a", "b"]) for (let i = 1; i <= order; i++) out.push([`estimate.${ab}[${i}]`, ONE]);
      return out;
    }
    default: return [];
  }
}

/** The dive view's charts: the live view's (the MPC horizon, a live-only series, left out) and the weights. */
export function diveSpecs(order) {
  const out = specs(order).map((s) => (s.id === "yaw" ? { ...s, title: "Yaw ψ and reference", series: s.series.slice(0, 2) }
    : s.id === "u" ? { ...s, series: s.series.slice(0, 1) } : s));
  out.push({ id: "weights", title: "MPC weights w1, w2 (Eqs. 30–31)", y: "",
    series: [line("w1", C.yaw), line("w2", C.ref)] });
  return out;
}

/** uPlot data of a /series answer: a decimated bucket is two points (min, max) at its time, so no extreme is lost. */
export function seriesToData(body, signals) {
  const x = [];
  const ys = signals.map(() => []);
  const sig = signals.map(([name, f]) => [body.signals[name], f]);
  for (let i = 0; i < body.t_s.length; i++) {
    const reps = body.decimated ? 2 : 1;
    for (let r = 0; r < reps; r++) {
      x.push(body.t_s[i]);
      sig.forEach(([s, f], k) => {
        const v = s ? (r === 0 ? s.min[i] : s.max[i]) : null;
        ys[k].push(v == null ? null : f(v));
      });
    }
  }
  return [x, ...ys];
}

