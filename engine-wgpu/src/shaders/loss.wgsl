// The training objective on the device, the WGSL twin of
// urbangs_engine::loss (same formulas in the same order, so the CPU engine
// is its reference): L1 and SSIM (11-tap Gaussian window, separable,
// zero padded, the region mask of the chosen border convention), the
// normal-prior loss L_n, the D-Normal loss from the rendered depth and the
// confidence-weighted inverse-depth loss with its median. One thread per
// pixel in every pass:
//
//   ssim_h, ssim_v      filtered moments, SSIM map, its partials (part)
//   ssim_bh, ssim_bv    adjoint filter of the partials, photometric gradient
//   geo_local           supervision, L_n, the D-Normal and its local
//                       gradients, inverse-depth pixels and median keys
//   (reduce: the pixel counts; select: the median of 1/D̂)
//   geo_grad            D-Normal gradient gather, w_d·L_id, gradients
//
// Per-pixel term values go to `vals` (VALS columns, see below) and are
// summed by reduce.wgsl; the host turns sums into means.

struct LossParams {
    dims: vec4<u32>,       // width, height, pixels, flags
    region: vec4<u32>,     // SSIM map region x0, x1, y0, y1 (half open)
    intr: vec4<f32>,       // fx, fy, cx, cy
    weights: vec4<f32>,    // λ (D-SSIM), λ1 (L_n), λ2 (L_dn), λ3 (L_id)
    conf: vec4<f32>,       // γ_d, τ, min_alpha, L_id scale (InvDepthUnits)
    norm: vec4<f32>,       // 1/(3·pixels) for L1, 1/(3·region pixels) for SSIM, w_d's min slope, 0
    taps: array<vec4<f32>, 3>,
}

const HAS_NORMAL_PRIOR: u32 = 1u;
const HAS_INV_PRIOR: u32 = 2u;
const HAS_MASK: u32 = 4u;
const NORMAL_ON: u32 = 8u;
const DNORMAL_ON: u32 = 16u;
const INV_DEPTH_ON: u32 = 32u;
const CONFIDENCE_ON: u32 = 64u;
const SSIM_ON: u32 = 128u;

// SSIM_RADIUS, SSIM_C1, SSIM_C2 and MIN_NORMAL_LENGTH are prepended from
// the engine's Rust definitions (constants.rs).

// Columns of `vals`: L1 (Σ over channels), SSIM map (Σ over channels in
// the region), squared error, L_n value and pixel, L_dn value and pixel,
// w_d·L_id value and pixel.
const VALS: u32 = 9u;
// Per pixel in `geo`: inverse-depth pixel flag, L_n gradient (3), D-Normal
// gradients w.r.t. ∇v (3) and ∇h (3).
const GEO: u32 = 10u;
// Per pixel in `images` (raster_fwd's layout) and in `view`.
const IMG: u32 = 9u;
const VIEW: u32 = 8u;   // target rgb, mask, prior 1/D, prior normal

@group(0) @binding(0) var<uniform> lp: LossParams;
@group(0) @binding(1) var<storage, read> images: array<f32>;
@group(0) @binding(2) var<storage, read> view: array<f32>;
@group(0) @binding(3) var<storage, read_write> tmp: array<f32>;     // 15 per pixel
@group(0) @binding(4) var<storage, read_write> part: array<f32>;    // 9 per pixel
@group(0) @binding(5) var<storage, read_write> geo: array<f32>;
@group(0) @binding(6) var<storage, read_write> vals: array<f32>;
// Upstream gradients per pixel, raster_bwd's layout: rgb, alpha, depth, normal.
@group(0) @binding(7) var<storage, read_write> gin: array<f32>;
@group(0) @binding(8) var<storage, read_write> mkeys: array<u32>;
// The median select state (select.wgsl): sel[256] is the selected key.
@group(0) @binding(9) var<storage, read> sel: array<u32>;
// Column sums after geo_local (the pixel counts).
@group(0) @binding(10) var<storage, read> counts: array<f32>;

fn tap(k: i32) -> f32 {
    return lp.taps[k / 4][k % 4];
}

