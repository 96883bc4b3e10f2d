// The optimiser side of a device training step, one thread per Gaussian,
// the WGSL twin of urbangs_engine::optim::adam, loss::flatten and
// densify::DensifyStats::add_view:
//
//   flatten        L_s: smallest scale per Gaussian (summed by reduce.wgsl)
//                  and its gradient added to the log-scale gradient
//   check_grads    the first non-finite gradient of each group
//   adam_step      Adam on every group with its learning rate (skipped
//                  entirely when a gradient or the loss is not finite,
//                  frozen Gaussians untouched) and the densification
//                  statistics of this view
//   check_params   the first non-finite parameter after the update
//   reset_opacity  opacity reset with its moments forgotten
//
// Parameters and moments use the packed chunk layout (means 3n,
// log-scales 3n, quaternions 4n, opacity n, SH k3·n); gradients are
// project_bwd's output (the same, with mean2d 2n before SH).

struct AdamParams {
    cfg: vec4<u32>,      // n, k3, gather statistics, flatten on
    lr: vec4<f32>,       // means, log-scales, quaternions, opacity
    lr_sh: vec4<f32>,    // SH DC, SH rest, flatten weight, 1/n
    adam: vec4<f32>,     // β1, β2, ε, 1/(1−β1ᵗ)
    misc: vec4<f32>,     // 1/√(1−β2ᵗ), W/2, H/2, 0
    reset: vec4<f32>,    // opacity reset: largest opacity, its logit, 0, 0
}

@group(0) @binding(0) var<uniform> ap: AdamParams;
@group(0) @binding(1) var<storage, read_write> params: array<f32>;
@group(0) @binding(2) var<storage, read_write> m1: array<f32>;
@group(0) @binding(3) var<storage, read_write> m2: array<f32>;
@group(0) @binding(4) var<storage, read_write> grads: array<f32>;
@group(0) @binding(5) var<storage, read> frozen: array<u32>;
@group(0) @binding(6) var<storage, read> radii: array<f32>;
// Per Gaussian: Σ‖∂L/∂mean2d‖ (NDC), views, largest radius; float bits.
@group(0) @binding(7) var<storage, read_write> stats: array<u32>;
// [0, 5): first bad gradient per group (means, log-scales, quaternions,
// opacity: Gaussian; SH: value position), [5, 10): the same for the
// parameters; stored as 0xffffffff − index so that a cleared buffer means
// none and atomicMax keeps the first.
@group(0) @binding(8) var<storage, read_write> flags: array<atomic<u32>>;
@group(0) @binding(9) var<storage, read_write> smin: array<f32>;
// Column sums of the loss values and the flattening sum: a non-finite one
// means a non-finite loss, and nothing is updated.
@group(0) @binding(10) var<storage, read> loss_sums: array<f32>;
@group(0) @binding(11) var<storage, read> flat_sum: array<f32>;

const LOSS_SUMS: u32 = 9u;

fn finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

fn gaussian_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * 256u + lid;
}

fn mark(slot: u32, index: u32) {
    atomicMax(&flags[slot], 0xffffffffu - index);
}

// Gradient offsets of the groups (project_bwd's layout).
fn g_means(n: u32) -> u32 { return 0u; }
fn g_ls(n: u32) -> u32 { return 3u * n; }
fn g_quats(n: u32) -> u32 { return 6u * n; }
fn g_opacity(n: u32) -> u32 { return 10u * n; }
fn g_mean2d(n: u32) -> u32 { return 11u * n; }
fn g_sh(n: u32) -> u32 { return 13u * n; }
// Parameter offsets (the chunk layout); SH starts at 11 n.
fn p_sh(n: u32) -> u32 { return 11u * n; }

@compute @workgroup_size(256)
fn flatten(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let i = gaussian_id(wid, nwg, lid);
    let n = ap.cfg.x;
    if i >= n { return; }
    let o = 3u * n + 3u * i;
    var k = 0u;
    if params[o + 1u] < params[o + k] { k = 1u; }
    if params[o + 2u] < params[o + k] { k = 2u; }
    let s = exp(params[o + k]);
    smin[i] = s;
    let g = g_ls(n) + 3u * i + k;
    grads[g] = grads[g] + ap.lr_sh.z * (s * ap.lr_sh.w);
}

