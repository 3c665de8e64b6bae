// Projection: one thread per Gaussian. Mirrors `render::project` of the CPU reference: world →
// camera, near/far and frustum culls, the EWA 2D covariance (Jacobian clamped to 1.3× the field
// of view, 0.3 px² dilation), the conic, the exact 1/255 footprint box (3DGS) or the 3σ disc
// (2DGS), SH colour (degree ≤ 3, 3DGS sign convention) and, per Gaussian, the number of 16×16
// tiles its box touches (0 when culled).

struct Camera {
    // Rows of the world → camera rotation W (xyz; w unused), then its translation t.
    rot0: vec4<f32>,
    rot1: vec4<f32>,
    rot2: vec4<f32>,
    trans: vec4<f32>,
    // Camera centre in the world frame.
    eye: vec4<f32>,
    // fx, fy, cx, cy (pixels; pixel centres at integers).
    intr: vec4<f32>,
    // near, far (metres), then the clamp of x/z: lx0, lx1.
    clip: vec4<f32>,
    // ly0, ly1, width, height (as floats).
    clip2: vec4<f32>,
    // width, height, tiles_x, tiles_y.
    dims: vec4<u32>,
    // Gaussians, SH degree, 1 for 2DGS surfels, SH coefficients per channel.
    info: vec4<u32>,
}

// One Gaussian: mean xyz + opacity; Σ (xx, xy, xz, yy), (yz, zz, 3σ_max extent, label as a float);
// σ-scaled world tangents (2DGS).
struct Gauss {
    mean_opacity: vec4<f32>,
    cov0: vec4<f32>,
    cov1: vec4<f32>,
    tangent_a: vec4<f32>,
    tangent_b: vec4<f32>,
}

// One projected splat (the CPU's `Hot`): u, v, conic a, b; conic c, depth, opacity,
// ln(1/(255·opacity)); RGB, label (as a float, exact below 2²⁴); footprint box x0, y0, x1, y1
// (inclusive).
struct Splat {
    mean_conic: vec4<f32>,
    conic_depth: vec4<f32>,
    color_label: vec4<f32>,
    bounds: vec4<i32>,
}

// A surfel in the camera frame: centre p, scaled tangents a, b, normal a × b.
struct Surfel {
    p: vec4<f32>,
    a: vec4<f32>,
    b: vec4<f32>,
    n: vec4<f32>,
}

const TILE: i32 = 16;
const MIN_ALPHA: f32 = 0.003921569; // 1/255
const DILATION: f32 = 0.3;

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> gauss: array<Gauss>;
@group(0) @binding(2) var<storage, read> sh: array<f32>;
@group(0) @binding(3) var<storage, read_write> splats: array<Splat>;
@group(0) @binding(4) var<storage, read_write> surfels: array<Surfel>;
@group(0) @binding(5) var<storage, read_write> counts: array<u32>;

fn sh_color(i: u32, d: vec3<f32>) -> vec3<f32> {
    let degree = cam.info.y;
    let coeffs = cam.info.w;
    var b: array<f32, 16>;
    let x = d.x;
    let y = d.y;
    let z = d.z;
    b[0] = 0.2820948;
    if degree >= 1u {
        let c1 = 0.48860252;
        b[1] = -c1 * y;
        b[2] = c1 * z;
        b[3] = -c1 * x;
    }
    if degree >= 2u {
        let xx = x * x;
        let yy = y * y;
        let zz = z * z;
        let xy = x * y;
        let yz = y * z;
        let xz = x * z;
        b[4] = 1.0925485 * xy;
        b[5] = -1.0925485 * yz;
        b[6] = 0.31539157 * (2.0 * zz - xx - yy);
        b[7] = -1.0925485 * xz;
        b[8] = 0.54627424 * (xx - yy);
        if degree >= 3u {
            b[9] = -0.5900436 * y * (3.0 * xx - yy);
            b[10] = 2.8906114 * xy * z;
            b[11] = -0.4570458 * y * (4.0 * zz - xx - yy);
            b[12] = 0.37317634 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
            b[13] = -0.4570458 * x * (4.0 * zz - xx - yy);
            b[14] = 1.4453057 * z * (xx - yy);
            b[15] = -0.5900436 * x * (xx - 3.0 * yy);
        }
    }
    let n = min((degree + 1u) * (degree + 1u), coeffs);
    var c = vec3<f32>(0.5, 0.5, 0.5);
    for (var k = 0u; k < n; k++) {
        let o = (i * coeffs + k) * 3u;
        c += b[k] * vec3<f32>(sh[o], sh[o + 1u], sh[o + 2u]);
    }
    return max(c, vec3<f32>(0.0));
}

