// The live 3-D view (three.js, vendored): the plate with its bores, the holes' bottoms and
// the peg, from an orbit camera the user sets, with the paper's oblique webcam as a preset.
import * as THREE from "three";
import { OrbitControls } from "/static/vendor/three/OrbitControls.js";

// Page (x, y, z) -> three.js: y is up in both; z is negated so that +z (W) goes away from a
// camera in front of the plate while +x stays to the right (three.js is right-handed).
const T = (p) => new THREE.Vector3(p.x, p.y, -p.z);

export class View3D {
  /** @param {HTMLElement} el  @param {object} geo  buildGeometry(scene) */
  constructor(el, geo) {
    this.el = el;
    this.geo = geo;
    // A software rasteriser (no GPU: SwiftShader, llvmpipe) spends the page's main thread on
    // every frame, and the command stream shares that thread: there the view draws without
    // multisampling at a lower resolution, and the frame budget below keeps it in check.
    this.software = softwareGL();
    this.renderer = new THREE.WebGLRenderer({ antialias: !this.software, powerPreference: "high-performance" });
    this.pixelRatio = this.software ? 0.5 : window.devicePixelRatio || 1;
    this.renderer.setPixelRatio(this.pixelRatio);
    this.budget = new FrameBudget();
    el.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x0d0f13);
    this.camera = new THREE.PerspectiveCamera(40, 1, 1, 5000);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = true;
    this.buildRig();
    this.presets = this.makePresets();
    this.setCamera("default");
    new ResizeObserver(() => this.resize()).observe(el);
    this.resize();
  }

  buildRig() {
    const g = this.geo, p = g.plate;
    this.scene.add(new THREE.HemisphereLight(0xdde6f0, 0x202428, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.8);
    sun.position.set(120, 300, 160);
    this.scene.add(sun);
    // The plate: its outline extruded downward with a real bore per hole (three's Shape holes).
    const x0 = p.centre.x - p.size.x / 2, x1 = p.centre.x + p.size.x / 2;
    const z0 = p.centre.z - p.size.z / 2, z1 = p.centre.z + p.size.z / 2;
    const shape = new THREE.Shape();
    // Shape coordinates (u, v) = (x, -z), three's (x, z) once the plane is laid flat below.
    shape.moveTo(x0, -z0); shape.lineTo(x1, -z0); shape.lineTo(x1, -z1); shape.lineTo(x0, -z1); shape.closePath();
    for (const h of g.holes) {
      const path = new THREE.Path();
      path.absarc(h.x, -h.z, h.radius, 0, 2 * Math.PI, true);
      shape.holes.push(path);
    }
    const thick = Math.max(p.size.y, p.depth + 1);
    const plateGeo = new THREE.ExtrudeGeometry(shape, { depth: thick, bevelEnabled: false, curveSegments: 32 });
    // Extrusion runs along the shape plane's +Z: a quarter turn about x lays the plane flat
    // ((u, v, w) -> (u, -w, v)) with the extrusion going down from the surface.
    plateGeo.rotateX(Math.PI / 2);
    plateGeo.translate(0, p.surface, 0);
    const plate = new THREE.Mesh(plateGeo, new THREE.MeshStandardMaterial({ color: 0xa9b4c2, metalness: 0.55, roughness: 0.45, side: THREE.DoubleSide }));
    this.scene.add(plate);
    // The bores' bottoms at the hole depth, and a number beside each hole.
    this.holeMarks = g.holes.map((h, i) => {
      const disc = new THREE.Mesh(new THREE.CircleGeometry(h.radius, 32), new THREE.MeshStandardMaterial({ color: 0x1c1f24 }));
      disc.rotateX(-Math.PI / 2);
      disc.position.copy(T({ x: h.x, y: p.surface - h.depth, z: h.z }));
      this.scene.add(disc);
      const ring = new THREE.Mesh(new THREE.RingGeometry(h.radius + 0.6, h.radius + 2.2, 40), new THREE.MeshBasicMaterial({ color: 0x6e7681 }));
      ring.rotateX(-Math.PI / 2);
      ring.position.copy(T({ x: h.x, y: p.surface + 0.2, z: h.z }));
      this.scene.add(ring);
      const label = this.textSprite(String(i));
      label.position.copy(T({ x: h.x + h.radius + 7, y: p.surface + 6, z: h.z + h.radius + 4 }));
      this.scene.add(label);
      return ring;
    });
    // The peg: a cylinder whose lower end is the tip (the position the model controls).
    const peg = g.peg;
    const pegGeo = new THREE.CylinderGeometry(peg.radius, peg.radius, peg.length, 24);
    pegGeo.translate(0, peg.length / 2, 0);
    this.pegMat = new THREE.MeshStandardMaterial({ color: 0xe3b341, metalness: 0.3, roughness: 0.4 });
    this.peg = new THREE.Mesh(pegGeo, this.pegMat);
    this.scene.add(this.peg);
    // A drop line from the tip to the plate's surface: depth cue for the height.
    this.dropGeo = new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(), new THREE.Vector3()]);
    this.scene.add(new THREE.Line(this.dropGeo, new THREE.LineBasicMaterial({ color: 0x58a6ff })));
    this.shadow = new THREE.Mesh(new THREE.CircleGeometry(peg.radius * 1.6, 24), new THREE.MeshBasicMaterial({ color: 0x58a6ff, transparent: true, opacity: 0.6 }));
    this.shadow.rotateX(-Math.PI / 2);
    this.scene.add(this.shadow);
    const grid = new THREE.GridHelper(400, 20, 0x2e343e, 0x1c2027);
    grid.position.y = p.surface - thick - 0.5;
    this.scene.add(grid);
  }

  textSprite(text) {
    const c = document.createElement("canvas");
    c.width = 64; c.height = 64;
    const ctx = c.getContext("2d");
    ctx.fillStyle = "#e3e6ea"; ctx.font = "bold 44px system-ui"; ctx.textAlign = "center"; ctx.textBaseline = "middle";
    ctx.fillText(text, 32, 34);
    const s = new THREE.Sprite(new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(c), depthTest: false }));
    s.scale.set(10, 10, 1);
    return s;
  }

  makePresets() {
    const g = this.geo, p = g.plate;
    const c = { x: p.centre.x, y: p.surface, z: p.centre.z };
    const span = Math.max(p.size.x, p.size.z);
    // The page's own presets, not the scene's camera_default/oblique_camera: the keyboard
    // map (D: +x to the right, W: +z away) needs the camera on the -z side of the plate.
    return {
      // In front of the plate, above it: the whole rig, little distortion.
      default: { position: { x: c.x, y: c.y + 1.3 * span, z: c.z - 1.35 * span }, target: c, fov: 40 },
      // Sec. 4.3: the slave-side webcam, low and to the side, close with a wide angle: depth
      // along the line of sight is hard to judge (the paper's perspective distortion).
      oblique: { position: { x: c.x + 0.95 * span, y: c.y + 0.28 * span, z: c.z - 0.55 * span },
                 target: { x: c.x - 0.1 * span, y: c.y, z: c.z }, fov: 72 },
    };
  }

  setCamera(name) {
    const cam = this.presets[name];
    this.camera.fov = cam.fov;
    this.camera.position.copy(T(cam.position));
    this.controls.target.copy(T(cam.target));
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.preset = name;
  }

  resize() {
    const w = this.el.clientWidth, h = this.el.clientHeight;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.renderer.domElement.style.width = "100%";
    this.renderer.domElement.style.height = "100%";
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  /** Draw one frame with the peg at `pos` ({x, y, z}); red above the force threshold. */
  render(pos, forceOver, inserted) {
    const start = performance.now();
    if (!this.budget.due(start)) return;
    if (pos) {
      this.peg.position.copy(T(pos));
      const surf = this.geo.plate.surface;
      this.dropGeo.setFromPoints([T(pos), T({ x: pos.x, y: surf + 0.3, z: pos.z })]);
      this.shadow.position.copy(T({ x: pos.x, y: surf + 0.3, z: pos.z }));
      this.shadow.visible = pos.y > surf;
      this.pegMat.color.set(forceOver ? 0xf85149 : 0xe3b341);
    }
    (this.holeMarks || []).forEach((ring, i) => ring.material.color.set(inserted?.includes(i) ? 0x3fb950 : 0x6e7681));
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
    this.budget.spent(start, performance.now());
  }

  /** Render at `ratio` device pixels per CSS pixel (lower: cheaper frames, coarser edges). */
  setPixelRatio(ratio) {
    this.pixelRatio = ratio;
    this.renderer.setPixelRatio(ratio);
    this.resize();
  }

  /** The 3-D view's frame cost (ms, smoothed) and whether it runs on a software rasteriser. */
  health() { return { cost: this.budget.cost, software: this.software, pixelRatio: this.pixelRatio }; }
}

/** True when WebGL runs on a CPU rasteriser (the renderer string names it). */
function softwareGL() {
  try {
    const gl = document.createElement("canvas").getContext("webgl2");
    const ext = gl && gl.getExtension("WEBGL_debug_renderer_info");
    const name = ext ? String(gl.getParameter(ext.UNMASKED_RENDERER_WEBGL)) : "";
    gl?.getExtension("WEBGL_lose_context")?.loseContext();
    return /swiftshader|llvmpipe|softpipe|software/i.test(name);
  } catch {
    return false;
  }
}

/**
 * Keeps the 3-D view's share of the main thread at most DUTY: a frame that took d ms is
 * followed by a pause of d * (1 - DUTY) / DUTY ms before the next one. The input, the
 * command stream and the 2-D views run on that thread and must not starve behind it.
 */
class FrameBudget {
  static DUTY = 0.3;
  constructor() { this.cost = 0; this.nextAt = 0; }
  due(now) { return now >= this.nextAt; }
  spent(start, end) {
    const d = end - start;
    this.cost = this.cost ? 0.8 * this.cost + 0.2 * d : d;
    this.nextAt = end + (this.cost * (1 - FrameBudget.DUTY)) / FrameBudget.DUTY;
  }
}
