// Backward compositing, one workgroup per tile, one thread per pixel: the
// tile's list is walked back to front from the furthest entry any pixel
// blended, each pixel reconstructing its transmittance by division (as
// raster::composite::backward_tile), and every pixel adds its share of a
// Gaussian's 14 projected-quantity gradients with float atomics. Upstream
// image gradients are first turned into gradients of the linear sums
// (as cpu::pixel_grads).

@group(0) @binding(0) var<uniform> cam: Cam;
@group(0) @binding(1) var<storage, read> proj: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> rects: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read> tile_vals: array<u32>;
@group(0) @binding(4) var<storage, read> ranges: array<u32>;
@group(0) @binding(5) var<storage, read> state: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> last_in: array<u32>;
// Upstream gradients per pixel: (rgb, alpha), (depth, normal).
@group(0) @binding(7) var<storage, read> gin: array<vec4<f32>>;
// 14 per Gaussian: mean2d 2, conic 3, opacity, colour 3, depth_p,
// depth_z, normal 3 (raster::project::ProjectedGrad).
@group(0) @binding(8) var<storage, read_write> pgrad: array<atomic<F32_ATOMIC>>;
ATOMIC_ADD(pgrad)

const BATCH: u32 = 128u;
var<workgroup> s_proj: array<vec4<f32>, 640>;
var<workgroup> s_rect: array<vec4<u32>, 128>;
var<workgroup> s_id: array<u32, 128>;
var<workgroup> kmax: atomic<u32>;
var<workgroup> s_uniform: u32;

@compute @workgroup_size(16, 16)
fn raster_bwd(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>,
              @builtin(local_invocation_index) t: u32) {
    let pr = tile_pixel(wid, lid3);
    let tile = pr.tile;
    let px = pr.px;
    let py = pr.py;
    let inside = pr.inside;
    let u = pr.u;
    let v = pr.v;
    let rx = pr.rx;
    let ry = pr.ry;
    let rnorm = pr.rnorm;
    let grazing = cam.center_grazing.w;
    let near = cam.trans_near.w;

    var tr = 0.0;
    var suffix = 0.0;
    var last = 0u;
    var g_rgb = vec3<f32>(0.0);
    var g_alpha = 0.0;
    var g_dsum = 0.0;
    var g_nsum = vec3<f32>(0.0);
    if t == 0u { atomicStore(&kmax, 0u); }
    workgroupBarrier();
    if inside {
        let pix = py * cam.dims.x + px;
        let s0 = state[2u * pix];
        let nsum = state[2u * pix + 1u].xyz;
        let g0 = gin[2u * pix];
        let g1 = gin[2u * pix + 1u];
        let a = s0.x;
        tr = s0.z;
        last = last_in[pix];
        g_rgb = g0.xyz;
        suffix = tr * dot(g_rgb, cam.bg.xyz);
        g_alpha = g0.w;
        if a > 0.0 {
            let gd = g1.x;
            g_dsum = gd / a;
            g_alpha -= gd * (s0.y / a) / a;
        }
        let len = sqrt(nsum.x * nsum.x + nsum.y * nsum.y + nsum.z * nsum.z);
        if len > 0.0 {
            let nh = nsum / len;
            let gn = g1.yzw;
            g_nsum = (gn - nh * dot(nh, gn)) / len;
        }
        atomicMax(&kmax, last);
    }
    if t == 0u { s_uniform = ranges[2u * tile]; }
    let start = workgroupUniformLoad(&s_uniform);
    if t == 0u { s_uniform = atomicLoad(&kmax); }
    var hi = workgroupUniformLoad(&s_uniform);

    loop {
        if hi == 0u { break; }
        var lo = 0u;
        if hi > BATCH { lo = hi - BATCH; }
        workgroupBarrier();
        if t < hi - lo {
            let g = tile_vals[start + lo + t];
            s_id[t] = g;
            for (var c = 0u; c < 5u; c++) { s_proj[5u * t + c] = proj[5u * g + c]; }
            s_rect[t] = rects[g];
        }
        workgroupBarrier();
        for (var jj = hi - lo; jj > 0u; jj--) {
            let j = jj - 1u;
            let k1 = lo + j + 1u;
            if k1 > last { continue; }
            if !covers(s_rect[j], pr) { continue; }
            let p0 = s_proj[5u * j];
            let p1 = s_proj[5u * j + 1u];
            let dx = p0.x - u;
            let dy = p0.y - v;
            let sigma = 0.5 * (p0.z * dx * dx + p1.x * dy * dy) + p0.w * dx * dy;
            let gv = fast_exp(-sigma);
            let raw = p1.y * gv;
            let alpha = min(ALPHA_MAX, raw);
            if !(sigma >= 0.0 && alpha >= ALPHA_MIN) { continue; }
            let color = s_proj[5u * j + 2u].xyz;
            let normal = s_proj[5u * j + 3u].xyz;
            let nrv = s_proj[5u * j + 4u];
            let one_minus = 1.0 - alpha;
            let t_i = tr / one_minus;
            let w = alpha * t_i;
            let nr = nrv.x * u + (nrv.y * v + nrv.z);
            var d = p1.w / nr;
            let ok = abs(nr) >= grazing * rnorm && d >= near;
            if !ok { d = p1.z; }
            let gf = dot(g_rgb, color) + g_alpha + g_dsum * d + dot(g_nsum, normal);
            let d_alpha = t_i * gf - suffix / one_minus;
            suffix += w * gf;
            tr = t_i;
            let ddw = w * g_dsum;
            var q = 0.0;
            var dz = ddw;
            if ok { q = ddw / nr; dz = 0.0; }
            let gn = w * g_nsum - q * d * vec3<f32>(rx, ry, 1.0);
            var da = 0.0;
            if raw <= ALPHA_MAX { da = d_alpha; }
            let ds = -da * alpha;
            let base = 14u * s_id[j];
            pgrad_add(base, ds * (p0.z * dx + p0.w * dy));
            pgrad_add(base + 1u, ds * (p0.w * dx + p1.x * dy));
            pgrad_add(base + 2u, ds * 0.5 * dx * dx);
            pgrad_add(base + 3u, ds * dx * dy);
            pgrad_add(base + 4u, ds * 0.5 * dy * dy);
            pgrad_add(base + 5u, da * gv);
            pgrad_add(base + 6u, w * g_rgb.x);
            pgrad_add(base + 7u, w * g_rgb.y);
            pgrad_add(base + 8u, w * g_rgb.z);
            pgrad_add(base + 9u, q);
            pgrad_add(base + 10u, dz);
            pgrad_add(base + 11u, gn.x);
            pgrad_add(base + 12u, gn.y);
            pgrad_add(base + 13u, gn.z);
        }
        hi = lo;
    }
}
