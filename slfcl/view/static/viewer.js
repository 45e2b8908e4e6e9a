// viewer.js — slfcl's viewer: shades a surface light field per pixel in WebGL2 fragment shaders
// (the codec's GLSL, the twin of its OpenCL shader), in three modes:
//   deferred  a given G-buffer (object, uv, view direction per pixel), the exact comparison with
//             `slfcl render`; the canvas is the G-buffer's size;
//   orbit     the scene's meshes rasterised (data/geometry.glb), each fragment's shading frame
//             rebuilt as the capture's; orbit camera (mouse drag / one finger: orbit, wheel /
//             pinch: distance, right drag / two fingers: pan);
//   atlas     an object's UV atlas, each texel towards one direction (drag turns it): the SLF's
//             direction slice.
// Several files show side by side at one camera. Query: hud=0 (the canvas only), mode=orbit|
// deferred|atlas, w, h (orbit canvas size), camera=ox,oy,oz,tx,ty,tz,fov, lod=N, exposure=X,
// object=NAME, dir=x,y,z, scale=N (atlas).
// window.slfcl is the page's interface for tests and benchmarks (readLinear, render, bench, ...).
"use strict";

const TEXW_CAP = 8192;                // elements per texture row: the GPU's largest texture side (a power of two), at most this
const params = new URLSearchParams(location.search);
const api = window.slfcl = {ready: false, error: null, panes: [], frameMs: []};

function fail(message) {
  api.error = String(message);
  const box = document.getElementById("error");
  box.textContent = api.error;
  box.hidden = false;
  for (const c of document.querySelectorAll("canvas")) c.hidden = true;
  document.getElementById("panes").hidden = true;
  console.error("slfcl view:", api.error);
}

async function fetchData(path, kind) {
  let r;
  try { r = await fetch(path, {cache: "no-store"}); } catch (e) { throw new Error(`${path}: cannot be fetched (${e.message}); serve the folder over http`); }
  if (!r.ok) throw new Error(`${path}: ${r.status} ${r.statusText}`);
  return kind === "json" ? r.json() : kind === "text" ? r.text() : r.arrayBuffer();
}

// --- small matrix helpers (column-major, float64 until upload) ---------------------------------
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = a => scale(a, 1 / Math.hypot(...a));

// Mitsuba's perspective camera (fov along x, through pixel centres) as one view-projection matrix.
function viewProj(cam, w, h, near, far) {
  const f = norm(sub(cam.target, cam.origin)), s = norm(cross(f, cam.up)), u = cross(s, f);
  const e = cam.origin;
  const view = [s[0], u[0], -f[0], 0, s[1], u[1], -f[1], 0, s[2], u[2], -f[2], 0,
                -dot(s, e), -dot(u, e), dot(f, e), 1];
  const fx = 1 / Math.tan(cam.fov * Math.PI / 360), fy = fx * w / h;
  const proj = [fx, 0, 0, 0, 0, fy, 0, 0, 0, 0, -(far + near) / (far - near), -1, 0, 0, -2 * far * near / (far - near), 0];
  const o = new Float32Array(16);
  for (let c = 0; c < 4; ++c) for (let r = 0; r < 4; ++r) {
    let acc = 0;
    for (let k = 0; k < 4; ++k) acc += proj[k * 4 + r] * view[c * 4 + k];
    o[c * 4 + r] = acc;
  }
  return o;
}

// --- WebGL helpers -----------------------------------------------------------------------------
function compile(gl, type, source, what) {
  const sh = gl.createShader(type);
  gl.shaderSource(sh, source);
  gl.compileShader(sh);
  if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(`${what}: shader does not compile: ${gl.getShaderInfoLog(sh)}`);
  return sh;
}

function program(gl, vs, fs, what) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, vs, what + " (vertex)"));
  gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, fs, what + " (fragment)"));
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(`${what}: program does not link: ${gl.getProgramInfoLog(p)}`);
  return p;
}