fn has(flag: u32) -> bool {
    return (lp.dims.w & flag) != 0u;
}

// Finite without relying on NaN/∞ comparisons (which shader compilers may
// assume away).
fn finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

fn pixel_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * 256u + lid;
}

// ---- photometric --------------------------------------------------------

fn rendered(p: u32, c: u32) -> f32 { return images[IMG * p + c]; }
fn reference(p: u32, c: u32) -> f32 { return view[VIEW * p + c]; }

@compute @workgroup_size(256)
fn ssim_h(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let p = pixel_id(wid, nwg, lid);
    if p >= lp.dims.z { return; }
    let w = i32(lp.dims.x);
    let x = i32(p % lp.dims.x);
    let row = p - p % lp.dims.x;
    for (var c = 0u; c < 3u; c++) {
        var a = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
        for (var k = 0; k < 2 * SSIM_RADIUS + 1; k++) {
            let xx = x + k - SSIM_RADIUS;
            if xx < 0 || xx >= w { continue; }
            let q = row + u32(xx);
            let t = tap(k);
            let u = rendered(q, c);
            let v = reference(q, c);
            a[0] += t * u;
            a[1] += t * v;
            a[2] += t * (u * u);
            a[3] += t * (v * v);
            a[4] += t * (u * v);
        }
        for (var j = 0u; j < 5u; j++) { tmp[15u * p + 5u * c + j] = a[j]; }
    }
}

fn in_region(x: u32, y: u32) -> bool {
    return x >= lp.region.x && x < lp.region.y && y >= lp.region.z && y < lp.region.w;
}

@compute @workgroup_size(256)
fn ssim_v(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let p = pixel_id(wid, nwg, lid);
    if p >= lp.dims.z { return; }
    let w = lp.dims.x;
    let h = i32(lp.dims.y);
    let x = p % w;
    let y = i32(p / w);
    let inside = in_region(x, u32(y));
    let inv_count = lp.norm.y;
    var l1 = 0.0;
    var sse = 0.0;
    var smap = 0.0;
    for (var c = 0u; c < 3u; c++) {
        let d = rendered(p, c) - reference(p, c);
        l1 += abs(d);
        sse += d * d;
        var a = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
        for (var k = 0; k < 2 * SSIM_RADIUS + 1; k++) {
            let yy = y + k - SSIM_RADIUS;
            if yy < 0 || yy >= h { continue; }
            let q = u32(yy) * w + x;
            let t = tap(k);
            for (var j = 0u; j < 5u; j++) { a[j] += t * tmp[15u * q + 5u * c + j]; }
        }
        var gm = 0.0;
        var gxx = 0.0;
        var gxy = 0.0;
        if inside && has(SSIM_ON) {
            let mx = a[0];
            let my = a[1];
            let sxx = a[2] - mx * mx;
            let syy = a[3] - my * my;
            let sxy = a[4] - mx * my;
            let a1 = 2.0 * mx * my + SSIM_C1;
            let a2 = 2.0 * sxy + SSIM_C2;
            let b1 = mx * mx + my * my + SSIM_C1;
            let b2 = sxx + syy + SSIM_C2;
            let s = (a1 * a2) / (b1 * b2);
            smap += s;
            let d_mu_sigma = 2.0 * my * a2 / (b1 * b2) - s * 2.0 * mx / b1;
            let d_sxx = -s / b2;
            let d_sxy = 2.0 * a1 / (b1 * b2);
            gm = inv_count * (d_mu_sigma - 2.0 * mx * d_sxx - my * d_sxy);
            gxx = inv_count * d_sxx;
            gxy = inv_count * d_sxy;
        }
        part[9u * p + 3u * c] = gm;
        part[9u * p + 3u * c + 1u] = gxx;
        part[9u * p + 3u * c + 2u] = gxy;
    }
    let o = VALS * p;
    vals[o] = l1;
    vals[o + 1u] = smap;
    vals[o + 2u] = sse;
    for (var j = 3u; j < VALS; j++) { vals[o + j] = 0.0; }
}

