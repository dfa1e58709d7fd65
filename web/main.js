// The control panel: fleet list (polled), one glider's live stream, plots, controls, history and events.
import { alarmBadge, renderAlarmBanner } from "./alarms.js";
import { adoptToken, getJSON, gliderPath, hasToken } from "./api.js";
import { Controls, describeChanges, headingOf, setReadOnly } from "./controls.js";
import { DiveView } from "./dives.js";
import { HelmView } from "./helm.js";
import { Plots } from "./plots.js";
import { Preview, describeCost } from "./preview.js";
import { Stream } from "./stream.js";

const $ = (id) => document.getElementById(id);
const STALE_MS = 1500; // no telemetry for this long: the glider's data is shown as stale
const SELECTED_KEY = "glider-selected";

const state = { glider: null, stream: null, streamOpen: false, lastTelMs: 0, alive: null, tel: null };
const plots = new Plots($("plots"));
const controls = new Controls();
const helm = new HelmView();
const preview = new Preview();
const dives = new DiveView();

function setPill(el, cls, text) {
  el.className = `pill ${cls}`;
  el.textContent = text;
}

function renderFleet(rows) {
  const list = $("fleet-list");
  $("fleet-count").textContent = rows.length ? `(${rows.length})` : "";
  $("fleet-empty").hidden = rows.length > 0;
  list.replaceChildren(...rows.map((g) => {
    const li = document.createElement("li");
    li.dataset.glider = g.glider;
    li.className = g.glider === state.glider ? "selected" : "";
    const live = g.alive && !g.stale ? "live" : g.alive ? "stale" : "gone";
    li.title = `${live}${g.age_s != null ? `, last telemetry ${g.age_s.toFixed(1)} s ago` : ""}`;
    const hd = g.yaw_rad != null ? `${headingOf(g.yaw_rad).toFixed(0)}°` : "—";
    li.innerHTML = `<span class="dot ${live}"></span><span class="gid"></span><span class="gmeta"></span>`;
    li.querySelector(".gid").textContent = g.glider;
    li.querySelector(".gmeta").textContent = `${g.mode ?? "—"} · ${hd}`;
    const badge = alarmBadge(g.alarms);
    if (badge) li.append(badge);
    li.addEventListener("click", () => select(g.glider));
    return li;
  }));
  const mine = rows.find((g) => g.glider === state.glider);
  renderAlarmBanner($("alarm-banner"), state.glider, mine ? mine.alarms : [], pollFleet);
  if (mine) helm.update(mine.helm);
  if (!state.glider && rows.length) {
    const saved = sessionStorage.getItem(SELECTED_KEY);
    select(rows.some((g) => g.glider === saved) ? saved : rows[0].glider);
  }
}

async function pollFleet() {
  try {
    renderFleet(await getJSON("/api/gliders"));
  } catch { /* the stream state shows the outage */ }
}

function addHistoryRow(rec) {
  const tr = document.createElement("tr");
  const ended = rec.setting_cost ? ` (ended setting: ${describeCost(rec.setting_cost)})` : "";
  const cells = [rec.seq, new Date(rec.wall_time * 1000).toLocaleTimeString(), rec.type, describeChanges(rec.changes) + ended, rec.client];
  for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.append(td); }
  const body = $("history-body");
  body.prepend(tr);
  while (body.children.length > 50) body.lastChild.remove();
}

function addEvent(ev) {
  const li = document.createElement("li");
  let text;
  if (ev.type === "ack") text = ev.ok ? `ack ${ev.cmd_id}: ${describeChanges(ev.changes)}` : `refused ${ev.cmd_id}: ${ev.error}`;
  else if (ev.type === "dive") text = `dive ${ev.phase}: ${ev.dive}`;
  else if (ev.type === "alarm") text = `alarm ${ev.alarm} ${ev.active ? "raised" : "cleared"}: ${ev.detail}`;
  else text = `${ev.type}: ${ev.detail}`;
  li.className = ev.type === "ack" && !ev.ok || ev.type === "error" || ev.type === "alarm" && ev.active ? "bad" : "";
  li.textContent = `${new Date(ev.wall_time * 1000).toLocaleTimeString()}  ${text}`;
  const list = $("events");
  list.prepend(li);
  while (list.children.length > 30) list.lastChild.remove();
}

function onTelemetry(tel) {
  state.tel = tel;
  state.lastTelMs = performance.now();
  plots.push(tel);
  controls.update(tel);
  preview.update(tel);
  $("b-source").textContent = tel.source === "replay" ? "source replay (a recorded dive)" : `source ${tel.source}`;
  $("b-source").className = `badge${tel.source === "replay" ? " replay" : ""}`;
  const replay = tel.source === "replay";
  if (replay !== state.readOnly) {
    state.readOnly = replay;
    setReadOnly(replay ? `${tel.glider} is a replay of a recorded dive: it takes no commands (read-only).` : "");
  }
  $("b-mode").textContent = `mode ${tel.mode}`;
  $("b-mode").className = `badge mode-${tel.mode}`;
  const st = tel.mpc.status;
  $("b-mpc").textContent = `MPC ${st}${tel.mpc.solve_us != null ? ` · ${tel.mpc.solve_us.toFixed(0)} µs` : ""}`;
  $("b-mpc").className = `badge mpc-${st}`;
  $("b-seq").textContent = `seq ${tel.seq} · t ${tel.t_s.toFixed(1)} s`;
  const c = tel.counters || {};
  $("b-counters").textContent = `refused ${c.cmds_rejected ?? 0} · misses ${c.deadline_misses ?? 0} · holds ${c.solver_holds ?? 0}`;
  $("b-counters").className = `badge${c.cmds_rejected || c.deadline_misses || c.solver_holds ? " warn" : ""}`;
  showLink(tel.link);
}