// A flat table (Int32Array / Float32Array, 1, 2 or 4 components an element) as a texture of TEXW
// elements a row, read by texelFetch (slfcl/view/tables.py).
function tableTexture(gl, data, comps, what, texw) {
  const n = Math.max(1, data.length / comps);
  const w = Math.min(texw, n), h = Math.ceil(n / texw);
  const max = gl.getParameter(gl.MAX_TEXTURE_SIZE);
  if (h > max) throw new Error(`${what}: ${n} elements need a texture of ${w}x${h}, more than this GPU's ${max}`);
  const padded = new data.constructor(w * h * comps);
  padded.set(data);
  const int = data instanceof Int32Array;
  const fmt = comps === 4 ? (int ? [gl.RGBA32I, gl.RGBA_INTEGER] : [gl.RGBA32F, gl.RGBA])
            : comps === 2 ? (int ? [gl.RG32I, gl.RG_INTEGER] : [gl.RG32F, gl.RG])
            : (int ? [gl.R32I, gl.RED_INTEGER] : [gl.R32F, gl.RED]);
  const t = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, t);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  gl.texImage2D(gl.TEXTURE_2D, 0, fmt[0], w, h, 0, fmt[1], int ? gl.INT : gl.FLOAT, padded);
  for (const k of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, k, gl.NEAREST);
  return t;
}

const HEADER = "#version 300 es\nprecision highp float;\nprecision highp int;\nprecision highp sampler2D;\nprecision highp isampler2D;\n";
const FULLSCREEN_VS = HEADER + "void main() { vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));" +
  " gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0); }\n";

// --- one pane: one file, its own canvas and WebGL2 context -----------------------------------
class Pane {
  constructor(desc, index, glsl, canvas) {
    this.desc = desc;
    this.index = index;
    this.canvas = canvas;
    const gl = canvas.getContext("webgl2", {antialias: false, preserveDrawingBuffer: true});
    if (!gl) throw new Error("This browser has no WebGL2: the viewer needs it (try a current Chrome, Firefox or Safari, with hardware acceleration or its software rasteriser enabled)");
    if (!gl.getExtension("EXT_color_buffer_float")) throw new Error("This browser's WebGL2 cannot render to float textures (EXT_color_buffer_float): the viewer needs it");
    canvas.addEventListener("webglcontextlost", e => { e.preventDefault(); fail("The browser dropped this page's WebGL2 context (the GPU was reset or ran out of memory): reload the page"); });
    this.gl = gl;
    this.texw = 1 << Math.floor(Math.log2(Math.min(gl.getParameter(gl.MAX_TEXTURE_SIZE), TEXW_CAP)));   // a power of two
    this.glsl = glsl;
    this.textures = {};
    this.programs = {};
  }

  async load() {
    const d = this.desc, gl = this.gl;
    for (const [name, t] of Object.entries(d.tables)) {
      const buf = await fetchData(t.file, "bin");
      const expect = t.count * t.components * 4;
      if (buf.byteLength !== expect)
        throw new Error(`${t.file}: ${buf.byteLength} bytes, the table needs ${expect} (a damaged or partial export)`);
      const arr = t.dtype === "int32" ? new Int32Array(buf) : new Float32Array(buf);
      if (name === "objects") this.objectRows = arr;        // rows, cols, first entry, 0 per object
      this.textures[name] = tableTexture(gl, arr, t.components, `${d.label}: table ${name}`, this.texw);
    }
    this.defines = `#define M1 ${d.m1}\n#define M2 ${d.m2}\n#define NC ${d.nc}\n#define TEXW ${this.texw}\n#define TEXW_SHIFT ${Math.round(Math.log2(this.texw))}\n#define MAXK ${Math.max(d.bound, 1)}\n`
      + Object.entries(d.defines || {}).map(([k, v]) => `#define ${k} ${v}\n`).join("");   // the shader's (SEGMENTS)
  }

