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
    this.ws = null;
    this.role = null;
    this.status = "connecting";
    this.counters = { received: 0, unparsed: 0, unknown: 0, unsent: 0, sent: 0 };
    this.retryDelay = 500;
    this.stopped = false;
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
    this.setStatus("connecting", null);
    const ws = new WebSocket(this.url(role));
    this.ws = ws;
    ws.onopen = () => { this.retryDelay = 500; };
    ws.onmessage = (ev) => this.receive(ev.data);
    ws.onclose = (ev) => this.closed(ev, role);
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

  closed(ev, role) {
    this.ws = null;
    this.role = null;
    if (FINAL[ev.code]) {
      this.stopped = true;
      this.setStatus("refused", FINAL[ev.code]);
      return;
    }
    if (ev.code === CLOSE.OPERATOR_TAKEN && role === "operator") {
      // Someone else holds the controls: watch read-only instead.
      this.wantRole = "watch";
      this.setStatus("connecting", "another operator is connected: watching");
      this.connect("watch");
      return;
    }
    this.setStatus("disconnected", `connection closed (${ev.code}); reconnecting`);
    const delay = this.retryDelay;
    this.retryDelay = Math.min(this.retryDelay * 2, 5000);
    setTimeout(() => this.connect(), delay);
  }

  setStatus(status, detail) {
    this.status = status;
    this.onStatus({ status, role: this.role, detail });
  }

  get open() { return this.ws !== null && this.ws.readyState === WebSocket.OPEN && this.role !== null; }
  get isOperator() { return this.open && this.role === "operator"; }

  /** Send a message; false (and counted) when the socket is not open. */
  send(msg) {
    if (!this.open) { this.counters.unsent += 1; return false; }
    this.ws.send(JSON.stringify(msg));
    this.counters.sent += 1;
    return true;
  }

  close() {
    this.stopped = true;
    if (this.ws) this.ws.close(1000);
  }
}
