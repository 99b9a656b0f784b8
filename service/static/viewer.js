// The SubdivNet viewer: open or drop a mesh, see it in 3D, its parts (segment), its class
// (classify) or the most similar shapes of a gallery (search). Plain ES modules, no build step;
// the 3D view is view.js, three.js is vendored under /static/vendor/three (see its LICENSE).
//
// The mesh is drawn as the service parsed it (POST /v1/mesh: the face order every per-face
// answer uses), so face f of the drawing is label f of a segmentation. Geometry and answer are
// requested at once; the mesh is drawn grey first and coloured when the labels arrive. A change
// of model, votes, gallery or k asks again about the mesh on screen; an error clears the view.
// For tests: <body data-state="idle|busy|shown|done|error">, data-render-ms (file chosen ->
// coloured frame), <canvas data-faces> (view.js) and window.viewerState.
import { canvas, clear, colour, geometryOf, render, resize, show, thumbnail, unpack, view, faceAt } from "./view.js";

const $ = (id) => document.getElementById(id);
const state = {
  task: "segment", file: null, drawn: null, models: {}, defaults: {}, labels: null, legend: {},
  choice: { segment: "", classify: "" }, // the model picked per task ("": the default)
  get mesh() { return view.mesh; },
};
window.viewerState = state;

// --- hover: the part under the pointer -----------------------------------------------------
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
  const f = e && state.labels ? faceAt(e.clientX, e.clientY) : null;
  if (f === null) { tip.hidden = true; return; }
  const r = canvas.getBoundingClientRect();
  const id = state.labels[f];
  tip.textContent = `${state.legend[id] ?? id} (face ${f})`;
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

// A whole number >= 1 from a number input; over the server's limit is the server's 422 to say.
function count(id, what) {
  const n = Number($(id).value);
  if (!Number.isInteger(n) || n < 1) throw new Problem(`${what} must be a whole number from 1 up, got "${$(id).value}".`);
  return n;
}

// Each run asks about one file; a newer run (another file, task or setting) makes an older
// one's answer stale: it is dropped, never drawn.
let runs = 0;

async function run(file) {
  const me = ++runs;
  const current = () => me === runs;
  const t0 = performance.now();
  const drawn = state.drawn === file && view.mesh; // the same mesh on screen: only ask again
  state.file = file;
  state.labels = null;
  document.body.dataset.state = drawn ? "shown" : "busy";
  delete document.body.dataset.renderMs;
  setError("");
  $("result").innerHTML = "";
  $("report-box").hidden = true;
  if (drawn) colour(null); // grey until the new answer
  const task = state.task;
  const ticker = setInterval(() => (current() ? setStatus(
    `${file.name}: the server is remeshing and running the model… ` +
    `${((performance.now() - t0) / 1000).toFixed(1)} s`, true) : clearInterval(ticker)), 200);
  setStatus(`${file.name}: uploading…`, true);
  let failed = false;
  try {
    const geometry = drawn ? null : call("/v1/mesh", upload(file)).then((r) => r.arrayBuffer()).then((buf) => {
      if (failed || !current()) return;
      show(geometryOf(unpack(buf)));
      state.drawn = file;
      if (document.body.dataset.state === "busy") document.body.dataset.state = "shown";
    });
    const answer = ask(task, file);
    const [, out] = await Promise.all([geometry, answer]);
    if (!current()) return;
    present(task, out);
    render();
    const ms = performance.now() - t0;
    document.body.dataset.renderMs = ms.toFixed(0);
    document.body.dataset.state = "done";
    setStatus(`${file.name}: ${task} answered by ${out.model || "the service"} in ` +
      `${(ms / 1000).toFixed(2)} s`);
  } catch (e) {
    failed = true;
    if (!current()) return;
    // the message alone: no mesh, answer, legend or hits of an earlier upload beside it
    clear();
    state.drawn = null;
    state.labels = null;
    $("result").innerHTML = "";
    $("report-box").hidden = true;
    document.body.dataset.state = "error";
    setStatus("");
    setError(e instanceof Problem ? e.message : `Unexpected error: ${e.message}`);
    if (!(e instanceof Problem)) console.error(e);
  } finally {
    clearInterval(ticker);
  }
}

