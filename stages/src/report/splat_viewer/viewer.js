// The UrbanGS splat viewer: draws window.URBANGS_SPLATS (see splat_viewer.rs
// for the format) with WebGL2, following our CPU renderer's conventions so a
// view from a dataset camera is the renderer's image:
// * COLMAP world-to-camera pose, OpenCV camera frame (x right, y down,
//   z forward), pinhole intrinsics fx, fy, cx, cy, pixel centres at +0.5;
// * EWA projection with gsplat's field-of-view clamp, 0.3 px² dilation,
//   alpha = min(0.99, o·exp(−σ)), skipped below 1/255, screen extent
//   min(3.33, √(2 ln(255 o))) standard deviations per axis;
// * colour = SH(direction camera centre → mean) + 0.5, clamped at 0;
// * Gaussians composited in order of their mean's camera z (ties by index).
// The renderer composites front to back and stops at transmittance 1e-4; here
// the same order is blended back to front, which differs only below that.
//
// The order and the view's SH colours are computed in a Web Worker (made from
// a blob: URL, which file:// pages allow). Splats are drawn as indexed quads
// whose vertex ids look up the sorted order in a texture, not instanced:
// software WebGL (SwiftShader) runs each instance as its own small draw,
// which is many times slower. window.urbangsViewer is the hook for tests and
// scripts (docs/viewer.md).
(function () {
  'use strict';

  const NEAR = 0.01; // the renderer's near plane for Gaussian means
  const TEX_W = 2048;
  // Frames drawn while the view moves (and the first one) cover a fraction
  // of the canvas's pixels, scaled up: fill rate bounds a software or small
  // GPU, and a moving picture needs frames more than pixels. The first frame
  // has PREVIEW_PIXELS; moving frames adapt their fraction towards
  // MOTION_MS a frame; SETTLE_MS after the last change the full resolution
  // follows.
  const PREVIEW_PIXELS = 320 * 240;
  const MOTION_MS = 60;
  const SETTLE_MS = 200;
  const MIN_FRACTION = 0.125;
  const root = document.getElementById('splat-viewer');
  const DATA = window.URBANGS_SPLATS;
  let resolveReady, rejectReady;
  const api = {
    ready: new Promise((res, rej) => { resolveReady = res; rejectReady = rej; }),
  };
  // A page without WebGL2 shows why in the status line; that is not an error
  // worth a console message, so the rejection is handled here as well.
  api.ready.catch(() => {});
  window.urbangsViewer = api;
  if (!root || !DATA) {
    rejectReady(new Error('no splat viewer on this page'));
    return;
  }
  const canvas = root.querySelector('.sv-canvas');
  const statusLine = root.querySelector('.sv-status');
  const ui = {
    camera: root.querySelector('.sv-camera'),
    mode: root.querySelector('.sv-mode'),
    colour: root.querySelector('.sv-colour'),
    splats: root.querySelector('.sv-splats'),
    frusta: root.querySelector('.sv-frusta'),
    mesh: root.querySelector('.sv-mesh'),
    overview: root.querySelector('.sv-overview'),
  };
  const fail = (e) => {
    statusLine.textContent = 'viewer: ' + e.message;
    rejectReady(e);
  };

  // ---- small 3-vector / row-major 3×3 helpers ----
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
  const unit = (a) => scale(a, 1 / (Math.hypot(a[0], a[1], a[2]) || 1));
  const row = (R, i) => [R[3 * i], R[3 * i + 1], R[3 * i + 2]];
  const mulRv = (R, v) => [dot(row(R, 0), v), dot(row(R, 1), v), dot(row(R, 2), v)];
  const mulRtv = (R, v) => add(add(scale(row(R, 0), v[0]), scale(row(R, 1), v[1])), scale(row(R, 2), v[2]));
  // Rotation by `angle` about unit `axis` (Rodrigues), row-major.
  function axisAngle(axis, angle) {
    const [x, y, z] = axis, c = Math.cos(angle), s = Math.sin(angle), k = 1 - c;
    return [c + x * x * k, x * y * k - z * s, x * z * k + y * s,
      y * x * k + z * s, c + y * y * k, y * z * k - x * s,
      z * x * k - y * s, z * y * k + x * s, c + z * z * k];
  }
  // The camera turned rigidly by world rotation Q: its axes (rows) rotate.
  const turned = (R, Q) => [...mulRv(Q, row(R, 0)), ...mulRv(Q, row(R, 1)), ...mulRv(Q, row(R, 2))];
  // World-to-camera rotation looking from `eye` at `target`.
  function lookAt(eye, target, up) {
    const f = unit(sub(target, eye));
    let r = cross(f, up);
    if (Math.hypot(...r) < 1e-9) r = cross(f, Math.abs(f[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0]);
    r = unit(r);
    return [...r, ...cross(f, r), ...f];
  }

  // ---- the data ----
  function bytesOf(b64) {
    if (typeof Uint8Array.fromBase64 === 'function') return Uint8Array.fromBase64(b64);
    const s = atob(b64), u = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return u;
  }
  // The data buffer from its base64 pieces (each decodes on its own).
  function joined(pieces) {
    const parts = pieces.map(bytesOf), out = new Uint8Array(parts.reduce((n, p) => n + p.length, 0));
    let at = 0;
    for (const p of parts) { out.set(p, at); at += p.length; }
    return out;
  }
  function section(bytes, T, name) {
    const [at, len] = DATA.sections[name];
    return new T(bytes.buffer, bytes.byteOffset + at, len / T.BYTES_PER_ELEMENT);
  }

  // Per Gaussian, three RGBA32F texels: (mean, opacity), (Σxx, Σxy, Σxz,
  // Σyy), (Σyz, Σzz, block colour packed as r + 256 g + 65536 b or −1,
  // valid). The SH coefficients go to the sort worker, which computes the
  // colours of each view.
  function decode(texW, bytes, means) {
    const n = DATA.count;
    const ls = section(bytes, Uint16Array, 'log_scales');
    const qs = section(bytes, Int16Array, 'quats');
    const op = section(bytes, Uint16Array, 'opacity');
    const blocks = DATA.sections.blocks ? section(bytes, Uint16Array, 'blocks') : null;
    const geo = new Float32Array(Math.ceil(3 * n / texW) * texW * 4);
    const [l0, l1] = DATA.log_scale_range;
    const colours = (DATA.block_colours || []).map((c) => c[0] + 256 * c[1] + 65536 * c[2]);
    for (let i = 0; i < n; i++) {
      const s = [0, 1, 2].map((a) => Math.exp(l0 + ls[3 * i + a] * (l1 - l0) / 65535));
      let [w, x, y, z] = [0, 1, 2, 3].map((a) => qs[4 * i + a] / 32767);
      const qn = Math.hypot(w, x, y, z);
      const g = 12 * i;
      geo[g] = means[3 * i]; geo[g + 1] = means[3 * i + 1]; geo[g + 2] = means[3 * i + 2];
      geo[g + 3] = op[i] / 65535;
      if (qn > 0) {
        w /= qn; x /= qn; y /= qn; z /= qn;
        // Columns of R are the local axes (as the renderer's rotation()).
        const R = [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
          2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
          2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)];
        // Σ = R diag(s²) Rᵀ
        const c = (a, b) => R[3 * a] * R[3 * b] * s[0] * s[0] + R[3 * a + 1] * R[3 * b + 1] * s[1] * s[1] +
          R[3 * a + 2] * R[3 * b + 2] * s[2] * s[2];
        geo[g + 4] = c(0, 0); geo[g + 5] = c(0, 1); geo[g + 6] = c(0, 2); geo[g + 7] = c(1, 1);
        geo[g + 8] = c(1, 2); geo[g + 9] = c(2, 2); geo[g + 11] = 1;
      }
      geo[g + 10] = blocks && blocks[i] < colours.length ? colours[blocks[i]] : -1;
    }
    return { n, geo };
  }

  // Robust centre and radius of the Gaussians (sampled medians: a model's
  // sky Gaussians sit far out and can be a quarter of it), for the default
  // view, the orbit target and the speeds.
  function extent(means, n) {
    const step = Math.max(1, Math.floor(n / 20000)), xs = [[], [], []];
    for (let i = 0; i < n; i += step) for (let a = 0; a < 3; a++) xs[a].push(means[3 * i + a]);
    const med = (v) => v.sort((p, q) => p - q)[v.length >> 1] || 0;
    const centre = xs.map((v) => med(v.slice()));
    const d = xs[0].map((_, i) => Math.hypot(xs[0][i] - centre[0], xs[1][i] - centre[1], xs[2][i] - centre[2]));
    d.sort((p, q) => p - q);
    return { centre, radius: Math.max(d[d.length >> 1] || 1, 1e-3) };
  }

  // ---- the sort worker (its source travels as a blob) ----
  // Per view it returns the back-to-front order of the Gaussians that can be
  // seen and every Gaussian's colour seen from the camera centre, both padded
  // to whole texture rows.
  function sortWorker() {
    let pos, n, texW, basis, dc, rest, d0, dStep, rStep, smax;
    let keys, vals, tk, tv;
    const hist = new Uint32Array(65536);
    // Stable LSD radix sort by the f32 bits of z (all positive, so the bits
    // order as the values), two 16-bit passes: ascending (z, index), the
    // renderer's front-to-back order; returned reversed.
    function pass(m, shift) {
      hist.fill(0);
      for (let i = 0; i < m; i++) hist[(keys[i] >>> shift) & 0xffff]++;
      for (let b = 0, sum = 0; b < 65536; b++) { const c = hist[b]; hist[b] = sum; sum += c; }
      for (let i = 0; i < m; i++) {
        const at = hist[(keys[i] >>> shift) & 0xffff]++;
        tk[at] = keys[i]; tv[at] = vals[i];
      }
      [keys, tk] = [tk, keys];
      [vals, tv] = [tv, vals];
    }
    // The Gaussians in front of the camera whose screen box can reach the
    // image widened by a quarter on each side (so a moving view has splats
    // at its edges until the next sort), in back-to-front order.
    function sort(c, near) {
      const f = Math.fround, R = c.R, [r0, r1, r2] = R.slice(6).map(f), t = f(c.t[2]), nr = f(near);
      const { fx, fy, cx, cy, width: w, height: h } = c.K;
      const tx = 0.5 * w / fx, ty = 0.5 * h / fy;
      const limX = [cx / fx + 0.3 * tx, (w - cx) / fx + 0.3 * tx], limY = [cy / fy + 0.3 * ty, (h - cy) / fy + 0.3 * ty];
      const mx = 0.25 * w, my = 0.25 * h;
      const zf = new Float32Array(1), zb = new Uint32Array(zf.buffer);
      let m = 0;
      for (let i = 0; i < n; i++) {
        const px = pos[3 * i], py = pos[3 * i + 1], pz = pos[3 * i + 2];
        // The renderer's f32 arithmetic, in its order: ((r0 x + r1 y) + r2 z) + t.
        const z = f(f(f(f(r0 * px) + f(r1 * py)) + f(r2 * pz)) + t);
        if (!(z >= nr)) continue;
        // A bound on the screen box: the 2D standard deviation along x is at
        // most |J row 0| · (largest scale), with the renderer's tangent clamp,
        // and the box is at most 3.34 of them (k for opacity 1).
        const x = (R[0] * px + R[1] * py + R[2] * pz + c.t[0]) / z, y = (R[3] * px + R[4] * py + R[5] * pz + c.t[1]) / z;
        const ux = Math.min(Math.max(x, -limX[0]), limX[1]), uy = Math.min(Math.max(y, -limY[0]), limY[1]);
        const s = smax[i] / z;
        const ex = 3.34 * Math.sqrt(fx * fx * (1 + ux * ux) * s * s + 0.3) + 1;
        const ey = 3.34 * Math.sqrt(fy * fy * (1 + uy * uy) * s * s + 0.3) + 1;
        const u = fx * x + cx, v = fy * y + cy;
        if (u + ex < -mx || u - ex > w + mx || v + ey < -my || v - ey > h + my) continue;
        zf[0] = z;
        keys[m] = zb[0]; vals[m] = i; m++;
      }
      pass(m, 0);
      pass(m, 16);
      const order = new Uint32Array(Math.max(1, Math.ceil(m / texW)) * texW);
      for (let j = 0; j < m; j++) order[j] = vals[m - 1 - j];
      return { order, count: m };
    }
    // colour = Σ_k sh_k Y_k(unit(mean − eye)) + 0.5, clamped at 0, with the
    // real SH basis in the order and signs of INRIA's computeColorFromSH.
    function colours(eye) {
      const out = new Float32Array(Math.ceil(n / texW) * texW * 4), Y = new Float64Array(16), k3 = 3 * basis;
      for (let i = 0; i < n; i++) {
        let x = pos[3 * i] - eye[0], y = pos[3 * i + 1] - eye[1], z = pos[3 * i + 2] - eye[2];
        const l = Math.hypot(x, y, z) || 1;
        x /= l; y /= l; z /= l;
        Y[0] = 0.28209479177387814;
        if (basis > 1) { Y[1] = -0.4886025119029199 * y; Y[2] = 0.4886025119029199 * z; Y[3] = -0.4886025119029199 * x; }
        if (basis > 4) {
          const xx = x * x, yy = y * y, zz = z * z;
          Y[4] = 1.0925484305920792 * x * y; Y[5] = -1.0925484305920792 * y * z;
          Y[6] = 0.31539156525252005 * (2 * zz - xx - yy); Y[7] = -1.0925484305920792 * x * z;
          Y[8] = 0.5462742152960396 * (xx - yy);
          if (basis > 9) {
            Y[9] = -0.5900435899266435 * y * (3 * xx - yy); Y[10] = 2.890611442640554 * x * y * z;
            Y[11] = -0.4570457994644658 * y * (4 * zz - xx - yy);
            Y[12] = 0.3731763325901154 * z * (2 * zz - 3 * xx - 3 * yy);
            Y[13] = -0.4570457994644658 * x * (4 * zz - xx - yy); Y[14] = 1.445305721320277 * z * (xx - yy);
            Y[15] = -0.5900435899266435 * x * (xx - 3 * yy);
          }
        }
        // The coefficients dequantised on the fly: DC over its range, the
        // rest symmetric over ±range.
        const o = (k3 - 3) * i;
        for (let ch = 0; ch < 3; ch++) {
          let c = 0.5 + Y[0] * (d0 + dc[3 * i + ch] * dStep);
          for (let k = 1; k < basis; k++) c += Y[k] * (rest[o + 3 * (k - 1) + ch] - 127.5) * rStep;
          out[4 * i + ch] = c > 0 ? c : 0;
        }
      }
      return out;
    }
    self.onmessage = (e) => {
      const msg = e.data;
      if (msg.positions) {
        ({ texW, basis } = msg);
        pos = msg.positions;
        n = pos.length / 3;
        keys = new Uint32Array(n); vals = new Uint32Array(n); tk = new Uint32Array(n); tv = new Uint32Array(n);
        ({ dc, rest } = msg);
        d0 = msg.dcRange[0];
        dStep = (msg.dcRange[1] - msg.dcRange[0]) / 65535;
        rStep = msg.restRange / 127.5;
        // Each Gaussian's largest scale, slightly inflated, from the
        // quantised log-scales the GPU gets too.
        const ls = msg.logScales, [l0, l1] = msg.logScaleRange;
        smax = new Float32Array(n);
        for (let i = 0; i < n; i++) {
          const q = Math.max(ls[3 * i], ls[3 * i + 1], ls[3 * i + 2]);
          smax[i] = 1.001 * Math.exp(l0 + q * (l1 - l0) / 65535);
        }
        return;
      }
      const t0 = performance.now();
      const { order, count } = sort(msg.camera, msg.near);
      const colour = colours(msg.eye.map(Math.fround));
      self.postMessage({ version: msg.version, order, count, colour, ms: performance.now() - t0 },
        [order.buffer, colour.buffer]);
    };
  }

  // ---- shaders ----
  const SPLAT_VS = `#version 300 es
precision highp float; precision highp int; precision highp sampler2D;
uniform sampler2D uGeo, uColour;
uniform highp usampler2D uOrder;
uniform int uTexW, uBlocks;
uniform mat3 uW; uniform vec3 uT;
uniform vec4 uK, uLim; uniform vec2 uSize, uDepth;
flat out vec3 vColor; flat out float vOpacity; flat out vec3 vConic; flat out vec2 vMean, vBox;
ivec2 at(int j) { return ivec2(j % uTexW, j / uTexW); }
void main() {
  int i = int(texelFetch(uOrder, at(gl_VertexID >> 2), 0).r);
  vec2 aCorner = vec2((gl_VertexID & 1) == 1 ? 1.0 : -1.0, (gl_VertexID & 2) == 2 ? 1.0 : -1.0);
  vec4 g0 = texelFetch(uGeo, at(3 * i), 0), g1 = texelFetch(uGeo, at(3 * i + 1), 0), g2 = texelFetch(uGeo, at(3 * i + 2), 0);
  gl_Position = vec4(0.0, 0.0, 2.0, 1.0); // culled: outside the clip volume
  vec3 p = uW * g0.xyz + uT;
  float o = g0.w;
  if (!(p.z >= 0.01) || g2.w == 0.0 || !(o > 1.0 / 255.0)) return;
  mat3 S = mat3(g1.x, g1.y, g1.z, g1.y, g1.w, g2.x, g1.z, g2.x, g2.y);
  float ux = clamp(p.x / p.z, -uLim.x, uLim.y), uy = clamp(p.y / p.z, -uLim.z, uLim.w);
  vec3 t0 = transpose(uW) * vec3(uK.x / p.z, 0.0, -uK.x * ux / p.z);
  vec3 t1 = transpose(uW) * vec3(0.0, uK.y / p.z, -uK.y * uy / p.z);
  float sa = dot(t0, S * t0) + 0.3, sb = dot(t0, S * t1), sc = dot(t1, S * t1) + 0.3;
  float det = sa * sc - sb * sb;
  if (!(det > 0.0)) return;
  vConic = vec3(sc / det, -sb / det, sa / det);
  vMean = vec2(uK.x * p.x / p.z + uK.z, uK.y * p.y / p.z + uK.w);
  vOpacity = o;
  if (uBlocks == 1) {
    float b = g2.z;
    vColor = b < 0.0 ? vec3(0.6) : vec3(mod(b, 256.0), mod(floor(b / 256.0), 256.0), floor(b / 65536.0)) / 255.0;
  } else {
    vColor = texelFetch(uColour, at(i), 0).rgb;
  }
  // The renderer's box: pixel centres within k standard deviations per
  // axis. Every pixel it shades lies in the ellipse σ ≤ ln(255 o), so the
  // quad is that ellipse's box along its axes (never larger, much smaller
  // for thin splats at an angle), and the fragments clip to the renderer's.
  float smax = log(255.0 * o);
  float k = min(sqrt(2.0 * smax), 3.33) * 1.001 + 1e-3;
  vBox = k * sqrt(vec2(sa, sc));
  float mid = 0.5 * (sa + sc), rad = sqrt(0.25 * (sa - sc) * (sa - sc) + sb * sb);
  float l1 = mid + rad, l2 = max(mid - rad, 0.0);
  vec2 e1 = abs(sb) > 1e-9 * mid ? normalize(vec2(sb, l1 - sa)) : (sa >= sc ? vec2(1.0, 0.0) : vec2(0.0, 1.0));
  vec2 e2 = vec2(-e1.y, e1.x);
  vec2 r = sqrt(2.0 * smax * vec2(l1, l2)) * 1.001 + 0.01;
  vec2 pix = vMean + aCorner.x * r.x * e1 + aCorner.y * r.y * e2;
  float zn = clamp(uDepth.x - uDepth.y / p.z, -1.0, 0.999999);
  gl_Position = vec4(2.0 * pix.x / uSize.x - 1.0, 1.0 - 2.0 * pix.y / uSize.y, zn, 1.0);
}`;
  const SPLAT_FS = `#version 300 es
precision highp float;
uniform vec2 uSize;
flat in vec3 vColor; flat in float vOpacity; flat in vec3 vConic; flat in vec2 vMean, vBox;
out vec4 outColor;
void main() {
  vec2 d = vec2(gl_FragCoord.x, uSize.y - gl_FragCoord.y) - vMean;
  if (abs(d.x) > vBox.x || abs(d.y) > vBox.y) discard;
  float sigma = 0.5 * (vConic.x * d.x * d.x + vConic.z * d.y * d.y) + vConic.y * d.x * d.y;
  if (sigma < 0.0) discard;
  float a = min(0.99, vOpacity * exp(-sigma));
  if (a < 1.0 / 255.0) discard;
  outColor = vec4(vColor * a, a); // premultiplied, blended back to front
}`;
  const LINE_VS = `#version 300 es
uniform mat4 uClip; in vec3 aPos; in vec3 aCol; out vec3 vCol; out vec3 vWorld;
void main() { vCol = aCol; vWorld = aPos; gl_Position = uClip * vec4(aPos, 1.0); }`;
  const LINE_FS = `#version 300 es
precision highp float; in vec3 vCol; in vec3 vWorld; uniform int uShade; uniform vec3 uEye; out vec4 o;
void main() {
  float s = 1.0;
  if (uShade == 1) { vec3 n = normalize(cross(dFdx(vWorld), dFdy(vWorld))); s = 0.25 + 0.75 * abs(dot(n, normalize(uEye - vWorld))); }
  o = vec4(vCol * s, 1.0);
}`;

  function program(gl, vs, fs) {
    const p = gl.createProgram();
    for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error('shader: ' + gl.getShaderInfoLog(s));
      gl.attachShader(p, s);
    }
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error('program: ' + gl.getProgramInfoLog(p));
    const u = {};
    const nu = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS);
    for (let i = 0; i < nu; i++) { const name = gl.getActiveUniform(p, i).name; u[name] = gl.getUniformLocation(p, name); }
    return { p, u };
  }

  function texture(gl, unit, width, data) {
    const t = gl.createTexture();
    gl.activeTexture(gl.TEXTURE0 + unit);
    gl.bindTexture(gl.TEXTURE_2D, t);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, width, data.length / 4 / width, 0, gl.RGBA, gl.FLOAT, data);
    return t;
  }

  // Column-major clip matrix of a pinhole camera: pixel (u, v) at depth z
  // maps to NDC (2u/W − 1, 1 − 2v/H), z from `near` to `far` onto [−1, 1].
  function clipMatrix(c, near, far) {
    const { fx, fy, cx, cy, width: W, height: H } = c.K;
    const P = [[2 * fx / W, 0, 2 * cx / W - 1, 0], [0, -2 * fy / H, 1 - 2 * cy / H, 0],
      [0, 0, (far + near) / (far - near), -2 * far * near / (far - near)], [0, 0, 1, 0]];
    const V = [[...row(c.R, 0), c.t[0]], [...row(c.R, 1), c.t[1]], [...row(c.R, 2), c.t[2]], [0, 0, 0, 1]];
    const out = new Float32Array(16);
    for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) {
      let s = 0;
      for (let j = 0; j < 4; j++) s += P[r][j] * V[j][k];
      out[4 * k + r] = s;
    }
    return out;
  }

  function start() {
    // Milliseconds of each start-up phase, for the load time's breakdown.
    const phases = {}, t0 = performance.now();
    let tPhase = t0;
    const phase = (name) => { const t = performance.now(); phases[name] = t - tPhase; tPhase = t; };
    // Data textures are TEX_W wide, the width WebGL2 guarantees, so the
    // worker can start before the context exists.
    const texW = TEX_W;
    const bytes = joined(DATA.data), means = section(bytes, Float32Array, 'means');
    const { centre, radius } = extent(means, DATA.count);
    const up = unit(DATA.up || [0, 0, 1]);
    const bg = DATA.background || [0, 0, 0];
    const cams = (DATA.cameras || []).map((c) => ({
      name: c.name, split: c.split, R: c.R, t: c.t,
      K: { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy },
    }));
    // Frusta are a quarter of the typical distance between neighbouring
    // cameras deep; the overview takes in the Gaussians and the cameras.
    const eyes = cams.map((c) => scale(mulRtv(c.R, c.t), -1));
    const gaps = eyes.map((e, i) => Math.min(...eyes.map((o, j) => (i === j ? Infinity : Math.hypot(...sub(e, o))))))
      .filter(Number.isFinite).sort((a, b) => a - b);
    const frustumDepth = gaps.length ? Math.max(0.25 * gaps[gaps.length >> 1], 1e-3 * radius) : 0.05 * radius;
    const span = Math.max(radius, ...eyes.map((e) => Math.hypot(...sub(e, centre))));

    // ---- the view: world-to-camera R, t and intrinsics K at its size ----
    let view = null, target = centre, current = -1, version = 0, queued = false, capturing = false;
    let changedAt = 0, settleTimer = 0, drawnFraction = 1;
    const eyeOf = (v) => scale(mulRtv(v.R, v.t), -1);
    const withEye = (R, eye, K) => ({ R, t: scale(mulRv(R, eye), -1), K });
    // The view drawn on a canvas of w×h: the same camera, intrinsics
    // rescaled (exactly the stored ones at the stored size).
    function sized(v, w, h) {
      if (v.K.width === w && v.K.height === h) return v;
      const sx = w / v.K.width, sy = h / v.K.height;
      return { R: v.R, t: v.t, K: { width: w, height: h, fx: v.K.fx * sx, fy: v.K.fy * sy, cx: v.K.cx * sx, cy: v.K.cy * sy } };
    }
    function setView(v, keepTarget) {
      view = v;
      changedAt = performance.now();
      if (!keepTarget) {
        const eye = eyeOf(v), f = row(v.R, 2);
        target = add(eye, scale(f, Math.max(dot(sub(centre, eye), f), 0.1 * radius)));
      }
      version++;
      requestSort();
      redraw();
    }
    function defaultView() {
      const w = canvas.width, h = canvas.height;
      const side = Math.abs(up[2]) < 0.9 ? cross(up, [0, 0, 1]) : cross(up, [1, 0, 0]);
      const eye = add(centre, add(scale(up, 1.5 * span), scale(unit(side), 2 * span)));
      const K = { width: w, height: h, fx: h, fy: h, cx: w / 2, cy: h / 2 };
      return withEye(lookAt(eye, centre, up), eye, K);
    }
    function cameraView(spec) {
      if (typeof spec === 'string') {
        const i = cams.findIndex((c) => c.name === spec);
        if (i < 0) throw new Error(`no camera named '${spec}'`);
        return { i, v: { R: cams[i].R, t: cams[i].t, K: cams[i].K } };
      }
      const { R, t, fx, fy, cx, cy, width, height } = spec;
      return { i: -1, v: { R, t, K: { width, height, fx, fy, cx, cy } } };
    }
    function jump(i) {
      current = i;
      if (ui.camera) ui.camera.value = String(i);
      const c = cams[i];
      canvas.height = Math.round(canvas.width * c.K.height / c.K.width);
      setView(sized({ R: c.R, t: c.t, K: c.K }, canvas.width, canvas.height), false);
    }

    // ---- sorting ----
    const worker = new Worker(URL.createObjectURL(new Blob([`(${sortWorker})();`], { type: 'text/javascript' })));
    {
      const basis = (DATA.sh_degree + 1) * (DATA.sh_degree + 1);
      worker.postMessage({
        positions: means.slice(), texW, basis,
        dc: section(bytes, Uint16Array, 'sh_dc').slice(), dcRange: DATA.sh_dc_range,
        rest: section(bytes, Uint8Array, 'sh_rest').slice(), restRange: DATA.sh_rest_range,
        logScales: section(bytes, Uint16Array, 'log_scales').slice(), logScaleRange: DATA.log_scale_range,
      });
    }
    let sorting = false, sortAgain = false, sortedVersion = -1, drawCount = 0, sortMs = 0;
    const sortWaiters = [];
    function requestSort() {
      if (sorting) { sortAgain = true; return; }
      sorting = true;
      const v = sized(view, canvas.width, canvas.height);
      worker.postMessage({ camera: { R: v.R, t: v.t, K: v.K }, eye: eyeOf(v), near: NEAR, version });
    }
    worker.onmessage = (e) => {
      const { order, count, colour, ms } = e.data;
      gl.activeTexture(gl.TEXTURE2);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, texW, order.length / texW, gl.RED_INTEGER, gl.UNSIGNED_INT, order);
      gl.activeTexture(gl.TEXTURE1);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, texW, colour.length / 4 / texW, gl.RGBA, gl.FLOAT, colour);
      drawCount = count;
      sortMs = ms;
      sortedVersion = e.data.version;
      sorting = false;
      if (sortAgain) { sortAgain = false; requestSort(); }
      for (let k = sortWaiters.length - 1; k >= 0; k--) {
        if (sortWaiters[k].version <= sortedVersion) { sortWaiters[k].resolve(); sortWaiters.splice(k, 1); }
      }
      redraw();
    };
    worker.onerror = (e) => fail(new Error('sort worker: ' + (e.message || 'failed to start')));
    // Resolves once the order of the current view is on the GPU.
    const sorted = () => sortedVersion === version && !sorting
      ? Promise.resolve() : new Promise((resolve) => sortWaiters.push({ version, resolve }));

    // The first sort runs in the worker while the rest is set up here.
    const first = cams.findIndex((c) => c.split === 'test');
    if (cams.length) jump(first >= 0 ? first : 0); else setView(defaultView(), false);
    phase('worker');

    const M = decode(texW, bytes, means);
    phase('decode');
    // Creating the context waits for the GPU process; the worker sorts meanwhile.
    const gl = canvas.getContext('webgl2', { alpha: false, antialias: false, depth: true });
    if (!gl) throw new Error('WebGL2 is not available in this browser');
    phase('context');
    const maxRows = gl.getParameter(gl.MAX_TEXTURE_SIZE);
    if (M.geo.length / 4 / texW > maxRows) {
      throw new Error(`${M.n} Gaussians need larger textures than this GPU has (${maxRows}²)`);
    }

    const splat = program(gl, SPLAT_VS, SPLAT_FS);
    const lines = program(gl, LINE_VS, LINE_FS);
    phase('shaders');
    texture(gl, 0, texW, M.geo);
    // Colours of the sorted view (RGBA32F, one texel per Gaussian).
    texture(gl, 1, texW, new Float32Array(Math.max(1, Math.ceil(M.n / texW)) * texW * 4));
    phase('textures');
    // The sorted order, one index per texel (R32UI), drawn front-most last.
    const orderRows = Math.max(1, Math.ceil(M.n / texW));
    gl.activeTexture(gl.TEXTURE2);
    gl.bindTexture(gl.TEXTURE_2D, gl.createTexture());
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.R32UI, texW, orderRows, 0, gl.RED_INTEGER, gl.UNSIGNED_INT,
      new Uint32Array(texW * orderRows));
    // Four vertices per splat, shared by its two triangles through an index
    // buffer, so each corner is shaded once.
    const splatVao = gl.createVertexArray();
    gl.bindVertexArray(splatVao);
    const quads = new Uint32Array(6 * Math.max(M.n, 1));
    for (let q = 0; q < M.n; q++) quads.set([4 * q, 4 * q + 1, 4 * q + 2, 4 * q + 2, 4 * q + 1, 4 * q + 3], 6 * q);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, quads, gl.STATIC_DRAW);
    gl.bindVertexArray(null);

    // Line and triangle geometry in world coordinates: (position, colour).
    function geometry(pos, col, idx) {
      const vao = gl.createVertexArray();
      gl.bindVertexArray(vao);
      for (const [name, data] of [['aPos', pos], ['aCol', col]]) {
        const b = gl.createBuffer(), loc = gl.getAttribLocation(lines.p, name);
        gl.bindBuffer(gl.ARRAY_BUFFER, b);
        gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
        gl.enableVertexAttribArray(loc);
        gl.vertexAttribPointer(loc, 3, data instanceof Uint8Array ? gl.UNSIGNED_BYTE : gl.FLOAT, data instanceof Uint8Array, 0, 0);
      }
      let count = pos.length / 3;
      if (idx) {
        const b = gl.createBuffer();
        gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, b);
        gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, idx, gl.STATIC_DRAW);
        count = idx.length;
      }
      gl.bindVertexArray(null);
      return { vao, count };
    }
    // Each camera: lines from its centre to the image corners at depth d,
    // and the image rectangle; test cameras orange, training blue.
    function frusta(skip) {
      const pos = [], col = [];
      cams.forEach((c, ci) => {
        if (ci === skip) return;
        const eye = scale(mulRtv(c.R, c.t), -1);
        const K = c.K, d = frustumDepth;
        const corner = (u, v) => add(mulRtv(c.R, [(u - K.cx) / K.fx * d, (v - K.cy) / K.fy * d, d]), eye);
        const q = [corner(0, 0), corner(K.width, 0), corner(K.width, K.height), corner(0, K.height)];
        const rgb = c.split === 'test' ? [1, 0.55, 0.1] : [0.3, 0.6, 1];
        for (let j = 0; j < 4; j++) {
          pos.push(...eye, ...q[j], ...q[j], ...q[(j + 1) % 4]);
          for (let k = 0; k < 4; k++) col.push(...rgb);
        }
      });
      return geometry(new Float32Array(pos), new Float32Array(col), null);
    }
    let frustaGeo = frusta(-1), frustaSkip = -1;
    let mesh = null;
    const MESH = window.URBANGS_MESH;
    if (MESH && ui.mesh) {
      const q = new Uint16Array(bytesOf(MESH.pos).buffer), pos = new Float32Array(q.length);
      for (let i = 0; i < q.length; i++) pos[i] = MESH.lo[i % 3] + (MESH.hi[i % 3] - MESH.lo[i % 3]) * q[i] / 65535;
      mesh = geometry(pos, bytesOf(MESH.col), new Uint32Array(bytesOf(MESH.idx).buffer));
    } else if (ui.mesh) {
      ui.mesh.parentElement.style.display = 'none';
    }

    // ---- drawing ----
    const state = { colour: 'rgb', splats: true, frusta: true, mesh: false };
    // The off-screen target of reduced-resolution frames: canvas-sized, so
    // a changing fraction draws into its corner without reallocating.
    let offscreen = null;
    function offscreenTarget() {
      const W = canvas.width, H = canvas.height;
      if (offscreen && offscreen.W === W && offscreen.H === H) return offscreen;
      if (offscreen) {
        gl.deleteFramebuffer(offscreen.fb);
        offscreen.rbs.forEach((rb) => gl.deleteRenderbuffer(rb));
      }
      const fb = gl.createFramebuffer();
      gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
      const rbs = [[gl.RGBA8, gl.COLOR_ATTACHMENT0], [gl.DEPTH_COMPONENT24, gl.DEPTH_ATTACHMENT]].map(([format, at]) => {
        const rb = gl.createRenderbuffer();
        gl.bindRenderbuffer(gl.RENDERBUFFER, rb);
        gl.renderbufferStorage(gl.RENDERBUFFER, format, W, H);
        gl.framebufferRenderbuffer(gl.FRAMEBUFFER, at, gl.RENDERBUFFER, rb);
        return rb;
      });
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      offscreen = { fb, rbs, W, H };
      return offscreen;
    }
    // Draws the view with state `s` on the canvas; at `fraction` < 1 of its
    // width and height off screen first, then scaled up to the canvas.
    function draw(s, fraction = 1) {
      const W = canvas.width, H = canvas.height;
      const reduced = fraction < 1 ? offscreenTarget() : null;
      const w = reduced ? Math.max(1, Math.round(W * fraction)) : W;
      const h = reduced ? Math.max(1, Math.round(H * fraction)) : H;
      const v = sized(view, w, h), K = v.K;
      const eye = eyeOf(v), near = Math.max(1e-4 * radius, 1e-3), far = 1e3 * radius;
      gl.bindFramebuffer(gl.FRAMEBUFFER, reduced ? reduced.fb : null);
      gl.viewport(0, 0, w, h);
      gl.clearColor(bg[0], bg[1], bg[2], 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      const clip = clipMatrix(v, near, far);
      if (s.mesh && mesh) {
        gl.useProgram(lines.p);
        gl.uniformMatrix4fv(lines.u.uClip, false, clip);
        gl.uniform1i(lines.u.uShade, 1);
        gl.uniform3fv(lines.u.uEye, eye);
        gl.enable(gl.DEPTH_TEST);
        gl.depthMask(true);
        gl.bindVertexArray(mesh.vao);
        gl.drawElements(gl.TRIANGLES, mesh.count, gl.UNSIGNED_INT, 0);
      }
      if (s.splats && drawCount > 0) {
        gl.useProgram(splat.p);
        const R = v.R.map(Math.fround);
        gl.uniformMatrix3fv(splat.u.uW, false, [R[0], R[3], R[6], R[1], R[4], R[7], R[2], R[5], R[8]]);
        gl.uniform3fv(splat.u.uT, v.t);
        gl.uniform4f(splat.u.uK, K.fx, K.fy, K.cx, K.cy);
        const tx = 0.5 * w / K.fx, ty = 0.5 * h / K.fy;
        gl.uniform4f(splat.u.uLim, K.cx / K.fx + 0.3 * tx, (w - K.cx) / K.fx + 0.3 * tx,
          K.cy / K.fy + 0.3 * ty, (h - K.cy) / K.fy + 0.3 * ty);
        gl.uniform2f(splat.u.uSize, w, h);
        gl.uniform2f(splat.u.uDepth, (far + near) / (far - near), 2 * far * near / (far - near));
        gl.uniform1i(splat.u.uGeo, 0);
        gl.uniform1i(splat.u.uColour, 1);
        gl.uniform1i(splat.u.uOrder, 2);
        gl.uniform1i(splat.u.uTexW, texW);
        gl.uniform1i(splat.u.uBlocks, s.colour === 'blocks' ? 1 : 0);
        if (s.mesh && mesh) gl.enable(gl.DEPTH_TEST); else gl.disable(gl.DEPTH_TEST);
        gl.depthMask(false);
        gl.enable(gl.BLEND);
        gl.blendFunc(gl.ONE, gl.ONE_MINUS_SRC_ALPHA);
        gl.bindVertexArray(splatVao);
        gl.drawElements(gl.TRIANGLES, 6 * drawCount, gl.UNSIGNED_INT, 0);
        gl.disable(gl.BLEND);
      }
      if (s.frusta && cams.length) {
        if (frustaSkip !== current) { frustaGeo = frusta(current); frustaSkip = current; }
        gl.useProgram(lines.p);
        gl.uniformMatrix4fv(lines.u.uClip, false, clip);
        gl.uniform1i(lines.u.uShade, 0);
        gl.disable(gl.DEPTH_TEST);
        gl.bindVertexArray(frustaGeo.vao);
        gl.drawArrays(gl.LINES, 0, frustaGeo.count);
      }
      gl.bindVertexArray(null);
      if (reduced) {
        gl.bindFramebuffer(gl.READ_FRAMEBUFFER, reduced.fb);
        gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
        gl.blitFramebuffer(0, 0, w, h, 0, 0, W, H, gl.COLOR_BUFFER_BIT, gl.LINEAR);
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      }
      drawnFraction = fraction;
    }
    // Milliseconds of draw(s, fraction), waited for with a one-pixel read.
    function timedDraw(s, fraction) {
      const t = performance.now();
      draw(s, fraction);
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
      return performance.now() - t;
    }
    const previewFraction = () => Math.min(1, Math.sqrt(PREVIEW_PIXELS / (canvas.width * canvas.height)));
    let motionFraction = 1, onFullFrame = null;
    // The next frame: at full resolution once the view has been still for
    // SETTLE_MS, otherwise at the motion fraction, which each such frame
    // moves towards MOTION_MS (frame time follows the pixel count).
    function redraw() {
      if (queued || capturing) return;
      queued = true;
      requestAnimationFrame(() => {
        queued = false;
        if (capturing) return;
        const still = performance.now() - changedAt;
        if (still >= SETTLE_MS) {
          if (onFullFrame) { timedDraw(state, 1); onFullFrame(); onFullFrame = null; } else draw(state);
        } else {
          const ms = timedDraw(state, motionFraction);
          const next = motionFraction * Math.min(2, Math.max(0.5, Math.sqrt(MOTION_MS / Math.max(ms, 1))));
          motionFraction = Math.min(1, Math.max(MIN_FRACTION, next));
          clearTimeout(settleTimer);
          settleTimer = setTimeout(redraw, SETTLE_MS - still);
        }
        showStatus();
      });
    }
    function showStatus() {
      const name = current >= 0 ? ` · view: ${cams[current].split} ${cams[current].name}` : '';
      const res = drawnFraction < 1 ? ` · drawn at ${Math.round(100 * drawnFraction)} % resolution` : '';
      statusLine.textContent = `${drawCount.toLocaleString('en')} of ${M.n.toLocaleString('en')} Gaussians in view` +
        ` · loaded in ${Math.round(api.loadMs || 0)} ms · sort ${sortMs.toFixed(0)} ms${name}${res}`;
    }

    // ---- controls ----
    // Turns the camera by a drag: about the world up (dx), then about its
    // own right axis (dy, refused close to straight up or down). Orbiting
    // moves the eye about the target; looking (fly mode) keeps the eye.
    function orbit(dx, dy, moveEye) {
      const k = 0.005;
      let R = turned(view.R, axisAngle(up, -dx * k));
      const tilted = turned(R, axisAngle(row(R, 0), dy * k));
      if (Math.abs(dot(row(tilted, 2), up)) < 0.995) R = tilted;
      let eye = eyeOf(view);
      const dist = Math.hypot(...sub(target, eye));
      // The world rotation taking the old axes to the new is Rᵀ·R_old.
      if (moveEye) eye = add(target, mulRtv(R, mulRv(view.R, sub(eye, target))));
      else target = add(eye, scale(row(R, 2), dist));
      setView(withEye(R, eye, view.K), true);
    }
    function pan(dx, dy) {
      const eye = eyeOf(view), d = Math.hypot(...sub(target, eye)), k = d / view.K.fx;
      const move = add(scale(row(view.R, 0), -dx * k), scale(row(view.R, 1), -dy * k));
      target = add(target, move);
      setView(withEye(view.R, add(eye, move), view.K), true);
    }
    function dolly(f) {
      const eye = eyeOf(view);
      setView(withEye(view.R, add(target, scale(sub(eye, target), f)), view.K), true);
    }
    function fly(dir, amount) {
      const eye = eyeOf(view), move = scale(dir, amount);
      target = add(target, move);
      setView(withEye(view.R, add(eye, move), view.K), true);
    }
    function leaveCamera() {
      if (current >= 0) { current = -1; if (ui.camera) ui.camera.value = '-1'; }
    }
    function pick(x, y) {
      const v = sized(view, canvas.width, canvas.height);
      let best = -1, bestD = 15 * 15;
      cams.forEach((c, i) => {
        if (i === current) return;
        const p = add(mulRv(v.R, scale(mulRtv(c.R, c.t), -1)), v.t);
        if (p[2] <= 0) return;
        const u = v.K.fx * p[0] / p[2] + v.K.cx - x, w = v.K.fy * p[1] / p[2] + v.K.cy - y;
        if (u * u + w * w < bestD) { bestD = u * u + w * w; best = i; }
      });
      if (best >= 0) jump(best);
    }
    let drag = null;
    const toCanvas = (e) => {
      const b = canvas.getBoundingClientRect();
      return [(e.clientX - b.left) * canvas.width / b.width, (e.clientY - b.top) * canvas.height / b.height];
    };
    canvas.addEventListener('contextmenu', (e) => e.preventDefault());
    canvas.addEventListener('pointerdown', (e) => {
      drag = { at: toCanvas(e), start: toCanvas(e), pan: e.button === 2 || e.shiftKey, moved: false };
      canvas.setPointerCapture(e.pointerId);
      canvas.focus();
    });
    canvas.addEventListener('pointermove', (e) => {
      if (!drag) return;
      const p = toCanvas(e), dx = p[0] - drag.at[0], dy = p[1] - drag.at[1];
      drag.at = p;
      if (!drag.moved && Math.hypot(p[0] - drag.start[0], p[1] - drag.start[1]) < 4) return;
      drag.moved = true;
      leaveCamera();
      if (drag.pan) pan(dx, dy);
      else orbit(dx, dy, state.mode !== 'fly');
    });
    canvas.addEventListener('pointerup', (e) => {
      if (drag && !drag.moved) { const p = toCanvas(e); pick(p[0], p[1]); }
      drag = null;
    });
    canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      leaveCamera();
      if (state.mode === 'fly') fly(row(view.R, 2), -e.deltaY * 1e-3 * radius);
      else dolly(Math.exp(e.deltaY * 1e-3));
    }, { passive: false });
    const held = new Set();
    let lastTick = 0;
    function tick(t) {
      if (!held.size) { lastTick = 0; return; }
      const dt = lastTick ? Math.min(t - lastTick, 100) / 1000 : 0;
      lastTick = t;
      const speed = 0.3 * radius * dt, R = view.R;
      const dirs = { w: row(R, 2), s: scale(row(R, 2), -1), d: row(R, 0), a: scale(row(R, 0), -1), e: up, q: scale(up, -1) };
      let move = [0, 0, 0];
      for (const k of held) if (dirs[k]) move = add(move, dirs[k]);
      if (dt > 0 && Math.hypot(...move) > 0) { leaveCamera(); fly(unit(move), speed); }
      requestAnimationFrame(tick);
    }
    canvas.addEventListener('keydown', (e) => {
      const k = e.key.toLowerCase();
      if (!'wasdqe'.includes(k) || k.length !== 1) return;
      e.preventDefault();
      if (!held.size) requestAnimationFrame(tick);
      held.add(k);
    });
    canvas.addEventListener('keyup', (e) => held.delete(e.key.toLowerCase()));
    canvas.addEventListener('blur', () => held.clear());

    function overview() {
      leaveCamera();
      setView(defaultView(), false);
    }
    if (ui.overview) ui.overview.addEventListener('click', overview);
    if (ui.camera) {
      ui.camera.add(new Option('free view', '-1'));
      cams.forEach((c, i) => ui.camera.add(new Option(`${c.split} · ${c.name}`, String(i))));
      ui.camera.value = String(current);
      ui.camera.addEventListener('change', () => { const i = Number(ui.camera.value); if (i >= 0) jump(i); });
    }
    state.mode = ui.mode ? ui.mode.value : 'orbit';
    if (ui.mode) ui.mode.addEventListener('change', () => { state.mode = ui.mode.value; });
    const toggles = { colour: ui.colour, splats: ui.splats, frusta: ui.frusta, mesh: ui.mesh };
    for (const [key, el] of Object.entries(toggles)) {
      if (!el) continue;
      const read = () => { state[key] = el.type === 'checkbox' ? el.checked : el.value; redraw(); };
      read();
      el.addEventListener('change', read);
    }

    // ---- the hook ----
    api.cameras = cams.map((c) => ({ name: c.name, split: c.split }));
    api.count = M.n;
    api.total = DATA.total;
    // Draws `spec` (a camera name or {R, t, fx, fy, cx, cy, width, height},
    // R row-major world-to-camera) at its own resolution, without frusta;
    // opts: colour 'rgb' (SH, default) or 'blocks', splats (default true),
    // mesh (default false), fraction (default 1: of the width and height
    // drawn, then scaled up, as moving frames are). Resolves to
    // {png: data URL, width, height}.
    api.capture = async (spec, opts = {}) => {
      const { i, v } = cameraView(spec);
      capturing = true;
      try {
        canvas.width = v.K.width;
        canvas.height = v.K.height;
        current = i;
        setView(v, false);
        await sorted();
        draw({ colour: opts.colour || 'rgb', splats: opts.splats !== false, frusta: false, mesh: !!opts.mesh },
          Math.min(1, opts.fraction || 1));
        return { png: canvas.toDataURL('image/png'), width: canvas.width, height: canvas.height, drawn: drawCount };
      } finally {
        capturing = false;
      }
    };
    // Mean time of `frames` draws of the current view, each waited for.
    api.frameTime = (frames = 10) => {
      let ms = 0;
      for (let k = 0; k < frames; k++) ms += timedDraw(state, 1);
      return { ms: ms / frames, width: canvas.width, height: canvas.height, gaussians: drawCount };
    };
    // Shows `spec` (as capture takes it) on the page's canvas.
    api.setView = (spec) => {
      const { i, v } = cameraView(spec);
      if (i >= 0) jump(i);
      else { leaveCamera(); setView(sized(v, canvas.width, canvas.height), false); }
      return sorted();
    };
    api.overview = () => { overview(); return sorted(); };
    // The view on the canvas, as capture takes it, and the dataset camera
    // it is (null for a free view).
    api.view = () => {
      const v = sized(view, canvas.width, canvas.height);
      return { R: v.R, t: v.t, ...v.K, camera: current >= 0 ? cams[current].name : null };
    };

    phase('setup');
    // Loaded: the first picture is on the canvas, at PREVIEW_PIXELS; the
    // full-resolution frame follows at once (`sharpMs`).
    sorted().then(() => {
      phase('first sort');
      const fraction = previewFraction();
      timedDraw(state, fraction);
      phase('first frame');
      api.loadMs = performance.now();
      showStatus();
      motionFraction = fraction;
      onFullFrame = () => {
        phase('full-resolution frame');
        api.sharpMs = performance.now();
        resolveReady({ loadMs: api.loadMs, sharpMs: api.sharpMs, previewFraction: fraction, startMs: t0, phases, gaussians: M.n, sortMs });
      };
      redraw();
    });
  }

  try {
    start();
  } catch (e) {
    fail(e);
  }
})();