  shadingProgram() {                 // the codec's shading of a G-buffer (given or rasterised)
    if (!this.programs.shade) {
      const g = this.glsl;
      this.programs.shade = program(this.gl, FULLSCREEN_VS, HEADER + this.defines + g["common.glsl"] + g[this.desc.glsl] + g["deferred_fs.glsl"],
                                    `${this.desc.label} (shading)`);
    }
    return this.programs.shade;
  }

  atlasProgram() {                   // the atlas preview: one object's atlas towards one direction
    if (!this.programs.atlas) {
      const g = this.glsl;
      this.programs.atlas = program(this.gl, FULLSCREEN_VS, HEADER + this.defines + g["common.glsl"] + g[this.desc.glsl] + g["atlas_fs.glsl"],
                                    `${this.desc.label} (atlas)`);
    }
    return this.programs.atlas;
  }

  rasterProgram() {                  // the orbit view's first pass: the G-buffer of the meshes
    if (!this.programs.raster)
      this.programs.raster = program(this.gl, HEADER + this.glsl["raster_vs.glsl"], HEADER + this.glsl["gbuffer_fs.glsl"], "G-buffer pass");
    return this.programs.raster;
  }

  displayProgram() {
    if (!this.programs.display) this.programs.display = program(this.gl, FULLSCREEN_VS, HEADER + this.glsl["display.glsl"], "display");
    return this.programs.display;
  }

  bindTables(p) {
    const gl = this.gl;
    let unit = 0;
    for (const [name, t] of Object.entries(this.textures)) {
      const loc = gl.getUniformLocation(p, "t_" + name);
      if (loc === null) continue;
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(gl.TEXTURE_2D, t);
      gl.uniform1i(loc, unit++);
    }
    gl.uniform1i(gl.getUniformLocation(p, "u_cap"), api.lod === null ? 1 << 30 : api.lod);
    return unit;
  }

