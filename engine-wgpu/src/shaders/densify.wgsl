// 3DGS density control on the device, the WGSL twin of
// urbangs_engine::densify::densify_and_prune for two samples per split:
//
//   mark        candidates (mean gradient ≥ threshold, not frozen, not
//               background) as sort keys, largest gradient first
//   (radix sort of the keys, ties by index as on the CPU)
//   take        the first `budget` candidates become clones (small) or
//               splits (large), the rest are capped; flags for the scans
//   (exclusive scans: each source's slot among the clones and the splits)
//   extend      the extended model: the originals, then the clones, then
//               two samples per split around their source (the host draws
//               the standard normals from the run's RNG, as the CPU does)
//   prune_mark  what survives: not a split source, and (unless frozen)
//               opaque enough and, after the first reset, not oversized
//   (exclusive scan of the survivors: their place in the new model)
//   compact     the new model, moments carried, new Gaussians' zero
//
// Packed layouts as in adam.wgsl: means 3n, log-scales 3n, quaternions 4n,
// opacity n, SH k3·n for `n` Gaussians (n, the extended m or the kept k).

struct DensifyParams {
    sizes: vec4<u32>,      // n, k3, extended m, kept
    plan: vec4<u32>,       // budget, prune big, background on, 0
    thr: vec4<f32>,        // gradient threshold, clone/split boundary, min opacity, max screen size
    big: vec4<f32>,        // largest world size, background radius, 0, 0
    centre: vec4<f32>,     // background centre
    slots: vec4<u32>,      // clones, splits, 0, 0
}

@group(0) @binding(0) var<uniform> dp: DensifyParams;
@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> m1: array<f32>;
@group(0) @binding(3) var<storage, read> m2: array<f32>;
@group(0) @binding(4) var<storage, read> stats: array<u32>;
@group(0) @binding(5) var<storage, read> frozen: array<u32>;
@group(0) @binding(6) var<storage, read_write> keys: array<u32>;
@group(0) @binding(7) var<storage, read_write> vals: array<u32>;
// 0: untouched, 1: clone, 2: split.
@group(0) @binding(8) var<storage, read_write> kind: array<u32>;
@group(0) @binding(9) var<storage, read_write> clone_slot: array<u32>;
@group(0) @binding(10) var<storage, read_write> split_slot: array<u32>;
// Candidates, capped, pruned.
@group(0) @binding(11) var<storage, read_write> counters: array<atomic<u32>>;
@group(0) @binding(12) var<storage, read_write> x_params: array<f32>;
@group(0) @binding(13) var<storage, read_write> x_m1: array<f32>;
@group(0) @binding(14) var<storage, read_write> x_m2: array<f32>;
@group(0) @binding(15) var<storage, read_write> x_frozen: array<u32>;
@group(0) @binding(16) var<storage, read_write> x_radii: array<f32>;
@group(0) @binding(17) var<storage, read_write> keep: array<u32>;
@group(0) @binding(18) var<storage, read_write> o_params: array<f32>;
@group(0) @binding(19) var<storage, read_write> o_m1: array<f32>;
@group(0) @binding(20) var<storage, read_write> o_m2: array<f32>;
@group(0) @binding(21) var<storage, read_write> o_frozen: array<u32>;
// Three standard normals per split sample, sources in index order.
@group(0) @binding(22) var<storage, read> noise: array<f32>;

fn item(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * 256u + lid;
}

// Offset of value `a` of group `g` (0 means, 1 log-scales, 2 quaternions,
// 3 opacity, 4 SH) of Gaussian `i` in a packed buffer of `n` Gaussians.
fn at(n: u32, g: u32, i: u32, a: u32) -> u32 {
    switch g {
        case 0u: { return 3u * i + a; }
        case 1u: { return 3u * n + 3u * i + a; }
        case 2u: { return 6u * n + 4u * i + a; }
        case 3u: { return 10u * n + i; }
        default: { return 11u * n + dp.sizes.y * i + a; }
    }
}

fn width(g: u32) -> u32 {
    switch g {
        case 0u, 1u: { return 3u; }
        case 2u: { return 4u; }
        case 3u: { return 1u; }
        default: { return dp.sizes.y; }
    }
}

fn mean_of(i: u32) -> vec3<f32> {
    let n = dp.sizes.x;
    return vec3<f32>(params[at(n, 0u, i, 0u)], params[at(n, 0u, i, 1u)], params[at(n, 0u, i, 2u)]);
}

fn scale_of(i: u32) -> vec3<f32> {
    let n = dp.sizes.x;
    return exp(vec3<f32>(params[at(n, 1u, i, 0u)], params[at(n, 1u, i, 1u)], params[at(n, 1u, i, 2u)]));
}

fn background(mean: vec3<f32>) -> bool {
    if dp.plan.z == 0u { return false; }
    let d = mean - dp.centre.xyz;
    return sqrt(d.x * d.x + d.y * d.y + d.z * d.z) > dp.big.y;
}

fn max3(v: vec3<f32>) -> f32 { return max(max(v.x, v.y), v.z); }