async function ask(task, file) {
  if (task === "search") {
    const g = $("gallery").value;
    if (!g) throw new Problem("No gallery to search: fill one with `subdivnet gallery add`.");
    const k = count("k", "k (the number of similar shapes)");
    const res = await call(`/v1/galleries/${encodeURIComponent(g)}/search?k=${k}`, upload(file));
    return { ...(await res.json()), gallery: g };
  }
  // votes left empty: the answering model's own default (GET /v1/models `votes`)
  const q = new URLSearchParams($("votes").value.trim() ? { votes: count("votes", "votes") } : {});
  if (state.choice[task]) q.set("model", state.choice[task]);
  const res = await call(`/v1/${task}?${q}`, upload(file));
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
// over its threshold (at most 1x: the upload is of the kind the model knows); none for an upload
// that is no surface (a triangle soup: no model is scored)
const ratios = (cands) => cands.map((c) => typeof c.ood_ratio === "number"
  ? `${c.model} ${c.ood_ratio.toFixed(2)}x` : `${c.model} not scored`).join(", ");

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
  // out of distribution: say so first; the nearest class and its scores are a guess, not an answer
  const ood = out.in_distribution === false;
  const head = ood ? `<h2 id="label">Not a kind of shape this model knows${badges(out)}</h2>` +
    `<p class="meta ood-note">This upload does not look like the shapes ${esc(out.model)} was ` +
    `trained on. The nearest class is ${esc(out.label)}; read the scores below as a guess.</p>`
    : `<h2 id="label">${esc(out.label)}${badges(out)}</h2>`;
  $("result").innerHTML = head + `<table id="scores"${ood ? ' class="guess"' : ""}>${rows}</table>` +
    `<p class="meta">scores: ${what}; model ${esc(out.model)}</p>`;
}

// A card per hit: preview, id (at most three lines; the whole id as its tooltip), score, match
// probability, metadata (wrapped): all inside the side panel at any window width.
function presentSearch(out) {
  const items = out.hits.map((h, i) => {
    const meta = Object.entries(h.metadata || {}).map(([k, v]) => `${k}: ${v}`).join(", ");
    return `<li class="hit" data-id="${esc(h.id)}"><div class="noprev" id="prev-${i}">no preview</div>` +
      `<div class="info"><b class="hit-id" title="${esc(h.id)}">${esc(h.id)}</b><div class="scores">` +
      `<span class="num score" title="cosine similarity">${h.score.toFixed(3)}</span>` +
      (typeof h.match_probability === "number" ? ` <span class="badge match" title="calibrated ` +
        `probability that this shape is of the upload's class">match ${pct(h.match_probability)}</span>` : "") +
      `</div><div class="meta" title="${esc(meta)}">${esc(meta)}</div></div></li>`;
  }).join("");
  $("result").innerHTML = `<h2>Similar in ${esc(out.gallery)}${badges({ in_distribution: out.query_in_distribution })}</h2>` +
    (out.hits.length ? `<ol class="hits" id="hits">${items}</ol>` : "<p>No shapes found: the gallery is empty.</p>") +
    `<p class="meta">${out.hits.length} most similar, model ${esc(out.model)}</p>`;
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

async function preview(gallery, id, slot) {
  try {
    const res = await call(`/v1/galleries/${encodeURIComponent(gallery)}/shapes/${encodeURIComponent(id)}/preview`);
    const img = new Image(96, 96);
    img.alt = `preview of ${id}`;
    img.src = thumbnail(await res.arrayBuffer());
    slot.replaceWith(img);
  } catch (e) {
    slot.textContent = "no preview";
  }
}

// --- page wiring ---------------------------------------------------------------------------
// The model picker of a task: its served models; "" (sent as no ?model=) is the default,
// "automatic (routed)" where the upload picks the model (segment).
function fillModels(task) {
  const pick = $("model-pick");
  pick.hidden = task === "search"; // a gallery is searched with its own model
  if (pick.hidden) return;
  const names = Object.values(state.models).filter((m) => m.task === task).map((m) => m.name);
  const dflt = state.defaults[task];
  const first = dflt === "route" ? "automatic (routed)" : dflt ? `${dflt} (default)` : "default";
  $("model").innerHTML = `<option value="">${esc(first)}</option>` + names.filter((n) => n !== dflt)
    .map((n) => `<option value="${esc(n)}">${esc(n)}</option>`).join("");
  $("model").value = names.includes(state.choice[task]) ? state.choice[task] : "";
}

function pick(task) {
  state.task = task;
  for (const b of document.querySelectorAll("#tasks button")) {
    b.setAttribute("aria-selected", String(b.dataset.task === task));
  }
  for (const id of ["gallery-pick", "k-pick"]) $(id).hidden = task !== "search";
  $("votes-pick").hidden = task === "search";
  fillModels(task);
  if (state.file) run(state.file);
}
for (const b of document.querySelectorAll("#tasks button")) b.onclick = () => pick(b.dataset.task);

// a new setting asks again about the mesh on screen
const askAgain = () => { if (state.file) run(state.file); };
$("model").addEventListener("change", (e) => { state.choice[state.task] = e.target.value; askAgain(); });
for (const id of ["gallery", "votes", "k"]) $(id).addEventListener("change", askAgain);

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
  try {
    const models = await (await call("/v1/models")).json();
    for (const m of models.models) state.models[m.name] = m;
    state.defaults = models.defaults || {};
    fillModels(state.task);
    const gs = await (await call("/v1/galleries")).json();
    $("gallery").innerHTML = gs.galleries.map((g) => `<option value="${esc(g.name)}" ` +
      `title="searched with ${esc(g.model)}">${esc(g.name)} (${g.count})</option>`).join("");
    if (!models.models.length) setError("The service has no models loaded (see /readyz).");
  } catch (e) {
    setError(e.message);
  }
  resize();
  if (!state.file) document.body.dataset.state = "idle";
}
start();
