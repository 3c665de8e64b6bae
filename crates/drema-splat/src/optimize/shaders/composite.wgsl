// The differentiable rasteriser's compositing on the GPU (optimize/wgpu.rs): the rules of
// optimize/raster.rs in f32. Projection, sorting and binning are done on the CPU; this file
// composites the binned splats front to back (`forward`), takes the loss's per-pixel gradients
// back to each (tile, splat) entry of the lists (`backward`, one workgroup per 16 × 16 tile,
// one invocation per pixel, a tree reduction in workgroup memory per splat: no atomics on
// floats), and sums each splat's entries (`reduce`).
//
// Gradient slots per splat, 6 × vec4 (the CPU's SLOTS = 22, slots 22–23 unused): colour 0–2,
// opacity 3, the centre's camera z 4, image position 5–6, conic 7–9 (3DGS); camera-frame
// centre 10–12, σ-scaled tangents 13–15, 16–18 and the facing unit normal 19–21 (2DGS).

const MIN_ALPHA: f32 = 0.003921569; // 1 / 255
const MAX_ALPHA: f32 = 0.99;
const MIN_TRANSMITTANCE: f32 = 1e-4;

struct Params {
    // fx, fy, cx, cy
    intr: vec4<f32>,
    // background rgb, 1 for 2DGS surfels (0 for 3DGS)
    background: vec4<f32>,
    // width, height, tiles_x, splat count
    dims: vec4<u32>,
}

