// The SubdivNet viewer: open or drop a mesh, see it in 3D, its parts (segment), its class
// (classify) or the most similar shapes of a gallery (search). Plain ES module, no build step;
// three.js is vendored under /static/vendor/three (see its LICENSE).
//
// The mesh is drawn as the service parsed it (POST /v1/mesh: the face order every per-face
// answer uses), so face f of the drawing is label f of a segmentation. Geometry and answer are
// requested at once; the mesh is drawn grey first and coloured when the labels arrive.
// For tests: <body data-state="idle|busy|shown|done|error">, data-render-ms (file chosen ->
// coloured frame) and window.viewerState.
import * as THREE from "three";
import { OrbitControls } from "three/addons/OrbitControls.js";

const $ = (id) => document.getElementById(id);
const GREY = [0.72, 0.74, 0.78];
const state = { task: "segment", file: null, models: {}, mesh: null, labels: null, legend: {} };
window.viewerState = state;

// --- 3D view -------------------------------------------------------------------------------
const canvas = $("view");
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

function render() {
  renderer.render(scene, camera);
}

function resize() {
  const { clientWidth: w, clientHeight: h } = canvas;
  if (!w || !h) return;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  render();
}
new ResizeObserver(resize).observe(canvas);

// Packed geometry of /v1/mesh and previews: uint32 V, uint32 F, float32 [V,3], uint32 [F,3].
function unpack(buf) {
  const head = new Uint32Array(buf, 0, 2);
  const [nv, nf] = [head[0], head[1]];
  return { vertices: new Float32Array(buf, 8, nv * 3), faces: new Uint32Array(buf, 8 + 12 * nv, nf * 3) };
}

