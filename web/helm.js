// The helm: who is in command of the selected glider; take, take over, release; a takeover is shown at once.
import { getJSON, gliderPath, hasToken, send } from "./api.js";

const $ = (id) => document.getElementById(id);
const KEEPALIVE_MS = 30_000; // the service releases a helm whose holder is silent for its helm timeout (120 s)

export class HelmView {
  constructor() {
    this.me = null;       // {name, role} of the token, once known
    this.glider = null;
    this.holder = null;
    // The button says "take over" while someone else holds the helm: the click is the explicit takeover.
    $("helm-take").addEventListener("click", () => this.take(!!this.holder && this.holder !== this.me?.name));
    $("helm-release").addEventListener("click", () => this.release());
    setInterval(() => { if (this.glider && this.holder && this.holder === this.me?.name) this.take(); }, KEEPALIVE_MS);
  }

  async whoami() {
    if (!hasToken()) return;
    try {
      this.me = await getJSON("/api/whoami", true);
      $("me").textContent = `${this.me.name} · ${this.me.role}`;
      $("me").hidden = false;
    } catch { /* a wrong token: the writes will say so */ }
    this.render();
  }

  select(glider) {
    this.glider = glider;
    this.holder = null;
    $("helm-banner").hidden = true;
    this.render();
  }

  /** The holder from a fleet row (polled) or a helm message (streamed). */
  update(holder) {
    this.holder = holder ?? null;
    this.render();
  }

  /** A helm message of the stream: a takeover (or expiry) of the helm I held is shown at once. */
  onMessage(data) {
    if (data.glider !== this.glider) return;
    const mine = this.me && data.previous === this.me.name && data.holder !== this.me.name;
    if (mine && data.action !== "release") {
      const when = new Date(data.wall_time * 1000).toLocaleTimeString();
      $("helm-banner").textContent = data.action === "expired"
        ? `Your helm of ${data.glider} expired at ${when} (no request from you for the helm timeout).`
        : `${data.by} took the helm of ${data.glider} from you at ${when}.`;
      $("helm-banner").hidden = false;
    } else if (this.me && data.holder === this.me.name) {
      $("helm-banner").hidden = true;
    }
    this.update(data.holder);
  }

  async take(takeover = false) {
    const r = await send("POST", gliderPath(this.glider, "helm"), { takeover });
    if (r.ok) { $("helm-banner").hidden = true; this.update(r.body.holder); }
    else if (r.status === 409) this.update(r.body?.detail?.holder);
  }

  async release() {
    const r = await send("POST", gliderPath(this.glider, "helm/release"), {});
    if (r.ok) this.update(r.body.holder);
  }

  render() {
    const el = $("helm-holder");
    const me = this.me?.name;
    el.textContent = `helm: ${this.holder ? (this.holder === me ? `${this.holder} (you)` : this.holder) : "free"}`;
    el.className = `badge${this.holder && this.holder === me ? " mine" : this.holder ? " warn" : ""}`;
    const canCommand = !!this.me && this.me.role !== "observer";
    $("helm-take").hidden = !canCommand || (!!this.holder && this.holder === me);
    $("helm-take").textContent = this.holder && this.holder !== me ? "take over" : "take the helm";
    $("helm-release").hidden = !canCommand || this.holder !== me || !me;
  }
}