  // The frame buffers: the frame (RGBA32F: linear radiance, alpha = what the pixel sees) and, for
  // the orbit view, its G-buffer (two RGBA32F targets + depth).
  target(w, h) {
    const gl = this.gl;
    if (this.fb && this.fbW === w && this.fbH === h) return;
    for (const t of this.fbTextures || []) gl.deleteTexture(t);
    if (this.fb) { gl.deleteFramebuffer(this.fb); gl.deleteFramebuffer(this.gfb); gl.deleteRenderbuffer(this.fbDepth); }
    const tex = () => {
      const t = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, t);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, w, h, 0, gl.RGBA, gl.FLOAT, null);
      for (const k of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, k, gl.NEAREST);
      return t;
    };
    this.fbTex = tex();
    this.fb = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.fb);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, this.fbTex, 0);
    if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) throw new Error("cannot render to an RGBA32F frame buffer here");
    this.raster = {t0: tex(), t1: tex()};
    this.fbDepth = gl.createRenderbuffer();
    gl.bindRenderbuffer(gl.RENDERBUFFER, this.fbDepth);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, w, h);
    this.gfb = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.gfb);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, this.raster.t0, 0);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT1, gl.TEXTURE_2D, this.raster.t1, 0);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, this.fbDepth);
    gl.drawBuffers([gl.COLOR_ATTACHMENT0, gl.COLOR_ATTACHMENT1]);
    if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) throw new Error("cannot render a G-buffer to two RGBA32F targets here");
    this.fbTextures = [this.fbTex, this.raster.t0, this.raster.t1];
    this.fbW = w; this.fbH = h;
  }

  setGBuffer(gb, data) {
    // gb0: u, v, this pane's object slot (by name; -1: none here), 0; gb1: the direction.
    const gl = this.gl, n = gb.width * gb.height;
    const slotOf = gb.objects.map(o => this.desc.names.indexOf(o));
    const g0 = new Float32Array(n * 4), g1 = new Float32Array(n * 4);
    for (let i = 0; i < n; ++i) {
      const o = data[8 * i + 2];
      g0[4 * i] = data[8 * i]; g0[4 * i + 1] = data[8 * i + 1];
      g0[4 * i + 2] = o < 0 ? -1 : slotOf[o];
      g1.set(data.subarray(8 * i + 4, 8 * i + 8), 4 * i);
    }
    const tex = arr => {
      const t = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, t);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, gb.width, gb.height, 0, gl.RGBA, gl.FLOAT, arr);
      for (const k of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, k, gl.NEAREST);
      return t;
    };
    this.gb = {width: gb.width, height: gb.height, t0: tex(g0), t1: tex(g1)};
  }

  setMeshes(meshes) {
    const gl = this.gl;
    this.meshes = meshes.map(m => {
      const slot = this.desc.names.indexOf(m.name);
      if (slot >= 0 && !m.uv) throw new Error(`geometry: mesh ${m.name} has no UVs (TEXCOORD_0): its light field is mapped by the UV atlas it was captured on`);
      if (slot >= 0 && (!m.normal || !m.dpdu)) throw new Error(`geometry: mesh ${m.name} lacks its shading frame (NORMAL and _DPDU): export it with slfcl view`);
      const vao = gl.createVertexArray();
      gl.bindVertexArray(vao);
      const attrs = [["a_position", m.position, 3], ["a_normal", m.normal || new Float32Array(m.count * 3), 3],
                     ["a_dpdu", m.dpdu || new Float32Array(m.count * 3), 3], ["a_uv", m.uv || new Float32Array(m.count * 2), 2]];
      const p = this.rasterProgram();
      for (const [name, arr, n] of attrs) {
        const loc = gl.getAttribLocation(p, name);
        if (loc < 0) continue;
        gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
        gl.bufferData(gl.ARRAY_BUFFER, arr, gl.STATIC_DRAW);
        gl.enableVertexAttribArray(loc);
        gl.vertexAttribPointer(loc, n, gl.FLOAT, false, 0, 0);
      }
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, m.indices, gl.STATIC_DRAW);
      gl.bindVertexArray(null);
      return {vao, slot: slot >= 0 ? slot : -2, count: m.indices.length, name: m.name};
    });
  }

  // One frame into the float frame buffer, then tone-mapped onto the canvas. Orbit: the meshes'
  // G-buffer first (a cheap pass: overdraw costs little), then every pixel shaded once from it.
  draw(mode, cam, w, h, near, far) {
    const gl = this.gl;
    if (this.canvas.width !== w || this.canvas.height !== h) { this.canvas.width = w; this.canvas.height = h; }
    this.target(w, h);
    gl.viewport(0, 0, w, h);
    if (mode === "atlas") {
      gl.bindFramebuffer(gl.FRAMEBUFFER, this.fb);
      const a = this.atlasProgram();
      gl.useProgram(a);
      this.bindTables(a);
      gl.uniform1i(gl.getUniformLocation(a, "u_object"), this.desc.names.indexOf(api.atlas.name));
      gl.uniform3fv(gl.getUniformLocation(a, "u_dir"), api.atlas.dir);
      gl.uniform2i(gl.getUniformLocation(a, "u_size"), w, h);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      this.display();
      return;
    }
    let gb = this.gb, flip = 1;
    if (mode !== "deferred") {
      gl.bindFramebuffer(gl.FRAMEBUFFER, this.gfb);
      gl.clearBufferfv(gl.COLOR, 0, [0, 0, -1, 0]);
      gl.clearBufferfv(gl.COLOR, 1, [0, 0, 0, 0]);
      gl.clearBufferfv(gl.DEPTH, 0, [1]);
      gl.enable(gl.DEPTH_TEST);
      gl.depthFunc(gl.LESS);
      gl.disable(gl.CULL_FACE);
      const r = this.rasterProgram();
      gl.useProgram(r);
      gl.uniformMatrix4fv(gl.getUniformLocation(r, "u_viewproj"), false, viewProj(cam, w, h, near, far));
      gl.uniform3fv(gl.getUniformLocation(r, "u_eye"), cam.origin);
      const slotLoc = gl.getUniformLocation(r, "u_slot");
      for (const m of this.meshes) {
        gl.uniform1i(slotLoc, m.slot);
        gl.bindVertexArray(m.vao);
        gl.drawElements(gl.TRIANGLES, m.count, gl.UNSIGNED_INT, 0);
      }
      gl.bindVertexArray(null);
      gl.disable(gl.DEPTH_TEST);
      gb = this.raster;
      flip = 0;
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.fb);
    const p = this.shadingProgram();
    gl.useProgram(p);
    const unit = this.bindTables(p);
    gl.activeTexture(gl.TEXTURE0 + unit); gl.bindTexture(gl.TEXTURE_2D, gb.t0);
    gl.uniform1i(gl.getUniformLocation(p, "t_gb0"), unit);
    gl.activeTexture(gl.TEXTURE0 + unit + 1); gl.bindTexture(gl.TEXTURE_2D, gb.t1);
    gl.uniform1i(gl.getUniformLocation(p, "t_gb1"), unit + 1);
    gl.uniform1i(gl.getUniformLocation(p, "u_height"), h);
    gl.uniform1i(gl.getUniformLocation(p, "u_flip"), flip);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    this.display();
  }

  display() {
    const gl = this.gl;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    const d = this.displayProgram();
    gl.useProgram(d);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.fbTex);
    gl.uniform1i(gl.getUniformLocation(d, "t_frame"), 0);
    gl.uniform1f(gl.getUniformLocation(d, "u_exposure"), api.exposure);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
  }

  finish() {                         // wait for the frame: a 1-pixel read-back blocks until done
    const gl = this.gl, px = new Uint8Array(4);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
  }

  // The last frame's linear RGBA (float32, rows from the image's top), from the float frame buffer.
  readLinear() {
    const gl = this.gl, w = this.fbW, h = this.fbH;
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.fb);
    const a = new Float32Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.FLOAT, a);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    const out = new Float32Array(w * h * 4);
    for (let y = 0; y < h; ++y) out.set(a.subarray((h - 1 - y) * w * 4, (h - y) * w * 4), y * w * 4);
    return out;
  }
}

