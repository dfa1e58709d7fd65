// Operator controls: weights, heading (with a compass), controller on/off, manual y_G, estimator.
// Values are sent only on slider release or Enter (never per keystroke); each write shows "pending", then
// "acknowledged old -> new" or "refused: reason" from the service.
import { gliderPath, send } from "./api.js";
import { DEG } from "./plots.js";

const $ = (id) => document.getElementById(id);
const fmt = (v) => (typeof v === "number" ? String(Number(v.toPrecision(4))) : String(v));
export const headingOf = (yawRad) => ((yawRad * DEG) % 360 + 360) % 360;

/** "w2 0.1 → 0.5, ..." from an ack's changes {field: {old, new}}; angles shown in degrees. */
export function describeChanges(changes) {
  const all = Object.entries(changes || {});
  const changed = all.filter(([, c]) => JSON.stringify(c.old) !== JSON.stringify(c.new));
  if (all.length && !changed.length) return `unchanged (${all.map(([k, c]) => `${k} ${fmt(c.new)}`).join(", ")})`;
  return changed.map(([k, c]) => {
    if (k.endsWith("_rad")) return `${k.replace(/_rad$/, "").replace(/^ref_yaw$/, "heading")} ${fmt(headingOf(c.old))}° → ${fmt(headingOf(c.new))}°`;
    if (k.endsWith("_m") && typeof c.new === "number") return `${k} ${fmt(c.old * 1e3)} → ${fmt(c.new * 1e3)} mm`;
    return `${k} ${fmt(c.old)} → ${fmt(c.new)}`;
  }).join(", ") || "no change";
}

/** Every command control of the live view disabled with `reason` shown (a replayed glider: it takes no
 * commands), or enabled again (reason ""). The helm and the what-if preview's apply buttons too. */
export function setReadOnly(reason) {
  const controls = document.querySelector(".controls");
  controls.classList.toggle("read-only", !!reason);
  const els = [...controls.querySelectorAll("input, select, button"), $("helm-take"), $("helm-release"), $("pv-run"),
    ...document.querySelectorAll("#pv-body button")];
  for (const el of els) {
    el.disabled = !!reason;
    if (reason) el.title = reason;
    else if (el.title === el.dataset.roReason) el.removeAttribute("title");
    el.dataset.roReason = reason;
  }
  const banner = $("replay-banner");
  banner.hidden = !reason;
  banner.textContent = reason;
}

function setStatus(el, cls, text) {
  el.className = `status ${cls}`;
  el.textContent = text;
}

export class Controls {
  constructor() {
    this.glider = null;
    this.editing = new Set(); // inputs the operator is editing: telemetry must not overwrite them
    this.wireWeights();
    this.wireHeading();
    this.wireController();
    this.wireEstimator();
  }

  async write(statusEl, method, path, body, pendingText) {
    if (!this.glider) return;
    setStatus(statusEl, "pending", `${pendingText} — pending…`);
    const r = await send(method, gliderPath(this.glider, path), body);
    if (r.ok) setStatus(statusEl, "ok", `acknowledged: ${describeChanges(r.body.changes)} (${r.body.ack_ms.toFixed(1)} ms)`);
    else setStatus(statusEl, "bad", `refused (${r.status || "offline"}): ${r.reason}`);
    return r;
  }

  track(input) {
    input.addEventListener("focus", () => this.editing.add(input.id));
    input.addEventListener("blur", () => this.editing.delete(input.id));
  }

  wireWeights() {
    const status = $("weights-status");
    const sendWeights = () => {
      const w1 = Number($("w1").value), w2 = Number($("w2").value);
      const text = `w1 ${fmt(this.cur?.w1)} → ${fmt(w1)}, w2 ${fmt(this.cur?.w2)} → ${fmt(w2)}`;
      this.write(status, "PUT", "weights", { w1, w2 }, text);
    };
    for (const w of ["w1", "w2"]) {
      const num = $(w), range = $(`${w}-range`);
      this.track(num);
      this.track(range);
      range.addEventListener("input", () => { num.value = fmt(10 ** Number(range.value)); });
      range.addEventListener("change", () => { num.value = fmt(10 ** Number(range.value)); sendWeights(); });
      num.addEventListener("keydown", (ev) => { if (ev.key === "Enter") { ev.preventDefault(); sendWeights(); } });
    }
  }

