// The btfdome viewer: loads compressed BTFs (half-float U and an SV level pyramid, see viewer/data.py),
// reconstructs them per pixel with WebGL2 and keeps its state in the URL:
//   ?view=THETA,PHI&light=THETA,PHI&geometry=texels|plane|sphere|cylinder|cloth&exposure=E|auto&btf=0
//    &compare=side|wipe|diff&with=1&wipe=0.5&interp=linear|nearest&tiles=1&zoom=1&size=512&follow=1&lod=auto
//    &shader=auto|pixel
// After the frame of a state is drawn from the SV level that matches it, window.btfdomeReady is true.
"use strict";

const GEOMETRIES = ["texels", "plane", "sphere", "cylinder", "cloth"];
const COMPARE = ["none", "side", "wipe", "diff"];
const AUTO_PERCENTILE = 99.0, AUTO_WHITE = 0.9; // as synthesis/render.py's auto_exposure
const LUMA = [0.2126, 0.7152, 0.0722];

window.btfdomeReady = false;
window.btfdomeError = null;
window.btfdomeTiming = {};

const el = (id) => document.getElementById(id);

function parseState(opening = {}) {
  const q = new URLSearchParams(location.search);
  const pair = (name, dflt) => {
    const v = (q.get(name) || dflt).split(",").map(Number);
    if (v.length !== 2 || !v.every(Number.isFinite)) throw new Error(`${name}=${q.get(name)} is not THETA,PHI`);
    return [Math.min(90, Math.max(0, v[0])), ((v[1] % 360) + 360) % 360];
  };
  const num = (name, dflt) => {
    const v = Number(q.get(name) ?? dflt);
    if (!Number.isFinite(v)) throw new Error(`${name}=${q.get(name)} is not a number`);
    return v;
  };
  const choice = (name, list, dflt) => {
    const v = q.get(name) || dflt;
    if (!list.includes(v)) throw new Error(`${name}=${v}: choose one of ${list.join(", ")}`);
    return v;
  };
  return {
    view: pair("view", "30,0"),
    light: pair("light", "45,90"),
    geometry: choice("geometry", GEOMETRIES, opening.geometry || "plane"),
    exposure: q.get("exposure") || "",
    btf: num("btf", 0),
    compare: choice("compare", COMPARE, "none"),
    with: num("with", 1),
    wipe: num("wipe", 0.5),
    interp: choice("interp", ["linear", "nearest"], "linear"),
    tiles: num("tiles", 1),
    zoom: num("zoom", 1),
    size: num("size", 512),
    follow: q.get("follow") === "1",
    lod: lodOf(q.get("lod")),
    shader: choice("shader", ["auto", "pixel"], "auto"),
    diffgain: num("diffgain", 4),
  };
}

// lod=auto (the level that matches the view) or the index of the SV level to draw from (0: full resolution).
function lodOf(text) {
  if (text === null || text === "auto") return "auto";
  const v = Number(text);
  if (!(Number.isInteger(v) && v >= 0)) throw new Error(`lod=${text} is not auto or a level (0, 1, ...)`);
  return v;
}

function writeState(s) {
  const f = (a) => `${+a[0].toFixed(2)},${+a[1].toFixed(2)}`;
  const q = new URLSearchParams();
  q.set("view", f(s.view));
  q.set("light", f(s.light));
  q.set("geometry", s.geometry);
  if (s.exposure) q.set("exposure", s.exposure);
  q.set("btf", s.btf);
  if (s.compare !== "none") { q.set("compare", s.compare); q.set("with", s.with); }
  if (s.compare === "wipe") q.set("wipe", s.wipe);
  if (s.interp !== "linear") q.set("interp", s.interp);
  if (s.tiles !== 1) q.set("tiles", s.tiles);
  if (s.zoom !== 1) q.set("zoom", s.zoom);
  if (s.size !== 512) q.set("size", s.size);
  if (s.follow) q.set("follow", "1");
  if (s.lod !== "auto") q.set("lod", s.lod);
  if (s.shader !== "auto") q.set("shader", s.shader);
  history.replaceState(null, "", "?" + q.toString());
}

