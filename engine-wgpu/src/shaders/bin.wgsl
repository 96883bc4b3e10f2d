// Tile binning. After the depth sort (`order` = Gaussians front to back,
// ties by index, as the CPU engine's bin::bin), `gather` lines up each
// Gaussian's tile count in that order (plus a trailing 0, so the exclusive
// scan's last element is the total), `emit` writes one (tile, Gaussian)
// pair per covered tile, and after the stable sort by tile `ranges` finds
// each tile's slice: every tile's list is then front to back.

@group(0) @binding(0) var<uniform> cam: Cam;
@group(0) @binding(1) var<storage, read> order: array<u32>;
@group(0) @binding(2) var<storage, read> touched: array<u32>;
@group(0) @binding(3) var<storage, read> rects: array<vec4<u32>>;
@group(0) @binding(4) var<storage, read_write> offsets: array<u32>;
@group(0) @binding(5) var<storage, read_write> tile_keys: array<u32>;
@group(0) @binding(6) var<storage, read_write> tile_vals: array<u32>;
@group(0) @binding(7) var<storage, read_write> ranges: array<u32>;
@group(0) @binding(8) var<uniform> count: vec4<u32>; // x: pairs

@compute @workgroup_size(256)
fn gather(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let s = group_index(wid, nwg) * 256u + lid;
    let n = cam.cfg.x;
    if s < n { offsets[s] = touched[order[s]]; }
    if s == n { offsets[s] = 0u; }
}

@compute @workgroup_size(256)
fn emit(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let s = group_index(wid, nwg) * 256u + lid;
    if s >= cam.cfg.x { return; }
    let g = order[s];
    if touched[g] == 0u { return; }
    let tr = rects[g] / TILE;
    var o = offsets[s];
    for (var ty = tr.y; ty <= tr.w; ty++) {
        for (var tx = tr.x; tx <= tr.z; tx++) {
            tile_keys[o] = ty * cam.dims.z + tx;
            tile_vals[o] = g;
            o++;
        }
    }
}

@compute @workgroup_size(256)
fn find_ranges(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let e = group_index(wid, nwg) * 256u + lid;
    let m = count.x;
    if e >= m { return; }
    let k = tile_keys[e];
    if e == 0u || tile_keys[e - 1u] != k { ranges[2u * k] = e; }
    if e + 1u == m || tile_keys[e + 1u] != k { ranges[2u * k + 1u] = e + 1u; }
}
