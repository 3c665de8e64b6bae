// Exclusive prefix sum, in place, of `data[0..len]` by one workgroup of 256 threads: each
// thread sums a contiguous chunk, the 256 chunk sums are scanned in workgroup memory
// (Hillis–Steele), and each thread writes its chunk's running sums. The grand total goes to
// `totals[total_slot]`. Used for the per-Gaussian tile offsets and the radix-sort histograms.

struct ScanParams {
    len: u32,
    total_slot: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<uniform> params: ScanParams;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> totals: array<u32>;

var<workgroup> sums: array<u32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) t: u32) {
    let n = params.len;
    let chunk = (n + 255u) / 256u;
    let start = min(t * chunk, n);
    let end = min(start + chunk, n);
    var s = 0u;
    for (var i = start; i < end; i++) {
        s += data[i];
    }
    sums[t] = s;
    workgroupBarrier();
    for (var off = 1u; off < 256u; off <<= 1u) {
        var v = 0u;
        if t >= off {
            v = sums[t - off];
        }
        workgroupBarrier();
        sums[t] += v;
        workgroupBarrier();
    }
    var run = 0u;
    if t > 0u {
        run = sums[t - 1u];
    }
    for (var i = start; i < end; i++) {
        let x = data[i];
        data[i] = run;
        run += x;
    }
    if t == 255u {
        totals[params.total_slot] = sums[255];
    }
}