struct Splat {
    // image position u, v; conic a, b
    m: vec4<f32>,
    // conic c; centre depth; opacity; unused
    c: vec4<f32>,
    color: vec4<f32>,
    // footprint x0, y0, x1, y1 (inclusive, clamped to the image)
    bounds: vec4<i32>,
    // 2DGS: camera-frame centre, σ-scaled tangents and their cross product
    p: vec4<f32>,
    a: vec4<f32>,
    b: vec4<f32>,
    n: vec4<f32>,
    // 2DGS: the unit normal turned to face the camera
    normal: vec4<f32>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> splats: array<Splat>;
// tile t's entries are list[starts[t] .. starts[t + 1]]
@group(0) @binding(2) var<storage, read> starts: array<u32>;
@group(0) @binding(3) var<storage, read> list: array<u32>;
// forward: colour over the background and final transmittance; weighted depth sum and the
// entries read up to the last contribution (bit pattern of a u32)
@group(0) @binding(4) var<storage, read_write> pix_color: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> pix_state: array<vec4<f32>>;
// backward: ∂L/∂colour and ∂L/∂alpha in total; ∂L/∂(depth sum), final transmittance, last
@group(0) @binding(6) var<storage, read> pix_grad: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> pix_grad2: array<vec4<f32>>;
// 6 vec4 per list entry
@group(0) @binding(8) var<storage, read_write> entry_grads: array<vec4<f32>>;
// reduce: splat k's entries are owners[owner_start[k] .. owner_start[k + 1]]
@group(0) @binding(9) var<storage, read> owner_start: array<u32>;
@group(0) @binding(10) var<storage, read> owners: array<u32>;
@group(0) @binding(11) var<storage, read_write> splat_grads: array<vec4<f32>>;
// forward (2DGS): the composited facing normals; backward: ∂L/∂normal
@group(0) @binding(12) var<storage, read_write> pix_normal: array<vec4<f32>>;
@group(0) @binding(13) var<storage, read> pix_grad3: array<vec4<f32>>;

struct Hit {
    ok: bool,
    alpha: f32,
    depth: f32,
    // the Gaussian's value (alpha before opacity and cap)
    value: f32,
    capped: bool,
    // 2DGS: the ray–plane value won over the low-pass one
    plane: bool,
}

fn ray(x: f32, y: f32) -> vec3<f32> {
    return vec3<f32>((x - params.intr.z) / params.intr.x, (y - params.intr.w) / params.intr.y, 1.0);
}

fn surfel() -> bool {
    return params.background.w > 0.5;
}

fn evaluate(s: Splat, x: i32, y: i32) -> Hit {
    var h: Hit;
    h.ok = false;
    if x < s.bounds.x || x > s.bounds.z || y < s.bounds.y || y > s.bounds.w {
        return h;
    }
    let px = f32(x);
    let py = f32(y);
    let dx = px - s.m.x;
    let dy = py - s.m.y;
    var value: f32;
    var depth = s.c.y;
    var plane = false;
    if surfel() {
        let r = ray(px, py);
        let denom = dot(s.n.xyz, r);
        let screen = exp(-(dx * dx + dy * dy));
        var g = 0.0;
        var t = s.c.y;
        if abs(denom) > 1e-12 {
            t = dot(s.n.xyz, s.p.xyz) / denom;
            let d = r * t - s.p.xyz;
            let u = dot(d, s.a.xyz) / dot(s.a.xyz, s.a.xyz);
            let v = dot(d, s.b.xyz) / dot(s.b.xyz, s.b.xyz);
            g = exp(-0.5 * (u * u + v * v));
        }
        if screen > g {
            value = screen;
        } else {
            value = g;
            depth = t;
            plane = true;
        }
    } else {
        let power = -0.5 * (s.m.z * dx * dx + s.c.x * dy * dy) - s.m.w * dx * dy;
        value = exp(power);
    }
    let raw = s.c.z * value;
    h.alpha = min(raw, MAX_ALPHA);
    h.depth = depth;
    h.value = value;
    h.capped = raw > MAX_ALPHA;
    h.plane = plane;
    h.ok = h.alpha >= MIN_ALPHA;
    return h;
}

@compute @workgroup_size(16, 16)
fn forward(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let x = wg.x * 16u + lid.x;
    let y = wg.y * 16u + lid.y;
    if x >= params.dims.x || y >= params.dims.y {
        return;
    }
    let tile = wg.y * params.dims.z + wg.x;
    let first = starts[tile];
    let end = starts[tile + 1u];
    var trans = 1.0;
    var color = vec3<f32>(0.0);
    var dsum = 0.0;
    var normal = vec3<f32>(0.0);
    var last = 0u;
    for (var k = first; k < end; k++) {
        let s = splats[list[k]];
        let h = evaluate(s, i32(x), i32(y));
        if !h.ok {
            continue;
        }
        let next = trans * (1.0 - h.alpha);
        if next < MIN_TRANSMITTANCE {
            break;
        }
        let weight = h.alpha * trans;
        color += s.color.xyz * weight;
        dsum += h.depth * weight;
        normal += s.normal.xyz * weight;
        trans = next;
        last = k - first + 1u;
    }
    let i = y * params.dims.x + x;
    pix_color[i] = vec4<f32>(color + trans * params.background.xyz, trans);
    pix_state[i] = vec4<f32>(dsum, bitcast<f32>(last), 0.0, 0.0);
    pix_normal[i] = vec4<f32>(normal, 0.0);
}

var<workgroup> red0: array<vec4<f32>, 256>;
var<workgroup> red1: array<vec4<f32>, 256>;
var<workgroup> red2: array<vec4<f32>, 256>;
var<workgroup> deepest: atomic<u32>;
var<workgroup> deepest_plain: u32;
// Whether any pixel took part in the current splat, rotating over three iterations so that
// a flag is reset two iterations after it was last read.
var<workgroup> flags: array<u32, 3>;

// Sums red0..red2 over the workgroup into element 0 (all invocations call it).
fn reduce_tree(li: u32) {
    workgroupBarrier();
    for (var step = 128u; step > 0u; step = step >> 1u) {
        if li < step {
            red0[li] += red0[li + step];
            red1[li] += red1[li + step];
            red2[li] += red2[li + step];
        }
        workgroupBarrier();
    }
}

@compute @workgroup_size(16, 16)
fn backward(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let x = wg.x * 16u + lid.x;
    let y = wg.y * 16u + lid.y;
    let inside = x < params.dims.x && y < params.dims.y;
    let tile = wg.y * params.dims.z + wg.x;
    let first = starts[tile];
    let is_surfel = surfel();
    var trans = 0.0;
    var after_c = vec3<f32>(0.0);
    var after_d = 0.0;
    var after_n = vec3<f32>(0.0);
    var gn = vec3<f32>(0.0);
    var gc = vec3<f32>(0.0);
    var g_alpha_total = 0.0;
    var g_dsum = 0.0;
    var t_final = 0.0;
    var last = 0u;
    if inside {
        let i = y * params.dims.x + x;
        let g0 = pix_grad[i];
        let g1 = pix_grad2[i];
        gc = g0.xyz;
        g_alpha_total = g0.w;
        g_dsum = g1.x;
        t_final = g1.y;
        last = bitcast<u32>(g1.z);
        gn = pix_grad3[i].xyz;
        trans = t_final;
        after_c = params.background.xyz * t_final;
    }
    if li == 0u {
        atomicStore(&deepest, 0u);
        flags[0] = 0u;
        flags[1] = 0u;
        flags[2] = 0u;
    }
    workgroupBarrier();
    atomicMax(&deepest, last);
    workgroupBarrier();
    if li == 0u {
        deepest_plain = atomicLoad(&deepest);
    }
    let top = workgroupUniformLoad(&deepest_plain);
    let xi = i32(x);
    let yi = i32(y);
    let px = f32(x);
    let py = f32(y);
    for (var kk = top; kk > 0u; kk--) {
        let k = kk - 1u;
        let e = first + k;
        let s = splats[list[e]];
        var v0 = vec4<f32>(0.0);
        var v1 = vec4<f32>(0.0);
        var v2 = vec4<f32>(0.0);
        var v3 = vec4<f32>(0.0);
        var v4 = vec4<f32>(0.0);
        var v5 = vec4<f32>(0.0);
        var took_part = false;
        if inside && k < last {
            let h = evaluate(s, xi, yi);
            if h.ok {
                took_part = true;
                let one_minus = 1.0 - h.alpha;
                let before = trans / one_minus;
                let weight = h.alpha * before;
                var g_a = g_alpha_total * t_final / one_minus;
                v0 = vec4<f32>(gc * weight, 0.0);
                g_a += dot(gc, s.color.xyz * before - after_c / one_minus);
                after_c += s.color.xyz * weight;
                g_a += g_dsum * (h.depth * before - after_d / one_minus);
                after_d += h.depth * weight;
                // 2DGS: the normal composites as a colour without background.
                let g_normal = gn * weight;
                g_a += dot(gn, s.normal.xyz * before - after_n / one_minus);
                after_n += s.normal.xyz * weight;
                let g_depth = g_dsum * weight;
                trans = before;
                // ∂L/∂(alpha, depth) of this splat at this pixel into its slots.
                if !h.capped {
                    v0.w = g_a * h.value;
                }
                var g_value = 0.0;
                if !h.capped {
                    g_value = g_a * s.c.z;
                }
                let dx = px - s.m.x;
                let dy = py - s.m.y;
                if !is_surfel {
                    // value = exp(−½(a dx² + c dy²) − b dx dy), depth the centre's z.
                    let g_power = g_value * h.value;
                    v1 = vec4<f32>(
                        g_depth,
                        (s.m.z * dx + s.m.w * dy) * g_power,
                        (s.m.w * dx + s.c.x * dy) * g_power,
                        -0.5 * dx * dx * g_power,
                    );
                    v2 = vec4<f32>(-dx * dy * g_power, -0.5 * dy * dy * g_power, 0.0, 0.0);
                } else if !h.plane {
                    // The low-pass value exp(−(dx² + dy²)) won; depth is the centre's z.
                    let g = g_value * h.value;
                    v1 = vec4<f32>(g_depth, 2.0 * dx * g, 2.0 * dy * g, 0.0);
                } else {
                    // value = exp(−½(u² + v²)) where the ray r meets p + u a + v b at t r.
                    let r = ray(px, py);
                    let p = s.p.xyz;
                    let a = s.a.xyz;
                    let b = s.b.xyz;
                    let n = s.n.xyz;
                    let denom = dot(n, r);
                    let t = dot(n, p) / denom;
                    let d = r * t - p;
                    let aa = dot(a, a);
                    let bb = dot(b, b);
                    let u = dot(d, a) / aa;
                    let v = dot(d, b) / bb;
                    let g_u = -u * h.value * g_value;
                    let g_v = -v * h.value * g_value;
                    let g_d = a * (g_u / aa) + b * (g_v / bb);
                    var g_ta = (d - a * (2.0 * u)) * (g_u / aa);
                    var g_tb = (d - b * (2.0 * v)) * (g_v / bb);
                    let g_t = g_depth + dot(g_d, r);
                    let g_num = g_t / denom;
                    let g_den = -g_t * t / denom;
                    let g_n = p * g_num + r * g_den;
                    let g_p = n * g_num - g_d;
                    g_ta += cross(b, g_n);
                    g_tb += cross(g_n, a);
                    v2 = vec4<f32>(0.0, 0.0, g_p.x, g_p.y);
                    v3 = vec4<f32>(g_p.z, g_ta);
                    v4 = vec4<f32>(g_tb, 0.0);
                }
                if is_surfel {
                    v4.w = g_normal.x;
                    v5 = vec4<f32>(g_normal.y, g_normal.z, 0.0, 0.0);
                }
            }
        }
        let slot = kk % 3u;
        if li == 0u {
            flags[(kk + 2u) % 3u] = 0u;
        }
        if took_part {
            flags[slot] = 1u;
        }
        let any = workgroupUniformLoad(&flags[slot]);
        if any == 0u {
            continue;
        }
        red0[li] = v0;
        red1[li] = v1;
        red2[li] = v2;
        reduce_tree(li);
        if li == 0u {
            entry_grads[e * 6u] = red0[0];
            entry_grads[e * 6u + 1u] = red1[0];
            entry_grads[e * 6u + 2u] = red2[0];
        }
        if is_surfel {
            workgroupBarrier();
            red0[li] = v3;
            red1[li] = v4;
            red2[li] = v5;
            reduce_tree(li);
            if li == 0u {
                entry_grads[e * 6u + 3u] = red0[0];
                entry_grads[e * 6u + 4u] = red1[0];
                entry_grads[e * 6u + 5u] = red2[0];
            }
        }
        workgroupBarrier();
    }
}

@compute @workgroup_size(256)
fn reduce(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let k = gid.x + gid.y * groups.x * 256u;
    if k >= params.dims.w {
        return;
    }
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    var acc4 = vec4<f32>(0.0);
    var acc5 = vec4<f32>(0.0);
    for (var j = owner_start[k]; j < owner_start[k + 1u]; j++) {
        let e = owners[j] * 6u;
        acc0 += entry_grads[e];
        acc1 += entry_grads[e + 1u];
        acc2 += entry_grads[e + 2u];
        acc3 += entry_grads[e + 3u];
        acc4 += entry_grads[e + 4u];
        acc5 += entry_grads[e + 5u];
    }
    splat_grads[k * 6u] = acc0;
    splat_grads[k * 6u + 1u] = acc1;
    splat_grads[k * 6u + 2u] = acc2;
    splat_grads[k * 6u + 3u] = acc3;
    splat_grads[k * 6u + 4u] = acc4;
    splat_grads[k * 6u + 5u] = acc5;
}
