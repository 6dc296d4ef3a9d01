// The two views an operator aims with: the x–z plane from above and the height y.

const C = {
  plate: "#3a4350", plateEdge: "#5b6675", hole: "#07090c", holeEdge: "#8b94a3", done: "#3fb950",
  next: "#58a6ff", peg: "#e3b341", pegBelow: "#f0883e", hot: "#f85149", trail: "rgba(227,179,65,.35)",
  target: "#c297ff", text: "#c9d1d9", dim: "#6e7681", grid: "#1c2027",
};

function fitCanvas(canvas) {
  // Draw at the device's pixel density at the canvas's laid-out size.
  const r = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(50, Math.round(r.width)), h = Math.max(50, Math.round(r.height));
  if (canvas.width !== w * dpr || canvas.height !== h * dpr) { canvas.width = w * dpr; canvas.height = h * dpr; }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { ctx, w, h };
}

export class TopView {
  /** @param {HTMLCanvasElement} canvas  @param {object} geo  buildGeometry(scene) */
  constructor(canvas, geo) {
    this.canvas = canvas;
    this.geo = geo;
    this.trail = [];
    this.view = null;
  }

  /** Model x–z of a pointer event (for the drag source). */
  toModel(ev) {
    const r = this.canvas.getBoundingClientRect();
    const v = this.view;
    if (!v) return null;
    return { x: (ev.clientX - r.left - v.ox) / v.k, z: -(ev.clientY - r.top - v.oy) / v.k };
  }

  /** Client (page) pixel of a model x–z point, the inverse of toModel. */
  toScreen(x, z) {
    const r = this.canvas.getBoundingClientRect();
    const v = this.view;
    return v ? { x: r.left + v.ox + v.k * x, y: r.top + v.oy - v.k * z } : null;
  }

  layout(w, h) {
    const { lo, hi } = this.geo.workspace;
    const p = this.geo.plate;
    const x0 = Math.min(lo.x, p.centre.x - p.size.x / 2), x1 = Math.max(hi.x, p.centre.x + p.size.x / 2);
    const z0 = Math.min(lo.z, p.centre.z - p.size.z / 2), z1 = Math.max(hi.z, p.centre.z + p.size.z / 2);
    const pad = 14;
    const k = Math.min((w - 2 * pad) / (x1 - x0), (h - 2 * pad) / (z1 - z0));
    // Screen right = +x, screen up = +z (W moves the peg up the screen).
    this.view = { k, ox: w / 2 - k * (x0 + x1) / 2, oy: h / 2 + k * (z0 + z1) / 2 };
  }

  draw(state, extra) {
    const { ctx, w, h } = fitCanvas(this.canvas);
    this.layout(w, h);
    const { k, ox, oy } = this.view;
    const X = (x) => ox + k * x, Z = (z) => oy - k * z;
    const g = this.geo;
    ctx.clearRect(0, 0, w, h);
    // Workspace bounds.
    ctx.strokeStyle = C.grid; ctx.lineWidth = 1;
    ctx.strokeRect(X(g.workspace.lo.x), Z(g.workspace.hi.z), k * (g.workspace.hi.x - g.workspace.lo.x), k * (g.workspace.hi.z - g.workspace.lo.z));
    // Plate.
    const p = g.plate;
    ctx.fillStyle = C.plate; ctx.strokeStyle = C.plateEdge;
    ctx.fillRect(X(p.centre.x - p.size.x / 2), Z(p.centre.z + p.size.z / 2), k * p.size.x, k * p.size.z);
    ctx.strokeRect(X(p.centre.x - p.size.x / 2), Z(p.centre.z + p.size.z / 2), k * p.size.x, k * p.size.z);
    // Holes: inserted ones green with their order, the next one ringed.
    const inserted = state?.holes_inserted || [];
    const next = extra?.nextHole;
    g.holes.forEach((hole, i) => {
      ctx.beginPath(); ctx.arc(X(hole.x), Z(hole.z), k * hole.radius, 0, 2 * Math.PI);
      ctx.fillStyle = C.hole; ctx.fill();
      ctx.lineWidth = 1.5; ctx.strokeStyle = inserted.includes(i) ? C.done : C.holeEdge; ctx.stroke();
      if (i === next) {
        ctx.beginPath(); ctx.arc(X(hole.x), Z(hole.z), k * hole.radius + 5, 0, 2 * Math.PI);
        ctx.setLineDash([4, 3]); ctx.strokeStyle = C.next; ctx.stroke(); ctx.setLineDash([]);
      }
      ctx.fillStyle = inserted.includes(i) ? C.done : C.dim; ctx.font = "11px system-ui";
      const order = inserted.indexOf(i);
      ctx.fillText(order >= 0 ? `${i}: #${order + 1}` : `${i}`, X(hole.x) + k * hole.radius + 3, Z(hole.z) - k * hole.radius);
    });
    const pos = extra?.position;
    if (!pos) return;
    // Trail of the last 2 s, the drag target and the peg (below the surface: orange).
    this.trail.push([pos.x, pos.z]);
    if (this.trail.length > 120) this.trail.shift();
    ctx.beginPath();
    this.trail.forEach(([x, z], i) => (i ? ctx.lineTo(X(x), Z(z)) : ctx.moveTo(X(x), Z(z))));
    ctx.strokeStyle = C.trail; ctx.lineWidth = 1.5; ctx.stroke();
    const tgt = extra?.dragTarget;
    if (tgt) {
      ctx.strokeStyle = C.target; ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.moveTo(X(pos.x), Z(pos.z)); ctx.lineTo(X(tgt.x), Z(tgt.z)); ctx.stroke();
      ctx.beginPath(); ctx.arc(X(tgt.x), Z(tgt.z), 6, 0, 2 * Math.PI); ctx.stroke();
    }
    const below = pos.y < p.surface;
    const hot = extra?.forceOver;
    ctx.beginPath(); ctx.arc(X(pos.x), Z(pos.z), Math.max(3, k * g.peg.radius), 0, 2 * Math.PI);
    ctx.fillStyle = hot ? C.hot : below ? C.pegBelow : C.peg; ctx.fill();
    // The commanded velocity as an arrow (0.25 s ahead).
    const v = extra?.velocity;
    if (v && Math.hypot(v.x, v.z) > 0.5) {
      ctx.beginPath(); ctx.moveTo(X(pos.x), Z(pos.z)); ctx.lineTo(X(pos.x + 0.25 * v.x), Z(pos.z + 0.25 * v.z));
      ctx.strokeStyle = C.peg; ctx.lineWidth = 2; ctx.stroke();
    }
    ctx.fillStyle = C.dim; ctx.font = "11px system-ui";
    ctx.fillText(`+x →   +z ↑   (${g.units})`, 6, h - 6);
  }
}

