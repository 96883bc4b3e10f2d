// Exclusive prefix sum of u32, in place: `scan_blocks` scans each block of
// 256 and writes the block totals to `sums`; the host scans `sums` the same
// way (recursively) and `add_sums` adds each block's offset back.

struct ScanParams {
    count: u32,
    blocks: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<uniform> sp: ScanParams;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

var<workgroup> sh: array<u32, 256>;

@compute @workgroup_size(256)
fn scan_blocks(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) t: u32) {
    let block = wid.x + wid.y * nwg.x;
    let i = block * 256u + t;
    var v = 0u;
    if i < sp.count { v = data[i]; }
    sh[t] = v;
    workgroupBarrier();
    for (var off = 1u; off < 256u; off <<= 1u) {
        var a = 0u;
        if t >= off { a = sh[t - off]; }
        workgroupBarrier();
        sh[t] += a;
        workgroupBarrier();
    }
    if i < sp.count { data[i] = sh[t] - v; }
    if t == 255u && block < sp.blocks { sums[block] = sh[255]; }
}

@compute @workgroup_size(256)
fn add_sums(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) t: u32) {
    let block = wid.x + wid.y * nwg.x;
    let i = block * 256u + t;
    if i < sp.count && block < sp.blocks { data[i] += sums[block]; }
}