function dirOf([theta, phi]) {
  const t = (theta * Math.PI) / 180, p = (phi * Math.PI) / 180;
  return [Math.sin(t) * Math.cos(p), Math.sin(t) * Math.sin(p), Math.cos(t)];
}
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const normalize = (a) => { const l = Math.hypot(...a); return a.map((x) => x / l); };

// Orthographic camera looking along -view, +y up (as render_cylinder); z up when looking along y.
function cameraBasis(view) {
  const up = Math.abs(view[1]) > 0.999 ? [0, 0, 1] : [0, 1, 0];
  const right = normalize(cross(up, view));
  return [right, cross(view, right)];
}

async function fetchBytes(url, progress) {
  const r = await fetch(url);
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
  const reader = r.body.getReader();
  // One buffer of the announced size (a 2048 x 2048 level is 512 MiB: no second copy); chunks otherwise.
  const announced = Number(r.headers.get("Content-Length"));
  const encoded = r.headers.get("Content-Encoding");
  const out = announced > 0 && !encoded ? new Uint8Array(announced) : null;
  const chunks = [];
  let filled = 0, size = 0;
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    if (out && !chunks.length && filled + value.length <= out.length) {
      out.set(value, filled);
      filled += value.length;
    } else {
      chunks.push(value);
    }
    size += value.length;
    progress(value.length);
  }
  if (out && filled === out.length && !chunks.length) return out.buffer;
  const all = new Uint8Array(size);
  if (out) all.set(out.subarray(0, filled));
  let at = filled;
  for (const c of chunks) { all.set(c, at); at += c.length; }
  return all.buffer;
}

class Progress {
  constructor(total) { this.total = total; this.done = 0; el("progress").hidden = false; this.show(); }
  add(n) { this.done += n; this.show(); }
  show() {
    el("progress").max = this.total;
    el("progress").value = this.done;
    el("progress-text").textContent = `${(this.done / 1048576).toFixed(1)} / ${(this.total / 1048576).toFixed(1)} MiB`;
  }
  finish() { el("progress").hidden = true; el("progress-text").textContent = ""; }
}

function compile(gl, type, source) {
  const s = gl.createShader(type);
  gl.shaderSource(s, source);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("shader: " + gl.getShaderInfoLog(s));
  return s;
}

function program(gl, fs) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, FULLSCREEN_VS));
  gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, fs));
  gl.bindAttribLocation(p, 0, "aPos");
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error("program: " + gl.getProgramInfoLog(p));
  const u = {};
  for (let i = 0; i < gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS); i++) {
    const name = gl.getActiveUniform(p, i).name;
    u[name] = gl.getUniformLocation(p, name);
  }
  return { p, u };
}

