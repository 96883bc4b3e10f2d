// The parts of the tile loop raster_fwd.wgsl and raster_bwd.wgsl share: a
// batch of the tile's depth-sorted entries staged in workgroup memory, a
// staged Gaussian's opacity at a pixel (conic, α cap) and its intersection
// depth with the grazing/near fallback, exactly as the CPU engine's
// raster::composite evaluates them.

const BATCH: u32 = 128u;
var<workgroup> s_proj: array<vec4<f32>, 640>;   // 5 per staged entry
var<workgroup> s_rect: array<vec4<u32>, 128>;
var<workgroup> s_id: array<u32, 128>;
var<workgroup> s_uniform: u32;

// Thread t stages entry `first + t` of the tile list when t < count.
fn stage_entry(first: u32, t: u32, count: u32) {
    if t < count {
        let g = tile_vals[first + t];
        s_id[t] = g;
        for (var c = 0u; c < 5u; c++) { s_proj[5u * t + c] = proj[5u * g + c]; }
        s_rect[t] = rects[g];
    }
}

// Staged entry j at pixel centre (u, v): offset from its mean, Mahalanobis
// term, falloff, uncapped and capped opacity.
struct Splat {
    dx: f32,
    dy: f32,
    sigma: f32,
    falloff: f32,
    raw: f32,
    alpha: f32,
}

fn splat_at(j: u32, u: f32, v: f32) -> Splat {
    let p0 = s_proj[5u * j];
    let p1 = s_proj[5u * j + 1u];
    var s: Splat;
    s.dx = p0.x - u;
    s.dy = p0.y - v;
    s.sigma = 0.5 * (p0.z * s.dx * s.dx + p1.x * s.dy * s.dy) + p0.w * s.dx * s.dy;
    s.falloff = fast_exp(-s.sigma);
    s.raw = p1.y * s.falloff;
    s.alpha = min(ALPHA_MAX, s.raw);
    return s;
}

// Whether the splat blends at all (α below 1/255 is skipped).
fn blends(s: Splat) -> bool {
    return s.sigma >= 0.0 && s.alpha >= ALPHA_MIN;
}

// Staged entry j's depth along the pixel's ray: the intersection with its
// plane, or its mean's z where the ray grazes the plane or meets it before
// the near plane (`ok` false).
struct EntryDepth {
    d: f32,
    nr: f32,
    ok: bool,
}

fn entry_depth(j: u32, u: f32, v: f32, rnorm: f32) -> EntryDepth {
    let nrv = s_proj[5u * j + 4u];
    var e: EntryDepth;
    e.nr = nrv.x * u + (nrv.y * v + nrv.z);
    e.d = s_proj[5u * j + 1u].w / e.nr;
    e.ok = abs(e.nr) >= cam.center_grazing.w * rnorm && e.d >= cam.trans_near.w;
    if !e.ok { e.d = s_proj[5u * j + 1u].z; }
    return e;
}
