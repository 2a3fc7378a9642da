// adagrid viewer: uploads a scene, orbits a camera around it and shows the
// service's renders, tile by tile, with their statistics and the boxes of the
// accel drawn over them.  It uses the public API only:
//   POST /v1/scenes, GET /v1/scenes/{id}, POST /v1/scenes/{id}/renders,
//   GET /v1/renders/{id}, GET /v1/renders/{id}/image.png[?partial=1],
//   DELETE /v1/renders/{id}, GET /v1/renders/{id}/accel.
"use strict";

const $ = (id) => document.getElementById(id);
const PREVIEW_DIVISOR = 4;   // previews while dragging: a quarter of the width and height
const TILE = 64;             // tile edge of every render the page asks for
const POLL_MS = 120;         // status polling while a render runs
const WHEEL_SETTLE_MS = 250; // the full render after the wheel stops this long
const KEY_STORE = "adagrid.apiKey";

// -- the API ------------------------------------------------------------------------------
class ApiError extends Error {
  constructor(status, body) {
    super(errorText(body, status));
    this.status = status;
    this.body = body;
  }
}

/** The service's error as a person reads it; a scene file's error names its line. */
function errorText(body, status) {
  if (!body || typeof body !== "object") return `HTTP ${status}`;
  const d = body.detail;
  if (d && typeof d === "object" && !Array.isArray(d)) {
    let text = d.message || JSON.stringify(d);
    if (d.line != null && !text.includes(`line ${d.line}`)) text += ` (line ${d.line})`;
    if (d.setting) text += ` [${d.setting}]`;
    return text;
  }
  if (Array.isArray(d)) return d.map((p) => `${p.field}: ${p.problem}`).join("\n");
  return `${d ?? body.error ?? "HTTP " + status}`;
}

function apiKey() { return sessionStorage.getItem(KEY_STORE) || ""; }

async function api(method, path, body) {
  const headers = {};
  if (apiKey()) headers["X-API-Key"] = apiKey();
  let payload;
  if (body instanceof FormData) payload = body;
  else if (body !== undefined) { payload = JSON.stringify(body); headers["Content-Type"] = "application/json"; }
  const resp = await fetch(path, { method, headers, body: payload });
  if (resp.status === 401) askForKey(await safeJson(resp));
  if (!resp.ok) throw new ApiError(resp.status, await safeJson(resp));
  const type = resp.headers.get("Content-Type") || "";
  return type.startsWith("image/") ? resp.blob() : type.includes("json") ? resp.json() : null;
}

async function safeJson(resp) {
  try { return await resp.clone().json(); } catch { return null; }
}

// -- tenants: the API key, and this key's scene list ----------------------------------------
function askForKey(body) {
  $("keyform").hidden = false;
  $("apikey").focus();
  showError(body ? errorText(body, 401) : "this service needs an API key");
}

/** A name for this key's storage that is not the key itself (SHA-256 where the
 * browser offers it, on http://localhost or https; else a 53-bit string hash). */
async function tenantTag() {
  const key = apiKey();
  if (!key) return "-";
  if (window.crypto && crypto.subtle) {
    const digest = await crypto.subtle.digest("SHA-256", new TextEncoder().encode(key));
    return Array.from(new Uint8Array(digest).slice(0, 12), (b) => b.toString(16).padStart(2, "0")).join("");
  }
  let h1 = 0xdeadbeef, h2 = 0x41c6ce57;
  for (let i = 0; i < key.length; i++) {
    const c = key.charCodeAt(i);
    h1 = Math.imul(h1 ^ c, 2654435761); h2 = Math.imul(h2 ^ c, 1597334677);
  }
  h1 = Math.imul(h1 ^ (h1 >>> 16), 2246822507) ^ Math.imul(h2 ^ (h2 >>> 13), 3266489909);
  h2 = Math.imul(h2 ^ (h2 >>> 16), 2246822507) ^ Math.imul(h1 ^ (h1 >>> 13), 3266489909);
  return "h" + (4294967296 * (2097151 & h2) + (h1 >>> 0)).toString(16);
}

