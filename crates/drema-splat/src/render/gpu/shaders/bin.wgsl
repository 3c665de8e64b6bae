// Tile binning. `emit`: every visible Gaussian writes one (tile, depth bits, index) triple per
// 16×16 tile its footprint box touches, at its exclusive-scan offset, so the triples start in
// index order. `ranges`: after sorting, each tile's [start, end) in the sorted list.

struct Splat {
    mean_conic: vec4<f32>,
    conic_depth: vec4<f32>,
    color_label: vec4<f32>,
    bounds: vec4<i32>,
}

struct BinParams {
    // Gaussians, sorted entries, image width, image height.
    count: u32,
    total: u32,
    width: u32,
    height: u32,
    // Tiles in x.
    tiles_x: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

const TILE: i32 = 16;

@group(0) @binding(0) var<uniform> params: BinParams;
@group(0) @binding(1) var<storage, read> splats: array<Splat>;
@group(0) @binding(2) var<storage, read> counts: array<u32>;
@group(0) @binding(3) var<storage, read> offsets: array<u32>;
@group(0) @binding(4) var<storage, read_write> key_hi: array<u32>;
@group(0) @binding(5) var<storage, read_write> key_lo: array<u32>;
@group(0) @binding(6) var<storage, read_write> values: array<u32>;
@group(0) @binding(7) var<storage, read_write> tile_ranges: array<vec2<u32>>;

@compute @workgroup_size(256)
fn emit(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) t: u32,
) {
    // Dispatches wider than 65535 workgroups wrap into y.
    let i = (wid.y * nwg.x + wid.x) * 256u + t;
    if i >= params.count || counts[i] == 0u {
        return;
    }
    let s = splats[i];
    let wi = i32(params.width);
    let hi = i32(params.height);
    let tx0 = max(s.bounds.x, 0) / TILE;
    let ty0 = max(s.bounds.y, 0) / TILE;
    let tx1 = min(s.bounds.z, wi - 1) / TILE;
    let ty1 = min(s.bounds.w, hi - 1) / TILE;
    let depth = bitcast<u32>(s.conic_depth.y);
    var o = offsets[i];
    for (var ty = ty0; ty <= ty1; ty++) {
        for (var tx = tx0; tx <= tx1; tx++) {
            key_hi[o] = u32(ty) * params.tiles_x + u32(tx);
            key_lo[o] = depth;
            values[o] = i;
            o++;
        }
    }
}

@compute @workgroup_size(256)
fn ranges(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) t: u32,
) {
    // Dispatches wider than 65535 workgroups wrap into y.
    let j = (wid.y * nwg.x + wid.x) * 256u + t;
    if j >= params.total {
        return;
    }
    let tile = key_hi[j];
    if j == 0u || key_hi[j - 1u] != tile {
        tile_ranges[tile].x = j;
    }
    if j + 1u == params.total || key_hi[j + 1u] != tile {
        tile_ranges[tile].y = j + 1u;
    }
}
