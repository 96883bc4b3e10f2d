// Projection backward, one thread per Gaussian of a chunk: chains the
// summed projected-quantity gradients to the parameters (conic → 2D
// covariance → Jacobian and M = W R S, screen mean, oriented normal and
// intersection depth, SH colour and view direction, opacity). Port of
// raster::project::project_one_backward; output layout as the chunk's
// parameters, plus mean2d at 11 len and SH at 13 len.

@group(0) @binding(0) var<uniform> cam: Cam;
@group(0) @binding(1) var<uniform> chunk: Chunk;
@group(0) @binding(2) var<storage, read> params: array<f32>;
@group(0) @binding(3) var<storage, read> touched: array<u32>;
@group(0) @binding(4) var<storage, read> pgrad: array<f32>;
@group(0) @binding(5) var<storage, read_write> grad_out: array<f32>;

// ∂L/∂(w, x, y, z) given ∂L/∂R, g[c][r] = ∂L/∂R[r][c].
fn rotation_backward(q: vec4<f32>, g: mat3x3<f32>) -> vec4<f32> {
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    let e00 = g[0][0]; let e01 = g[1][0]; let e02 = g[2][0];
    let e10 = g[0][1]; let e11 = g[1][1]; let e12 = g[2][1];
    let e20 = g[0][2]; let e21 = g[1][2]; let e22 = g[2][2];
    let gw = 2.0 * (-z * e01 + y * e02 + z * e10 - x * e12 - y * e20 + x * e21);
    let gx = 2.0 * (y * e01 + z * e02 + y * e10 - 2.0 * x * e11 - w * e12 + z * e20 + w * e21 - 2.0 * x * e22);
    let gy = 2.0 * (-2.0 * y * e00 + x * e01 + w * e02 + x * e10 + z * e12 - w * e20 + z * e21 - 2.0 * y * e22);
    let gz = 2.0 * (-2.0 * z * e00 - w * e01 + x * e02 + w * e10 - 2.0 * z * e11 + y * e12 + x * e20 + y * e21);
    return vec4<f32>(gw, gx, gy, gz);
}

fn outer(a: vec3<f32>, b: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(a * b.x, a * b.y, a * b.z);
}

