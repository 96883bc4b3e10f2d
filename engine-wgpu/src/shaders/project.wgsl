// Projection forward, one thread per Gaussian of a chunk: EWA projection
// with gsplat's tangent clamp, dilated 2D covariance and conic, opacity,
// SH colour, oriented plane normal with the intersection-depth terms, and
// the opacity-aware screen rectangle. Port of raster::project::project_one.

@group(0) @binding(0) var<uniform> cam: Cam;
@group(0) @binding(1) var<uniform> chunk: Chunk;
@group(0) @binding(2) var<storage, read> params: array<f32>;
// 5 vec4 per Gaussian: (mean2d, conic.ab), (conic.c, opacity, z, n·p),
// (colour, 0), (normal, 0), (nr, 0).
@group(0) @binding(3) var<storage, read_write> proj: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> rects: array<vec4<u32>>;
@group(0) @binding(5) var<storage, read_write> radii: array<f32>;
// Depth sort key (bits of z, all ones when culled) and its payload.
@group(0) @binding(6) var<storage, read_write> depth_keys: array<u32>;
@group(0) @binding(7) var<storage, read_write> order: array<u32>;
@group(0) @binding(8) var<storage, read_write> touched: array<u32>;

fn sh_color(i: u32, dir_unnorm: vec3<f32>) -> vec3<f32> {
    let l = max(sqrt(dir_unnorm.x * dir_unnorm.x + dir_unnorm.y * dir_unnorm.y + dir_unnorm.z * dir_unnorm.z), 1e-12);
    let d = dir_unnorm / l;
    var b: array<f32, 16>;
    sh_basis(cam.cfg.y, d, &b);
    let nb = (cam.cfg.y + 1u) * (cam.cfg.y + 1u);
    let k3 = cam.cfg.z * 3u;
    let off = 11u * chunk.len + k3 * i;
    var c = vec3<f32>(0.5);
    for (var k = 0u; k < nb; k++) {
        c += b[k] * vec3<f32>(params[off + 3u * k], params[off + 3u * k + 1u], params[off + 3u * k + 2u]);
    }
    return max(c, vec3<f32>(0.0));
}

@compute @workgroup_size(256)
fn project(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let i = group_index(wid, nwg) * 256u + lid;
    if i >= chunk.len { return; }
    let g = chunk.base + i;
    order[g] = g;
    depth_keys[g] = 0xffffffffu;
    touched[g] = 0u;
    radii[g] = 0.0;
    let near = cam.trans_near.w;
    let f = footprint(i);
    let mean = f.mean;
    let p = f.p;
    if !(p.z >= near) { return; }
    let opacity = f.opacity;
    let sigma_max = log(opacity / ALPHA_MIN);
    if !(sigma_max > 0.0) { return; }
    if !(f.qn > 0.0) { return; }
    let ls = f.ls;
    let wr = f.wr;
    let fx = cam.intr.x;
    let fy = cam.intr.y;
    let sa = f.sa;
    let sb = f.sb;
    let sc = f.sc;
    let det = f.det;
    if !(det > 0.0) { return; }
    let conic = vec3<f32>(sc / det, -sb / det, sa / det);
    let mean2d = vec2<f32>(fx * p.x / p.z + cam.intr.z, fy * p.y / p.z + cam.intr.w);
    let k = min(sqrt(2.0 * sigma_max), EXTENT_SIGMAS) * 1.001 + 1e-3;
    let ex = k * sqrt(sa);
    let ey = k * sqrt(sc);
    let x0 = max(ceil(mean2d.x - ex - 0.5), 0.0);
    let x1 = min(floor(mean2d.x + ex - 0.5), f32(cam.dims.x) - 1.0);
    let y0 = max(ceil(mean2d.y - ey - 0.5), 0.0);
    let y1 = min(floor(mean2d.y + ey - 0.5), f32(cam.dims.y) - 1.0);
    if !(x0 <= x1 && y0 <= y1) { return; }
    let rect = vec4<u32>(u32(x0), u32(y0), u32(x1), u32(y1));

    let kmin = smallest_axis(ls);
    var wrv = wr;
    var n = wrv[kmin];
    if dot(n, p) > 0.0 { n = -n; }
    let cx = cam.intr.z;
    let cy = cam.intr.w;
    let nr = vec3<f32>(n.x / fx, n.y / fy, n.z - n.x * cx / fx - n.y * cy / fy);
    let color = sh_color(i, mean - cam.center_grazing.xyz);

    proj[5u * g] = vec4<f32>(mean2d, conic.x, conic.y);
    proj[5u * g + 1u] = vec4<f32>(conic.z, opacity, p.z, dot(n, p));
    proj[5u * g + 2u] = vec4<f32>(color, 0.0);
    proj[5u * g + 3u] = vec4<f32>(n, 0.0);
    proj[5u * g + 4u] = vec4<f32>(nr, 0.0);
    rects[g] = rect;
    radii[g] = max(ex, ey);
    depth_keys[g] = bitcast<u32>(p.z);
    let tr = rect / TILE;
    touched[g] = (tr.z - tr.x + 1u) * (tr.w - tr.y + 1u);
}
