// GLSL ES 3.00 sources of the viewer. RADIANCE_FS reconstructs linear radiance per pixel into a float
// framebuffer; COMPOSITE_FS applies exposure and the sRGB transfer (as synthesis/render.py's tonemap)
// and lays out one BTF, two side by side, a wipe or their difference.
"use strict";

const FULLSCREEN_VS = `#version 300 es
in vec2 aPos;
void main() { gl_Position = vec4(aPos, 0.0, 1.0); }`;

// LAYERS (components / 4, rounded up) is defined per BTF when the program is compiled, and SHARED where
// every pixel has the same local directions (geometry texels and plane): then the page interpolates the
// directions once and compiles the frame's U rows into radiance() (sharedRadiance below).
const RADIANCE_FS_TEMPLATE = `
precision highp float;
precision highp int;
precision highp sampler2DArray;
precision highp usampler2D;

uniform sampler2D uU;            // U: RGBA16F; pair p = v * nLights + l at row p / uPairsPerRow,
                                 // column (p % uPairsPerRow) * 3 * LAYERS + c * LAYERS + q
uniform sampler2DArray uSV;      // SV: RGBA16F, components 4q..4q+3 in layer q
uniform usampler2D uViewLut, uLightLut;      // disk cell -> (i0, i1, i2, kind)
uniform sampler2D uViewSamples, uLightSamples; // row 0: disk coordinates, 1: unit vectors, 2: hull edges
uniform int uNViews, uNLights, uViewHull, uLightHull, uLutSize, uPairsPerRow;
uniform ivec2 uTexSize;          // full-resolution texels (width, height)
uniform ivec2 uLevelSize;        // texels of the loaded SV level
uniform float uEps;
uniform int uGeometry;           // 0 texels, 1 plane, 2 sphere, 3 cylinder, 4 cloth
uniform int uInterp;             // 0 nearest sample, 1 interpolated
uniform vec3 uView, uLight;      // camera and light directions (world = sample frame of the plane)
uniform vec3 uRight, uUp;        // orthographic camera basis
uniform vec2 uViewport;          // pixels of this view
uniform float uZoom, uTiles;
out vec4 outColor;

const float PI = 3.14159265358979;
const float EDGE_TIE = 1e-6;

vec2 diskOf(vec3 d) {
  d = normalize(d);
  float r = acos(clamp(d.z, -1.0, 1.0)) / (0.5 * PI);
  float l = length(d.xy);
  return l > 1e-12 ? r * d.xy / l : vec2(0.0);
}

// Indices and weights over a sampling, as btfcore.directions.Sampling.interpolation_weights
// (nearest: the sample of largest dot product, weight 1).
void weightsOf(vec3 d, usampler2D lut, sampler2D samples, int n, int nHull, out ivec3 idx, out vec3 w) {
  if (uInterp == 0 || nHull == 0) {
    vec3 q = normalize(d);
    float best = -2.0;
    int bi = 0;
    for (int i = 0; i < n; i++) {
      float c = dot(q, texelFetch(samples, ivec2(i, 1), 0).xyz);
      if (c > best) { best = c; bi = i; }
    }
    idx = ivec3(bi, 0, 0);
    w = vec3(1.0, 0.0, 0.0);
    return;
  }
  vec2 p = diskOf(d);
  ivec2 cell = clamp(ivec2(floor((p * 0.5 + 0.5) * float(uLutSize))), ivec2(0), ivec2(uLutSize - 1));
  // The triangle of the cell, or of a neighbouring cell, that holds p; outside them all, the nearest
  // hull edge (as Sampling.interpolation_weights outside the hull: the first of equally near edges).
  for (int n = 0; n < 9; n++) {
    ivec2 c = clamp(cell + ivec2(n == 0 ? 0 : (n - 1) % 3 - 1, n == 0 ? 0 : (n - 1) / 3 - 1), ivec2(0),
                    ivec2(uLutSize - 1));
    uvec4 e = texelFetch(lut, c, 0);
    if (e.w != 0u) continue;
    ivec3 ci = ivec3(e.xyz);
    vec2 a = texelFetch(samples, ivec2(ci.x, 0), 0).xy;
    vec2 b = texelFetch(samples, ivec2(ci.y, 0), 0).xy;
    vec2 cc = texelFetch(samples, ivec2(ci.z, 0), 0).xy;
    float det = (b.x - a.x) * (cc.y - a.y) - (cc.x - a.x) * (b.y - a.y);
    float wb = ((p.x - a.x) * (cc.y - a.y) - (cc.x - a.x) * (p.y - a.y)) / det;
    float wc = ((b.x - a.x) * (p.y - a.y) - (p.x - a.x) * (b.y - a.y)) / det;
    vec3 bary = vec3(1.0 - wb - wc, wb, wc);
    if (min(bary.x, min(bary.y, bary.z)) >= -1e-6) {
      idx = ci;
      w = max(bary, vec3(0.0));
      w = mix(w, vec3(0.0), lessThan(w, vec3(1e-9)));
      w /= (w.x + w.y + w.z);
      return;
    }
  }
  // Near a hull vertex the vertex's two edges are equally near in float32; the one whose projection is
  // not clamped to the vertex is the nearer in exact arithmetic.
  float best = 1e30;
  bool bestClamped = true;
  for (int h = 0; h < nHull; h++) {
    ivec2 edge = ivec2(texelFetch(samples, ivec2(h, 2), 0).xy);
    vec2 a = texelFetch(samples, ivec2(edge.x, 0), 0).xy;
    vec2 ab = texelFetch(samples, ivec2(edge.y, 0), 0).xy - a;
    float s = dot(p - a, ab) / dot(ab, ab);
    float t = clamp(s, 0.0, 1.0);
    float dist = length(p - a - t * ab);
    bool clamped = s != t;
    if (dist < best - EDGE_TIE || (dist < best + EDGE_TIE && bestClamped && !clamped)) {
      best = dist;
      bestClamped = clamped;
      idx = ivec3(edge, 0);
      w = vec3(1.0 - t, t, 0.0);
    }
  }
  w = mix(w, vec3(0.0), lessThan(w, vec3(1e-9)));
  w /= (w.x + w.y + w.z);
}


// The texel of the loaded SV level under texel (col, row) of the full-resolution grid (wrapping).
ivec2 levelTexel(vec2 texel) {
  ivec2 px = ivec2(floor(texel * vec2(uLevelSize) / vec2(uTexSize)));
  return ((px % uLevelSize) + uLevelSize) % uLevelSize;
}

#ifdef SHARED
SHARED_RADIANCE
#else
// Linear RGB at texel (col, row) of the full-resolution grid for local view and light directions.
vec3 radiance(vec2 texel, vec3 v, vec3 l) {
  ivec3 iv, il;
  vec3 wv, wl;
  weightsOf(v, uViewLut, uViewSamples, uNViews, uViewHull, iv, wv);
  weightsOf(l, uLightLut, uLightSamples, uNLights, uLightHull, il, wl);
  ivec2 px = levelTexel(texel);
  ivec2 pairs[9];  // where the pair's 3 * LAYERS texels start in the U texture
  float pw[9];
  vec3 logv[9];
  for (int a = 0; a < 3; a++) for (int b = 0; b < 3; b++) {
    int s = a * 3 + b;
    int pair = iv[a] * uNLights + il[b];
    pairs[s] = ivec2((pair % uPairsPerRow) * 3 * LAYERS, pair / uPairsPerRow);
    pw[s] = wv[a] * wl[b];
    logv[s] = vec3(0.0);
  }
  for (int q = 0; q < LAYERS; q++) {
    vec4 sv = texelFetch(uSV, ivec3(px, q), 0);
    for (int s = 0; s < 9; s++) {
      if (pw[s] <= 0.0) continue;
      ivec2 at = pairs[s] + ivec2(q, 0);
      logv[s] += vec3(dot(texelFetch(uU, at, 0), sv), dot(texelFetch(uU, at + ivec2(LAYERS, 0), 0), sv),
                      dot(texelFetch(uU, at + ivec2(2 * LAYERS, 0), 0), sv));
    }
  }
  vec3 rgb = vec3(0.0);
  for (int s = 0; s < 9; s++) if (pw[s] > 0.0) rgb += pw[s] * (exp(logv[s]) - uEps);
  return rgb;
}
#endif

// Cloth: a sheet over [-1, 1]^2 folded along x, height CLOTH_A * sin(CLOTH_F * x).
const float CLOTH_A = 0.12, CLOTH_F = 2.5 * PI;
float clothZ(float x) { return CLOTH_A * sin(CLOTH_F * x); }

void main() {
  vec2 frag = gl_FragCoord.xy;
  if (uGeometry == 0) {
    // One texel per pixel at zoom 1, row 0 at the top; the URL's view and light for every texel.
    vec2 texel = vec2(floor(frag.x / uZoom), floor((uViewport.y - frag.y) / uZoom));
    outColor = vec4(radiance(texel + 0.5, uView, uLight), 1.0);
    return;
  }
  vec2 ndc = (frag / uViewport) * 2.0 - 1.0;
  ndc.x *= uViewport.x / uViewport.y;
  vec3 origin = (ndc.x * uRight + ndc.y * uUp) / uZoom + 3.0 * uView;
  vec3 dir = -uView;
  vec3 n, tangent, p;
  vec2 uv;  // texture coordinates in tiles: [0, 1) spans the texture once
  bool hit = false;
  if (uGeometry == 1 && dir.z < -1e-6) {
    p = origin + (origin.z / -dir.z) * dir;
    hit = abs(p.x) <= 1.0 && abs(p.y) <= 1.0;
    n = vec3(0.0, 0.0, 1.0);
    tangent = vec3(1.0, 0.0, 0.0);
    uv = vec2((p.x + 1.0) * 0.5, (1.0 - p.y) * 0.5);
#ifndef SHARED  // the shared program draws texels and the plane only
  } else if (uGeometry == 2) {
    float b = dot(origin, dir), c = dot(origin, origin) - 1.0, disc = b * b - c;
    if (disc >= 0.0) {
      p = origin + (-b - sqrt(disc)) * dir;
      hit = true;
      n = normalize(p);
      float lon = atan(n.x, n.z), lat = asin(clamp(n.y, -1.0, 1.0));
      tangent = vec3(cos(lon), 0.0, -sin(lon));
      uv = vec2(lon / (2.0 * PI) + 0.5, 0.5 - lat / PI);
    }
  } else if (uGeometry == 3) {
    // As synthesis.render.render_cylinder: axis y, radius 1, the texture's width spans half the
    // circumference (0 facing +z at its middle column), its height the cylinder's.
    float a = dir.x * dir.x + dir.z * dir.z;
    float b = 2.0 * (origin.x * dir.x + origin.z * dir.z);
    float c = origin.x * origin.x + origin.z * origin.z - 1.0;
    float disc = b * b - 4.0 * a * c;
    if (a > 1e-9 && disc >= 0.0) {
      p = origin + ((-b - sqrt(disc)) / (2.0 * a)) * dir;
      hit = abs(p.y) <= 1.0;
      float angle = atan(p.x, p.z);
      n = vec3(sin(angle), 0.0, cos(angle));
      tangent = vec3(cos(angle), 0.0, -sin(angle));
      uv = vec2(angle / PI + 0.5, (1.0 - p.y) * 0.5);
    }
  } else if (uGeometry == 4 && dir.z < -1e-6) {
    // March from the slab's top to its bottom, then refine the crossing by bisection.
    float t0 = (origin.z - CLOTH_A) / -dir.z, t1 = (origin.z + CLOTH_A) / -dir.z;
    float prev = t0;
    for (int i = 1; i <= 64 && !hit; i++) {
      float t = mix(t0, t1, float(i) / 64.0);
      vec3 q = origin + t * dir;
      if (q.z <= clothZ(q.x)) {
        float lo = prev, hi = t;
        for (int j = 0; j < 20; j++) {
          float m = 0.5 * (lo + hi);
          vec3 r = origin + m * dir;
          if (r.z <= clothZ(r.x)) hi = m; else lo = m;
        }
        p = origin + hi * dir;
        hit = abs(p.x) <= 1.0 && abs(p.y) <= 1.0;
        float slope = CLOTH_A * CLOTH_F * cos(CLOTH_F * p.x);
        n = normalize(vec3(-slope, 0.0, 1.0));
        tangent = normalize(vec3(1.0, 0.0, slope));
        uv = vec2((p.x + 1.0) * 0.5, (1.0 - p.y) * 0.5);
      }
      prev = t;
    }
#endif
  }
  if (!hit) { outColor = vec4(0.0); return; }
  vec3 bitangent = cross(n, tangent);
  mat3 toLocal = transpose(mat3(tangent, bitangent, n));
  vec3 v = toLocal * uView, l = toLocal * uLight;
  if (v.z <= 0.0 || l.z <= 0.0) { outColor = vec4(0.0, 0.0, 0.0, 1.0); return; }
  vec2 texel = fract(uv * uTiles) * vec2(uTexSize);
  outColor = vec4(radiance(texel, v, l), 1.0);
}`;