const tenant = {
  tag: "-",
  storeName() { return `adagrid.scenes.${this.tag}`; },
  scenes() {
    try { return JSON.parse(localStorage.getItem(this.storeName())) || []; } catch { return []; }
  },
  remember(meta) {
    const list = this.scenes().filter((s) => s.scene_id !== meta.scene_id);
    list.unshift({ scene_id: meta.scene_id, filename: meta.filename, n_prims: meta.n_prims });
    localStorage.setItem(this.storeName(), JSON.stringify(list.slice(0, 50)));
  },
  forget(sceneId) {
    localStorage.setItem(this.storeName(), JSON.stringify(this.scenes().filter((s) => s.scene_id !== sceneId)));
  },
};

/** Start over as the tenant of the current key: nothing of the previous one stays on the page. */
async function switchTenant() {
  stopRender();
  view.scene = null; view.camera = null; view.shown = null;
  accels.clear();
  clearCanvas($("image")); clearCanvas($("overlay-canvas"));
  $("image").dataset.renderId = ""; $("image").dataset.status = "";
  $("stats").innerHTML = ""; $("sstats").innerHTML = ""; $("legend").innerHTML = "";
  showError("");
  tenant.tag = await tenantTag();
  $("tenant").textContent = apiKey() ? `key …${apiKey().slice(-4)}` : "";
  $("keychange").hidden = !apiKey();
  fillSceneList();
  // Does this service want a key, and is ours one of its keys?  Any tenant route
  // answers 401 if not; a made-up scene id is 404 otherwise.
  try { await api("GET", "/v1/scenes/probe-key"); } catch (err) {
    if (err.status === 401) return;
  }
  $("keyform").hidden = true;
  setStatus("Drop a scene to start. Left drag orbits, right drag (or shift-drag) pans, the wheel zooms.");
}

function fillSceneList(selected) {
  const sel = $("scenes");
  sel.innerHTML = "";
  const list = tenant.scenes();
  sel.append(new Option(list.length ? "(choose an uploaded scene)" : "(none yet)", ""));
  for (const s of list) sel.append(new Option(`${s.filename} · ${s.n_prims.toLocaleString()} prims · ${s.scene_id.slice(0, 8)}`, s.scene_id));
  sel.value = selected || "";
}

// -- the camera (core/render/camera.py, center sampling) ------------------------------------
const v3 = {
  add: (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]],
  sub: (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]],
  mul: (a, s) => [a[0] * s, a[1] * s, a[2] * s],
  dot: (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2],
  cross: (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]],
  len: (a) => Math.hypot(a[0], a[1], a[2]),
  unit: (a) => v3.mul(a, 1 / v3.len(a)),
  /** ``a`` turned by ``angle`` radians about the unit axis ``k`` (Rodrigues). */
  rotate: (a, k, angle) => {
    const c = Math.cos(angle), s = Math.sin(angle);
    return v3.add(v3.add(v3.mul(a, c), v3.mul(v3.cross(k, a), s)), v3.mul(k, v3.dot(k, a) * (1 - c)));
  },
};

/** camera_frame: forward, up made perpendicular to it (Gram-Schmidt), right =
 * forward x up, and the lattice step: the full field of view ``angle`` spans the
 * first to the last pixel centre of the narrower side. */
function cameraFrame(cam) {
  const fwd = v3.unit(v3.sub(cam.at, cam.eye));
  const up = v3.unit(v3.sub(cam.up, v3.mul(fwd, v3.dot(cam.up, fwd))));
  const right = v3.unit(v3.cross(fwd, up));
  const n = Math.min(cam.width, cam.height);
  const half = Math.tan((cam.angle * Math.PI) / 360);
  return { eye: cam.eye, fwd, up, right, step: n > 1 ? (2 * half) / (n - 1) : 2 * half };
}

/** Canvas coordinates of a point at depth z > 0 in front of the eye: pixel
 * column x's centre is the ray i = x - (W - 1) / 2 steps right of the centre,
 * drawn at x + 0.5, so X = i + W / 2 (rows likewise, downwards). */
