// Alarms in force: a badge per glider in the fleet list and, for the selected glider, a banner with acknowledge.
import { gliderPath, hasToken, send } from "./api.js";

/** A badge for a fleet row ("⚠ 2"), coloured by the most severe alarm; null without alarms. */
export function alarmBadge(alarms) {
  if (!alarms || !alarms.length) return null;
  const span = document.createElement("span");
  const critical = alarms.some((a) => a.level === "critical");
  span.className = `abadge${critical ? " critical" : ""}`;
  span.textContent = `⚠ ${alarms.length} ${alarms.map((a) => a.alarm).join(", ")}`;
  return span;
}

/** Draw the banner of the selected glider's alarms; each unacknowledged one gets an acknowledge button. */
export function renderAlarmBanner(el, glider, alarms, onAcked) {
  el.replaceChildren(...(alarms || []).map((a) => {
    const row = document.createElement("div");
    row.className = `alarm ${a.level}${a.acked_by ? " acked" : ""}`;
    row.dataset.alarm = a.alarm;
    const name = document.createElement("span");
    name.className = "aname";
    name.textContent = `${a.level} · ${a.alarm}`;
    const detail = document.createElement("span");
    detail.className = "adetail";
    detail.textContent = a.detail;
    row.append(name, detail);
    if (a.acked_by) {
      const who = document.createElement("span");
      who.className = "muted";
      who.textContent = `acknowledged by ${a.acked_by}`;
      row.append(who);
    } else if (hasToken()) {
      const btn = document.createElement("button");
      btn.type = "button";
      btn.textContent = "acknowledge";
      btn.addEventListener("click", async () => {
        btn.disabled = true;
        const r = await send("POST", gliderPath(glider, `alarms/${encodeURIComponent(a.alarm)}/ack`), {});
        if (!r.ok) btn.title = r.reason;
        onAcked();
      });
      row.append(btn);
    }
    return row;
  }));
  el.hidden = !(alarms && alarms.length);
}
