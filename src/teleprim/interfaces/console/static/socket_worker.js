// The station's websocket, in a worker thread of its own.
//
// The page's main thread also draws the views; on a machine without a GPU one 3-D frame can
// take tens of milliseconds, and a command stream timed on that thread would stall past the
// server's 100 ms stale-command timeout. Here the commands keep their 50 Hz whatever the main
// thread does. The main thread posts the velocity it wants (on every input change and every
// tick); if it falls silent for HEARTBEAT_MS (a hung page) the worker sends one zero and
// stops, so a frozen page never keeps the peg moving. A velocity may carry a shorter `ttl`
// (ms; a script's, which a person does not hold through a stall of the page).
//
// Commands: {type: "command", v, seq, sent}.
// main -> worker: {op: "connect", url} | {op: "send", msg} | {op: "velocity", v: {name: value} | null, ttl?} | {op: "close"}
// worker -> main: {op: "open"} | {op: "message", data: string} | {op: "close", code}

const TICK_MS = 20;
const HEARTBEAT_MS = 250;

let ws = null;
let velocity = null;     // the held command, keyed by DOF name, or null when idle
let heard = 0;           // when the main thread last posted a velocity
let ttl = HEARTBEAT_MS;  // how long that velocity holds without a new post
let active = false;      // the last command sent was not a zero
let seq = 0;

// Each command carries its sequence number and the page's clock when it went out (ms since
// the epoch, performance.timeOrigin-based: the same clock in this worker and the page); the
// state echoes them for the command the loop applied, so the page can measure its delay.
function sendCommand(v) {
  if (!ws || ws.readyState !== WebSocket.OPEN) return;
  ws.send(JSON.stringify({ type: "command", v, seq: ++seq, sent: performance.timeOrigin + performance.now() }));
}

function zero(v) { return Object.fromEntries(Object.keys(v).map((k) => [k, 0])); }

function tick() {
  const now = performance.now();
  if (velocity && now - heard > ttl) {
    sendCommand(zero(velocity));   // the page went quiet: stop, do not hold
    velocity = null;
    active = false;
    return;
  }
  if (velocity) { sendCommand(velocity); active = true; }
}

const ops = {
  connect({ url }) {
    if (ws) ws.close(1000);
    const sock = new WebSocket(url);
    ws = sock;
    sock.onopen = () => postMessage({ op: "open" });
    sock.onmessage = (ev) => postMessage({ op: "message", data: ev.data });
    sock.onclose = (ev) => {
      if (ws === sock) { ws = null; velocity = null; active = false; }
      postMessage({ op: "close", code: ev.code, reason: ev.reason });
    };
  },
  send({ msg }) { if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg)); },
  velocity({ v, ttl: life }) {
    heard = performance.now();
    ttl = Number.isFinite(life) && life > 0 ? Math.min(life, HEARTBEAT_MS) : HEARTBEAT_MS;
    if (v) { velocity = v; return; }
    // Idle now: one zero at once (a release is not left to the stale timeout).
    if (active && velocity) sendCommand(zero(velocity));
    velocity = null;
    active = false;
  },
  close() { if (ws) ws.close(1000); ws = null; },
};

onmessage = (e) => ops[e.data.op]?.(e.data);
setInterval(tick, TICK_MS);
