// Interactive point-cloud view (three.js, vendored under static/vendor).
//
// Renders on demand (on camera change or new data) instead of in a loop:
// operators leave job pages open for hours, and software WebGL on a server
// without a GPU would otherwise burn a core per tab.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const BACKGROUND = 0x0f172a;
const LABEL_ON = new THREE.Color(0xf97316);
const LABEL_OFF = new THREE.Color(0x94a3b8);
const PLAIN = new THREE.Color(0xcbd5e1);
// viridis, five stops: enough for a smooth ramp
const RAMP = [0x440154, 0x3b528b, 0x21918c, 0x5ec962, 0xfde725].map((c) => new THREE.Color(c));

export const COLOR_MODES = {
  label: "label",
  displacement: "displacement",
  plain: "plain",
};

export function webglAvailable() {
  try {
    const c = document.createElement("canvas");
    return !!(c.getContext("webgl2") || c.getContext("webgl"));
  } catch {
    return false;
  }
}

function rampColor(t, out) {
  const x = Math.min(1, Math.max(0, t)) * (RAMP.length - 1);
  const i = Math.min(RAMP.length - 2, Math.floor(x));
  return out.copy(RAMP[i]).lerp(RAMP[i + 1], x - i);
}

/** 95th percentile: one far outlier should not wash out the ramp. */
export function robustMax(values) {
  if (!values || !values.length) return 0;
  const step = Math.max(1, Math.floor(values.length / 20000));
  const sample = [];
  for (let i = 0; i < values.length; i += step) sample.push(values[i]);
  sample.sort((a, b) => a - b);
  return sample[Math.floor(0.95 * (sample.length - 1))] || sample[sample.length - 1] || 0;
}

/** Centre and radius of a cloud, so input and result share one frame. */
export function frameOf(positions) {
  const box = new THREE.Box3();
  const v = new THREE.Vector3();
  for (let i = 0; i < positions.length; i += 3) box.expandByPoint(v.set(positions[i], positions[i + 1], positions[i + 2]));
  const center = box.getCenter(new THREE.Vector3());
  const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-9);
  return { center, radius };
}