@compute @workgroup_size(256)
fn project_bwd(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = group_index(wid, nwg) * 256u + lid;
    let c = chunk.len;
    if i >= c { return; }
    let g = chunk.base + i;
    let k3 = cam.cfg.z * 3u;
    // Zero this Gaussian's outputs (culled ones stay zero).
    for (var a = 0u; a < 3u; a++) { grad_out[3u * i + a] = 0.0; grad_out[3u * c + 3u * i + a] = 0.0; }
    for (var a = 0u; a < 4u; a++) { grad_out[6u * c + 4u * i + a] = 0.0; }
    grad_out[10u * c + i] = 0.0;
    grad_out[11u * c + 2u * i] = 0.0;
    grad_out[11u * c + 2u * i + 1u] = 0.0;
    for (var a = 0u; a < k3; a++) { grad_out[13u * c + k3 * i + a] = 0.0; }
    if touched[g] == 0u { return; }

    let pb = 14u * g;
    let pg_mean2d = vec2<f32>(pgrad[pb], pgrad[pb + 1u]);
    let pg_conic = vec3<f32>(pgrad[pb + 2u], pgrad[pb + 3u], pgrad[pb + 4u]);
    let pg_opacity = pgrad[pb + 5u];
    let pg_color = vec3<f32>(pgrad[pb + 6u], pgrad[pb + 7u], pgrad[pb + 8u]);
    let pg_depth_p = pgrad[pb + 9u];
    let pg_depth_z = pgrad[pb + 10u];
    let pg_normal = vec3<f32>(pgrad[pb + 11u], pgrad[pb + 12u], pgrad[pb + 13u]);

    let f = footprint(i);
    let mean = f.mean;
    let rot = cam_rot();
    let p = f.p;
    let opacity = f.opacity;
    let qn = f.qn;
    let qh = f.qh;
    let r = f.r;
    let ls = f.ls;
    let s = f.s;
    let wr = f.wr;
    let m = f.m;
    let fx = cam.intr.x;
    let fy = cam.intr.y;
    let z = p.z;
    let ux = f.ux;
    let uy = f.uy;
    let clamped_x = ux != p.x / z;
    let clamped_y = uy != p.y / z;
    let j0 = f.j0;
    let j1 = f.j1;
    let t0 = f.t0;
    let t1 = f.t1;
    let sa = f.sa;
    let sb = f.sb;
    let sc = f.sc;
    let det = f.det;
    let qa = sc / det;
    let qb = -sb / det;
    let qc = sa / det;

    let ga = pg_conic.x;
    let gb = 0.5 * pg_conic.y;
    let gc = pg_conic.z;
    let x00 = ga * qa + gb * qb;
    let x01 = ga * qb + gb * qc;
    let x10 = gb * qa + gc * qb;
    let x11 = gb * qb + gc * qc;
    let gs00 = -(qa * x00 + qb * x10);
    let gs01 = -(qa * x01 + qb * x11);
    let gs11 = -(qb * x01 + qc * x11);
    let gt0 = 2.0 * (t0 * gs00 + t1 * gs01);
    let gt1 = 2.0 * (t0 * gs01 + t1 * gs11);
    let gm = outer(j0, gt0) + outer(j1, gt1);
    let gj0 = m * gt0;
    let gj1 = m * gt1;

    var gp = vec3<f32>(0.0);
    let tx = ux * z;
    let ty = uy * z;
    let z2 = z * z;
    let z3 = z2 * z;
    gp.z += gj0.x * (-fx / z2) + gj0.z * (2.0 * fx * tx / z3);
    gp.z += gj1.y * (-fy / z2) + gj1.z * (2.0 * fy * ty / z3);
    let gtx = gj0.z * (-fx / z2);
    let gty = gj1.z * (-fy / z2);
    if clamped_x { gp.z += gtx * tx / z; } else { gp.x += gtx; }
    if clamped_y { gp.z += gty * ty / z; } else { gp.y += gty; }
    let gu = pg_mean2d.x;
    let gv = pg_mean2d.y;
    gp.x += fx / z * gu;
    gp.y += fy / z * gv;
    gp.z += -fx * p.x / z2 * gu - fy * p.y / z2 * gv;

    let kmin = smallest_axis(ls);
    var wrv = wr;
    var n = wrv[kmin];
    var flip = 1.0;
    if dot(n, p) > 0.0 { flip = -1.0; }
    n *= flip;
    gp += n * pg_depth_p;
    gp.z += pg_depth_z;
    let gn = pg_normal + p * pg_depth_p;

    let wt = transpose(rot);
    let grs = wt * gm;
    var gr = mat3x3<f32>(grs[0] * s.x, grs[1] * s.y, grs[2] * s.z);
    gr[kmin] += wt * gn * flip;
    var rv = r;
    var grsv = grs;
    for (var a = 0u; a < 3u; a++) {
        grad_out[3u * c + 3u * i + a] = s[a] * dot(rv[a], grsv[a]);
    }
    let gq = rotation_backward(qh, gr);
    let dq = dot(gq, qh);
    let gqo = (gq - qh * dq) / qn;
    for (var a = 0u; a < 4u; a++) { grad_out[6u * c + 4u * i + a] = gqo[a]; }

    // SH colour (also moves the mean through the view direction).
    let dir = mean - cam.center_grazing.xyz;
    let len = max(sqrt(dir.x * dir.x + dir.y * dir.y + dir.z * dir.z), 1e-12);
    let d = dir / len;
    var b: array<f32, 16>;
    var gb3: array<vec3<f32>, 16>;
    sh_basis(cam.cfg.y, d, &b);
    sh_basis_grad(cam.cfg.y, d, &gb3);
    let nb = (cam.cfg.y + 1u) * (cam.cfg.y + 1u);
    let off = 11u * c + k3 * i;
    var raw = vec3<f32>(0.5);
    for (var k = 0u; k < nb; k++) {
        raw += b[k] * vec3<f32>(params[off + 3u * k], params[off + 3u * k + 1u], params[off + 3u * k + 2u]);
    }
    let gcol = select(pg_color, vec3<f32>(0.0), raw < vec3<f32>(0.0));
    var d_dir = vec3<f32>(0.0);
    for (var k = 0u; k < nb; k++) {
        let co = vec3<f32>(params[off + 3u * k], params[off + 3u * k + 1u], params[off + 3u * k + 2u]);
        let o = 13u * c + k3 * i + 3u * k;
        grad_out[o] = b[k] * gcol.x;
        grad_out[o + 1u] = b[k] * gcol.y;
        grad_out[o + 2u] = b[k] * gcol.z;
        d_dir += dot(co, gcol) * gb3[k];
    }
    let gdir = (d_dir - d * dot(d, d_dir)) / len;
    let gmean = wt * gp + gdir;
    grad_out[3u * i] = gmean.x;
    grad_out[3u * i + 1u] = gmean.y;
    grad_out[3u * i + 2u] = gmean.z;
    grad_out[10u * c + i] = pg_opacity * opacity * (1.0 - opacity);
    grad_out[11u * c + 2u * i] = pg_mean2d.x;
    grad_out[11u * c + 2u * i + 1u] = pg_mean2d.y;
}