@compute @workgroup_size(256)
fn ssim_bh(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let p = pixel_id(wid, nwg, lid);
    if p >= lp.dims.z { return; }
    let w = i32(lp.dims.x);
    let x = i32(p % lp.dims.x);
    let row = p - p % lp.dims.x;
    var a = array<f32, 9>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (var k = 0; k < 2 * SSIM_RADIUS + 1; k++) {
        let xx = x + k - SSIM_RADIUS;
        if xx < 0 || xx >= w { continue; }
        let q = row + u32(xx);
        let t = tap(k);
        for (var j = 0u; j < 9u; j++) { a[j] += t * part[9u * q + j]; }
    }
    for (var j = 0u; j < 9u; j++) { tmp[15u * p + j] = a[j]; }
}

@compute @workgroup_size(256)
fn ssim_bv(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let p = pixel_id(wid, nwg, lid);
    if p >= lp.dims.z { return; }
    let w = lp.dims.x;
    let h = i32(lp.dims.y);
    let x = p % w;
    let y = i32(p / w);
    var a = array<f32, 9>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (var k = 0; k < 2 * SSIM_RADIUS + 1; k++) {
        let yy = y + k - SSIM_RADIUS;
        if yy < 0 || yy >= h { continue; }
        let q = u32(yy) * w + x;
        let t = tap(k);
        for (var j = 0u; j < 9u; j++) { a[j] += t * tmp[15u * q + j]; }
    }
    let lam = lp.weights.x;
    let inv_n = lp.norm.x;
    for (var c = 0u; c < 3u; c++) {
        let u = rendered(p, c);
        let v = reference(p, c);
        let d = u - v;
        var g = 0.0;
        if d > 0.0 { g = inv_n; } else if d < 0.0 { g = -inv_n; }
        var out = (1.0 - lam) * g;
        if has(SSIM_ON) {
            let gs = a[3u * c] + 2.0 * u * a[3u * c + 1u] + v * a[3u * c + 2u];
            out -= lam * gs;
        }
        gin[8u * p + c] = out;
    }
    for (var j = 3u; j < 8u; j++) { gin[8u * p + j] = 0.0; }
}

// ---- geometry -----------------------------------------------------------

fn alpha_at(p: u32) -> f32 { return images[IMG * p + 3u]; }
fn depth_at(p: u32) -> f32 { return images[IMG * p + 4u]; }
fn rnormal(p: u32) -> vec3<f32> {
    return vec3<f32>(images[IMG * p + 5u], images[IMG * p + 6u], images[IMG * p + 7u]);
}
fn prior_inv(p: u32) -> f32 { return view[VIEW * p + 4u]; }
fn prior_normal(p: u32) -> vec3<f32> {
    return vec3<f32>(view[VIEW * p + 5u], view[VIEW * p + 6u], view[VIEW * p + 7u]);
}

fn prior_is_valid(v: f32) -> bool { return finite(v) && v > 0.0; }

// Pixels the geometry terms may use (objective::evaluate's `supervise`).
fn supervised(p: u32) -> bool {
    if has(HAS_MASK) && !(view[VIEW * p + 3u] > 0.5) { return false; }
    if !(alpha_at(p) >= lp.conf.z) { return false; }
    if has(HAS_INV_PRIOR) && !prior_is_valid(prior_inv(p)) { return false; }
    return true;
}

struct Unit {
    n: vec3<f32>,
    len: f32,
    ok: bool,
}

// loss::normal::normalize.
fn normalize3(v: vec3<f32>) -> Unit {
    var u: Unit;
    u.ok = false;
    if !(finite(v.x) && finite(v.y) && finite(v.z)) { return u; }
    let len = sqrt(v.x * v.x + v.y * v.y + v.z * v.z);
    if !(finite(len) && len > MIN_NORMAL_LENGTH) { return u; }
    u.n = vec3<f32>(v.x / len, v.y / len, v.z / len);
    u.len = len;
    u.ok = true;
    return u;
}

struct Discrepancy {
    value: f32,
    grad: vec3<f32>,
}