fn cull(i: u32) {
    counts[i] = 0u;
}

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) t: u32,
) {
    // Dispatches wider than 65535 workgroups wrap into y.
    let i = (wid.y * nwg.x + wid.x) * 256u + t;
    if i >= cam.info.x {
        return;
    }
    let g = gauss[i];
    let m = g.mean_opacity.xyz;
    let opacity = g.mean_opacity.w;
    let w0 = cam.rot0.xyz;
    let w1 = cam.rot1.xyz;
    let w2 = cam.rot2.xyz;
    let p = vec3<f32>(dot(w0, m), dot(w1, m), dot(w2, m)) + cam.trans.xyz;
    let z = p.z;
    if z < cam.clip.x || z > cam.clip.y {
        cull(i);
        return;
    }
    let fx = cam.intr.x;
    let fy = cam.intr.y;
    let width = cam.clip2.z;
    let height = cam.clip2.w;
    let u = fx * p.x / z + cam.intr.z;
    let v = fy * p.y / z + cam.intr.w;
    let reach = max(fx, fy) * g.cov1.z / z + 2.0;
    if u + reach < 0.0 || v + reach < 0.0 || u - reach >= width || v - reach >= height {
        cull(i);
        return;
    }
    let cov = mat3x3<f32>(
        vec3<f32>(g.cov0.x, g.cov0.y, g.cov0.z),
        vec3<f32>(g.cov0.y, g.cov0.w, g.cov1.x),
        vec3<f32>(g.cov0.z, g.cov1.x, g.cov1.y),
    );
    // W as a matrix (columns are the transposed rows).
    let wm = transpose(mat3x3<f32>(w0, w1, w2));
    let cov_cam = wm * cov * transpose(wm);
    let tx = clamp(p.x / z, cam.clip.z, cam.clip.w) * z;
    let ty = clamp(p.y / z, cam.clip2.x, cam.clip2.y) * z;
    let j0 = vec3<f32>(fx / z, 0.0, -fx * tx / (z * z));
    let j1 = vec3<f32>(0.0, fy / z, -fy * ty / (z * z));
    let cj0 = cov_cam * j0;
    let cj1 = cov_cam * j1;
    let c00 = dot(j0, cj0) + DILATION;
    let c01 = dot(j0, cj1);
    let c11 = dot(j1, cj1) + DILATION;
    let det = c00 * c11 - c01 * c01;
    if !(det > 0.0) || det > 3.0e38 {
        cull(i);
        return;
    }
    let ca = c11 / det;
    let cb = -c01 / det;
    let cc = c00 / det;
    let log_cutoff = log(MIN_ALPHA / opacity);
    var hx: f32;
    var hy: f32;
    if cam.info.z == 1u {
        let mid = 0.5 * (c00 + c11);
        let lambda = mid + sqrt(max(mid * mid - det, 0.1));
        let r = max(reach, ceil(3.0 * sqrt(lambda)));
        hx = r;
        hy = r;
        let a = wm * g.tangent_a.xyz;
        let b = wm * g.tangent_b.xyz;
        surfels[i] = Surfel(vec4<f32>(p, 0.0), vec4<f32>(a, 0.0), vec4<f32>(b, 0.0), vec4<f32>(cross(a, b), 0.0));
    } else {
        let q = -2.0 * log_cutoff;
        let det_conic = ca * cc - cb * cb;
        if q <= 0.0 || !(det_conic > 0.0) {
            cull(i);
            return;
        }
        hx = sqrt(q * cc / det_conic) * 1.001 + 0.01;
        hy = sqrt(q * ca / det_conic) * 1.001 + 0.01;
    }
    if u + hx < 0.0 || v + hy < 0.0 || u - hx >= width || v - hy >= height {
        cull(i);
        return;
    }
    let dir = normalize(m - cam.eye.xyz);
    let color = sh_color(i, dir);
    let lim = 32767.0;
    let bx0 = i32(clamp(ceil(u - hx), -lim, lim));
    let by0 = i32(clamp(ceil(v - hy), -lim, lim));
    let bx1 = i32(clamp(floor(u + hx), -lim, lim));
    let by1 = i32(clamp(floor(v + hy), -lim, lim));
    splats[i] = Splat(
        vec4<f32>(u, v, ca, cb),
        vec4<f32>(cc, z, opacity, log_cutoff),
        vec4<f32>(color, g.cov1.w),
        vec4<i32>(bx0, by0, bx1, by1),
    );
    let wi = i32(cam.dims.x);
    let hi = i32(cam.dims.y);
    if bx1 < 0 || by1 < 0 || bx0 > wi - 1 || by0 > hi - 1 || bx1 < bx0 || by1 < by0 {
        cull(i);
        return;
    }
    let tx0 = max(bx0, 0) / TILE;
    let ty0 = max(by0, 0) / TILE;
    let tx1 = min(bx1, wi - 1) / TILE;
    let ty1 = min(by1, hi - 1) / TILE;
    counts[i] = u32((tx1 - tx0 + 1) * (ty1 - ty0 + 1));
}