export class HeightGauge {
  constructor(canvas, geo) { this.canvas = canvas; this.geo = geo; }
  draw(extra) {
    const { ctx, w, h } = fitCanvas(this.canvas);
    const g = this.geo, p = g.plate;
    const bottom = p.surface - p.depth;
    const y0 = Math.min(g.workspace.lo.y, bottom - 5), y1 = Math.max(g.workspace.hi.y, p.surface + 20);
    const pad = 16, k = (h - 2 * pad) / (y1 - y0);
    const Y = (y) => h - pad - k * (y - y0);
    ctx.clearRect(0, 0, w, h);
    const cx = w * 0.42;
    // The scale.
    ctx.strokeStyle = C.dim; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(cx, Y(y0)); ctx.lineTo(cx, Y(y1)); ctx.stroke();
    // The plate (from the surface down) with the bore, and its bottom at the hole depth.
    ctx.fillStyle = C.plate; ctx.fillRect(6, Y(p.surface), w - 12, Y(y0) - Y(p.surface));
    ctx.fillStyle = C.hole; ctx.fillRect(cx - 10, Y(p.surface), 20, Y(bottom) - Y(p.surface));
    ctx.strokeStyle = C.plateEdge; ctx.beginPath(); ctx.moveTo(6, Y(p.surface)); ctx.lineTo(w - 6, Y(p.surface)); ctx.stroke();
    ctx.strokeStyle = C.holeEdge; ctx.setLineDash([3, 3]);
    ctx.beginPath(); ctx.moveTo(cx - 14, Y(bottom)); ctx.lineTo(cx + 14, Y(bottom)); ctx.stroke(); ctx.setLineDash([]);
    ctx.fillStyle = C.text; ctx.font = "10px system-ui";
    ctx.fillText(`surface ${p.surface.toFixed(0)}`, 8, Y(p.surface) - 4);
    ctx.fillText(`bottom ${bottom.toFixed(0)}`, 8, Y(bottom) + 12);
    ctx.fillText(`y (${g.units})`, 8, 12);
    const pos = extra?.position;
    if (!pos) return;
    const yy = Math.max(y0, Math.min(y1, pos.y));
    ctx.fillStyle = extra.forceOver ? C.hot : pos.y < p.surface ? C.pegBelow : C.peg;
    ctx.beginPath(); ctx.moveTo(cx + 12, Y(yy)); ctx.lineTo(cx + 26, Y(yy) - 7); ctx.lineTo(cx + 26, Y(yy) + 7); ctx.fill();
    ctx.fillRect(cx - 3, Y(yy) - 2, 6, 4);
    ctx.fillStyle = C.text; ctx.font = "11px ui-monospace, monospace";
    ctx.fillText(pos.y.toFixed(1), cx + 28, Y(yy) + 4);
  }
}
