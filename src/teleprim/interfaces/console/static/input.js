// The operator's input devices and the command stream.
//
// Every device is a source with one method, velocity(ctx) -> {x, y, z} in model units/s or
// null when it is idle. The CommandStream sums the active sources on every input change and
// every tick, clips to the speed cap and hands the result to the socket's worker, which sends
// it as a `command` at 50 Hz (well inside the server's 100 ms stale-command timeout); when the
// last source goes idle, and on blur or when the page is hidden, one zero command goes at
// once (the server also treats a stale command as zero).

export const TICK_MS = 20;
// Keyboard speed at 1x, as a fraction of the rig's velocity limit; Shift gives FINE of it.
export const KEY_FRACTION = 0.24;
export const FINE = 0.25;
// Pointer drag: velocity toward the pointer = GAIN * distance (1/s), capped at the speed.
const DRAG_GAIN = 4.0;
const DRAG_DEADBAND = 0.3;   // model units
const STICK_DEADZONE = 0.12;
// Standard-mapping gamepad buttons held as the deadman: LB (4) or RB (5).
const DEADMAN_BUTTONS = [4, 5];

const ZERO = () => ({ x: 0, y: 0, z: 0 });

// Default map (shown on the page): A/D -x/+x, W/S +z/-z, Q/E -y/+y.
export const KEYMAP = {
  KeyA: ["x", -1], KeyD: ["x", 1],
  KeyW: ["z", 1], KeyS: ["z", -1],
  KeyQ: ["y", -1], KeyE: ["y", 1],
};

export class KeyboardSource {
  constructor(target = window) {
    this.held = new Set();
    this.shift = false;
    target.addEventListener("keydown", (e) => {
      if (isTyping(e.target)) return;
      this.shift = e.shiftKey;
      if (KEYMAP[e.code]) { this.held.add(e.code); e.preventDefault(); this.onChange?.(); }
    });
    target.addEventListener("keyup", (e) => {
      this.shift = e.shiftKey;
      if (this.held.delete(e.code)) this.onChange?.();
    });
  }
  clear() { this.held.clear(); this.shift = false; }
  velocity({ speed }) {
    if (this.held.size === 0) return null;
    const v = ZERO();
    const s = speed * (this.shift ? FINE : 1);
    for (const code of this.held) { const [axis, sign] = KEYMAP[code]; v[axis] += sign * s; }
    return v;
  }
}

function isTyping(el) {
  return el && (el.tagName === "INPUT" && (el.type === "text" || el.type === "number") || el.tagName === "TEXTAREA");
}

export class GamepadSource {
  constructor() { this.pad = null; this.deadman = false; this.lastRumble = 0; }
  poll() {
    const pads = navigator.getGamepads ? Array.from(navigator.getGamepads()).filter(Boolean) : [];
    this.pad = pads[0] || null;
    this.deadman = !!this.pad && DEADMAN_BUTTONS.some((i) => this.pad.buttons[i]?.pressed);
    return this.pad;
  }
  velocity({ speed }) {
    if (!this.poll() || !this.deadman) return null;   // no deadman, no motion
    const a = this.pad.axes;
    const dz = (u) => (Math.abs(u) < STICK_DEADZONE ? 0 : (u - Math.sign(u) * STICK_DEADZONE) / (1 - STICK_DEADZONE));
    // Left stick: x right, z forward (stick up is negative); right stick vertical: y.
    return { x: dz(a[0] ?? 0) * speed, y: -dz(a[3] ?? 0) * speed, z: -dz(a[1] ?? 0) * speed };
  }
  /** Rumble in proportion to the contact force (force / (2 threshold)), where supported. */
  rumble(force, threshold, now) {
    const act = this.pad?.vibrationActuator;
    if (!act || now - this.lastRumble < 100) return;
    this.lastRumble = now;
    const m = Math.max(0, Math.min(1, force / (2 * Math.max(threshold, 1e-6))));
    if (m > 0.02) act.playEffect?.("dual-rumble", { duration: 120, strongMagnitude: m, weakMagnitude: m });
  }
  describe() {
    if (!this.pad) return "none (press a button on it)";
    return `${this.pad.id.slice(0, 40)} · deadman ${this.deadman ? "HELD" : "released"}` +
      (this.pad.vibrationActuator ? " · rumble" : "");
  }
}

