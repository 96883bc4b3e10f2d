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

fn rotation(w: f32, x: f32, y: f32, z: f32) -> mat3x3<f32> {
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

fn smallest_axis(ls: vec3<f32>) -> u32 {
    var k = 0u;
    if ls.y < ls[k] { k = 1u; }
    if ls.z < ls[k] { k = 2u; }
    return k;
}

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
    let c = chunk.len;
    order[g] = g;
    depth_keys[g] = 0xffffffffu;
    touched[g] = 0u;
    radii[g] = 0.0;
    let near = cam.trans_near.w;
    let mean = vec3<f32>(params[3u * i], params[3u * i + 1u], params[3u * i + 2u]);
    let rot = cam_rot();
    let p = rot * mean + cam.trans_near.xyz;
    if !(p.z >= near) { return; }
    let opacity = 1.0 / (1.0 + exp(-params[10u * c + i]));
    let sigma_max = log(opacity / ALPHA_MIN);
    if !(sigma_max > 0.0) { return; }
    let q = vec4<f32>(params[6u * c + 4u * i], params[6u * c + 4u * i + 1u],
                      params[6u * c + 4u * i + 2u], params[6u * c + 4u * i + 3u]);
    let qn = sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
    if !(qn > 0.0) { return; }
    let r = rotation(q.x / qn, q.y / qn, q.z / qn, q.w / qn);
    let ls = vec3<f32>(params[3u * c + 3u * i], params[3u * c + 3u * i + 1u], params[3u * c + 3u * i + 2u]);
    let s = exp(ls);
    let wr = rot * r;
    let m = mat3x3<f32>(wr[0] * s.x, wr[1] * s.y, wr[2] * s.z);
    let fx = cam.intr.x;
    let fy = cam.intr.y;
    let ux = clamp(p.x / p.z, -cam.lims.x, cam.lims.y);
    let uy = clamp(p.y / p.z, -cam.lims.z, cam.lims.w);
    let j0 = vec3<f32>(fx / p.z, 0.0, -fx * ux / p.z);
    let j1 = vec3<f32>(0.0, fy / p.z, -fy * uy / p.z);
    let mt = transpose(m);
    let t0 = mt * j0;
    let t1 = mt * j1;
    let sa = dot(t0, t0) + DILATION;
    let sb = dot(t0, t1);
    let sc = dot(t1, t1) + DILATION;
    let det = sa * sc - sb * sb;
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
