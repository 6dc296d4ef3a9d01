// teleprim console, the operator's station: wires the connection, the views, the inputs and
// the controls. Plain ES modules, no build step.
import { Connection } from "/static/connection.js";
import { buildGeometry, toPage } from "/static/geometry.js";
import { CommandStream, DragSource, GamepadSource, KEY_FRACTION, KeyboardSource, ScriptedSource } from "/static/input.js";
import { Controls } from "/static/controls.js";
import { HeightGauge, TopView } from "/static/views2d.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(window.location.search);

const page = {
  scene: null, geo: null, state: null, views: null, controls: null,
  stateTimes: [], pingMs: null,
  // [page time, ms] of the last second: from a command's send to a state that shows the loop
  // applying it (state.command echoes its stamp), as the page receives that state.
  inputLag: [],
};

const sources = {
  keyboard: new KeyboardSource(window),
  gamepad: new GamepadSource(),
  drag: new DragSource(),
  scripted: new ScriptedSource(),
};

const handlers = {
  hello: (m) => onHello(m),
  state: (m) => onState(m),
  reply: (m) => { if (m.ok === false) showError(m.message || `${m.request} refused`); },
  error: (m) => showError(m.message),
  pong: (m) => { page.pingMs = performance.now() - m.t; },
};

const connection = new Connection({
  token: params.get("token"),
  role: params.get("role") === "watch" ? "watch" : "operator",
  handlers,
  onStatus: ({ status, role, detail }) => {
    const badge = $("conn");
    badge.textContent = status;
    badge.dataset.state = status;
    badge.className = `badge ${status === "connected" ? "ok" : status === "refused" ? "bad" : "warn"}`;
    $("role").textContent = `role: ${role || "–"}`;
    if (detail) showError(detail, status === "refused" ? 0 : 4000);
    page.controls?.setOperator(connection.isOperator);
  },
});

const stream = new CommandStream({
  connection,
  sources,
  context: () => {
    const limit = page.geo?.limit ?? 250;
    return {
      limit,
      speed: KEY_FRACTION * limit * +$("speed").value,
      position: page.state ? toPage(page.state.position, page.geo.names, page.geo.axes) : null,
      axes: page.geo?.axes ?? { x: "x", y: "y", z: "z" },
    };
  },
});

let errorTimer = null;
function showError(text, ms = 6000) {
  $("error").textContent = text || "";
  clearTimeout(errorTimer);
  if (ms) errorTimer = setTimeout(() => { $("error").textContent = ""; }, ms);
}

async function onHello(m) {
  page.scene = m.scene;
  page.geo = buildGeometry(m.scene);
  if (!page.views) await buildViews();
  if (!page.controls) page.controls = new Controls({ connection, geo: page.geo });
  page.controls.setOperator(m.role === "operator");
  $("role").textContent = `role: ${m.role}`;
}

async function buildViews() {
  const geo = page.geo;
  const top = new TopView($("topview"), geo);
  const gauge = new HeightGauge($("gauge"), geo);
  let v3d = null;
  if (params.get("view3d") === "off") {
    $("view3d-fallback").textContent = "3-D view off (view3d=off in the URL); the top view and the height gauge are live.";
    $("view3d-fallback").hidden = false;
  } else try {
    // Loaded lazily: a browser without WebGL still gets the 2-D views and every control.
    const { View3D } = await import("/static/views3d.js");
    v3d = new View3D($("view3d"), geo);
  } catch (err) {
    $("view3d-fallback").hidden = false;
    console.warn("3-D view unavailable:", err);
  }
  page.views = { top, gauge, v3d };
  $("cam-reset").addEventListener("click", () => v3d?.setCamera("default"));
  $("cam-oblique").addEventListener("click", () => v3d?.setCamera("oblique"));
  wireDrag(top);
  requestAnimationFrame(frame);
}