// A float as a GLSL literal (exact: the shortest decimal that reads back as the same double).
const glslFloat = (x) => { const t = String(x); return /[.e]/.test(t) ? t : t + ".0"; };

// The shared program's radiance for one frame's direction pairs [{weight, rows}] (rows: Float32Array of
// 3 * 4 * layers, channel-major, as a pair's U texels): the U rows are compiled into the program as
// constants. SwiftShader reads a uniform block or a texture lane by lane, about 30 ns per vec4 and pixel;
// constants cost nothing, and the program's compilation (about a second) is less than the loads of a
// 512 x 512 frame at k = 64 (about 4 CPU seconds).
function sharedRadiance(layers, pairs) {
  const lines = ["vec3 radiance(vec2 texel, vec3 v, vec3 l) {", "  ivec2 px = levelTexel(texel);"];
  for (let q = 0; q < layers; q++) lines.push(`  vec4 sv${q} = texelFetch(uSV, ivec3(px, ${q}), 0);`);
  lines.push("  vec3 rgb = vec3(0.0);");
  for (const { weight, rows } of pairs) {
    const sum = (c) => [...Array(layers).keys()].map((q) => {
      const at = 4 * (c * layers + q), v = [0, 1, 2, 3].map((i) => glslFloat(rows[at + i])).join(", ");
      return `dot(vec4(${v}), sv${q})`;
    }).join(" + ");
    lines.push(`  rgb += ${glslFloat(weight)} * (exp(vec3(${sum(0)}, ${sum(1)}, ${sum(2)})) - uEps);`);
  }
  lines.push("  return rgb;", "}");
  return lines.join("\n");
}