function texture(gl, target = gl.TEXTURE_2D) {
  const t = gl.createTexture();
  gl.bindTexture(target, t);
  for (const k of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(target, k, gl.NEAREST);
  for (const k of [gl.TEXTURE_WRAP_S, gl.TEXTURE_WRAP_T]) gl.texParameteri(target, k, gl.CLAMP_TO_EDGE);
  return t;
}

// float16 bits -> value, for the U rows the page interpolates itself.
const HALF = (() => {
  const t = new Float32Array(65536);
  for (let h = 0; h < 65536; h++) {
    const sign = h & 0x8000 ? -1 : 1, e = (h >> 10) & 31, f = h & 1023;
    t[h] = e === 0 ? sign * f * 2 ** -24 : e === 31 ? (f ? NaN : sign * Infinity) : sign * (1 + f / 1024) * 2 ** (e - 15);
  }
  return t;
})();
// World units of the object along the texture's columns and rows (to find the level that matches the screen).
const EXTENT = { plane: [2, 2], cloth: [2, 2], sphere: [2 * Math.PI, Math.PI], cylinder: [Math.PI, 2] };
const EDGE_TIE = 1e-6; // as the shader's
const SHARED_PROGRAMS = 4; // shared-directions programs kept per BTF
const PREVIEW_DIV = 4; // the first frame, from the coarsest level, at a quarter of the resolution

// One BTF on the GPU: its textures, its radiance programs and its float framebuffer.
class GpuBTF {
  constructor(gl, meta, base) {
    this.gl = gl;
    this.meta = meta;
    this.base = base;
    this.levels = new Map(); // SV level index -> texture
    this.loading = new Map(); // SV level index -> promise of its texture
    this.level = null;       // the level of the last frame
    this.pixelProgram = null;
    this.sharedPrograms = new Map(); // source -> program, the most recently used last
  }

  // The per-pixel radiance program (compiled at its first use), or with `pairs` the shared program of
  // those direction pairs (the last SHARED_PROGRAMS are kept: a redraw of a state compiles nothing).
  program(pairs) {
    const gl = this.gl;
    if (!pairs) {
      this.pixelProgram ??= program(gl, radianceSource(this.meta.layers));
      return this.pixelProgram;
    }
    const source = radianceSource(this.meta.layers, pairs);
    let prog = this.sharedPrograms.get(source);
    this.sharedPrograms.delete(source);
    prog ??= program(gl, source);
    this.sharedPrograms.set(source, prog);
    for (const [key, old] of this.sharedPrograms) {
      if (this.sharedPrograms.size <= SHARED_PROGRAMS) break;
      gl.deleteProgram(old.p);
      this.sharedPrograms.delete(key);
    }
    return prog;
  }

  // The U texture, lookups and samples (once, however many loads ask).
  tables(progress) {
    this.tablesLoaded ??= this.loadTables(progress);
    return this.tablesLoaded;
  }

  async loadTables(progress) {
    const gl = this.gl, m = this.meta;
    const [u, vl, ll, vs, ls] = await Promise.all(
      ["U.bin", "views_lookup.bin", "lights_lookup.bin", "views_samples.bin", "lights_samples.bin"].map((f) =>
        fetchBytes(this.base + f, (n) => progress.add(n))));
    this.uHalf = new Uint16Array(u);
    this.lookup = { views: new Uint16Array(vl), lights: new Uint16Array(ll) };
    this.samples = { views: new Float32Array(vs), lights: new Float32Array(ls) };
    this.uTex = texture(gl);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA16F, m.u_width, m.u_height, 0, gl.RGBA, gl.HALF_FLOAT, this.uHalf);
    const lut = (table) => {
      const t = texture(gl);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA16UI, m.lookup_size, m.lookup_size, 0, gl.RGBA_INTEGER,
        gl.UNSIGNED_SHORT, table);
      return t;
    };
    const samples = (values, n) => {
      const t = texture(gl);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, n, 3, 0, gl.RGBA, gl.FLOAT, values);
      return t;
    };
    this.viewLut = lut(this.lookup.views);
    this.lightLut = lut(this.lookup.lights);
    this.viewSamples = samples(this.samples.views, m.n_views);
    this.lightSamples = samples(this.samples.lights, m.n_lights);
  }

  // The SV level that matches the view: the finest level with at least one texel per pixel where the object
  // faces the camera (texels: one per pixel at zoom 1, so level 0), or the URL's lod=N.
  targetLevel(state) {
    const m = this.meta, n = m.levels.length;
    if (state.lod !== "auto") return Math.min(n - 1, state.lod);
    let perPixel = 1 / state.zoom;
    if (state.geometry !== "texels") {
      const [ex, ey] = EXTENT[state.geometry];
      perPixel = (2 * state.tiles * Math.min(m.width / ex, m.height / ey)) / (state.size * state.zoom);
    }
    return Math.min(n - 1, Math.max(0, Math.floor(Math.log2(perPixel) + 1e-9)));
  }

  // The loaded level to draw the state from: the coarsest loaded one at or finer than its target, else the
  // finest loaded (a coarse frame while the target streams).
  drawLevel(state) {
    const target = this.targetLevel(state), loaded = [...this.levels.keys()];
    const fine = loaded.filter((l) => l <= target);
    return fine.length ? Math.max(...fine) : Math.min(...loaded);
  }

  hasLevelFor(state) {
    return this.drawLevel(state) <= this.targetLevel(state);
  }

  // SV level `index` as an RGBA16F texture array (once, however many loads ask).
  loadLevel(index, progress) {
    if (!this.loading.has(index)) this.loading.set(index, this.fetchLevel(index, progress));
    return this.loading.get(index);
  }

  async fetchLevel(index, progress) {
    const gl = this.gl, lv = this.meta.levels[index];
    const data = await fetchBytes(this.base + lv.file, (n) => progress.add(n));
    const t = texture(gl, gl.TEXTURE_2D_ARRAY);
    gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGBA16F, lv.width, lv.height, this.meta.layers, 0, gl.RGBA,
      gl.HALF_FLOAT, new Uint16Array(data));
    this.levels.set(index, t);
  }

  // Indices and weights of direction d over the view or light sampling ("views", "lights"): the shader's
  // weightsOf in double precision, so Sampling.interpolation_weights (nearest: largest dot product).
  weights(which, d, nearest) {
    const m = this.meta, n = m[which].count, nHull = m[which].hull_edges, size = m.lookup_size;
    const s = this.samples[which], lut = this.lookup[which];
    const q = normalize(d);
    if (nearest || nHull === 0) {
      let best = -2, bi = 0;
      for (let i = 0; i < n; i++) {
        const o = 4 * (n + i), c = q[0] * s[o] + q[1] * s[o + 1] + q[2] * s[o + 2];
        if (c > best) { best = c; bi = i; }
      }
      return [[bi, 0, 0], [1, 0, 0]];
    }
    const r = Math.acos(Math.min(1, Math.max(-1, q[2]))) / (0.5 * Math.PI), len = Math.hypot(q[0], q[1]);
    const p = len > 1e-12 ? [(r * q[0]) / len, (r * q[1]) / len] : [0, 0];
    const cellOf = (x) => Math.min(size - 1, Math.max(0, Math.floor((x * 0.5 + 0.5) * size)));
    const clampCell = (x) => Math.min(size - 1, Math.max(0, x));
    const cx = cellOf(p[0]), cy = cellOf(p[1]);
    const disk = (i) => [s[4 * i], s[4 * i + 1]];
    const finish = (idx, w) => {
      w = w.map((x) => (x < 1e-9 ? 0 : x));
      const sum = w[0] + w[1] + w[2];
      return [idx, w.map((x) => x / sum)];
    };
    for (let k = 0; k < 9; k++) {
      const x = clampCell(cx + (k === 0 ? 0 : ((k - 1) % 3) - 1));
      const y = clampCell(cy + (k === 0 ? 0 : Math.floor((k - 1) / 3) - 1));
      const e = 4 * (y * size + x);
      if (lut[e + 3] !== 0) continue;
      const idx = [lut[e], lut[e + 1], lut[e + 2]];
      const [a, b, c] = idx.map(disk);
      const det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]);
      const wb = ((p[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (p[1] - a[1])) / det;
      const wc = ((b[0] - a[0]) * (p[1] - a[1]) - (p[0] - a[0]) * (b[1] - a[1])) / det;
      const bary = [1 - wb - wc, wb, wc];
      if (Math.min(...bary) >= -1e-6) return finish(idx, bary.map((x) => Math.max(0, x)));
    }
    // Outside the hull: the nearest hull edge (ties as the shader's).
    let best = Infinity, bestClamped = true, idx = [0, 0, 0], w = [1, 0, 0];
    for (let h = 0; h < nHull; h++) {
      const o = 4 * (2 * n + h), i0 = s[o], i1 = s[o + 1];
      const a = disk(i0), bb = disk(i1), ab = [bb[0] - a[0], bb[1] - a[1]];
      const sp = ((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / (ab[0] * ab[0] + ab[1] * ab[1]);
      const t = Math.min(1, Math.max(0, sp));
      const dist = Math.hypot(p[0] - a[0] - t * ab[0], p[1] - a[1] - t * ab[1]);
      const clamped = sp !== t;
      if (dist < best - EDGE_TIE || (dist < best + EDGE_TIE && bestClamped && !clamped)) {
        best = dist;
        bestClamped = clamped;
        idx = [i0, i1, 0];
        w = [1 - t, t, 0];
      }
    }
    return finish(idx, w);
  }

  // The direction pairs of non-zero weight for one local view and light, [{weight, rows}], rows the pair's
  // U texels (half floats, as the U texture) as a Float32Array of 3 * 4 * layers (channel-major).
  sharedPairs(view, light, nearest) {
    const m = this.meta, n = 12 * m.layers, pairs = [];
    if (view[2] <= 0 || light[2] <= 0) return pairs;
    const [iv, wv] = this.weights("views", view, nearest), [il, wl] = this.weights("lights", light, nearest);
    for (let a = 0; a < 3; a++) {
      for (let b = 0; b < 3; b++) {
        const weight = wv[a] * wl[b];
        if (!(weight > 0)) continue;
        const pair = iv[a] * m.n_lights + il[b];
        const row = Math.floor(pair / m.u_pairs_per_row), col = (pair % m.u_pairs_per_row) * 3 * m.layers;
        const start = 4 * (row * m.u_width + col), rows = new Float32Array(n);
        for (let j = 0; j < n; j++) rows[j] = HALF[this.uHalf[start + j]];
        pairs.push({ weight, rows });
      }
    }
    return pairs;
  }

  // Draw linear radiance into this BTF's float framebuffer of w x h pixels.
  // `div`: pixels of the view per pixel drawn (a preview at 1 / div of the resolution in each direction).
  render(state, w, h, div = 1) {
    const gl = this.gl, m = this.meta;
    const view = dirOf(state.view), light = state.follow ? view : dirOf(state.light);
    // texels: the URL's directions are every pixel's local ones; plane: its sample frame is the world's.
    const shared = state.shader === "auto" && (state.geometry === "texels" || state.geometry === "plane");
    const prog = this.program(shared ? this.sharedPairs(view, light, state.interp === "nearest") : null);
    const u = prog.u;
    if (!this.fbo || this.fboW !== w || this.fboH !== h) {
      if (this.fbo) { gl.deleteFramebuffer(this.fbo); gl.deleteTexture(this.fboTex); }
      this.fboTex = texture(gl);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, w, h, 0, gl.RGBA, gl.FLOAT, null);
      this.fbo = gl.createFramebuffer();
      gl.bindFramebuffer(gl.FRAMEBUFFER, this.fbo);
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, this.fboTex, 0);
      if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) {
        throw new Error("this browser cannot render to float framebuffers (EXT_color_buffer_float)");
      }
      this.fboW = w;
      this.fboH = h;
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.fbo);
    gl.viewport(0, 0, w, h);
    gl.useProgram(prog.p);
    const bind = (unit, target, tex, name) => {
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(target, tex);
      gl.uniform1i(u[name], unit);
    };
    bind(0, gl.TEXTURE_2D, this.uTex, "uU");
    this.level = this.drawLevel(state);
    bind(1, gl.TEXTURE_2D_ARRAY, this.levels.get(this.level), "uSV");
    bind(2, gl.TEXTURE_2D, this.viewLut, "uViewLut");
    bind(3, gl.TEXTURE_2D, this.lightLut, "uLightLut");
    bind(4, gl.TEXTURE_2D, this.viewSamples, "uViewSamples");
    bind(5, gl.TEXTURE_2D, this.lightSamples, "uLightSamples");
    const lv = m.levels[this.level];
    const [right, up] = cameraBasis(view);
    gl.uniform1i(u.uNViews, m.n_views);
    gl.uniform1i(u.uNLights, m.n_lights);
    gl.uniform1i(u.uViewHull, m.views.hull_edges);
    gl.uniform1i(u.uLightHull, m.lights.hull_edges);
    gl.uniform1i(u.uLutSize, m.lookup_size);
    gl.uniform1i(u.uPairsPerRow, m.u_pairs_per_row);
    gl.uniform2i(u.uTexSize, m.width, m.height);
    gl.uniform2i(u.uLevelSize, lv.width, lv.height);
    gl.uniform1f(u.uEps, m.eps);
    gl.uniform1i(u.uGeometry, GEOMETRIES.indexOf(state.geometry));
    gl.uniform1i(u.uInterp, state.interp === "nearest" ? 0 : 1);
    gl.uniform3fv(u.uView, view);
    gl.uniform3fv(u.uLight, light);
    gl.uniform3fv(u.uRight, right);
    gl.uniform3fv(u.uUp, up);
    gl.uniform2f(u.uViewport, w, h);
    gl.uniform1f(u.uZoom, state.geometry === "texels" ? state.zoom / div : state.zoom);
    gl.uniform1f(u.uTiles, state.tiles);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
  }

  // numpy.percentile's linear interpolation of the luminance, as synthesis/render.py's auto_exposure.
  autoExposure(w, h) {
    const gl = this.gl, px = new Float32Array(w * h * 4);
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.fbo);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.FLOAT, px);
    const luma = new Float32Array(w * h);
    for (let i = 0; i < w * h; i++) {
      luma[i] = Math.fround(Math.fround(px[4 * i] * LUMA[0]) + Math.fround(px[4 * i + 1] * LUMA[1]) +
        Math.fround(px[4 * i + 2] * LUMA[2]));
    }
    luma.sort();
    const pos = (AUTO_PERCENTILE / 100) * (luma.length - 1), lo = Math.floor(pos);
    const level = luma[lo] + (luma[Math.min(lo + 1, luma.length - 1)] - luma[lo]) * (pos - lo);
    return level > 0 ? AUTO_WHITE / level : 1.0;
  }
}