function wireDrag(top) {
  const canvas = top.canvas;
  canvas.addEventListener("pointerdown", (e) => {
    if (!connection.isOperator) return;
    canvas.setPointerCapture(e.pointerId);
    sources.drag.set(top.toModel(e));
  });
  canvas.addEventListener("pointermove", (e) => { if (sources.drag.target) sources.drag.set(top.toModel(e)); });
  const end = () => sources.drag.clear();
  canvas.addEventListener("pointerup", end);
  canvas.addEventListener("pointercancel", end);
  canvas.addEventListener("lostpointercapture", end);
}

function onState(s) {
  page.state = s;
  const now = performance.now();
  page.stateTimes.push(now);
  while (page.stateTimes.length && now - page.stateTimes[0] > 1000) page.stateTimes.shift();
  const sent = s.command?.sent;
  if (Number.isFinite(sent)) page.inputLag.push([now, performance.timeOrigin + now - sent]);
  while (page.inputLag.length && now - page.inputLag[0][0] > 1000) page.inputLag.shift();
  page.controls?.update(s);
}

function nextHole(s, n) {
  if (!n) return null;
  const ins = s?.holes_inserted || [];
  return ins.length ? (ins[ins.length - 1] + 1) % n : null;
}

function fmt(v, d = 1) { return Number.isFinite(v) ? v.toFixed(d) : "–"; }

// The median input lag of the last second (ms), or null while no command is applied.
function inputLag() {
  if (!page.inputLag.length) return null;
  const v = page.inputLag.map((p) => p[1]).sort((a, b) => a - b);
  return v[Math.floor(v.length / 2)];
}

function readouts(s, pos) {
  const g = page.geo;
  $("position").textContent = pos ? `x ${fmt(pos.x)}  y ${fmt(pos.y)}  z ${fmt(pos.z)} ${g.units}` : "–";
  const f = +s.force || 0, thr = +s.force_threshold || 1;
  const bar = $("force-bar");
  bar.style.width = `${Math.min(100, (50 * f) / thr)}%`;
  bar.classList.toggle("over", f > thr);
  $("force-threshold").style.left = "50%";
  $("force").textContent = `${fmt(f, 2)} N (limit ${fmt(thr, 1)})`;
  const c = s.clock || {};
  $("clock").textContent = c.s === null || c.s === undefined ? "no agent" : `s = ${fmt(c.s, 3)}`;
  if (Number.isFinite(c.rate) && Number.isFinite(c.learned_rate) && c.learned_rate > 0) {
    $("pace-bar").style.width = `${Math.max(0, Math.min(100, (50 * c.rate) / c.learned_rate))}%`;
    $("pace-learned").style.left = "50%";
    $("pace").textContent = `${fmt(c.rate, 3)}/s vs learned ${fmt(c.learned_rate, 3)}/s (${fmt((100 * c.rate) / c.learned_rate, 0)} %)`;
  } else {
    $("pace-bar").style.width = "0";
    $("pace").textContent = "–";
  }
  const drivers = g.names.map((n) => {
    const gm = s.gamma?.[n];
    const who = s.autonomous ? "agent" : gm === undefined ? "?" : gm >= 1 ? "operator" : gm <= 0 ? "agent" : `shared γ ${fmt(gm, 2)}`;
    const cls = who === "operator" ? "who-operator" : who === "agent" ? "who-agent" : "who-shared";
    return `<span class="${cls}">${n}: ${who}</span>`;
  });
  $("drivers").innerHTML = drivers.join(" · ");
  const ins = s.holes_inserted || [];
  const n = s.n_holes ?? g.holes.length;
  $("holes").innerHTML = `${ins.map((h) => `<span class="hole">${h}</span>`).join("")}` +
    `${Array.from({ length: Math.max(0, n - ins.length) }, () => '<span class="hole pending">·</span>').join("")}` +
    ` <span class="mono">${ins.length}/${n}</span>`;
  $("collisions").textContent = String(s.collisions ?? "–");
  $("trial-time").textContent = s.trial_time === null || s.trial_time === undefined ? "–" : `${fmt(s.trial_time, 1)} s`;
  $("mode-now").textContent = `${s.mode}${s.autonomous ? " (autonomous)" : ""}`;
  $("op-connected").textContent = s.operator_connected ? "yes" : "no";
  $("watchers").textContent = String(s.watchers ?? "–");
}