function project(f, cam, p, z) {
  const r = v3.sub(p, f.eye);
  return [v3.dot(r, f.right) / (z * f.step) + cam.width / 2, -v3.dot(r, f.up) / (z * f.step) + cam.height / 2];
}

function cameraOf(meta) {
  if (meta.camera) {
    const c = meta.camera;
    return { eye: c.from, at: c.at, up: c.up, angle: c.angle, hither: c.hither, width: c.width, height: c.height };
  }
  // No camera in the file: core's framing_camera, the bounds seen from the (+x, -y, +z) diagonal.
  const b = meta.bounds, lo = b.slice(0, 3), hi = b.slice(3);
  const centre = v3.mul(v3.add(lo, hi), 0.5);
  const radius = Math.max(v3.len(v3.sub(hi, lo)) / 2, 1e-6);
  const dist = (radius / Math.sin((45 * Math.PI) / 360)) * 1.05;
  return { eye: v3.add(centre, v3.mul(v3.unit([1, -1.6, 0.9]), dist)), at: centre, up: [0, 0, 1], angle: 45,
           hither: radius * 1e-4, width: 512, height: 512 };
}

function orbit(cam, dx, dy) {
  const worldUp = v3.unit(cam.up);
  let off = v3.sub(cam.eye, cam.at);
  off = v3.rotate(off, worldUp, -dx * 0.01);
  const turned = v3.rotate(off, v3.unit(v3.cross(v3.unit(off), worldUp)), -dy * 0.01);
  // Never over the pole: the view must not run along up.
  const polar = Math.acos(Math.max(-1, Math.min(1, v3.dot(v3.unit(turned), worldUp))));
  if (polar > 0.02 && polar < Math.PI - 0.02) off = turned;
  return { ...cam, eye: v3.add(cam.at, off) };
}

function pan(cam, dx, dy) {
  const f = cameraFrame(cam);
  const perPixel = v3.len(v3.sub(cam.eye, cam.at)) * f.step;
  const move = v3.add(v3.mul(f.right, -dx * perPixel), v3.mul(f.up, dy * perPixel));
  return { ...cam, eye: v3.add(cam.eye, move), at: v3.add(cam.at, move) };
}

function zoom(cam, factor) {
  const off = v3.sub(cam.eye, cam.at);
  const d = v3.len(off);
  const nd = Math.max(d * factor, cam.hither * 2, 1e-9);
  return { ...cam, eye: v3.add(cam.at, v3.mul(off, nd / d)) };
}

// -- renders ---------------------------------------------------------------------------------
const view = {
  scene: null,   // the upload's answer
  camera: null,  // the camera the next render uses (full size)
  shown: null,   // {render, camera} of the image on the canvas
  run: null,     // {id, seq, preview} of the render in flight
  seq: 0,
  dirty: false,  // the camera moved since the preview in flight was asked for
  dragging: false,
};

function sized(cam) {
  const v = $("size").value;
  if (v === "file") return cam;
  const s = Number(v), long = Math.max(cam.width, cam.height);
  return { ...cam, width: Math.max(1, Math.round((cam.width * s) / long)), height: Math.max(1, Math.round((cam.height * s) / long)) };
}

function stopRender() {
  const run = view.run;
  view.run = null;
  view.seq++;
  // Stale: cancel it (409 when it is done already); one still being asked for is cancelled when its id comes.
  if (run && run.id && !run.finished) api("DELETE", `/v1/renders/${run.id}`).catch(() => {});
}

