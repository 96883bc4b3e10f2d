// One pass of a stable LSD radix sort of (key, value) u32 pairs on the
// 4-bit digit at `shift`, portable (no subgroup operations): blocks of
// 2048 elements, 128 threads × 16 consecutive elements each, so thread
// order is element order and the scatter is stable. `hist` counts digits
// per block into `hist[digit · blocks + block]`; the host scans that array
// (exclusive), which makes it the global start of each (digit, block);
// `scatter` recounts, ranks within the block and writes out.

struct SortParams {
    count: u32,
    shift: u32,
    blocks: u32,
    pad0: u32,
}

const PER_THREAD: u32 = 16u;
const THREADS: u32 = 128u;
const BLOCK: u32 = 2048u;

@group(0) @binding(0) var<uniform> rp: SortParams;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> vals_in: array<u32>;
@group(0) @binding(3) var<storage, read_write> hist: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> vals_out: array<u32>;

var<workgroup> cnt: array<atomic<u32>, 16>;
var<workgroup> ranks: array<u32, 2048>;
var<workgroup> part: array<u32, 128>;

@compute @workgroup_size(128)
fn hist_pass(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) t: u32) {
    let block = wid.x + wid.y * nwg.x;
    if t < 16u { atomicStore(&cnt[t], 0u); }
    workgroupBarrier();
    var local: array<u32, 16>;
    let base = block * BLOCK + t * PER_THREAD;
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = base + j;
        if e < rp.count && block < rp.blocks {
            let d = (keys_in[e] >> rp.shift) & 15u;
            local[d] += 1u;
        }
    }
    for (var d = 0u; d < 16u; d++) {
        if local[d] > 0u { atomicAdd(&cnt[d], local[d]); }
    }
    workgroupBarrier();
    if t < 16u && block < rp.blocks { hist[t * rp.blocks + block] = atomicLoad(&cnt[t]); }
}

@compute @workgroup_size(128)
fn scatter_pass(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) t: u32) {
    let block = wid.x + wid.y * nwg.x;
    let valid_block = block < rp.blocks;
    var local: array<u32, 16>;
    var digit: array<u32, 16>;
    let base = block * BLOCK + t * PER_THREAD;
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = base + j;
        if e < rp.count && valid_block {
            let d = (keys_in[e] >> rp.shift) & 15u;
            digit[j] = d;
            local[d] += 1u;
        }
    }
    for (var d = 0u; d < 16u; d++) { ranks[d * THREADS + t] = local[d]; }
    workgroupBarrier();
    // Exclusive scan of `ranks` (digit-major): thread t owns 16 consecutive
    // entries, then the 128 partial sums are scanned across threads.
    var tmp: array<u32, 16>;
    var s = 0u;
    for (var j = 0u; j < PER_THREAD; j++) {
        tmp[j] = s;
        s += ranks[t * PER_THREAD + j];
    }
    part[t] = s;
    workgroupBarrier();
    for (var off = 1u; off < THREADS; off <<= 1u) {
        var a = 0u;
        if t >= off { a = part[t - off]; }
        workgroupBarrier();
        part[t] += a;
        workgroupBarrier();
    }
    let prefix = part[t] - s;
    workgroupBarrier();
    for (var j = 0u; j < PER_THREAD; j++) { ranks[t * PER_THREAD + j] = tmp[j] + prefix; }
    workgroupBarrier();
    if !valid_block { return; }
    // ranks[d·128 + t] − ranks[d·128] = elements of digit d before thread t.
    var next: array<u32, 16>;
    for (var d = 0u; d < 16u; d++) {
        next[d] = hist[d * rp.blocks + block] + ranks[d * THREADS + t] - ranks[d * THREADS];
    }
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = base + j;
        if e < rp.count {
            let d = digit[j];
            let dst = next[d];
            next[d] = dst + 1u;
            keys_out[dst] = keys_in[e];
            vals_out[dst] = vals_in[e];
        }
    }
}
