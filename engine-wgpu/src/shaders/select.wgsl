// Exact selection of the lower median of the used pixels' 1/D̂ (the
// inverse-depth loss's `median`), as a 4-pass most-significant-digit radix
// select on the float bits: positive floats order like their bits, and
// unused pixels hold the key 0xffffffff, above every candidate. Each pass
// histograms the 8-bit digit of the keys that share the prefix found so
// far (`sel_hist`), then one thread walks the histogram to the digit
// holding the wanted rank (`sel_pick`). After the fourth pass sel[256] is
// the median's bits.

// sel[0..256): histogram; 256: prefix; 257: prefix mask; 258: rank within
// the prefix; 259: passes done.
@group(0) @binding(0) var<uniform> n_keys: vec4<u32>;
@group(0) @binding(1) var<storage, read> keys: array<u32>;
@group(0) @binding(2) var<storage, read_write> sel: array<atomic<u32>>;
// Column sums of the loss values: counts[8] is the number of used pixels.
@group(0) @binding(3) var<storage, read> counts: array<f32>;

var<workgroup> local_hist: array<atomic<u32>, 256>;

@compute @workgroup_size(1)
fn sel_init() {
    let n = u32(counts[8]);
    var rank = 0u;
    if n > 0u { rank = (n - 1u) / 2u; }
    for (var b = 0u; b < 256u; b++) { atomicStore(&sel[b], 0u); }
    atomicStore(&sel[256], 0u);
    atomicStore(&sel[257], 0u);
    atomicStore(&sel[258], rank);
    atomicStore(&sel[259], 0u);
}

@compute @workgroup_size(256)
fn sel_hist(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    atomicStore(&local_hist[lid], 0u);
    workgroupBarrier();
    let i = (wid.x + wid.y * nwg.x) * 256u + lid;
    let prefix = atomicLoad(&sel[256]);
    let mask = atomicLoad(&sel[257]);
    let shift = 24u - 8u * atomicLoad(&sel[259]);
    if i < n_keys.x {
        let k = keys[i];
        if (k & mask) == prefix { atomicAdd(&local_hist[(k >> shift) & 255u], 1u); }
    }
    workgroupBarrier();
    let c = atomicLoad(&local_hist[lid]);
    if c > 0u { atomicAdd(&sel[lid], c); }
}

@compute @workgroup_size(1)
fn sel_pick() {
    let pass_ = atomicLoad(&sel[259]);
    let shift = 24u - 8u * pass_;
    var rank = atomicLoad(&sel[258]);
    var digit = 255u;
    for (var b = 0u; b < 256u; b++) {
        let c = atomicLoad(&sel[b]);
        if rank < c {
            digit = b;
            break;
        }
        rank -= c;
    }
    for (var b = 0u; b < 256u; b++) { atomicStore(&sel[b], 0u); }
    atomicStore(&sel[256], atomicLoad(&sel[256]) | (digit << shift));
    atomicStore(&sel[257], atomicLoad(&sel[257]) | (255u << shift));
    atomicStore(&sel[258], rank);
    atomicStore(&sel[259], pass_ + 1u);
}