@compute @workgroup_size(256)
fn mark(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = item(wid, nwg, lid);
    let n = dp.sizes.x;
    if i >= n { return; }
    let denom = stats[3u * i + 1u];
    var grad = 0.0;
    if denom > 0u { grad = bitcast<f32>(stats[3u * i]) / f32(denom); }
    vals[i] = i;
    keys[i] = 0xffffffffu;
    kind[i] = 0u;
    if grad >= dp.thr.x && frozen[i] == 0u && !background(mean_of(i)) {
        // Non-negative floats order like their bits: complementing sorts
        // the largest gradient first.
        keys[i] = ~bitcast<u32>(grad);
        atomicAdd(&counters[0], 1u);
    }
}

@compute @workgroup_size(256)
fn take(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let r = item(wid, nwg, lid);
    let n = dp.sizes.x;
    if r >= n { return; }
    if keys[r] != 0xffffffffu {
        let i = vals[r];
        if r < dp.plan.x {
            if max3(scale_of(i)) <= dp.thr.y { kind[i] = 1u; } else { kind[i] = 2u; }
        } else {
            atomicAdd(&counters[1], 1u);
        }
    }
}

@compute @workgroup_size(256)
fn flags(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let i = item(wid, nwg, lid);
    let n = dp.sizes.x;
    if i > n { return; }
    var k = 0u;
    if i < n { k = kind[i]; }
    clone_slot[i] = u32(k == 1u);
    split_slot[i] = u32(k == 2u);
}

// Copies Gaussian `i` (parameters, and moments when `moments`) to slot `e`
// of the extended model.
fn copy_out(i: u32, e: u32, moments: bool) {
    let n = dp.sizes.x;
    let m = dp.sizes.z;
    for (var g = 0u; g < 5u; g++) {
        for (var a = 0u; a < width(g); a++) {
            let src = at(n, g, i, a);
            let dst = at(m, g, e, a);
            x_params[dst] = params[src];
            if moments {
                x_m1[dst] = m1[src];
                x_m2[dst] = m2[src];
            } else {
                x_m1[dst] = 0.0;
                x_m2[dst] = 0.0;
            }
        }
    }
}

@compute @workgroup_size(256)
fn extend(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = item(wid, nwg, lid);
    let n = dp.sizes.x;
    if i >= n { return; }
    let m = dp.sizes.z;
    copy_out(i, i, true);
    x_frozen[i] = frozen[i];
    x_radii[i] = bitcast<f32>(stats[3u * i + 2u]);
    let k = kind[i];
    if k == 1u {
        let e = n + clone_slot[i];
        copy_out(i, e, false);
        x_frozen[e] = 0u;
        x_radii[e] = 0.0;
    } else if k == 2u {
        let s = scale_of(i);
        let mean = mean_of(i);
        let q = vec4<f32>(params[at(n, 2u, i, 0u)], params[at(n, 2u, i, 1u)],
                          params[at(n, 2u, i, 2u)], params[at(n, 2u, i, 3u)]);
        let qh = q / sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
        let r = rotation(qh.x, qh.y, qh.z, qh.w);
        let ls = log(s / 1.6);
        for (var t = 0u; t < 2u; t++) {
            let e = n + dp.slots.x + 2u * split_slot[i] + t;
            copy_out(i, e, false);
            let z = 6u * split_slot[i] + 3u * t;
            let p = mean + r * (vec3<f32>(noise[z], noise[z + 1u], noise[z + 2u]) * s);
            for (var a = 0u; a < 3u; a++) {
                x_params[at(m, 0u, e, a)] = p[a];
                x_params[at(m, 1u, e, a)] = ls[a];
            }
            x_frozen[e] = 0u;
            x_radii[e] = 0.0;
        }
    }
}

@compute @workgroup_size(256)
fn prune_mark(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let e = item(wid, nwg, lid);
    let n = dp.sizes.x;
    let m = dp.sizes.z;
    if e > m { return; }
    if e == m {
        keep[e] = 0u;
        return;
    }
    if e < n && kind[e] == 2u {
        keep[e] = 0u;
        return;
    }
    keep[e] = 1u;
    if x_frozen[e] != 0u { return; }
    let mean = vec3<f32>(x_params[at(m, 0u, e, 0u)], x_params[at(m, 0u, e, 1u)], x_params[at(m, 0u, e, 2u)]);
    let s = exp(vec3<f32>(x_params[at(m, 1u, e, 0u)], x_params[at(m, 1u, e, 1u)], x_params[at(m, 1u, e, 2u)]));
    let big = dp.plan.y != 0u && !background(mean) && (x_radii[e] > dp.thr.w || max3(s) > dp.big.x);
    let opacity = 1.0 / (1.0 + exp(-x_params[at(m, 3u, e, 0u)]));
    if opacity < dp.thr.z || big {
        keep[e] = 0u;
        atomicAdd(&counters[2], 1u);
    }
}

@compute @workgroup_size(256)
fn compact(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let e = item(wid, nwg, lid);
    let m = dp.sizes.z;
    let k = dp.sizes.w;
    if e >= m { return; }
    let o = keep[e];
    if keep[e + 1u] == o { return; }
    for (var g = 0u; g < 5u; g++) {
        for (var a = 0u; a < width(g); a++) {
            let src = at(m, g, e, a);
            let dst = at(k, g, o, a);
            o_params[dst] = x_params[src];
            o_m1[dst] = x_m1[src];
            o_m2[dst] = x_m2[src];
        }
    }
    o_frozen[o] = x_frozen[e];
}
