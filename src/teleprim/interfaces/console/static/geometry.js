// The rig as the page draws it: scene() (fixed per rig) turned into page axes.
//
// Page axes: x and z span the plate (x to the right, z away from the operator), y is the
// insertion axis (up; insertion toward negative y). The DOF names come from scene.names; a
// model whose names are not x, y, z is mapped in names order.

export function axesOf(names) {
  const n = names || ["x", "y", "z"];
  if (["x", "y", "z"].every((a) => n.includes(a))) return { x: "x", y: "y", z: "z" };
  return { x: n[0], y: n[1], z: n[2] };
}

/** A point given in names order ([..]) or keyed by DOF name ({..}) as {x, y, z}. */
export function toPage(p, names, axes) {
  if (!p) return null;
  if (Array.isArray(p)) {
    const byName = Object.fromEntries(names.map((n, i) => [n, p[i]]));
    return { x: +byName[axes.x], y: +byName[axes.y], z: +byName[axes.z] };
  }
  return { x: +p[axes.x], y: +p[axes.y], z: +p[axes.z] };
}

export function buildGeometry(scene) {
  const names = scene.names || ["x", "y", "z"];
  const axes = axesOf(names);
  const holes = (scene.holes || []).map((h) => ({ ...toPage(h.centre, names, axes), radius: +h.radius, depth: +h.depth }));
  const size = toPage(scene.plate?.size || [200, 10, 160], names, axes);
  const centre = toPage(scene.plate?.centre || [0, -5, 0], names, axes);
  const surface = holes.length ? holes[0].y : centre.y + size.y / 2;
  const depth = holes.length ? holes[0].depth : 25;
  const lo = toPage(scene.workspace?.lo || [-120, -40, -100], names, axes);
  const hi = toPage(scene.workspace?.hi || [120, 120, 100], names, axes);
  return {
    names, axes, holes, units: scene.units || "mm",
    plate: { size, centre, surface, depth },
    peg: { radius: +(scene.peg?.radius ?? 2), length: +(scene.peg?.length ?? 60) },
    workspace: { lo, hi },
    start: toPage(scene.start, names, axes),
    limit: +(scene.velocity_limit ?? 250),
    model: scene.model || null,
  };
}