async function render(preview) {
  if (!view.scene) return;
  stopRender();
  const seq = view.seq;
  const full = sized(view.camera);
  const cam = preview
    ? { ...full, width: Math.max(1, Math.round(full.width / PREVIEW_DIVISOR)), height: Math.max(1, Math.round(full.height / PREVIEW_DIVISOR)) }
    : full;
  view.dirty = false;
  const body = {
    camera: { from: cam.eye, at: cam.at, up: cam.up, angle: cam.angle, hither: cam.hither, width: cam.width, height: cam.height },
    accel: { kind: $("kind").value },
    tile_size: TILE,
  };
  const run = { id: null, seq, preview, finished: false };
  view.run = run;
  let r;
  try {
    r = await api("POST", `/v1/scenes/${view.scene.scene_id}/renders`, body);
  } catch (err) {
    run.finished = true;
    if (seq === view.seq) { showError(err.message); setStatus("the render was refused"); }
    return;
  }
  run.id = r.render_id;
  if (preview) {  // for tests and the curious: the previews asked for, and the last one's id
    const c = $("image");
    c.dataset.previews = String(Number(c.dataset.previews || 0) + 1);
    c.dataset.lastPreview = run.id;
  }
  if (seq !== view.seq) { api("DELETE", `/v1/renders/${run.id}`).catch(() => {}); return; }
  if (!preview) prepareCanvas(full);
  await follow(run, full);
}

function prepareCanvas(cam) {
  for (const c of [$("image"), $("overlay-canvas")]) {
    if (c.width !== cam.width || c.height !== cam.height) { c.width = cam.width; c.height = cam.height; }
  }
}

async function follow(run, full) {
  const live = () => run.seq === view.seq;
  const drawn = new Set();
  let tiles = 0;
  while (live()) {
    let r;
    try { r = await api("GET", `/v1/renders/${run.id}`); } catch (err) {
      if (live()) showError(err.message);
      return;
    }
    if (!live()) return;
    setStatus(`${run.preview ? "preview" : "render"} ${r.render_id.slice(0, 8)}: ${r.status}, ${r.tiles_done}/${r.tiles_total} tiles`);
    if (r.status === "done") {
      run.finished = true;
      const blob = await api("GET", `/v1/renders/${run.id}/image.png`);
      if (!live()) return;
      await drawImage(blob, run, full, r);
      showStats(r);
      if (run.preview && view.dirty && !view.dragging) render(false);
      else if (run.preview && view.dirty) render(true);
      else if (!run.preview) showAccel(r);
      return;
    }
    if (r.status === "failed" || r.status === "cancelled") {
      run.finished = true;
      if (r.status === "failed") showError(r.error || "the render failed");
      return;
    }
    if (!run.preview && r.tiles_done > tiles) {
      tiles = r.tiles_done;
      const blob = await api("GET", `/v1/renders/${run.id}/image.png?partial=1`).catch(() => null);
      if (blob && live()) await drawTiles(blob, r, drawn);
    }
    await new Promise((ok) => setTimeout(ok, POLL_MS));
  }
}

async function bitmap(blob) {
  // The PNG's bytes as they are: no colour management, no premultiplication.
  return createImageBitmap(blob, { colorSpaceConversion: "none", premultiplyAlpha: "none" });
}

async function drawImage(blob, run, full, r) {
  const img = await bitmap(blob);
  const canvas = $("image"), ctx = canvas.getContext("2d");
  if (run.preview) {
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(img, 0, 0, canvas.width, canvas.height);
  } else {
    prepareCanvas(full);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.drawImage(img, 0, 0);
  }
  canvas.dataset.renderId = r.render_id;
  canvas.dataset.status = run.preview ? "preview" : "done";
  canvas.dataset.sceneId = r.scene_id;
  view.shown = { render: r, camera: { ...full } };
  drawOverlay();
}

/** Draw the tiles of a partial image that have arrived (a tile still all zeros is
 * one not traced yet; it comes with the final image if it is truly black). */
async function drawTiles(blob, r, drawn) {
  const img = await bitmap(blob);
  const off = document.createElement("canvas");
  off.width = img.width; off.height = img.height;
  const octx = off.getContext("2d", { willReadFrequently: true });
  octx.drawImage(img, 0, 0);
  const ctx = $("image").getContext("2d");
  for (let y = 0; y < img.height; y += r.tile_size) {
    for (let x = 0; x < img.width; x += r.tile_size) {
      const key = `${x},${y}`;
      if (drawn.has(key)) continue;
      const w = Math.min(r.tile_size, img.width - x), h = Math.min(r.tile_size, img.height - y);
      const px = octx.getImageData(x, y, w, h).data;
      let any = false;
      for (let i = 0; i < px.length && !any; i += 4) any = px[i] | px[i + 1] | px[i + 2];
      if (!any) continue;
      drawn.add(key);
      ctx.drawImage(off, x, y, w, h, x, y, w, h);
    }
  }
  $("image").dataset.status = "partial";
}