// One triangle soup (3 vertices per face), so a face can have its own colour and
// raycasting's faceIndex is the uploaded face index.
function geometryOf({ vertices, faces }) {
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

function show(geom) {
  if (state.mesh) { scene.remove(state.mesh); state.mesh.geometry.dispose(); }
  state.mesh = new THREE.Mesh(geom, material);
  scene.add(state.mesh);
  $("drop").hidden = true;
  fit();
}

function fit() {
  if (!state.mesh) return;
  const { center, radius } = state.mesh.geometry.boundingSphere;
  const d = radius / Math.sin((camera.fov * Math.PI) / 360);
  camera.near = d / 100; camera.far = d * 100;
  camera.position.copy(center).add(new THREE.Vector3(0.6, 0.5, 1).normalize().multiplyScalar(d));
  camera.updateProjectionMatrix();
  controls.target.copy(center);
  controls.update();
  render();
}
$("fit").onclick = fit;
window.addEventListener("keydown", (e) => { if (e.key === "f" || e.key === "F") fit(); });

function colour(labels, legend) {
  const col = state.mesh.geometry.getAttribute("color");
  const rgb = {};
  for (const e of legend) rgb[e.id] = new THREE.Color(e.color).toArray();
  for (let f = 0; f < labels.length; f++) {
    const c = rgb[labels[f]] || GREY;
    for (let k = 0; k < 3; k++) col.array.set(c, 9 * f + 3 * k);
  }
  col.needsUpdate = true;
  render();
}

// --- hover: the part under the pointer -----------------------------------------------------
const ray = new THREE.Raycaster();
let pending = null;
canvas.addEventListener("pointermove", (e) => {
  pending = e;
  requestAnimationFrame(hover);
});
canvas.addEventListener("pointerleave", () => { $("tip").hidden = true; });

function hover() {
  const e = pending;
  pending = null;
  const tip = $("tip");
  if (!e || !state.mesh || !state.labels) { tip.hidden = true; return; }
  const r = canvas.getBoundingClientRect();
  ray.setFromCamera(new THREE.Vector2(((e.clientX - r.left) / r.width) * 2 - 1,
    -((e.clientY - r.top) / r.height) * 2 + 1), camera);
  const hit = ray.intersectObject(state.mesh)[0];
  if (!hit) { tip.hidden = true; return; }
  const id = state.labels[hit.faceIndex];
  tip.textContent = `${state.legend[id] ?? id} (face ${hit.faceIndex})`;
  tip.style.left = `${e.clientX - r.left + 12}px`;
  tip.style.top = `${e.clientY - r.top + 12}px`;
  tip.hidden = false;
}

// --- requests ------------------------------------------------------------------------------
class Problem extends Error {}

async function call(url, options = {}) {
  let res;
  try {
    res = await fetch(url, options);
  } catch (e) {
    throw new Problem(`Could not reach the service (${e.message}).`);
  }
  if (res.ok) return res;
  let text = `${res.status} ${res.statusText}`;
  try {
    const p = await res.json();
    text = `${p.title || "Error"} (${p.status || res.status}${p.code ? `, ${p.code}` : ""})` +
      (p.detail ? `: ${p.detail}` : "");
    if (p.routing && p.routing.candidates) text += ` Scores against each part model's ` +
      `threshold: ${ratios(p.routing.candidates)}.`;
  } catch (e) { /* not problem+json: keep the status line */ }
  throw new Problem(text);
}

function upload(file) {
  const body = new FormData();
  body.append("file", file, file.name);
  return { method: "POST", body };
}

function setStatus(text, busy = false) {
  const s = $("status");
  s.textContent = text;
  s.classList.toggle("busy", busy);
}

function setError(text) {
  $("error").hidden = !text;
  $("error").textContent = text || "";
}

const esc = (s) => String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
const pct = (x) => `${(100 * x).toFixed(1)}%`;

async function run(file) {
  const t0 = performance.now();
  state.file = file;
  state.labels = null;
  document.body.dataset.state = "busy";
  delete document.body.dataset.renderMs;
  setError("");
  $("result").innerHTML = "";
  $("report-box").hidden = true;
  const task = state.task;
  const ticker = setInterval(() => setStatus(
    `${file.name}: the server is remeshing and running the model… ` +
    `${((performance.now() - t0) / 1000).toFixed(1)} s`, true), 200);
  setStatus(`${file.name}: uploading…`, true);
  try {
    const geometry = call("/v1/mesh", upload(file)).then((r) => r.arrayBuffer()).then((buf) => {
      show(geometryOf(unpack(buf)));
      if (document.body.dataset.state === "busy") document.body.dataset.state = "shown";
    });
    const answer = ask(task, file);
    const [, out] = await Promise.all([geometry, answer]);
    present(task, out);
    render();
    const ms = performance.now() - t0;
    document.body.dataset.renderMs = ms.toFixed(0);
    document.body.dataset.state = "done";
    setStatus(`${file.name}: ${task} answered by ${out.model || "the service"} in ` +
      `${(ms / 1000).toFixed(2)} s`);
  } catch (e) {
    document.body.dataset.state = "error";
    setStatus("");
    setError(e instanceof Problem ? e.message : `Unexpected error: ${e.message}`);
    if (!(e instanceof Problem)) console.error(e);
  } finally {
    clearInterval(ticker);
  }
}

async function ask(task, file) {
  const votes = Math.max(1, parseInt($("votes").value, 10) || 1);
  if (task === "search") {
    const g = $("gallery").value;
    if (!g) throw new Problem("No gallery to search: fill one with `subdivnet gallery add`.");
    const res = await call(`/v1/galleries/${encodeURIComponent(g)}/search?k=8`, upload(file));
    return { ...(await res.json()), gallery: g };
  }
  const res = await call(`/v1/${task}?votes=${votes}`, upload(file));
  return res.json();
}

// --- answers -------------------------------------------------------------------------------
function present(task, out) {
  if (task === "segment") presentSegment(out);
  else if (task === "classify") presentClassify(out);
  else presentSearch(out);
  if (out.report) presentReport(out.report);
}

// "coseg-chairs 0.42x, human-seg 3.10x": each routing candidate's out-of-distribution score
// over its threshold (at most 1x: the upload is of the kind the model knows)
const ratios = (cands) => cands.map((c) => `${c.model} ${c.ood_ratio.toFixed(2)}x`).join(", ");

function badges(out) {
  let html = "";
  // out of distribution: the answer is "I don't know", so no confident percentage beside it
  if (typeof out.confidence === "number" && out.in_distribution !== false) html += ` <span class="badge">confidence ${pct(out.confidence)}</span>`;
  if (out.in_distribution === false) html += ` <span class="badge ood" title="this upload does not look like the shapes the model was trained on">out of distribution</span>`;
  else if (out.in_distribution === true) html += ` <span class="badge ind">in distribution</span>`;
  return html;
}

function presentSegment(out) {
  const model = state.models[out.model] || {};
  // the answer's own legend (a model over part sets answers in one of them), else the model's
  const legend = out.legend || model.legend || Object.entries(out.label_names).map(([id, name], i) => ({
    id: Number(id), name, color: `hsl(${(i * 222.5) % 360} 65% 50%)` }));
  state.labels = Int32Array.from(out.labels);
  state.legend = Object.fromEntries(legend.map((e) => [e.id, e.name]));
  colour(state.labels, legend);
  const counts = {};
  for (const l of state.labels) counts[l] = (counts[l] || 0) + 1;
  const rows = legend.map((e) => `<tr data-part="${e.id}"><td><span class="swatch" ` +
    `style="background:${e.color}"></span></td><td>${esc(e.name)}</td>` +
    `<td class="num">${pct((counts[e.id] || 0) / state.labels.length)}</td></tr>`).join("");
  const routed = out.routing ? `<p class="meta" id="routing">Part model chosen for this ` +
    `upload: <b>${esc(out.model)}</b>, the one that takes it as its own kind of shape ` +
    `(out-of-distribution score against each model's threshold: ` +
    `${esc(ratios(out.routing.candidates))}).</p>` : "";
  const ood = out.in_distribution === false ? `<p class="meta ood-note">This upload does not ` +
    `look like the shapes ${esc(out.model)} was trained on: read these parts as a guess.</p>` : "";
  $("result").innerHTML = `<h2>Parts${badges(out)}</h2>${routed}${ood}<table id="legend"><tr><th></th>` +
    `<th>part</th><th class="num">faces</th></tr>${rows}</table>` +
    `<p class="meta">${state.labels.length} faces, model ${esc(out.model)}. Hover the mesh to see a face's part.</p>`;
}

function presentClassify(out) {
  const rows = out.scores.map((s) => `<tr><td>${esc(s.label)}</td><td class="num">${pct(s.score)}</td>` +
    `<td style="width:40%"><div class="bar" style="width:${(100 * s.score).toFixed(1)}%"></div></td></tr>`).join("");
  const what = typeof out.confidence === "number" ? "calibrated" : "mean probability over the votes";
  $("result").innerHTML = `<h2 id="label">${esc(out.label)}${badges(out)}</h2>` +
    `<table id="scores">${rows}</table><p class="meta">scores: ${what}; model ${esc(out.model)}</p>`;
}

function presentSearch(out) {
  const items = out.hits.map((h, i) => `<li class="hit" data-id="${esc(h.id)}">` +
    `<div class="noprev" id="prev-${i}">no preview</div><div><b>${esc(h.id)}</b>` +
    ` <span class="num">${h.score.toFixed(3)}</span>` +
    (typeof h.match_probability === "number" ? ` <span class="badge match" title="calibrated ` +
      `probability that this shape is of the upload's class">match ${pct(h.match_probability)}</span>` : "") +
    `<div class="meta">` +
    `${esc(Object.entries(h.metadata || {}).map(([k, v]) => `${k}: ${v}`).join(", "))}</div></div></li>`).join("");
  $("result").innerHTML = `<h2>Similar in ${esc(out.gallery)}${badges({ in_distribution: out.query_in_distribution })}</h2>` +
    (out.hits.length ? `<ol class="hits" id="hits">${items}</ol>` : "<p>The gallery is empty.</p>");
  out.hits.forEach((h, i) => preview(out.gallery, h.id, $(`prev-${i}`)));
}

function presentReport(rep) {
  const parts = (rep.parts && rep.parts[0]) || [];
  const rows = parts.map((p) => `<tr><td>${p.faces_in}</td><td class="num">${pct(p.area_fraction)}</td>` +
    `<td>${esc(p.strategy)}</td><td>${p.kept ? "kept" : `dropped: ${esc(p.reason || "")}`}</td></tr>`).join("");
  const kept = (rep.area_kept || []).map(pct).join(", ");
  $("report").innerHTML = `<p>${rep.input_faces} faces in; base ${esc((rep.base_faces || []).join(", "))}` +
    ` faces; area kept ${kept}${rep.reconstructed ? "; reconstructed watertight" : ""}</p>` +
    (rows ? `<table><tr><th>faces</th><th class="num">area</th><th>how</th><th></th></tr>${rows}</table>` : "") +
    `<ul>${(rep.steps || []).map((s) => `<li>${esc(s)}</li>`).join("")}</ul>`;
  $("report-box").hidden = false;
}

// Hit thumbnails: one small offscreen renderer draws each preview into an <img>.
let thumbs = null;
async function preview(gallery, id, slot) {
  try {
    const res = await call(`/v1/galleries/${encodeURIComponent(gallery)}/shapes/${encodeURIComponent(id)}/preview`);
    const geom = geometryOf(unpack(await res.arrayBuffer()));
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
    const img = new Image(96, 96);
    img.alt = `preview of ${id}`;
    img.src = thumbs.domElement.toDataURL();
    slot.replaceWith(img);
    geom.dispose();
  } catch (e) {
    slot.textContent = "no preview";
  }
}

// --- page wiring ---------------------------------------------------------------------------
function pick(task) {
  state.task = task;
  for (const b of document.querySelectorAll("#tasks button")) {
    b.setAttribute("aria-selected", String(b.dataset.task === task));
  }
  $("gallery-pick").hidden = task !== "search";
  if (state.file) run(state.file);
}
for (const b of document.querySelectorAll("#tasks button")) b.onclick = () => pick(b.dataset.task);

$("file").addEventListener("change", (e) => { if (e.target.files[0]) run(e.target.files[0]); });
const stage = $("stage");
stage.addEventListener("dragover", (e) => { e.preventDefault(); stage.classList.add("dragging"); });
stage.addEventListener("dragleave", () => stage.classList.remove("dragging"));
stage.addEventListener("drop", (e) => {
  e.preventDefault();
  stage.classList.remove("dragging");
  if (e.dataTransfer.files[0]) run(e.dataTransfer.files[0]);
});

async function start() {
  document.body.dataset.state = "idle";
  try {
    const models = await (await call("/v1/models")).json();
    for (const m of models.models) state.models[m.name] = m;
    const gs = await (await call("/v1/galleries")).json();
    $("gallery").innerHTML = gs.galleries.map((g) =>
      `<option value="${esc(g.name)}">${esc(g.name)} (${g.count})</option>`).join("");
    if (!models.models.length) setError("The service has no models loaded (see /readyz).");
  } catch (e) {
    setError(e.message);
  }
  resize();
}
start();
