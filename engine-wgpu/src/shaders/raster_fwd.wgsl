// Forward compositing, one workgroup per 16×16 tile, one thread per pixel:
// the tile's front-to-back list is staged through workgroup memory in
// batches; each pixel blends exactly as raster::composite::forward_tile
// (α cap, 1/255 skip, stop before T < 1e-4, intersection depth with the
// grazing/near fallback, median depth) and counts hits and significance
// per Gaussian with atomics (unless the render is for training). The tile stops once every pixel is done.

@group(0) @binding(0) var<uniform> cam: Cam;
@group(0) @binding(1) var<storage, read> proj: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> rects: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read> tile_vals: array<u32>;
@group(0) @binding(4) var<storage, read> ranges: array<u32>;
// Per pixel: (alpha, Σwd, T_final, 0), (Σwn, 0) — what backward needs.
@group(0) @binding(5) var<storage, read_write> state: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> last_out: array<u32>;
@group(0) @binding(7) var<storage, read_write> hits: array<atomic<u32>>;
@group(0) @binding(8) var<storage, read_write> sig: array<atomic<F32_ATOMIC>>;
ATOMIC_ADD(sig)
// Per pixel: rgb, alpha, depth, normal, median (9 floats).
@group(0) @binding(9) var<storage, read_write> images: array<f32>;

const BATCH: u32 = 128u;
var<workgroup> s_proj: array<vec4<f32>, 640>;
var<workgroup> s_rect: array<vec4<u32>, 128>;
var<workgroup> s_id: array<u32, 128>;
var<workgroup> n_done: atomic<u32>;
var<workgroup> s_uniform: u32;

@compute @workgroup_size(16, 16)
fn raster_fwd(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>,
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
    let live = (min(cam.dims.x, (wid.x + 1u) * TILE) - wid.x * TILE)
             * (min(cam.dims.y, (wid.y + 1u) * TILE) - wid.y * TILE);
    let grazing = cam.center_grazing.w;
    let near = cam.trans_near.w;
    let median = (cam.cfg.w & 1u) != 0u;
    // Training does not read hits and significance: skip their atomics.
    let stats = (cam.cfg.w & 2u) == 0u;

    if t == 0u {
        atomicStore(&n_done, 0u);
        s_uniform = ranges[2u * tile];
    }
    let start = workgroupUniformLoad(&s_uniform);
    if t == 0u { s_uniform = ranges[2u * tile + 1u]; }
    let end = workgroupUniformLoad(&s_uniform);

    var tr = 1.0;
    var rgb = vec3<f32>(0.0);
    var dsum = 0.0;
    var nsum = vec3<f32>(0.0);
    var last = 0u;
    var med = 0.0;
    var done = !inside;

    for (var b = start; b < end; b += BATCH) {
        workgroupBarrier();
        if t < BATCH && b + t < end {
            let g = tile_vals[b + t];
            s_id[t] = g;
            for (var c = 0u; c < 5u; c++) { s_proj[5u * t + c] = proj[5u * g + c]; }
            s_rect[t] = rects[g];
        }
        if t == 0u { s_uniform = atomicLoad(&n_done); }
        let nd = workgroupUniformLoad(&s_uniform);
        if nd >= live { break; }
        let cnt = min(BATCH, end - b);
        for (var j = 0u; j < cnt; j++) {
            if done { break; }
            if !covers(s_rect[j], pr) { continue; }
            let p0 = s_proj[5u * j];
            let p1 = s_proj[5u * j + 1u];
            let dx = p0.x - u;
            let dy = p0.y - v;
            let sigma = 0.5 * (p0.z * dx * dx + p1.x * dy * dy) + p0.w * dx * dy;
            let alpha = min(ALPHA_MAX, p1.y * fast_exp(-sigma));
            if !(sigma >= 0.0 && alpha >= ALPHA_MIN) { continue; }
            let t_new = tr * (1.0 - alpha);
            if t_new < T_MIN {
                done = true;
                atomicAdd(&n_done, 1u);
                break;
            }
            let w = alpha * tr;
            let nrv = s_proj[5u * j + 4u];
            let nr = nrv.x * u + (nrv.y * v + nrv.z);
            var d = p1.w / nr;
            if !(abs(nr) >= grazing * rnorm && d >= near) { d = p1.z; }
            rgb += w * s_proj[5u * j + 2u].xyz;
            nsum += w * s_proj[5u * j + 3u].xyz;
            dsum += w * d;
            if median && tr > 0.5 && t_new <= 0.5 { med = d; }
            tr = t_new;
            last = b - start + j + 1u;
            if stats {
                let g = s_id[j];
                atomicAdd(&hits[g], 1u);
                sig_add(g, w);
            }
        }
    }
    if !inside { return; }
    let pix = py * cam.dims.x + px;
    let a = 1.0 - tr;
    state[2u * pix] = vec4<f32>(a, dsum, tr, 0.0);
    state[2u * pix + 1u] = vec4<f32>(nsum, 0.0);
    last_out[pix] = last;
    let o = 9u * pix;
    images[o] = rgb.x + tr * cam.bg.x;
    images[o + 1u] = rgb.y + tr * cam.bg.y;
    images[o + 2u] = rgb.z + tr * cam.bg.z;
    images[o + 3u] = a;
    var depth = 0.0;
    if a > 0.0 { depth = dsum / a; }
    images[o + 4u] = depth;
    let len = sqrt(nsum.x * nsum.x + nsum.y * nsum.y + nsum.z * nsum.z);
    var nrm = vec3<f32>(0.0);
    if len > 0.0 { nrm = nsum / len; }
    images[o + 5u] = nrm.x;
    images[o + 6u] = nrm.y;
    images[o + 7u] = nrm.z;
    images[o + 8u] = med;
}
