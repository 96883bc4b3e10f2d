// Column sums of a row-major table of `k` floats per row: each workgroup
// sums 256 rows in a fixed tree order and writes one row of partial sums,
// and the host runs the kernel again on the partials until one row is
// left, so a sum is the same bits every run.

struct ReduceParams {
    rows: u32,
    k: u32,
    groups: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> rp: ReduceParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

var<workgroup> acc: array<f32, 256>;

@compute @workgroup_size(256)
fn reduce_cols(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let g = wid.x + wid.y * nwg.x;
    let i = g * 256u + lid;
    for (var c = 0u; c < rp.k; c++) {
        var v = 0.0;
        if i < rp.rows { v = src[i * rp.k + c]; }
        acc[lid] = v;
        workgroupBarrier();
        for (var s = 128u; s > 0u; s >>= 1u) {
            if lid < s { acc[lid] += acc[lid + s]; }
            workgroupBarrier();
        }
        if lid == 0u && g < rp.groups { dst[g * rp.k + c] = acc[0]; }
        workgroupBarrier();
    }
}