@compute @workgroup_size(256)
fn check_grads(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = gaussian_id(wid, nwg, lid);
    let n = ap.cfg.x;
    if i >= n { return; }
    let k3 = ap.cfg.y;
    var ok = true;
    for (var a = 0u; a < 3u; a++) { ok = ok && finite(grads[g_means(n) + 3u * i + a]); }
    if !ok { mark(0u, i); }
    ok = true;
    for (var a = 0u; a < 3u; a++) { ok = ok && finite(grads[g_ls(n) + 3u * i + a]); }
    if !ok { mark(1u, i); }
    ok = true;
    for (var a = 0u; a < 4u; a++) { ok = ok && finite(grads[g_quats(n) + 4u * i + a]); }
    if !ok { mark(2u, i); }
    if !finite(grads[g_opacity(n) + i]) { mark(3u, i); }
    for (var a = 0u; a < k3; a++) {
        if !finite(grads[g_sh(n) + k3 * i + a]) {
            mark(4u, k3 * i + a);
            break;
        }
    }
}

fn update(p: u32, g: f32, lr: f32) {
    let b1 = ap.adam.x;
    let b2 = ap.adam.y;
    let m = b1 * m1[p] + (1.0 - b1) * g;
    let v = b2 * m2[p] + (1.0 - b2) * g * g;
    m1[p] = m;
    m2[p] = v;
    let denom = sqrt(v) * ap.misc.x + ap.adam.z;
    params[p] = params[p] - lr * ap.adam.w * m / denom;
}

@compute @workgroup_size(256)
fn adam_step(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let i = gaussian_id(wid, nwg, lid);
    let n = ap.cfg.x;
    if i >= n { return; }
    for (var s = 0u; s < 5u; s++) {
        if atomicLoad(&flags[s]) != 0u { return; }
    }
    for (var c = 0u; c < LOSS_SUMS; c++) {
        if !finite(loss_sums[c]) { return; }
    }
    if ap.cfg.w != 0u && !finite(flat_sum[0]) { return; }
    let k3 = ap.cfg.y;
    if ap.cfg.z != 0u {
        let r = radii[i];
        if r > 0.0 {
            let gx = grads[g_mean2d(n) + 2u * i] * ap.misc.y;
            let gy = grads[g_mean2d(n) + 2u * i + 1u] * ap.misc.z;
            stats[3u * i] = bitcast<u32>(bitcast<f32>(stats[3u * i]) + sqrt(gx * gx + gy * gy));
            stats[3u * i + 1u] = stats[3u * i + 1u] + 1u;
            stats[3u * i + 2u] = bitcast<u32>(max(bitcast<f32>(stats[3u * i + 2u]), r));
        }
    }
    if frozen[i] != 0u { return; }
    for (var a = 0u; a < 3u; a++) { update(3u * i + a, grads[g_means(n) + 3u * i + a], ap.lr.x); }
    for (var a = 0u; a < 3u; a++) { update(3u * n + 3u * i + a, grads[g_ls(n) + 3u * i + a], ap.lr.y); }
    for (var a = 0u; a < 4u; a++) { update(6u * n + 4u * i + a, grads[g_quats(n) + 4u * i + a], ap.lr.z); }
    update(10u * n + i, grads[g_opacity(n) + i], ap.lr.w);
    for (var a = 0u; a < k3; a++) {
        var lr = ap.lr_sh.y;
        if a < 3u { lr = ap.lr_sh.x; }
        update(p_sh(n) + k3 * i + a, grads[g_sh(n) + k3 * i + a], lr);
    }
}

@compute @workgroup_size(256)
fn check_params(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let i = gaussian_id(wid, nwg, lid);
    let n = ap.cfg.x;
    if i >= n { return; }
    let k3 = ap.cfg.y;
    var ok = true;
    for (var a = 0u; a < 3u; a++) { ok = ok && finite(params[3u * i + a]); }
    if !ok { mark(5u, i); }
    ok = true;
    for (var a = 0u; a < 3u; a++) { ok = ok && finite(params[3u * n + 3u * i + a]); }
    if !ok { mark(6u, i); }
    ok = true;
    for (var a = 0u; a < 4u; a++) { ok = ok && finite(params[6u * n + 4u * i + a]); }
    if !ok { mark(7u, i); }
    if !finite(params[10u * n + i]) { mark(8u, i); }
    for (var a = 0u; a < k3; a++) {
        if !finite(params[p_sh(n) + k3 * i + a]) {
            mark(9u, k3 * i + a);
            break;
        }
    }
}

@compute @workgroup_size(256)
fn reset_opacity(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) lid: u32) {
    let i = gaussian_id(wid, nwg, lid);
    let n = ap.cfg.x;
    if i >= n { return; }
    let o = 10u * n + i;
    m1[o] = 0.0;
    m2[o] = 0.0;
    if frozen[i] != 0u { return; }
    if 1.0 / (1.0 + exp(-params[o])) > ap.reset.x { params[o] = ap.reset.y; }
}