// The radiance program's source for a BTF of `layers` RGBA layers; with `pairs`, the shared program.
function radianceSource(layers, pairs = null) {
  const defines = `#version 300 es\n#define LAYERS ${layers}\n${pairs ? "#define SHARED\n" : ""}`;
  return defines + RADIANCE_FS_TEMPLATE.replace("SHARED_RADIANCE", pairs ? sharedRadiance(layers, pairs) : "");
}

const COMPOSITE_FS = `#version 300 es
precision highp float;
uniform sampler2D uA, uB;
uniform int uMode;        // 0 one BTF, 1 side by side, 2 wipe, 3 difference |A - B|
uniform float uExposure, uWipe, uDiffGain;
uniform float uViewWidth;  // pixels of one view (the left half in side-by-side mode)
uniform int uDiv;          // pixels of the view per radiance pixel (a preview: more than 1)
out vec4 outColor;

vec3 srgb(vec3 x) {
  x = clamp(x, 0.0, 1.0);
  return mix(1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, 12.92 * x, lessThanEqual(x, vec3(0.0031308)));
}

void main() {
  ivec2 px = ivec2(gl_FragCoord.xy);
  vec4 c;
  if (uMode == 1) {
    c = px.x < int(uViewWidth) ? texelFetch(uA, px / uDiv, 0)
                               : texelFetch(uB, (px - ivec2(int(uViewWidth), 0)) / uDiv, 0);
  } else if (uMode == 2) {
    c = gl_FragCoord.x < uWipe * uViewWidth ? texelFetch(uA, px / uDiv, 0) : texelFetch(uB, px / uDiv, 0);
  } else if (uMode == 3) {
    vec4 a = texelFetch(uA, px / uDiv, 0), b = texelFetch(uB, px / uDiv, 0);
    c = vec4(abs(a.rgb - b.rgb) * uDiffGain, max(a.a, b.a));
  } else {
    c = texelFetch(uA, px / uDiv, 0);
  }
  outColor = c.a > 0.0 ? vec4(srgb(c.rgb * uExposure), 1.0) : vec4(0.18, 0.18, 0.2, 1.0);
}`;
