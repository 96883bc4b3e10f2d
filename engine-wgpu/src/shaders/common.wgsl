// Shared by every kernel: the per-render constants, the chunk of Gaussians
// a dispatch works on, and the float atomic add (compare-exchange on u32 as
// the portable path). Mirrors urbangs_engine::raster constants exactly.

struct Cam {
    rot0: vec4<f32>,          // columns of the world-to-camera rotation
    rot1: vec4<f32>,
    rot2: vec4<f32>,
    trans_near: vec4<f32>,    // translation, near plane
    center_grazing: vec4<f32>,// camera centre (world), grazing cosine
    intr: vec4<f32>,          // fx, fy, cx, cy
    lims: vec4<f32>,          // tangent clamp: -x, +x, -y, +y
    bg: vec4<f32>,            // background rgb
    dims: vec4<u32>,          // width, height, tiles_x, tiles_y
    cfg: vec4<u32>,           // gaussians, active SH degree, stored coeffs, median flag
}

// One chunk of the packed Gaussian parameters: `base` is the first
// Gaussian, `len` how many; in the chunk buffer means start at 0,
// log-scales at 3 len, quaternions at 6 len, opacity logits at 10 len and
// SH at 11 len.
struct Chunk {
    base: u32,
    len: u32,
    pad0: u32,
    pad1: u32,
}

const TILE: u32 = 16u;
const ALPHA_MAX: f32 = 0.99;
const ALPHA_MIN: f32 = 1.0 / 255.0;
const T_MIN: f32 = 1e-4;
const DILATION: f32 = 0.3;
const EXTENT_SIGMAS: f32 = 3.33;

// Linear workgroup index of a dispatch laid out as (x ≤ 65535, y).
fn group_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + wid.y * nwg.x;
}

// The pixel a rasteriser thread owns (one 16×16 workgroup per tile) and
// its camera ray (rx, ry, 1), shared by raster_fwd.wgsl and
// raster_bwd.wgsl (the CPU engine's RayParams).
struct TilePixel {
    tile: u32,
    px: u32,
    py: u32,
    inside: bool,
    u: f32,       // pixel centre
    v: f32,
    rx: f32,
    ry: f32,
    rnorm: f32,   // |(rx, ry, 1)|
}

fn tile_pixel(wid: vec3<u32>, lid3: vec3<u32>) -> TilePixel {
    var p: TilePixel;
    p.tile = wid.x + wid.y * cam.dims.z;
    p.px = wid.x * TILE + lid3.x;
    p.py = wid.y * TILE + lid3.y;
    p.inside = p.px < cam.dims.x && p.py < cam.dims.y;
    p.u = f32(p.px) + 0.5;
    p.v = f32(p.py) + 0.5;
    p.rx = (p.u - cam.intr.z) / cam.intr.x;
    p.ry = (p.v - cam.intr.w) / cam.intr.y;
    p.rnorm = sqrt(p.rx * p.rx + p.ry * p.ry + 1.0);
    return p;
}

// Whether a Gaussian with culling rectangle `rect` (pixels, inclusive) is
// evaluated at the pixel: its rows, and the eight-pixel chunks of the tile
// row the rectangle's columns touch — exactly the pixels the CPU engine's
// chunked compositing evaluates (raster::composite::footprint).
fn covers(rect: vec4<u32>, p: TilePixel) -> bool {
    if p.py < rect.y || p.py > rect.w { return false; }
    let x0 = p.px - p.px % TILE;
    let chunk = (p.px - x0) / 8u;
    return chunk >= (max(rect.x, x0) - x0) / 8u && chunk <= (min(rect.z, x0 + TILE - 1u) - x0) / 8u;
}

fn cam_rot() -> mat3x3<f32> {
    return mat3x3<f32>(cam.rot0.xyz, cam.rot1.xyz, cam.rot2.xyz);
}

// exp(x) exactly as urbangs_engine::raster::composite::fast_exp computes it
// (Cody–Waite reduction, Cephes polynomial), so the α tests of both
// engines agree; round() replaces the CPU's shift trick (same result).
fn fast_exp(x_in: f32) -> f32 {
    let x = clamp(x_in, -87.0, 88.0);
    let n = round(x * 1.4426950408889634);
    let r = x - n * 0.6933594 - n * -2.1219444e-4;
    var p = 1.9875691e-4;
    p = p * r + 1.3981999e-3;
    p = p * r + 8.333452e-3;
    p = p * r + 4.1665796e-2;
    p = p * r + 1.6666665e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    return y * bitcast<f32>(u32(i32(n) + 127) << 23u);
}