// --- the page ------------------------------------------------------------------------------------
function toBase64(bytes) {
  let s = "";
  for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  return btoa(s);
}

function parseCamera(text) {
  const v = text.split(",").map(Number);
  if (v.length !== 7 || v.some(x => !isFinite(x))) throw new Error(`camera=${text}: expected ox,oy,oz,tx,ty,tz,fov`);
  return {origin: v.slice(0, 3), target: v.slice(3, 6), up: [0, 0, 1], fov: v[6]};
}

function boundsOf(meshes) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (const m of meshes) for (let i = 0; i < m.position.length; i += 3)
    for (let k = 0; k < 3; ++k) { lo[k] = Math.min(lo[k], m.position[i + k]); hi[k] = Math.max(hi[k], m.position[i + k]); }
  return {lo, hi, centre: scale(add(lo, hi), 0.5), radius: 0.5 * Math.hypot(...sub(hi, lo))};
}

async function main() {
  const hud = params.get("hud") !== "0";
  document.body.classList.toggle("nohud", !hud);
  const manifest = await fetchData("data/view.json", "json");
  if (!manifest.panes || !manifest.panes.length) throw new Error("data/view.json lists no files to show");
  document.title = manifest.title || "slfcl view";
  const names = ["common.glsl", "deferred_fs.glsl", "raster_vs.glsl", "gbuffer_fs.glsl", "atlas_fs.glsl", "display.glsl",
                 ...new Set(manifest.panes.map(p => p.glsl))];
  const glsl = {};
  for (const n of names) glsl[n] = await fetchData("glsl/" + n, "text");
  api.lod = params.has("lod") ? Math.max(0, parseInt(params.get("lod"), 10)) : null;
  api.exposure = params.has("exposure") ? parseFloat(params.get("exposure")) : 1.0;
  const row = document.getElementById("panes");
  for (const [k, desc] of manifest.panes.entries()) {
    const box = document.createElement("div");
    box.className = "pane";
    const canvas = document.createElement("canvas");
    const label = document.createElement("div");
    label.className = "label hud";
    box.append(canvas, label);
    row.append(box);
    const pane = new Pane(desc, k, glsl, canvas);
    pane.label = label;
    await pane.load();
    api.panes.push(pane);
  }
  const gb = manifest.gbuffer;
  if (gb) {
    const data = new Float32Array(await fetchData(gb.file, "bin"));
    if (data.length !== gb.width * gb.height * 8) throw new Error(`${gb.file}: ${data.length * 4} bytes, a ${gb.width}x${gb.height} G-buffer needs ${gb.width * gb.height * 32}`);
    for (const p of api.panes) p.setGBuffer(gb, data);
  }
  let bounds = null;
  if (manifest.geometry) {
    const meshes = glbMeshes(await fetchData(manifest.geometry, "bin"), manifest.geometry);
    if (!meshes.length) throw new Error(`${manifest.geometry}: no triangle meshes`);
    for (const p of api.panes) p.setMeshes(meshes);
    bounds = boundsOf(meshes);
  }
  api.mode = params.get("mode") || (gb ? "deferred" : "orbit");
  if (!["deferred", "orbit", "atlas"].includes(api.mode)) throw new Error(`mode=${api.mode}: the modes are orbit, deferred and atlas`);
  const names0 = api.panes[0].desc.names, pick = params.get("object");
  const dir0 = params.has("dir") ? params.get("dir").split(",").map(Number) : [0, 0, 1];
  if (dir0.length !== 3 || dir0.some(x => !isFinite(x))) throw new Error(`dir=${params.get("dir")}: expected x,y,z`);
  api.atlas = {name: pick === null ? names0[0] : names0.includes(pick) ? pick : names0[parseInt(pick, 10)], dir: dir0};
  if (api.atlas.name === undefined) throw new Error(`object=${pick}: the first file holds ${names0.join(", ")}`);
  if (api.mode === "deferred" && !gb) throw new Error("mode=deferred: this view has no G-buffer (slfcl view --gbuffer)");
  if (api.mode === "orbit" && !bounds) throw new Error("mode=orbit: this view has no geometry (slfcl view --scene)");
  let cam = params.has("camera") ? parseCamera(params.get("camera")) : manifest.camera && manifest.camera.origin
    ? {origin: manifest.camera.origin, target: manifest.camera.target, up: manifest.camera.up || [0, 0, 1], fov: manifest.camera.fov}
    : bounds ? {origin: add(bounds.centre, [0, -2.5 * bounds.radius, 1.2 * bounds.radius]), target: bounds.centre, up: [0, 0, 1], fov: 40}
    : {origin: [0, -1, 0], target: [0, 0, 0], up: [0, 0, 1], fov: 40};
  api.camera = cam;
  const size = () => {
    if (api.mode === "deferred") return [gb.width, gb.height];
    if (api.mode === "atlas") {         // the atlas (pane 0's object) at an integer scale
      const k = names0.indexOf(api.atlas.name), rows = api.panes[0].objectRows[4 * k], cols = api.panes[0].objectRows[4 * k + 1];
      const fit = Math.floor(Math.min((window.innerWidth - 16) / api.panes.length / cols, (window.innerHeight - (hud ? 120 : 8)) / rows));
      const sc = params.has("scale") ? Math.max(1, parseInt(params.get("scale"), 10)) : Math.max(1, fit);
      return [cols * sc, rows * sc];
    }
    const w = params.has("w") ? parseInt(params.get("w"), 10) : Math.max(64, Math.floor((window.innerWidth - 16) / api.panes.length) - 8);
    const h = params.has("h") ? parseInt(params.get("h"), 10) : Math.max(48, window.innerHeight - (hud ? 120 : 8));
    return [w, h];
  };
  const clip = () => {
    if (!bounds) return [0.01, 1000];
    const d = Math.hypot(...sub(api.camera.origin, bounds.centre));
    const far = d + 2 * bounds.radius;
    return [Math.max(far * 1e-5, Math.min(0.5 * (d - bounds.radius), far * 1e-2)), far];
  };
  const stats = document.getElementById("stats");
  api.render = () => {
    const [w, h] = size(), [near, far] = clip();
    const ms = [];
    for (const p of api.panes) {
      const t0 = performance.now();
      p.draw(api.mode, api.camera, w, h, near, far);
      p.finish();
      ms.push(performance.now() - t0);
      const bytes = p.desc.bytes ? `, ${(p.desc.bytes / 1024).toFixed(1)} kB` : "";
      p.label.textContent = `${p.desc.label} (${p.desc.codec}${bytes}): ${ms[ms.length - 1].toFixed(1)} ms, ${(1000 / ms[ms.length - 1]).toFixed(1)} fps`;
    }
    api.frameMs = ms;
    stats.textContent = `${api.mode} ${w}x${h}` + (api.lod === null ? "" : `, lod ${api.lod}`);
    return ms;
  };
  api.readLinear = (k = 0) => toBase64(new Uint8Array(api.panes[k].readLinear().buffer));
  api.size = () => size();
  api.setCamera = c => { api.camera = {origin: c.origin, target: c.target, up: c.up || [0, 0, 1], fov: c.fov}; return api.render(); };
  api.setLod = n => { api.lod = n === null ? null : Math.max(0, n | 0); return api.render(); };
  api.setMode = m => { api.mode = m; return api.render(); };
  api.setAtlas = a => { api.atlas = {name: a.name ?? api.atlas.name, dir: a.dir ?? api.atlas.dir}; return api.render(); };
  api.bench = (frames = 10) => {
    const out = api.panes.map(() => []);
    for (let f = 0; f < frames; ++f) api.render().forEach((ms, k) => out[k].push(ms));
    return out;
  };
  setupControls(bounds, names0);
  let pending = false;
  api.request = () => { if (!pending) { pending = true; requestAnimationFrame(() => { pending = false; api.render(); }); } };
  api.render();
  api.ready = true;
}