// ‖a − b‖₁ + (1 − a·b) and its gradient w.r.t. a (loss::normal).
fn discrepancy(a: vec3<f32>, b: vec3<f32>) -> Discrepancy {
    var r: Discrepancy;
    r.value = 1.0;
    for (var k = 0u; k < 3u; k++) {
        let d = a[k] - b[k];
        r.value += abs(d) - a[k] * b[k];
        r.grad[k] = sign(d) - b[k];
    }
    return r;
}

fn normalize_backward(n: vec3<f32>, len: f32, g: vec3<f32>) -> vec3<f32> {
    let d = n.x * g.x + n.y * g.y + n.z * g.z;
    return vec3<f32>((g.x - n.x * d) / len, (g.y - n.y * d) / len, (g.z - n.z * d) / len);
}

fn cross3(a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

fn ray(x: u32, y: u32) -> vec3<f32> {
    return vec3<f32>((f32(x) + 0.5 - lp.intr.z) / lp.intr.x, (f32(y) + 0.5 - lp.intr.w) / lp.intr.y, 1.0);
}

fn point(x: u32, y: u32) -> vec3<f32> {
    let d = depth_at(y * lp.dims.x + x);
    let r = ray(x, y);
    return vec3<f32>(d * r.x, d * r.y, d);
}

fn depth_ok(p: u32) -> bool {
    let d = depth_at(p);
    return supervised(p) && finite(d) && d > 0.0;
}

@compute @workgroup_size(256)
fn geo_local(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let p = pixel_id(wid, nwg, lid);
    if p >= lp.dims.z { return; }
    let w = lp.dims.x;
    let h = lp.dims.y;
    let x = p % w;
    let y = p / w;
    let o = VALS * p;
    let g = GEO * p;
    for (var j = 0u; j < GEO; j++) { geo[g + j] = 0.0; }
    mkeys[p] = 0xffffffffu;
    if !supervised(p) { return; }

    if has(NORMAL_ON) {
        let t = normalize3(prior_normal(p));
        let r = normalize3(rnormal(p));
        if t.ok && r.ok {
            let d = discrepancy(r.n, t.n);
            let gr = normalize_backward(r.n, r.len, d.grad);
            vals[o + 3u] = d.value;
            vals[o + 4u] = 1.0;
            geo[g + 1u] = gr.x;
            geo[g + 2u] = gr.y;
            geo[g + 3u] = gr.z;
        }
    }

    if has(DNORMAL_ON) {
        var tn = rnormal(p);
        if has(HAS_NORMAL_PRIOR) { tn = prior_normal(p); }
        let t = normalize3(tn);
        let border = x == 0u || y == 0u || x + 1u >= w || y + 1u >= h;
        if t.ok && !border && depth_ok(p) && depth_ok(p - 1u) && depth_ok(p + 1u)
            && depth_ok(p - w) && depth_ok(p + w) {
            let dh = point(x + 1u, y) - point(x - 1u, y);
            let dv = point(x, y + 1u) - point(x, y - 1u);
            let c = normalize3(cross3(dv, dh));
            if c.ok {
                var s = 1.0;
                if dot3(c.n, point(x, y)) > 0.0 { s = -1.0; }
                let nrm = s * c.n;
                let d = discrepancy(nrm, t.n);
                let gs = s * d.grad;
                let gc = normalize_backward(s * nrm, c.len, gs);
                let gv = cross3(dh, gc);
                let gh = cross3(gc, dv);
                vals[o + 5u] = d.value;
                vals[o + 6u] = 1.0;
                for (var k = 0u; k < 3u; k++) {
                    geo[g + 4u + k] = gv[k];
                    geo[g + 7u + k] = gh[k];
                }
            }
        }
    }

    if has(INV_DEPTH_ON) {
        let d = depth_at(p);
        if finite(d) && d > 0.0 && prior_is_valid(prior_inv(p)) {
            geo[g] = 1.0;
            vals[o + 8u] = 1.0;
            mkeys[p] = bitcast<u32>(1.0 / d);
        }
    }
}

fn id_used(p: u32) -> bool { return geo[GEO * p] > 0.5; }

fn gv_at(p: u32) -> vec3<f32> {
    return vec3<f32>(geo[GEO * p + 4u], geo[GEO * p + 5u], geo[GEO * p + 6u]);
}
fn gh_at(p: u32) -> vec3<f32> {
    return vec3<f32>(geo[GEO * p + 7u], geo[GEO * p + 8u], geo[GEO * p + 9u]);
}

// cos φ between the image gradients of D̂ and of the prior depth
// (loss::inverse_depth).
fn cos_phi(x: u32, y: u32) -> f32 {
    let w = lp.dims.x;
    if x == 0u || y == 0u || x + 1u >= w || y + 1u >= lp.dims.y { return 1.0; }
    let p = y * w + x;
    let l = p - 1u;
    let r = p + 1u;
    let u = p - w;
    let d = p + w;
    if !(id_used(l) && id_used(r) && id_used(u) && id_used(d)) { return 1.0; }
    let gh = vec2<f32>(depth_at(r) - depth_at(l), depth_at(d) - depth_at(u));
    let ge = vec2<f32>(1.0 / prior_inv(r) - 1.0 / prior_inv(l), 1.0 / prior_inv(d) - 1.0 / prior_inv(u));
    let nh = sqrt(gh.x * gh.x + gh.y * gh.y);
    let ne = sqrt(ge.x * ge.x + ge.y * ge.y);
    let floor = 2.0 * lp.norm.z;
    if !(nh > floor * depth_at(p) && ne > floor / prior_inv(p)) { return 1.0; }
    let norms = nh * ne;
    if !(finite(norms) && norms > 0.0) { return 1.0; }
    return clamp((gh.x * ge.x + gh.y * ge.y) / norms, -1.0, 1.0);
}

@compute @workgroup_size(256)
fn geo_grad(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let p = pixel_id(wid, nwg, lid);
    if p >= lp.dims.z { return; }
    let w = lp.dims.x;
    let h = lp.dims.y;
    let x = p % w;
    let y = p / w;

    var gn = vec3<f32>(0.0);
    let n_count = counts[4];
    if has(NORMAL_ON) && vals[VALS * p + 4u] > 0.5 {
        let inv = 1.0 / n_count;
        let gr = vec3<f32>(geo[GEO * p + 1u], geo[GEO * p + 2u], geo[GEO * p + 3u]);
        gn = lp.weights.y * (gr * inv);
    }

    var gd = 0.0;
    let dn_count = counts[6];
    if has(DNORMAL_ON) && dn_count > 0.0 {
        let inv = 1.0 / dn_count;
        var dp = vec3<f32>(0.0);
        if y >= 1u { dp += gv_at(p - w); }
        if y + 1u < h { dp -= gv_at(p + w); }
        if x >= 1u { dp += gh_at(p - 1u); }
        if x + 1u < w { dp -= gh_at(p + 1u); }
        gd = gd + lp.weights.z * (inv * dot3(dp, ray(x, y)));
    }

    let id_count = counts[8];
    if has(INV_DEPTH_ON) && id_used(p) {
        let inv_count = lp.conf.w / id_count;
        let inv = 1.0 / depth_at(p);
        let diff = inv - prior_inv(p);
        let l = abs(diff);
        var wd = 1.0;
        if has(CONFIDENCE_ON) {
            let median = bitcast<f32>(sel[256]);
            let eps = l / median;
            wd = exp((cos_phi(x, y) - 1.0) / lp.conf.x) * exp(-eps / lp.conf.y);
        }
        var s = 0.0;
        if diff > 0.0 { s = 1.0; } else if diff < 0.0 { s = -1.0; }
        vals[VALS * p + 7u] = wd * l;
        gd = gd + lp.weights.w * (inv_count * wd * s * (-inv * inv));
    }
    gin[8u * p + 4u] = gd;
    gin[8u * p + 5u] = gn.x;
    gin[8u * p + 6u] = gn.y;
    gin[8u * p + 7u] = gn.z;
}