// -- statistics --------------------------------------------------------------------------------
const fmt = {
  s: (x) => (x == null ? "–" : x < 1 ? `${(x * 1000).toFixed(1)} ms` : `${x.toFixed(2)} s`),
  n: (x) => (x == null ? "–" : Math.round(x).toLocaleString("en")),
  f: (x, d = 2) => (x == null ? "–" : Number(x).toFixed(d)),
  si: (x) => (x == null || !isFinite(x) ? "–" : x >= 1e6 ? `${(x / 1e6).toFixed(2)} M` : x >= 1e3 ? `${(x / 1e3).toFixed(1)} k` : x.toFixed(0)),
};

function fillList(dl, rows) {
  dl.innerHTML = "";
  for (const [k, v, cls, id] of rows) {
    const dt = document.createElement("dt"), dd = document.createElement("dd");
    dt.textContent = k; dd.textContent = v;
    if (cls) dd.className = cls;
    if (id) dd.id = id;
    dl.append(dt, dd);
  }
}

function showStats(r) {
  const t = r.timings, st = r.stats || {}, rays = st.rays || {}, per = st.per_ray || {};
  const raysPerS = t.trace_s > 0 && rays.total != null ? rays.total / t.trace_s : null;
  fillList($("stats"), [
    ["render", `${r.render_id.slice(0, 8)} · ${r.width}×${r.height}`],
    ["accel", r.cache_hit ? "cache hit" : "built", r.cache_hit ? "hit" : "built", "cache"],
    ["build time", fmt.s(t.build_s)],
    ["tile time (sum)", fmt.s(t.trace_s)],
    ["total time", fmt.s(t.total_s)],
    ["rays", fmt.n(rays.total)],
    ["rays / s / thread", `${fmt.si(raysPerS)}`, null, "rays-per-s"],
    ["N_IT", fmt.f(per.N_IT), null, "n-it"],
    ["N_TS", fmt.f(per.N_TS), null, "n-ts"],
    ["N_BIT", fmt.f(per.N_BIT)],
  ]);
}

// -- the accel overlay ------------------------------------------------------------------
const accels = new Map(); // scene id + accel -> accel answer (boxes do not move with the camera)
const PALETTE = ["#ffffff", "#5fb3ff", "#ffc15f", "#7ddc7d", "#ff7de0", "#ff6b6b", "#b59cff", "#5fe0d8"];
const colourOf = (depth) => PALETTE[Math.min(depth, PALETTE.length - 1)];
const alphaOf = (depth, maxDepth) => (maxDepth === 0 ? 0.9 : 0.9 - (0.6 * depth) / maxDepth);