function setupControls(bounds, names) {
  const lod = document.getElementById("lod"), lodValue = document.getElementById("lodValue");
  const maxk = Math.max(...api.panes.map(p => p.desc.bound));
  if (maxk > 0) {
    lod.max = maxk; lod.value = api.lod === null ? maxk : api.lod;
    lodValue.textContent = api.lod === null ? "all" : api.lod;
    lod.oninput = () => { const v = +lod.value; api.lod = v >= maxk ? null : v; lodValue.textContent = api.lod === null ? "all" : v; api.request(); };
  } else document.getElementById("lodBox").hidden = true;
  const exp = document.getElementById("exposure");
  exp.value = Math.log2(api.exposure);
  exp.oninput = () => { api.exposure = Math.pow(2, +exp.value); api.request(); };
  const mode = document.getElementById("mode");
  mode.value = api.mode;
  for (const o of mode.options) o.disabled = (o.value === "deferred" && !api.panes[0].gb) || (o.value === "orbit" && !bounds);
  mode.onchange = () => { api.mode = mode.value; atlasBox.hidden = api.mode !== "atlas"; api.request(); };
  const atlasBox = document.getElementById("atlasBox"), obj = document.getElementById("object");
  for (const n of names) obj.add(new Option(n, n));
  obj.value = api.atlas.name;
  obj.onchange = () => { api.atlas.name = obj.value; api.request(); };
  atlasBox.hidden = api.mode !== "atlas";
  window.addEventListener("resize", () => api.request());
  // Orbit camera: azimuth / elevation about the target (z up), distance, pan.
  const orbit = (dAz, dEl, zoom, pan) => {
    if (api.mode === "atlas" && !pan) {   // the atlas preview: dragging turns its direction
      const d = api.atlas.dir, r = Math.hypot(...d) || 1;
      let az = Math.atan2(d[1], d[0]) - dAz, el = Math.asin(Math.max(-1, Math.min(1, d[2] / r))) + dEl;
      el = Math.max(0, Math.min(Math.PI / 2, el));
      api.atlas.dir = [Math.cos(el) * Math.cos(az), Math.cos(el) * Math.sin(az), Math.sin(el)];
      api.request();
      return;
    }
    if (api.mode !== "orbit") return;
    const c = api.camera, v = sub(c.origin, c.target);
    let r = Math.hypot(...v), az = Math.atan2(v[1], v[0]), el = Math.asin(Math.max(-1, Math.min(1, v[2] / r)));
    az -= dAz; el = Math.max(-1.55, Math.min(1.55, el + dEl)); r *= zoom;
    let target = c.target;
    if (pan) {
      const f = norm(scale(v, -1)), s = norm(cross(f, c.up)), u = cross(s, f);
      target = add(target, add(scale(s, -pan[0] * r), scale(u, pan[1] * r)));
    }
    const o = add(target, [r * Math.cos(el) * Math.cos(az), r * Math.cos(el) * Math.sin(az), r * Math.sin(el)]);
    api.camera = {origin: o, target, up: c.up, fov: c.fov};
    api.request();
  };
  let last = null;
  const row = document.getElementById("panes");
  row.addEventListener("contextmenu", e => e.preventDefault());
  row.addEventListener("pointerdown", e => { last = {x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey}; row.setPointerCapture(e.pointerId); });
  row.addEventListener("pointermove", e => {
    if (!last || touches.size > 1) return;
    const dx = e.clientX - last.x, dy = e.clientY - last.y;
    if (last.pan) orbit(0, 0, 1, [dx / 400, dy / 400]); else orbit(dx * 0.01, dy * 0.01, 1, null);
    last = {x: e.clientX, y: e.clientY, pan: last.pan};
  });
  row.addEventListener("pointerup", () => { last = null; });
  row.addEventListener("wheel", e => { e.preventDefault(); orbit(0, 0, Math.exp(e.deltaY * 0.001), null); }, {passive: false});
  // Two fingers: pinch to zoom, move to pan.
  const touches = new Map();
  let pinch = null;
  row.addEventListener("touchstart", e => { for (const t of e.changedTouches) touches.set(t.identifier, t); pinch = null; }, {passive: true});
  row.addEventListener("touchmove", e => {
    for (const t of e.changedTouches) touches.set(t.identifier, t);
    if (touches.size !== 2) return;
    e.preventDefault();
    const [a, b] = [...touches.values()];
    const d = Math.hypot(a.clientX - b.clientX, a.clientY - b.clientY), mx = (a.clientX + b.clientX) / 2, my = (a.clientY + b.clientY) / 2;
    if (pinch) orbit(0, 0, pinch.d / d, [(mx - pinch.mx) / 400, (my - pinch.my) / 400]);
    pinch = {d, mx, my};
  }, {passive: false});
  const end = e => { for (const t of e.changedTouches) touches.delete(t.identifier); pinch = null; };
  row.addEventListener("touchend", end);
  row.addEventListener("touchcancel", end);
}

main().catch(e => fail(e.message || e));
