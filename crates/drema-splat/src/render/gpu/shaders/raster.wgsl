// Rasterization: one workgroup per 16×16 tile, one thread per pixel. Each pixel composites its
// tile's splats front to back exactly as the CPU reference's `PixelState::add`: alpha =
// min(opacity · G, 0.99), contributions below 1/255 skipped, stop before transmittance would
// fall below 1e-4; colour, alpha, expected depth, median depth (where transmittance crosses ½)
// and the label of the strongest contribution. The workgroup stops when all its pixels have.

struct Splat {
    mean_conic: vec4<f32>,
    conic_depth: vec4<f32>,
    color_label: vec4<f32>,
    bounds: vec4<i32>,
}

struct Surfel {
    p: vec4<f32>,
    a: vec4<f32>,
    b: vec4<f32>,
    n: vec4<f32>,
}

struct RasterParams {
    // width, height, tiles_x, 1 for 2DGS surfels.
    dims: vec4<u32>,
    // Background RGB (alpha unused).
    background: vec4<f32>,
    // fx, fy, cx, cy: the pixel rays of 2DGS surfels.
    ray: vec4<f32>,
}

const MIN_ALPHA: f32 = 0.003921569; // 1/255
const MAX_ALPHA: f32 = 0.99;
const MIN_TRANSMITTANCE: f32 = 1e-4;

@group(0) @binding(0) var<uniform> params: RasterParams;
@group(0) @binding(1) var<storage, read> splats: array<Splat>;
@group(0) @binding(2) var<storage, read> surfels: array<Surfel>;
@group(0) @binding(3) var<storage, read> values: array<u32>;
@group(0) @binding(4) var<storage, read> tile_ranges: array<vec2<u32>>;
// Two texels per pixel: (r, g, b, alpha), (expected depth, median depth, label, 0).
@group(0) @binding(5) var<storage, read_write> image: array<vec4<f32>>;

var<workgroup> range: vec2<u32>;
var<workgroup> finished: atomic<u32>;
var<workgroup> finished_seen: u32;

@compute @workgroup_size(16, 16)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) t: u32,
) {
    let tile = wid.y * params.dims.z + wid.x;
    let px = wid.x * 16u + lid.x;
    let py = wid.y * 16u + lid.y;
    let inside = px < params.dims.x && py < params.dims.y;
    if t == 0u {
        range = tile_ranges[tile];
        atomicStore(&finished, 0u);
    }
    let r = workgroupUniformLoad(&range);
    var done = !inside;
    if done {
        atomicAdd(&finished, 1u);
    }
    let fpx = f32(px);
    let fpy = f32(py);
    let ipx = i32(px);
    let ipy = i32(py);
    var trans = 1.0;
    var color = vec3<f32>(0.0);
    var depth_sum = 0.0;
    var weight_sum = 0.0;
    var median = 0.0;
    var best = 0.0;
    var label = 0.0;
    for (var j = r.x; j < r.y; j++) {
        if !done {
            let i = values[j];
            let s = splats[i];
            let b = s.bounds;
            if ipx >= b.x && ipx <= b.z && ipy >= b.y && ipy <= b.w {
                let dx = fpx - s.mean_conic.x;
                let dy = fpy - s.mean_conic.y;
                var value: f32;
                var depth = s.conic_depth.y;
                if params.dims.w == 1u {
                    let sf = surfels[i];
                    let ray = vec3<f32>(
                        (fpx - params.ray.z) / params.ray.x,
                        (fpy - params.ray.w) / params.ray.y,
                        1.0,
                    );
                    let denom = dot(sf.n.xyz, ray);
                    let screen = exp(-(dx * dx + dy * dy));
                    var g = 0.0;
                    var z = depth;
                    if abs(denom) > 1e-12 {
                        let tt = dot(sf.n.xyz, sf.p.xyz) / denom;
                        let d = ray * tt - sf.p.xyz;
                        let u = dot(d, sf.a.xyz) / dot(sf.a.xyz, sf.a.xyz);
                        let v = dot(d, sf.b.xyz) / dot(sf.b.xyz, sf.b.xyz);
                        g = exp(-0.5 * (u * u + v * v));
                        z = tt;
                    }
                    if screen > g {
                        value = screen;
                    } else {
                        value = g;
                        depth = z;
                    }
                } else {
                    let a = s.mean_conic.z;
                    let bb = s.mean_conic.w;
                    let c = s.conic_depth.x;
                    let power = -0.5 * (a * dx * dx + c * dy * dy) - bb * dx * dy;
                    value = exp(min(power, 0.0));
                }
                let alpha = min(s.conic_depth.z * value, MAX_ALPHA);
                if alpha >= MIN_ALPHA {
                    let next = trans * (1.0 - alpha);
                    if next < MIN_TRANSMITTANCE {
                        done = true;
                        atomicAdd(&finished, 1u);
                    } else {
                        let weight = alpha * trans;
                        color += s.color_label.xyz * weight;
                        depth_sum += depth * weight;
                        weight_sum += weight;
                        if trans > 0.5 && next <= 0.5 {
                            median = depth;
                        }
                        if weight > best {
                            best = weight;
                            label = s.color_label.w;
                        }
                        trans = next;
                    }
                }
            }
        }
        // Every 32 splats, stop the whole tile once all its pixels are saturated.
        if ((j - r.x) & 31u) == 31u {
            workgroupBarrier();
            if t == 0u {
                finished_seen = atomicLoad(&finished);
            }
            if workgroupUniformLoad(&finished_seen) == 256u {
                break;
            }
        }
    }
    if inside {
        let o = 2u * (py * params.dims.x + px);
        var expected = 0.0;
        if weight_sum > 0.0 {
            expected = depth_sum / weight_sum;
        }
        image[o] = vec4<f32>(color + trans * params.background.xyz, 1.0 - trans);
        image[o + 1u] = vec4<f32>(expected, median, label, 0.0);
    }
}