class Viewer {
  constructor(index) {
    this.index = index;
    this.canvas = el("view");
    const gl = this.canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true, alpha: false });
    if (!gl) throw new Error("this browser has no WebGL2");
    if (!gl.getExtension("EXT_color_buffer_float")) throw new Error("this browser cannot render to float textures");
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    this.gl = gl;
    this.tri = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.tri);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 3, -1, -1, 3]), gl.STATIC_DRAW);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    this.composite = program(gl, COMPOSITE_FS);
    this.btfs = {};
    this.onePixel = new Uint8Array(4);
  }

  shown(state) {
    const ids = [state.btf];
    if (state.compare !== "none") ids.push(state.with);
    for (const i of ids) {
      if (!(i >= 0 && i < this.index.length && Number.isInteger(i))) {
        throw new Error(`btf=${i}: this server has BTFs 0 to ${this.index.length - 1}`);
      }
    }
    return ids;
  }

  // Load what the state needs: the tables of BTFs not yet loaded and their coarsest SV level, drawn at once
  // (a first frame), then each shown BTF's level that matches the view, drawn again (btfdomeReady).
  // btfdomeTiming's first_frame_ms and load_ms count from `t0` (the page's first load: from its navigation).
  async load(state, t0 = performance.now()) {
    const shown = this.shown(state), fresh = shown.filter((i) => !this.btfs[i]);
    const metas = await Promise.all(fresh.map((i) => fetch(this.index[i].meta).then((r) => r.json())));
    fresh.forEach((i, j) => {
      this.btfs[i] = new GpuBTF(this.gl, metas[j], this.index[i].meta.replace(/meta\.json$/, ""));
    });
    const gpus = [...new Set(shown.map((i) => this.btfs[i]))];
    const coarse = gpus.filter((g) => !g.levels.size);
    let total = 0;
    for (const g of gpus) {
      const m = g.meta, need = new Set(g.levels.size ? [] : [m.levels.length - 1]);
      if (!g.uTex) total += m.u_width * m.u_height * 8 + 2 * (m.lookup_size ** 2 * 8) + 48 * (m.n_views + m.n_lights);
      if (!g.hasLevelFor(state)) need.add(g.targetLevel(state));
      for (const l of need) total += m.levels[l].bytes;
    }
    const progress = new Progress(total);
    await Promise.all([
      ...gpus.map((g) => g.tables(progress)),
      ...coarse.map((g) => g.loadLevel(g.meta.levels.length - 1, progress)),
    ]);
    const more = gpus.some((g) => !g.hasLevelFor(state));
    // The finer levels are requested before the first frame is drawn, so that they stream meanwhile.
    const finer = gpus.map((g) => (g.hasLevelFor(state) ? null : g.loadLevel(g.targetLevel(state), progress)));
    if (coarse.length && more) {
      this.draw(state, false);
      window.btfdomeTiming.first_frame_ms = performance.now() - t0;
    }
    await Promise.all(finer);
    this.draw(state, true);
    if (coarse.length && !more) window.btfdomeTiming.first_frame_ms = performance.now() - t0;
    window.btfdomeTiming.load_ms = performance.now() - t0;
    progress.finish();
  }

  needsLoad(state) {
    return this.shown(state).some((i) => !this.btfs[i] || !this.btfs[i].hasLevelFor(state));
  }

  viewSize(state) {
    const m = this.btfs[state.btf].meta;
    if (state.geometry === "texels") return [Math.round(m.width * state.zoom), Math.round(m.height * state.zoom)];
    return [state.size, state.size];
  }

  // Draw the state; `final`: its SV level is in, so the frame is the state's (btfdomeReady). Otherwise a
  // preview from the loaded level, drawn at 1 / PREVIEW_DIV of the resolution (a frame costs per pixel).
  draw(state, final = true) {
    const gl = this.gl;
    const t0 = performance.now();
    const [w, h] = this.viewSize(state), div = final ? 1 : PREVIEW_DIV;
    const rw = Math.ceil(w / div), rh = Math.ceil(h / div);
    const ids = this.shown(state);
    const a = this.btfs[ids[0]], b = this.btfs[ids[1] ?? ids[0]];
    a.render(state, rw, rh, div);
    if (b !== a) b.render(state, rw, rh, div);
    const cw = state.compare === "side" ? 2 * w : w;
    if (this.canvas.width !== cw || this.canvas.height !== h) {
      this.canvas.width = cw;
      this.canvas.height = h;
      this.canvas.style.width = `${cw}px`;
      this.canvas.style.height = `${h}px`;
    }
    let exposure = Number(state.exposure);
    if (state.exposure === "auto") exposure = a.autoExposure(rw, rh);
    else if (!(exposure > 0)) exposure = a.meta.default_exposure;
    this.exposure = exposure;
    const c = this.composite;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.viewport(0, 0, cw, h);
    gl.useProgram(c.p);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, a.fboTex);
    gl.uniform1i(c.u.uA, 0);
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, b.fboTex);
    gl.uniform1i(c.u.uB, 1);
    gl.uniform1i(c.u.uMode, COMPARE.indexOf(state.compare));
    gl.uniform1f(c.u.uExposure, exposure);
    gl.uniform1f(c.u.uWipe, state.wipe);
    gl.uniform1f(c.u.uDiffGain, state.diffgain);
    gl.uniform1f(c.u.uViewWidth, w);
    gl.uniform1i(c.u.uDiv, div);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    // Reading one pixel waits for the frame (gl.finish need not), so frame_ms is the frame's real time.
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, this.onePixel);
    window.btfdomeTiming.frame_ms = performance.now() - t0;
    showState(state, this, final);
    if (final) requestAnimationFrame(() => { window.btfdomeReady = true; });
  }
}