export class CloudViewer {
  constructor(container) {
    this.container = container;
    this.canvas = document.createElement("canvas");
    this.canvas.className = "viewer-canvas";
    container.append(this.canvas);
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.001, 1000);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.addEventListener("change", () => {
      this.render();
      if (!this._syncing) for (const peer of this.peers) peer._follow(this);
    });
    this.peers = [];
    this.points = null;
    this.data = null;
    this.colorMode = COLOR_MODES.label;
    this.dispScale = 0;
    this._resize = new ResizeObserver(() => this.resize());
    this._resize.observe(container);
    this.resize();
  }

  /** Rotating one view rotates the other: input and result stay comparable. */
  linkWith(other) {
    this.peers.push(other);
    other.peers.push(this);
  }

  _follow(src) {
    this._syncing = true;
    this.camera.position.copy(src.camera.position);
    this.camera.quaternion.copy(src.camera.quaternion);
    this.controls.target.copy(src.controls.target);
    this.camera.updateMatrixWorld();
    this.render();
    this._syncing = false;
  }

  /**
   * data: {positions: Float32Array (3n), labels: Uint8Array|null,
   *        displacement: Float32Array|null}; frame: {center, radius}
   */
  setCloud(data, frame, dispScale) {
    this.data = data;
    this.dispScale = dispScale || robustMax(data.displacement);
    if (this.points) {
      this.scene.remove(this.points);
      this.points.geometry.dispose();
      this.points.material.dispose();
    }
    const n = data.positions.length / 3;
    const geom = new THREE.BufferGeometry();
    const pos = new Float32Array(data.positions.length);
    for (let i = 0; i < pos.length; i += 3) {
      pos[i] = (data.positions[i] - frame.center.x) / frame.radius;
      pos[i + 1] = (data.positions[i + 1] - frame.center.y) / frame.radius;
      pos[i + 2] = (data.positions[i + 2] - frame.center.z) / frame.radius;
    }
    geom.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    geom.setAttribute("color", new THREE.BufferAttribute(new Float32Array(pos.length), 3));
    const px = Math.min(5, Math.max(1.5, 160 / Math.sqrt(Math.max(n, 1))));
    const mat = new THREE.PointsMaterial({ size: px, sizeAttenuation: false, vertexColors: true });
    this.points = new THREE.Points(geom, mat);
    this.scene.add(this.points);
    this._paint();
    if (!this._framed) this.resetCamera();
    this.render();
  }

  /** A surface over the result (triangle corners, 9 floats a triangle), drawn with the points. */
  setMesh(corners, frame) {
    this._dropMesh();
    const pos = new Float32Array(corners.length);
    for (let i = 0; i < pos.length; i += 3) {
      pos[i] = (corners[i] - frame.center.x) / frame.radius;
      pos[i + 1] = (corners[i + 1] - frame.center.y) / frame.radius;
      pos[i + 2] = (corners[i + 2] - frame.center.z) / frame.radius;
    }
    const geom = new THREE.BufferGeometry();
    geom.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    geom.computeVertexNormals();
    // Normal colours need no lights, and show every facet's orientation.
    this.mesh = new THREE.Mesh(geom, new THREE.MeshNormalMaterial({ side: THREE.DoubleSide, flatShading: true }));
    this.scene.add(this.mesh);
    this.render();
  }

  /** Surface, points, or both (the surface then translucent: it lies just outside its points). */
  showMesh(mesh, points) {
    if (this.mesh) {
      const m = this.mesh.material;
      this.mesh.visible = mesh;
      m.transparent = mesh && points;
      m.opacity = m.transparent ? 0.45 : 1;
      m.depthWrite = !m.transparent;
      m.needsUpdate = true;
    }
    if (this.points) this.points.visible = points;
    this.render();
  }

  _dropMesh() {
    if (!this.mesh) return;
    this.scene.remove(this.mesh);
    this.mesh.geometry.dispose();
    this.mesh.material.dispose();
    this.mesh = null;
  }

  resetCamera() {
    this._framed = true;
    this.camera.position.set(0.9, 0.7, 2.6);
    this.controls.target.set(0, 0, 0);
    this.controls.update();
  }

  setColorMode(mode) {
    this.colorMode = mode;
    this._paint();
    this.render();
  }

  _paint() {
    if (!this.points || !this.data) return;
    const attr = this.points.geometry.getAttribute("color");
    const out = attr.array;
    const { labels, displacement } = this.data;
    const c = new THREE.Color();
    const n = out.length / 3;
    for (let i = 0; i < n; i++) {
      if (this.colorMode === COLOR_MODES.label && labels) c.copy(labels[i] ? LABEL_ON : LABEL_OFF);
      else if (this.colorMode === COLOR_MODES.displacement && displacement && this.dispScale > 0) rampColor(displacement[i] / this.dispScale, c);
      else c.copy(PLAIN);
      out[3 * i] = c.r;
      out[3 * i + 1] = c.g;
      out[3 * i + 2] = c.b;
    }
    attr.needsUpdate = true;
  }

  resize() {
    const w = this.container.clientWidth || 300;
    const h = this.container.clientHeight || 300;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  dispose() {
    this._resize.disconnect();
    this.controls.dispose();
    if (this.points) {
      this.points.geometry.dispose();
      this.points.material.dispose();
    }
    this._dropMesh();
    this.renderer.dispose();
  }
}


/** Parse the preview endpoint's binary body (see service/routes/preview.py). */
export async function readPreview(resp) {
  const n = Number(resp.headers.get("X-Point-Count"));
  const total = Number(resp.headers.get("X-Total-Points") || n);
  const hasLabels = resp.headers.get("X-Has-Labels") === "1";
  const hasDisp = resp.headers.get("X-Has-Displacement") === "1";
  const buf = await resp.arrayBuffer();
  if (!Number.isFinite(n) || buf.byteLength < n * 17) throw new Error("The preview from the server is incomplete");
  const positions = new Float32Array(buf, 0, 3 * n);
  const displacement = hasDisp ? new Float32Array(buf, 12 * n, n) : null;
  const labels = hasLabels ? new Uint8Array(buf, 16 * n, n) : null;
  return { positions, displacement, labels, count: n, total };
}

/** Triangle corners (9 floats a triangle) of a binary STL (the mesh endpoint's format=stl). */
export async function readStl(resp) {
  const buf = await resp.arrayBuffer();
  const view = new DataView(buf);
  const n = buf.byteLength >= 84 ? view.getUint32(80, true) : -1;
  if (n < 0 || buf.byteLength < 84 + 50 * n) throw new Error("The mesh from the server is incomplete");
  const corners = new Float32Array(9 * n);
  for (let t = 0; t < n; t++) {
    const at = 84 + 50 * t + 12; // past the facet's normal
    for (let j = 0; j < 9; j++) corners[9 * t + j] = view.getFloat32(at + 4 * j, true);
  }
  return { corners, triangles: n };
}
