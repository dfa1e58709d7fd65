// Axis ranges and ticks of the panel's plots (live view and dive view), as small pure functions.
//
// The rules (docs/operator.md, "Plot axes"):
// - a y axis spans the data, padded by 5% each side, and never less than the minimum span of its unit, centred
//   on the data: a flat yaw at 0° gets -0.5°..0.5°, not uPlot's default 0..100;
// - minimum spans: deg 1, mm 0.1, m 0.1, N 0.01, µs 10, s 1; a plot may set its own (the prediction error,
//   small by nature: 1e-4 deg); a dimensionless axis 10% of the data's magnitude (1 for data all at 0);
// - ticks at 1-2-5 steps, about one per 40 px, each labelled with the digits its step needs (0.0005 steps get
//   four decimals), so two ticks never read the same, and never "-0".

export const MIN_SPAN = { deg: 1, mm: 0.1, m: 0.1, N: 0.01, "µs": 10, s: 1 };

/** The minimum span of an axis in `unit` for data reaching `magnitude` (max |value|). */
export function minSpanOf(unit, magnitude = 0) {
  if (unit in MIN_SPAN) return MIN_SPAN[unit];
  return magnitude > 0 ? magnitude * 0.1 : 1;
}

/** [lo, hi] of an axis showing data in [min, max] (null: no data) with at least `minSpan`. */
export function fitRange(min, max, minSpan) {
  if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) {
    return [-minSpan / 2, minSpan / 2];
  }
  const span = max - min;
  if (span < minSpan) {
    const mid = (min + max) / 2;
    return [mid - minSpan / 2, mid + minSpan / 2];
  }
  const pad = span * 0.05;
  return [min - pad, max + pad];
}

/** A 1-2-5 step giving about `target` intervals over `span`. */
export function niceStep(span, target = 5) {
  if (!(span > 0) || !Number.isFinite(span)) return 1;
  const raw = span / Math.max(target, 1);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const norm = raw / mag;
  const nice = norm < 1.5 ? 1 : norm < 3 ? 2 : norm < 7 ? 5 : 10;
  return nice * mag;
}

/** Decimals a tick label needs at `step` (0.5 -> 1, 0.0002 -> 4, 20 -> 0). */
export function decimalsOf(step) {
  return Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
}

/** The tick values within [lo, hi] at multiples of `step` (rounded to the step's digits). */
export function ticks(lo, hi, step) {
  const d = decimalsOf(step);
  const out = [];
  const first = Math.ceil(lo / step - 1e-9);
  for (let k = first; k * step <= hi + step * 1e-9 && out.length < 1000; k++) {
    out.push(Number((k * step).toFixed(Math.min(d, 20))));
  }
  return out;
}

/** A tick label: the step's digits, and "0" (never "-0") for zero. */
export function formatTick(v, step) {
  const s = v.toFixed(Math.min(decimalsOf(step), 20));
  return Number(s) === 0 ? "0" : s;
}

/** uPlot options of a y scale and axis: range by the rules above, 1-2-5 ticks, labels that differ. */
export function yScaleRange(unit, minSpan) {
  return (u, min, max) => {
    const mag = Math.max(Math.abs(min ?? 0), Math.abs(max ?? 0));
    return fitRange(min, max, minSpan ?? minSpanOf(unit, mag));
  };
}

/** The next smaller 1-2-5 step (0.5 -> 0.2, 0.2 -> 0.1, 0.1 -> 0.05). */
export function smallerStep(step) {
  const mag = 10 ** Math.floor(Math.log10(step) + 1e-9);
  const m = Math.round(step / mag);
  return m >= 5 ? 2 * mag : m >= 2 ? mag : 0.5 * mag;
}

/** A step for [lo, hi] with about `target` intervals and at least 3 ticks (a short axis still reads). */
export function axisStep(lo, hi, target) {
  let step = niceStep(hi - lo, target);
  for (let i = 0; i < 4 && ticks(lo, hi, step).length < 3; i++) step = smallerStep(step);
  return step;
}

/** Splits and labels for a uPlot axis (`space`: about one tick per this many pixels). */
export function tickOptions(space = 40) {
  const stepOf = (u, axisIdx, lo, hi) => {
    const ax = u.axes[axisIdx];
    const px = ax.side % 2 ? u.bbox.height / devicePixelRatio : u.bbox.width / devicePixelRatio;
    return axisStep(lo, hi, Math.max(2, Math.floor(px / space)));
  };
  return {
    splits: (u, axisIdx, lo, hi) => ticks(lo, hi, stepOf(u, axisIdx, lo, hi)),
    values: (u, splits, axisIdx) => {
      const sc = u.scales[u.axes[axisIdx].scale];
      const step = splits.length > 1 ? splits[1] - splits[0] : stepOf(u, axisIdx, sc.min, sc.max);
      return splits.map((v) => formatTick(v, step));
    },
  };
}

/** "1:02:03.4" (or "2:03.4") of a time in s, for the dive view's time axis and cursor. */
export function formatClock(tS, decimals = 1) {
  if (tS == null || !Number.isFinite(tS)) return "—";
  const sign = tS < 0 ? "-" : "";
  let t = Math.round(Math.abs(tS) * 10 ** decimals) / 10 ** decimals; // "0:60.0" never appears
  const h = Math.floor(t / 3600);
  t -= h * 3600;
  const m = Math.floor(t / 60);
  const s = (t - m * 60).toFixed(decimals).padStart(decimals ? decimals + 3 : 2, "0");
  return h ? `${sign}${h}:${String(m).padStart(2, "0")}:${s}` : `${sign}${m}:${s}`;
}

/** A typed time: "90", "90.5", "1:30", "1:02:03.5" -> s (NaN if unreadable). */
export function parseClock(text) {
  const parts = String(text).trim().split(":");
  if (!parts.length || parts.length > 3 || parts.some((p) => p.trim() === "" || Number.isNaN(Number(p)))) return NaN;
  return parts.reduce((acc, p) => acc * 60 + Number(p), 0);
}

const TIME_STEPS = [0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 14400];

/** A step of a time axis (s) giving about `target` intervals over `span`: seconds, minutes, hours. */
export function timeStep(span, target = 6) {
  const raw = span / Math.max(target, 1);
  return TIME_STEPS.find((s) => s >= raw) ?? niceStep(span, target);
}

/** Splits and clock labels for a uPlot time axis in s. */
export function timeTickOptions(space = 90) {
  const stepOf = (u, lo, hi) => timeStep(hi - lo, Math.max(2, Math.floor(u.bbox.width / devicePixelRatio / space)));
  return {
    splits: (u, axisIdx, lo, hi) => ticks(lo, hi, stepOf(u, lo, hi)),
    values: (u, splits) => {
      const step = splits.length > 1 ? splits[1] - splits[0] : 1;
      return splits.map((v) => formatClock(v, step < 1 ? 1 : 0));
    },
  };
}