  wireHeading() {
    const status = $("heading-status"), input = $("heading");
    this.track(input);
    const sendHeading = (deg) => {
      this.write(status, "PUT", "reference", { heading_deg: deg }, `heading → ${fmt(deg)}°`);
    };
    input.addEventListener("keydown", (ev) => {
      if (ev.key === "Enter") { ev.preventDefault(); sendHeading(Number(input.value)); }
    });
    const ticks = $("compass-ticks");
    for (let d = 0; d < 360; d += 15) {
      const r0 = d % 90 === 0 ? 46 : d % 45 === 0 ? 49 : 51;
      const a = d / DEG, l = document.createElementNS("http://www.w3.org/2000/svg", "line");
      l.setAttribute("x1", r0 * Math.sin(a)); l.setAttribute("y1", -r0 * Math.cos(a));
      l.setAttribute("x2", 54 * Math.sin(a)); l.setAttribute("y2", -54 * Math.cos(a));
      ticks.append(l);
    }
    $("compass").addEventListener("click", (ev) => {
      const box = ev.currentTarget.getBoundingClientRect();
      const x = ev.clientX - (box.left + box.width / 2), y = ev.clientY - (box.top + box.height / 2);
      const deg = Math.round(headingOf(Math.atan2(x, -y))) % 360;
      input.value = deg;
      sendHeading(deg);
    });
  }

  wireController() {
    const status = $("controller-status"), manual = $("manual");
    this.track(manual);
    $("ctl-on").addEventListener("click", () => this.write(status, "PUT", "controller", { enabled: true }, "MPC on"));
    $("ctl-off").addEventListener("click", () => this.write(status, "PUT", "controller", { enabled: false }, "MPC off"));
    manual.addEventListener("keydown", (ev) => {
      if (ev.key !== "Enter") return;
      ev.preventDefault();
      const mm = Number(manual.value);
      this.write(status, "PUT", "manual", { u_m: mm / 1e3 }, `manual y_G → ${fmt(mm)} mm`);
    });
  }

  wireEstimator() {
    const status = $("estimator-status");
    $("est-apply").addEventListener("click", () => {
      const body = { reset: $("est-reset").checked };
      if ($("est-order").value) body.order = Number($("est-order").value);
      if ($("est-forgetting").value) body.forgetting = Number($("est-forgetting").value);
      this.write(status, "POST", "estimator", body, `estimator ${JSON.stringify(body)}`);
    });
  }

  /** Show a new glider's values; clear the previous one's statuses. */
  select(glider) {
    this.glider = glider;
    this.cur = null;
    for (const id of ["weights-status", "heading-status", "controller-status", "estimator-status"]) setStatus($(id), "", "");
  }

  /** Follow the telemetry (except in the inputs being edited). */
  update(tel) {
    this.cur = tel;
    for (const w of ["w1", "w2"]) {
      if (!this.editing.has(w) && !this.editing.has(`${w}-range`)) {
        $(w).value = fmt(tel[w]);
        $(`${w}-range`).value = Math.log10(Math.max(tel[w], 1e-3));
      }
    }
    const hNow = headingOf(tel.yaw_rad), hRef = headingOf(tel.ref_yaw_rad);
    $("heading-now").textContent = `${hNow.toFixed(1)}°`;
    $("heading-ref").textContent = `${hRef.toFixed(1)}°`;
    if (!this.editing.has("heading") && document.activeElement !== $("heading")) $("heading").value = hRef.toFixed(1);
    $("needle").setAttribute("transform", `rotate(${hNow})`);
    $("needle-ref").setAttribute("transform", `rotate(${hRef})`);
    if (!this.editing.has("manual")) $("manual").value = (tel.u_m * 1e3).toFixed(2);
    $("ctl-on").classList.toggle("active", tel.mode === "auto");
    $("ctl-off").classList.toggle("active", tel.mode === "off");
  }
}