// A hardware bridge's serial link (docs/bridge.md); hidden for a source without one.
function showLink(link) {
  const badge = $("b-link");
  badge.hidden = !link;
  if (!link) return;
  const ms = (s) => (s == null ? "—" : `${(s * 1000).toFixed(0)} ms`);
  badge.textContent = `link ${link.connected ? "" : "closed · "}rtt ${ms(link.rtt_s)} · age ${ms(link.age_s)} · ` +
    `bad ${link.bad_checksums} · garbage ${link.garbage} · timeouts ${link.timeouts} · reconnects ${link.reconnects}`;
  const trouble = !link.connected || link.bad_checksums || link.garbage || link.timeouts || link.reconnects;
  badge.className = `badge${trouble ? " warn" : ""}`;
}

function onMessage(msg) {
  if (msg.glider && msg.glider !== state.glider) return;
  if (msg.kind === "telemetry") onTelemetry(msg.data);
  else if (msg.kind === "event") addEvent(msg.data);
  else if (msg.kind === "change") addHistoryRow(msg.data);
  else if (msg.kind === "alive") state.alive = msg.data.alive;
  else if (msg.kind === "tick") $("b-drops").textContent = `drops ${msg.data.dropped}`;
  else if (msg.kind === "alarm" || msg.kind === "alarm_ack") pollFleet();
  else if (msg.kind === "helm") helm.onMessage(msg.data);
}

async function select(glider) {
  if (glider === state.glider) return;
  state.glider = glider;
  state.tel = null;
  state.readOnly = false;
  setReadOnly("");
  showLink(null);
  state.lastTelMs = 0;
  state.alive = null;
  sessionStorage.setItem(SELECTED_KEY, glider);
  $("glider-name").textContent = glider;
  for (const li of $("fleet-list").children) li.classList.toggle("selected", li.dataset.glider === glider);
  plots.reset();
  controls.select(glider);
  helm.select(glider);
  preview.select(glider);
  $("history-body").replaceChildren();
  $("events").replaceChildren();
  if (state.stream) state.stream.close();
  state.stream = new Stream(gliderPath(glider, "stream"), onMessage, (s) => {
    state.streamOpen = s === "open";
    refreshState();
  });
  try {
    const [detail, hist] = await Promise.all([getJSON(gliderPath(glider)),
      getJSON(gliderPath(glider, "history?limit=50"))]);
    if (state.glider !== glider) return;
    if (detail.config) {
      plots.dtS = detail.config.dt_s;
      plots.uMaxMm = detail.config.limits.u_max_m * 1e3;
    }
    for (const rec of hist) addHistoryRow(rec);
    for (const ev of detail.events || []) addEvent(ev);
  } catch { /* shown by the state pills */ }
}

/** The connection pill and the stale banner: disconnected, stale, gone, or live. */
function refreshState() {
  const banner = $("stale-banner");
  const age = state.lastTelMs ? performance.now() - state.lastTelMs : Infinity;
  let problem = "";
  if (!state.streamOpen) {
    setPill($("conn"), "pill-bad", "disconnected — reconnecting");
    problem = "Disconnected from the service: the values shown are the last received.";
  } else if (!state.glider) {
    setPill($("conn"), "pill-ok", "connected");
  } else if (state.alive === false) {
    setPill($("conn"), "pill-bad", "vehicle gone");
    problem = `${state.glider} left the bus (no liveliness): its last values are shown.`;
  } else if (age > STALE_MS) {
    setPill($("conn"), "pill-warn", "stale");
    problem = state.lastTelMs ? `No telemetry from ${state.glider} for ${(age / 1000).toFixed(1)} s.` : `Waiting for telemetry from ${state.glider}…`;
  } else {
    setPill($("conn"), "pill-ok", "live");
  }
  banner.hidden = !problem;
  banner.textContent = problem;
  document.body.classList.toggle("is-stale", !!problem);
}

/** The Rerun viewer link in the header, when the recorder serves one (GET /api/rerun); embedding is lazy. */
async function setupRerun() {
  let info;
  try { info = await getJSON("/api/rerun"); } catch { return; } // a service without a recorder: no link
  if (!info.viewer_url || !info.running) return;
  const link = $("rerun-link");
  link.href = info.viewer_url;
  link.hidden = false;
  const toggle = $("rerun-embed-toggle");
  toggle.hidden = false;
  toggle.addEventListener("click", () => {
    const box = $("rerun-embed");
    box.hidden = !box.hidden;
    if (!box.hidden && !$("rerun-frame").src) $("rerun-frame").src = info.viewer_url;
    toggle.textContent = box.hidden ? "embed Rerun" : "hide Rerun";
  });
}

/** #dives: the recorded dives; #dive/<id>: one dive; anything else: the live view. */
function route() {
  const hash = window.location.hash;
  const one = /^#dive\/(.+)$/.exec(hash);
  const diveMode = hash === "#dives" || !!one;
  $("live-view").hidden = diveMode;
  $("dive-view").hidden = !diveMode;
  $("nav-live").classList.toggle("active", !diveMode);
  $("nav-dives").classList.toggle("active", diveMode);
  if (one) dives.open(decodeURIComponent(one[1]));
  else if (diveMode) dives.showList();
  else dives.close();
}

adoptToken();
window.addEventListener("hashchange", route);
route();
setupRerun();
setPill($("auth"), hasToken() ? "pill-ok" : "pill-warn", hasToken() ? "write access" : "read only (no token)");
helm.whoami();
pollFleet();
setInterval(pollFleet, 1000);
setInterval(refreshState, 250);
