// One WebSocket to the service with automatic reconnection; every message is {kind, glider, data}.

export class Stream {
  /** @param {string} path  e.g. "/api/gliders/sg-001/stream"; @param {(msg) => void} onMessage */
  constructor(path, onMessage, onState) {
    this.path = path;
    this.onMessage = onMessage;
    this.onState = onState;
    this.backoffMs = 500;
    this.closed = false;
    this.lastMessageMs = 0;
    this.connect();
  }

  connect() {
    const proto = window.location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${window.location.host}${this.path}`);
    this.ws = ws;
    ws.onopen = () => { this.backoffMs = 500; this.onState("open"); };
    ws.onmessage = (ev) => {
      this.lastMessageMs = performance.now();
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      // A frame is one message, or an array of the messages the server had queued.
      if (Array.isArray(msg)) for (const m of msg) this.onMessage(m);
      else this.onMessage(msg);
    };
    ws.onclose = () => {
      if (this.closed) return;
      this.onState("closed");
      setTimeout(() => { if (!this.closed) this.connect(); }, this.backoffMs);
      this.backoffMs = Math.min(this.backoffMs * 2, 5000);
    };
    ws.onerror = () => ws.close();
  }

  close() {
    this.closed = true;
    this.ws.close();
  }
}