async function showAccel(r) {
  const key = `${r.scene_id}|${JSON.stringify(r.accel)}`;
  let s = accels.get(key);
  if (!s) {
    try { s = await api("GET", `/v1/renders/${r.render_id}/accel`); } catch (err) {
      fillList($("sstats"), [["boxes", err.message]]);
      return;
    }
    if (view.shown?.render.render_id !== r.render_id) return;
    accels.set(key, s);
  }
  view.accel = s;
  const maxDepth = s.depth.length ? Math.max(...s.depth) : 0;
  const slider = $("depth");
  if (slider.dataset.key !== key) {
    slider.max = String(maxDepth); slider.value = String(maxDepth); slider.dataset.key = key;
  }
  slider.disabled = !s.depth.length;
  const counts = Object.entries(s.counts).map(([k, v]) => [k.replace(/_/g, " "), fmt.n(v)]);
  const b = s.stats;
  fillList($("sstats"), [
    ["kind", s.kind],
    ...counts,
    ["memory", `${(s.nbytes / 1e6).toFixed(2)} MB`],
    ["build time", fmt.s(b.build_s)],
    ...(b.merge_passes != null ? [["merge passes", fmt.n(b.merge_passes)], ["orphans", fmt.n(b.orphans)]] : []),
    ...(b.max_depth != null ? [["tree depth", fmt.n(b.max_depth)], ["SAH cost", fmt.f(b.sah_cost)]] : []),
    ["boxes", `${fmt.n(s.box.length)}${s.truncated ? ` of ${fmt.n(s.total)}` : ""}`, null, "boxes"],
  ]);
  const legend = $("legend");
  legend.innerHTML = "";
  for (let d = 0; d <= maxDepth; d++) {
    const n = s.depth.filter((x) => x === d).length;
    const span = document.createElement("span");
    span.innerHTML = `<i style="background:${colourOf(d)}"></i>`;
    span.append(`${d === 0 ? "root" : "depth " + d}: ${n}`);
    legend.append(span);
  }
  drawOverlay();
}

function clearCanvas(c) { c.getContext("2d").clearRect(0, 0, c.width, c.height); }

/** Every box's twelve edges, clipped to the space in front of the eye, projected
 * with the camera of the image shown; one path per depth. */
function drawOverlay() {
  const canvas = $("overlay-canvas");
  clearCanvas(canvas);
  canvas.dataset.boxes = "0";
  const s = view.accel, shown = view.shown;
  $("depthval").textContent = $("depth").disabled ? "" : `≤ ${$("depth").value}`;
  if (!$("overlay").checked || !s || !shown || shown.render.scene_id !== view.scene?.scene_id) return;
  const cam = { ...shown.camera, width: canvas.width, height: canvas.height };
  const f = cameraFrame(cam);
  const near = Math.max(cam.hither, 1e-6 * v3.len(v3.sub(cam.eye, cam.at)));
  const maxShown = Number($("depth").value), maxDepth = Number($("depth").max);
  const ctx = canvas.getContext("2d");
  ctx.lineWidth = Math.max(1, canvas.width / 512);
  let drawnBoxes = 0;
  for (let d = 0; d <= maxShown; d++) {
    ctx.beginPath();
    for (let k = 0; k < s.box.length; k++) {
      if (s.depth[k] !== d) continue;
      const [x0, y0, z0, x1, y1, z1] = s.box[k];
      const c = [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0], [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]];
      for (const [a, b] of EDGES) segment(ctx, f, cam, near, c[a], c[b]);
      drawnBoxes++;
    }
    ctx.strokeStyle = colourOf(d);
    ctx.globalAlpha = alphaOf(d, maxDepth);
    ctx.stroke();
  }
  ctx.globalAlpha = 1;
  canvas.dataset.boxes = String(drawnBoxes);
}

const EDGES = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];

function segment(ctx, f, cam, near, p, q) {
  let zp = v3.dot(v3.sub(p, f.eye), f.fwd), zq = v3.dot(v3.sub(q, f.eye), f.fwd);
  if (zp < near && zq < near) return;
  if (zp < near) { const t = (near - zp) / (zq - zp); p = v3.add(p, v3.mul(v3.sub(q, p), t)); zp = near; }
  else if (zq < near) { const t = (near - zq) / (zp - zq); q = v3.add(q, v3.mul(v3.sub(p, q), t)); zq = near; }
  const a = project(f, cam, p, zp), b = project(f, cam, q, zq);
  ctx.moveTo(a[0], a[1]);
  ctx.lineTo(b[0], b[1]);
}

// -- scenes ------------------------------------------------------------------------------------
async function upload(file) {
  showError("");
  setStatus(`uploading ${file.name} …`);
  const form = new FormData();
  form.append("file", file, file.name);
  let meta;
  try { meta = await api("POST", "/v1/scenes", form); } catch (err) {
    showError(err.message);
    setStatus(`${file.name} was refused`);
    view.pending = err.status === 401 ? file : null;
    return;
  }
  tenant.remember(meta);
  fillSceneList(meta.scene_id);
  openScene(meta);
}

