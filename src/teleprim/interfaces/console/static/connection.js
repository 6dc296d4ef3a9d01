// The page's websocket to the console server (/ws): connect, reconnect, and hand each
// message to its handler (a table by message type, as the protocol's `type` field selects).

// Close codes the server uses before or after accepting (docs/console.md).
export const CLOSE = { TOKEN: 4401, ORIGIN: 4403, OPERATOR_TAKEN: 4409 };

// Codes after which reconnecting cannot help: the page says why and stops.
const FINAL = {
  [CLOSE.TOKEN]: "refused: wrong or missing token (open the URL the console printed)",
  [CLOSE.ORIGIN]: "refused: this page's origin is not the console's",
};

export class Connection {
  /**
   * @param {object} o
   * @param {string|null} o.token  the token from the page's URL (the cookie is sent too)
   * @param {string} o.role  "operator" or "watch" (the role asked for first)
   * @param {object} o.handlers  {hello, state, reply, error, pong}: fn(message)
   * @param {function} o.onStatus  fn({status, role, detail}) on every change
   */
  constructor({ token, role, handlers, onStatus }) {
    this.token = token;
    this.wantRole = role;
    this.handlers = handlers;
    this.onStatus = onStatus;
    this.role = null;
    this.socketOpen = false;
    this.status = "connecting";
    this.counters = { received: 0, unparsed: 0, unknown: 0, unsent: 0, sent: 0 };
    this.retryDelay = 500;
    this.stopped = false;
    // The socket lives in a worker (socket_worker.js): the command stream keeps its rate
    // while this thread draws.
    this.worker = new Worker("/static/socket_worker.js");
    const ops = {
      open: () => { this.socketOpen = true; this.retryDelay = 500; },
      message: (m) => this.receive(m.data),
      close: (m) => this.closed(m.code),
    };
    this.worker.onmessage = (e) => ops[e.data.op]?.(e.data);
  }

  url(role) {
    const u = new URL("/ws", window.location.href);
    u.protocol = u.protocol === "https:" ? "wss:" : "ws:";
    u.searchParams.set("role", role);
    if (this.token) u.searchParams.set("token", this.token);
    return u.toString();
  }

  connect(role = this.wantRole) {
    if (this.stopped) return;
    this.connectingAs = role;
    this.setStatus("connecting", null);
    this.worker.postMessage({ op: "connect", url: this.url(role) });
  }

  receive(data) {
    this.counters.received += 1;
    let msg;
    try { msg = JSON.parse(data); } catch { this.counters.unparsed += 1; return; }
    const handler = msg && typeof msg === "object" ? this.handlers[msg.type] : undefined;
    if (!handler) { this.counters.unknown += 1; return; }
    if (msg.type === "hello") {
      this.role = msg.role;
      this.setStatus("connected", null);
    }
    handler(msg);
  }

  closed(code) {
    const role = this.connectingAs;
    this.socketOpen = false;
    this.role = null;
    if (FINAL[code]) {
      this.stopped = true;
      this.setStatus("refused", FINAL[code]);
      return;
    }
    if (code === CLOSE.OPERATOR_TAKEN && role === "operator") {
      // Someone else holds the controls: watch read-only instead.
      this.wantRole = "watch";
      this.setStatus("connecting", "another operator is connected: watching");
      this.connect("watch");
      return;
    }
    this.setStatus("disconnected", `connection closed (${code}); reconnecting`);
    const delay = this.retryDelay;
    this.retryDelay = Math.min(this.retryDelay * 2, 5000);
    setTimeout(() => this.connect(), delay);
  }

  setStatus(status, detail) {
    this.status = status;
    this.onStatus({ status, role: this.role, detail });
  }

  get open() { return this.socketOpen && this.role !== null; }
  get isOperator() { return this.open && this.role === "operator"; }

  /** Send a control message; false (and counted) when the socket is not open. */
  send(msg) {
    if (!this.open) { this.counters.unsent += 1; return false; }
    this.worker.postMessage({ op: "send", msg });
    this.counters.sent += 1;
    return true;
  }

  /** The operator's velocity ({DOF name: value}), or null when nothing is held. */
  setVelocity(v, ttl) { this.worker.postMessage({ op: "velocity", v, ttl }); }

  close() {
    this.stopped = true;
    this.worker.postMessage({ op: "close" });
  }
}
