// REST client of the operator service: the token from the link fragment, errors turned into readable reasons.

const TOKEN_KEY = "glider-token";

/** Take `#token=...` from the URL into sessionStorage and remove it from the address bar. */
export function adoptToken() {
  const m = /(?:^#|&)token=([^&]+)/.exec(window.location.hash);
  if (m) {
    sessionStorage.setItem(TOKEN_KEY, decodeURIComponent(m[1]));
    history.replaceState(null, "", window.location.pathname + window.location.search);
  }
  return sessionStorage.getItem(TOKEN_KEY);
}

export const hasToken = () => !!sessionStorage.getItem(TOKEN_KEY);

/** `/api/gliders/<id>` (or `/api/gliders/<id>/<rest>`), the id URL-encoded. */
export const gliderPath = (glider, rest = "") =>
  `/api/gliders/${encodeURIComponent(glider)}${rest ? `/${rest}` : ""}`;

/** A readable reason out of an error response of the service (422 names the field). */
export function reasonOf(status, body) {
  const d = body && body.detail;
  if (status === 401) return "not authorized: open the dashboard link that carries the token";
  if (Array.isArray(d)) {
    return d.map((e) => {
      const loc = (e.loc || []).filter((p) => p !== "body").join(".");
      return loc ? `${loc}: ${e.msg}` : e.msg;
    }).join("; ");
  }
  if (d && typeof d === "object" && d.error) return d.error;
  if (typeof d === "string") return d;
  return `HTTP ${status}`;
}

export async function getJSON(path, authorized = false) {
  const headers = { Accept: "application/json" };
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (authorized && token) headers.Authorization = `Bearer ${token}`;
  const r = await fetch(path, { headers });
  if (!r.ok) throw new Error(reasonOf(r.status, await r.json().catch(() => null)));
  return r.json();
}

/** A write (PUT/POST) with the bearer token; resolves to {ok, status, body, reason}. */
export async function send(method, path, payload) {
  const headers = { "Content-Type": "application/json", Accept: "application/json", "X-Client": "panel" };
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (token) headers.Authorization = `Bearer ${token}`;
  let r;
  try {
    r = await fetch(path, { method, headers, body: JSON.stringify(payload) });
  } catch (err) {
    return { ok: false, status: 0, body: null, reason: `service unreachable (${err.message})` };
  }
  const body = await r.json().catch(() => null);
  return { ok: r.ok, status: r.status, body, reason: r.ok ? "" : reasonOf(r.status, body) };
}