function showState(state, viewer, final) {
  const fmt = (a) => `θ ${a[0].toFixed(1)}°, φ ${a[1].toFixed(1)}°`;
  const a = viewer.btfs[state.btf];
  const light = state.follow ? state.view : state.light;
  el("angles").textContent = `view ${fmt(state.view)} · light ${fmt(light)}`;
  el("info").textContent = `${a.meta.name}: ${a.meta.width}×${a.meta.height} texels, k = ${a.meta.components}, ` +
    `level ${a.level}${final ? "" : " (loading finer levels)"} · exposure ${viewer.exposure.toPrecision(3)} · ` +
    `frame ${window.btfdomeTiming.frame_ms.toFixed(0)} ms`;
  window.btfdomeState = { ...state, exposure_used: viewer.exposure, level: a.level };
}

function bindControls(viewer, state) {
  const redraw = () => {
    window.btfdomeReady = false;
    writeState(state);
    if (viewer.needsLoad(state)) viewer.load(state).catch(fail);
    else requestAnimationFrame(() => { try { viewer.draw(state); } catch (e) { fail(e); } });
    syncControls(state);
  };
  const names = viewer.index.map((b, i) => `<option value="${i}">${i}: ${b.name.replace(/[<>&"]/g, "")}</option>`);
  el("btf").innerHTML = names.join("");
  el("with").innerHTML = names.join("");
  const on = (id, ev, f) => el(id).addEventListener(ev, (e) => { f(e.target); redraw(); });
  on("geometry", "change", (t) => { state.geometry = t.value; });
  on("btf", "change", (t) => { state.btf = Number(t.value); });
  on("with", "change", (t) => { state.with = Number(t.value); });
  on("compare", "change", (t) => { state.compare = t.value; });
  on("interp", "change", (t) => { state.interp = t.value; });
  on("follow", "change", (t) => { state.follow = t.checked; });
  on("tiles", "change", (t) => { state.tiles = Math.max(0.25, Number(t.value) || 1); });
  on("exposure", "input", (t) => { state.exposure = String(+(2 ** Number(t.value)).toPrecision(4)); });
  on("wipe", "input", (t) => { state.wipe = Number(t.value); });
  on("light-theta", "input", (t) => { state.light[0] = Number(t.value); });
  on("light-phi", "input", (t) => { state.light[1] = Number(t.value); });
  // Drag turns the object (the view direction); shift-drag or the right button moves the light.
  let last = null;
  viewer.canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  viewer.canvas.addEventListener("pointerdown", (e) => {
    last = [e.clientX, e.clientY, e.shiftKey || e.button === 2];
    viewer.canvas.setPointerCapture(e.pointerId);
  });
  viewer.canvas.addEventListener("pointerup", () => { last = null; });
  viewer.canvas.addEventListener("pointermove", (e) => {
    if (!last) return;
    const dx = e.clientX - last[0], dy = e.clientY - last[1];
    const target = last[2] && !state.follow ? state.light : state.view;
    target[0] = Math.min(89, Math.max(0, target[0] + dy * 0.3));
    target[1] = (((target[1] - dx * 0.5) % 360) + 360) % 360;
    last = [e.clientX, e.clientY, last[2]];
    redraw();
  });
  syncControls(state);
  return redraw;
}