function header() {
  $("state-rate").textContent = String(page.stateTimes.length);
  $("ping").textContent = page.pingMs === null ? "–" : page.pingMs.toFixed(1);
  const lag = inputLag();
  $("input-lag").textContent = lag === null ? "–" : lag.toFixed(0);
  const k = connection.counters;
  const st = page.state?.stats || {};
  // The server's dropped frames (state.server.dropped, by reason) and the commands the loop
  // refused (the loop's stats' *reject* keys).
  const sum = (o) => Object.values(o || {}).reduce((a, v) => a + (Number.isFinite(v) ? v : 0), 0);
  const dropped = page.state?.server?.dropped;
  const server = (Number.isFinite(dropped) ? dropped : Number.isFinite(dropped?.total) ? dropped.total : sum(dropped)) +
    sum(Object.fromEntries(Object.entries(st).filter(([key]) => /reject/i.test(key))));
  $("dropped").textContent = `page ${k.unparsed + k.unknown + k.unsent} · server ${server}`;
  $("loop-stats").textContent = Number.isFinite(st.real_time_factor)
    ? `RTF ${st.real_time_factor.toFixed(3)} · overruns ${st.overruns ?? 0}/${st.cycles ?? 0}` : "–";
  const held = sources.keyboard.held;
  for (const kbd of document.querySelectorAll(".keymap kbd")) kbd.classList.toggle("held", held.has(`Key${kbd.textContent}`));
  const v = stream.last;
  $("sending").textContent = stream.active ? `v = (${fmt(v.x)}, ${fmt(v.y)}, ${fmt(v.z)}) ${page.geo?.units}/s` : "idle";
  $("gamepad").textContent = sources.gamepad.describe();
}

function frame() {
  const s = page.state;
  const g = page.geo;
  const pos = s ? toPage(s.position, g.names, g.axes) : null;
  const forceOver = s ? (+s.force || 0) > (+s.force_threshold || Infinity) : false;
  const extra = {
    position: pos, forceOver, nextHole: nextHole(s, g.holes.length), dragTarget: sources.drag.target,
    velocity: s?.velocity ? toPage(s.velocity, g.names, g.axes) : null,
  };
  page.views.top.draw(s, extra);
  page.views.gauge.draw(extra);
  page.views.v3d?.render(pos, forceOver, s?.holes_inserted);
  // The text readouts at 20 Hz: a person reads no faster, and layout costs the main thread.
  const now = performance.now();
  if (now - (page.readAt || 0) >= 50) {
    page.readAt = now;
    if (s) readouts(s, pos);
    header();
  }
  if (s && connection.isOperator) sources.gamepad.rumble(+s.force || 0, +s.force_threshold || 1, now);
  requestAnimationFrame(frame);
}

setInterval(() => connection.send({ type: "ping", t: performance.now() }), 1000);
stream.start();
connection.connect();

// For scripts and tests: the page's state and its own command path (a scripted source summed
// with the devices, sent by the same stream).
window.teleprimConsole = {
  connection, stream, scripted: sources.scripted,
  state: () => page.state, scene: () => page.scene, inputLag,
  setCamera: (name) => page.views?.v3d?.setCamera(name),
  cameraPreset: () => page.views?.v3d?.preset ?? null,
  ready: () => page.views !== null,
  has3d: () => !!page.views?.v3d,
  health: () => page.views?.v3d?.health() ?? null,
  setPixelRatio: (r) => page.views?.v3d?.setPixelRatio(r),
  topViewPixel: (x, z) => page.views?.top.toScreen(x, z) ?? null,
};