/** Pointer drag in the top view: a velocity toward the pointer (a target in x–z). */
export class DragSource {
  constructor() { this.target = null; }
  // A drag's start and end go out at once, as a key's press and release do (not at the next tick).
  set(target) { const started = !this.target; this.target = target; if (started) this.onChange?.(); }
  clear() { if (!this.target) return; this.target = null; this.onChange?.(); }
  velocity({ speed, position }) {
    if (!this.target || !position) return null;
    const dx = this.target.x - position.x, dz = this.target.z - position.z;
    const d = Math.hypot(dx, dz);
    if (d < DRAG_DEADBAND) return ZERO();
    const s = Math.min(speed, DRAG_GAIN * d) / d;
    return { x: dx * s, y: 0, z: dz * s };
  }
}

/** A velocity set by a script (tests, automation) through the same command path. A script
 * that sets it on a timer passes `ttl` (ms): if the page stalls past it, the socket's worker
 * sends a zero instead of holding the script's last velocity (a person's held key is held). */
export class ScriptedSource {
  constructor() { this.v = null; this.ttl = null; }
  set(v, ttl = null) {
    this.v = v ? { x: +v.x || 0, y: +v.y || 0, z: +v.z || 0 } : null;
    this.ttl = Number.isFinite(ttl) && ttl > 0 ? ttl : null;
    this.onChange?.();   // like a key: a change goes out at once, not at the next tick
  }
  velocity() { return this.v; }
}

export class CommandStream {
  /**
   * @param {object} o
   * @param {Connection} o.connection
   * @param {object} o.sources  name -> source
   * @param {function} o.context  () => {speed, limit, position, axes} (axes: page axis -> DOF name)
   */
  constructor({ connection, sources, context }) {
    this.connection = connection;
    this.sources = sources;
    this.context = context;
    this.active = false;
    this.last = ZERO();
    this.timer = null;
    for (const src of Object.values(sources)) src.onChange = () => this.tick();
    const stop = () => this.releaseAll();
    window.addEventListener("blur", stop);
    document.addEventListener("visibilitychange", () => { if (document.hidden) stop(); });
  }
  start() { this.timer = setInterval(() => this.tick(), TICK_MS); }
  stop() { clearInterval(this.timer); }

  /** The summed velocity of the active sources, or null when all are idle. */
  mix(ctx) {
    let v = null;
    for (const src of Object.values(this.sources)) {
      const u = src.velocity(ctx);
      if (!u) continue;
      v = v || ZERO();
      for (const k of ["x", "y", "z"]) v[k] += Number.isFinite(u[k]) ? u[k] : 0;
    }
    if (!v) return null;
    for (const k of ["x", "y", "z"]) v[k] = Math.max(-ctx.limit, Math.min(ctx.limit, v[k]));
    return v;
  }

  /** Post the summed velocity (or idle) to the socket's worker, which sends it at 50 Hz. */
  tick() {
    const ctx = this.context();
    const v = this.connection.isOperator ? this.mix(ctx) : null;
    this.active = v !== null;
    this.last = v || ZERO();
    if (!v) { this.connection.setVelocity(null); return; }
    const out = {};
    for (const [axis, name] of Object.entries(ctx.axes)) out[name] = v[axis];
    // The shortest lifetime an active source asked for (a script's), else the worker's own.
    const ttls = Object.values(this.sources).filter((s) => s.ttl && s.velocity(ctx)).map((s) => s.ttl);
    this.connection.setVelocity(out, ttls.length ? Math.min(...ttls) : undefined);
  }

  /** Blur, hidden page: forget what is held and send one zero command now. */
  releaseAll() {
    for (const src of Object.values(this.sources)) src.clear?.();
    this.tick();
  }
}