function syncControls(state) {
  el("geometry").value = state.geometry;
  el("btf").value = state.btf;
  el("with").value = state.with;
  el("compare").value = state.compare;
  el("interp").value = state.interp;
  el("follow").checked = state.follow;
  el("tiles").value = state.tiles;
  el("light-theta").value = state.light[0];
  el("light-phi").value = state.light[1];
  el("with-label").hidden = state.compare === "none";
  el("wipe-label").hidden = state.compare !== "wipe";
  const e = Number(state.exposure);
  if (e > 0) el("exposure").value = Math.log2(e);
}

function fail(e) {
  window.btfdomeError = String(e.message || e);
  el("error").textContent = window.btfdomeError;
  el("error").hidden = false;
}

async function main() {
  try {
    const site = await (await fetch("btfdome-site.json")).json();
    const opening = site.opening || {};  // what the page opens with where the URL does not say
    const state = parseState(opening);
    const viewer = new Viewer(site.btfs);
    window.btfdomeViewer = viewer;
    const redraw = bindControls(viewer, state);
    await viewer.load(state, 0);
    writeState(state);
    // Another state without reloading the page (tests and benchmarks): btfdomeSet("?view=...").
    window.btfdomeSet = (search) => {
      window.btfdomeReady = false;
      history.replaceState(null, "", search);
      try { Object.assign(state, parseState(opening)); } catch (e) { fail(e); return; }
      redraw();
    };
  } catch (e) {
    fail(e);
  }
}

// Mean frame time (ms) of n redraws of the current state, for benchmarks.
window.btfdomeBench = (n) => {
  const v = window.btfdomeViewer, s = parseState();
  const t0 = performance.now();
  for (let i = 0; i < n; i++) v.draw(s);
  return (performance.now() - t0) / n;
};

main();
