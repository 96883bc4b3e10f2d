// The projection prologue shared by project.wgsl and project_bwd.wgsl, the
// WGSL twin of urbangs_engine::raster::project::Footprint: a Gaussian's
// parameters read from the chunk's packed layout, its camera-space mean,
// rotation and scales, M = W R S, the tangent-clamped Jacobian rows and the
// dilated 2D covariance. The including shader declares `chunk` and
// `params`. Values of culled Gaussians may be non-finite; callers test
// before using them.

fn smallest_axis(ls: vec3<f32>) -> u32 {
    var k = 0u;
    if ls.y < ls[k] { k = 1u; }
    if ls.z < ls[k] { k = 2u; }
    return k;
}

struct Footprint {
    mean: vec3<f32>,      // world
    p: vec3<f32>,         // camera frame
    opacity: f32,
    qn: f32,              // length of the stored quaternion
    qh: vec4<f32>,        // the unit quaternion (w, x, y, z)
    r: mat3x3<f32>,       // R(qh)
    ls: vec3<f32>,        // log-scales
    s: vec3<f32>,
    wr: mat3x3<f32>,      // W R
    m: mat3x3<f32>,       // W R S
    ux: f32,              // p.x / p.z, clamped to the tangent limits
    uy: f32,
    j0: vec3<f32>,        // Jacobian rows
    j1: vec3<f32>,
    t0: vec3<f32>,        // Mᵀ j0, Mᵀ j1
    t1: vec3<f32>,
    sa: f32,              // dilated 2D covariance [[sa, sb], [sb, sc]]
    sb: f32,
    sc: f32,
    det: f32,
}

fn footprint(i: u32) -> Footprint {
    let c = chunk.len;
    var f: Footprint;
    f.mean = vec3<f32>(params[3u * i], params[3u * i + 1u], params[3u * i + 2u]);
    let rot = cam_rot();
    f.p = rot * f.mean + cam.trans_near.xyz;
    f.opacity = 1.0 / (1.0 + exp(-params[10u * c + i]));
    let q = vec4<f32>(params[6u * c + 4u * i], params[6u * c + 4u * i + 1u],
                      params[6u * c + 4u * i + 2u], params[6u * c + 4u * i + 3u]);
    f.qn = sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
    f.qh = q / f.qn;
    f.r = rotation(f.qh.x, f.qh.y, f.qh.z, f.qh.w);
    f.ls = vec3<f32>(params[3u * c + 3u * i], params[3u * c + 3u * i + 1u], params[3u * c + 3u * i + 2u]);
    f.s = exp(f.ls);
    f.wr = rot * f.r;
    f.m = mat3x3<f32>(f.wr[0] * f.s.x, f.wr[1] * f.s.y, f.wr[2] * f.s.z);
    let fx = cam.intr.x;
    let fy = cam.intr.y;
    let z = f.p.z;
    f.ux = clamp(f.p.x / z, -cam.lims.x, cam.lims.y);
    f.uy = clamp(f.p.y / z, -cam.lims.z, cam.lims.w);
    f.j0 = vec3<f32>(fx / z, 0.0, -fx * f.ux / z);
    f.j1 = vec3<f32>(0.0, fy / z, -fy * f.uy / z);
    let mt = transpose(f.m);
    f.t0 = mt * f.j0;
    f.t1 = mt * f.j1;
    f.sa = dot(f.t0, f.t0) + DILATION;
    f.sb = dot(f.t0, f.t1);
    f.sc = dot(f.t1, f.t1) + DILATION;
    f.det = f.sa * f.sc - f.sb * f.sb;
    return f;
}
