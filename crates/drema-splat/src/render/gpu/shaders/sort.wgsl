// One pass of a stable least-significant-digit radix sort of (key_hi, key_lo, value) triples by
// the 8-bit digit `(word >> shift) & 255` of key_lo (word 0) or key_hi (word 1). Four passes
// over key_lo (depth bits) then two over key_hi (tile index) order the pairs by tile, then
// depth, then emission order (the Gaussian's index): the CPU renderer's order.
//
// `histogram`: per block of 256 elements, how many have each digit, stored digit-major
// (`block_hist[digit · blocks + block]`) so that one exclusive scan (scan.wgsl) gives every
// block's first destination per digit. `scatter`: each element goes to its block's offset for
// its digit plus the number of earlier elements of the block with the same digit (stable).

struct SortParams {
    len: u32,
    blocks: u32,
    word: u32,
    shift: u32,
}

@group(0) @binding(0) var<uniform> params: SortParams;
@group(0) @binding(1) var<storage, read> hi_in: array<u32>;
@group(0) @binding(2) var<storage, read> lo_in: array<u32>;
@group(0) @binding(3) var<storage, read> val_in: array<u32>;
@group(0) @binding(4) var<storage, read_write> hi_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> lo_out: array<u32>;
@group(0) @binding(6) var<storage, read_write> val_out: array<u32>;
@group(0) @binding(7) var<storage, read_write> block_hist: array<u32>;

var<workgroup> hist: array<atomic<u32>, 256>;
var<workgroup> digits: array<u32, 256>;

fn digit(i: u32) -> u32 {
    var k: u32;
    if params.word == 0u {
        k = lo_in[i];
    } else {
        k = hi_in[i];
    }
    return (k >> params.shift) & 255u;
}

@compute @workgroup_size(256)
fn histogram(
    @builtin(local_invocation_index) t: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    atomicStore(&hist[t], 0u);
    workgroupBarrier();
    // Dispatches wider than 65535 workgroups wrap into y.
    let block = wid.y * nwg.x + wid.x;
    let i = block * 256u + t;
    if i < params.len {
        atomicAdd(&hist[digit(i)], 1u);
    }
    workgroupBarrier();
    if block < params.blocks {
        block_hist[t * params.blocks + block] = atomicLoad(&hist[t]);
    }
}

@compute @workgroup_size(256)
fn scatter(
    @builtin(local_invocation_index) t: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    // Dispatches wider than 65535 workgroups wrap into y.
    let block = wid.y * nwg.x + wid.x;
    let i = block * 256u + t;
    var d = 0xffffffffu;
    if i < params.len {
        d = digit(i);
    }
    digits[t] = d;
    workgroupBarrier();
    if i < params.len {
        var rank = 0u;
        for (var k = 0u; k < t; k++) {
            if digits[k] == d {
                rank++;
            }
        }
        let dst = block_hist[d * params.blocks + block] + rank;
        hi_out[dst] = hi_in[i];
        lo_out[dst] = lo_in[i];
        val_out[dst] = val_in[i];
    }
}