async function chooseScene(sceneId) {
  if (!sceneId) return;
  showError("");
  try { openScene(await api("GET", `/v1/scenes/${sceneId}`)); } catch (err) {
    if (err.status === 404) { tenant.forget(sceneId); fillSceneList(); }
    showError(err.message);
  }
}

function openScene(meta) {
  stopRender();
  view.scene = meta;
  view.camera = cameraOf(meta);
  view.accel = null;
  clearCanvas($("overlay-canvas"));
  render(false);
}

// -- the page's controls -------------------------------------------------------------------------
function showError(text) { $("error").textContent = text; $("error").hidden = !text; }
function setStatus(text) { $("status").textContent = text; }

function canvasScale() {
  const c = $("image"), rect = c.getBoundingClientRect();
  return rect.width > 0 ? c.width / rect.width : 1;
}

function wire() {
  $("file").addEventListener("change", (e) => { const f = e.target.files[0]; if (f) upload(f); e.target.value = ""; });
  const drop = $("drop");
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => {
    e.preventDefault(); drop.classList.remove("over");
    const f = e.dataTransfer.files[0]; if (f) upload(f);
  });
  $("scenes").addEventListener("change", (e) => chooseScene(e.target.value));
  $("kind").addEventListener("change", () => render(false));
  $("size").addEventListener("change", () => render(false));
  $("overlay").addEventListener("change", drawOverlay);
  $("depth").addEventListener("input", drawOverlay);
  $("keyform").addEventListener("submit", async (e) => {
    e.preventDefault();
    sessionStorage.setItem(KEY_STORE, $("apikey").value.trim());
    $("apikey").value = "";
    const pending = view.pending;
    view.pending = null;
    await switchTenant();
    if (pending && $("keyform").hidden) upload(pending);
  });
  $("keychange").addEventListener("click", () => { $("keyform").hidden = false; $("apikey").focus(); });

  const stage = $("stage");
  let last = null, mode = null;
  stage.addEventListener("contextmenu", (e) => e.preventDefault());
  stage.addEventListener("pointerdown", (e) => {
    if (!view.camera) return;
    mode = e.button === 2 || e.shiftKey ? "pan" : e.button === 0 ? "orbit" : null;
    if (!mode) return;
    last = [e.clientX, e.clientY];
    view.dragging = true;
    stage.classList.add("dragging");
    stage.setPointerCapture(e.pointerId);
  });
  stage.addEventListener("pointermove", (e) => {
    if (!view.dragging) return;
    const k = canvasScale();
    const dx = (e.clientX - last[0]) * k, dy = (e.clientY - last[1]) * k;
    last = [e.clientX, e.clientY];
    if (!dx && !dy) return;
    view.camera = mode === "pan" ? pan(view.camera, dx, dy) : orbit(view.camera, dx, dy);
    movedWhileDragging();
  });
  const end = (e) => {
    if (!view.dragging) return;
    view.dragging = false;
    stage.classList.remove("dragging");
    if (stage.hasPointerCapture(e.pointerId)) stage.releasePointerCapture(e.pointerId);
    render(false); // the mouse stopped: the full-size render
  };
  stage.addEventListener("pointerup", end);
  stage.addEventListener("pointercancel", end);
  let settle = null;
  stage.addEventListener("wheel", (e) => {
    if (!view.camera) return;
    e.preventDefault();
    view.camera = zoom(view.camera, Math.exp(e.deltaY * 0.0015));
    movedWhileDragging();
    clearTimeout(settle);
    settle = setTimeout(() => render(false), WHEEL_SETTLE_MS);
  }, { passive: false });
}

/** One preview in flight at a time: while it runs, moves only mark the camera
 * dirty, and the preview's end asks for the next. */
function movedWhileDragging() {
  if (view.run && view.run.preview && !view.run.finished) { view.dirty = true; return; }
  render(true);
}

wire();
switchTenant();
