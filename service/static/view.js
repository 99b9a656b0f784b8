// The 3D view of the SubdivNet viewer (viewer.js): one mesh drawn as the service parsed it, a
// colour per face, orbit controls, the face under the pointer, and the hit thumbnails.
// For tests: <canvas data-faces> is the number of faces drawn now ("0": nothing drawn).
import * as THREE from "three";
import { OrbitControls } from "three/addons/OrbitControls.js";

const GREY = [0.72, 0.74, 0.78];
export const view = { mesh: null }; // the drawn THREE.Mesh, or null

export const canvas = document.getElementById("view");
canvas.dataset.faces = "0";
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xf3f4f6);
const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.4);
sun.position.set(1, 2, 3);
camera.add(sun);
scene.add(camera);
const controls = new OrbitControls(camera, canvas);
controls.addEventListener("change", render);

export function render() {
  renderer.render(scene, camera);
}

export function resize() {
  const { clientWidth: w, clientHeight: h } = canvas;
  if (!w || !h) return;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  render();
}
new ResizeObserver(resize).observe(canvas);

// Packed geometry of /v1/mesh and previews: uint32 V, uint32 F, float32 [V,3], uint32 [F,3].
export function unpack(buf) {
  const head = new Uint32Array(buf, 0, 2);
  const [nv, nf] = [head[0], head[1]];
  return { vertices: new Float32Array(buf, 8, nv * 3), faces: new Uint32Array(buf, 8 + 12 * nv, nf * 3) };
}

// One triangle soup (3 vertices per face), so a face can have its own colour and
// raycasting's faceIndex is the uploaded face index.
export function geometryOf({ vertices, faces }) {
  const pos = new Float32Array(faces.length * 3);
  for (let i = 0; i < faces.length; i++) {
    const v = faces[i] * 3;
    pos[3 * i] = vertices[v]; pos[3 * i + 1] = vertices[v + 1]; pos[3 * i + 2] = vertices[v + 2];
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.BufferAttribute(pos, 3));
  const col = new Float32Array(pos.length);
  for (let i = 0; i < col.length; i += 3) col.set(GREY, i);
  g.setAttribute("color", new THREE.BufferAttribute(col, 3));
  g.computeVertexNormals();
  g.computeBoundingSphere();
  return g;
}

const material = new THREE.MeshStandardMaterial({
  vertexColors: true, flatShading: true, roughness: 0.8, metalness: 0, side: THREE.DoubleSide,
});

function drop() {
  if (!view.mesh) return;
  scene.remove(view.mesh);
  view.mesh.geometry.dispose();
  view.mesh = null;
}

export function show(geom) {
  drop();
  view.mesh = new THREE.Mesh(geom, material);
  scene.add(view.mesh);
  canvas.dataset.faces = String(geom.getAttribute("position").count / 3);
  document.getElementById("drop").hidden = true;
  fit();
}

/** Nothing drawn: the empty view and the "drop a mesh" hint. */
export function clear() {
  drop();
  canvas.dataset.faces = "0";
  document.getElementById("drop").hidden = false;
  render();
}

export function fit() {
  if (!view.mesh) return;
  const { center, radius } = view.mesh.geometry.boundingSphere;
  const d = radius / Math.sin((camera.fov * Math.PI) / 360);
  camera.near = d / 100; camera.far = d * 100;
  camera.position.copy(center).add(new THREE.Vector3(0.6, 0.5, 1).normalize().multiplyScalar(d));
  camera.updateProjectionMatrix();
  controls.target.copy(center);
  controls.update();
  render();
}

/** Face f in the colour of legend entry labels[f] (grey where none; every face without labels). */
export function colour(labels, legend = []) {
  if (!view.mesh) return;
  const col = view.mesh.geometry.getAttribute("color");
  const rgb = {};
  for (const e of legend) rgb[e.id] = new THREE.Color(e.color).toArray();
  for (let f = 0; f < col.count / 3; f++) {
    const c = (labels && rgb[labels[f]]) || GREY;
    for (let k = 0; k < 3; k++) col.array.set(c, 9 * f + 3 * k);
  }
  col.needsUpdate = true;
  render();
}

// --- the face under the pointer ------------------------------------------------------------
const ray = new THREE.Raycaster();

/** The index of the drawn face under the client point (x, y), or null. */
export function faceAt(x, y) {
  if (!view.mesh) return null;
  const r = canvas.getBoundingClientRect();
  ray.setFromCamera(new THREE.Vector2(((x - r.left) / r.width) * 2 - 1,
    -((y - r.top) / r.height) * 2 + 1), camera);
  const hit = ray.intersectObject(view.mesh)[0];
  return hit ? hit.faceIndex : null;
}

// --- hit thumbnails: one small offscreen renderer draws each preview -------------------------
let thumbs = null;

/** A 96x96 PNG data URL of a packed preview geometry. */
export function thumbnail(buf) {
  const geom = geometryOf(unpack(buf));
  if (!thumbs) {
    thumbs = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    thumbs.setSize(96, 96);
  }
  const s = new THREE.Scene();
  s.background = new THREE.Color(0xf9fafb);
  s.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.0));
  const cam = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
  const { center, radius } = geom.boundingSphere;
  cam.position.copy(center).add(new THREE.Vector3(0.6, 0.5, 1).normalize().multiplyScalar(radius * 3));
  cam.lookAt(center);
  const l = new THREE.DirectionalLight(0xffffff, 1.2);
  l.position.copy(cam.position);
  s.add(l, new THREE.Mesh(geom, material));
  thumbs.render(s, cam);
  const url = thumbs.domElement.toDataURL();
  geom.dispose();
  return url;
}

window.addEventListener("keydown", (e) => {
  if ((e.key === "f" || e.key === "F") && !/^(INPUT|SELECT|TEXTAREA)$/.test(e.target.tagName)) fit();
});
document.getElementById("fit").onclick = fit;
