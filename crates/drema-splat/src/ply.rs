//! Gaussian clouds as PLY files in the INRIA 3DGS layout (what gsplat, nerfstudio, brush and
//! SuperSplat read): `x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3`, with
//! `rot_*` stored **w, x, y, z** (converted to drema's x, y, z, w here and only here) and
//! `f_rest` channel-major. The 2DGS variant has `scale_0, scale_1` only. drema adds an optional
//! `label` (uint16) property that other readers ignore.
//!
//! Hand-written rather than through a PLY crate: the 3DGS subset is small, and strict typed
//! errors (truncation, non-finite values, inconsistent SH counts) are the point.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use crate::SplatError;
use crate::cloud::{GaussianCloud, SplatKind};
use crate::sh::{coefficient_count, degree_of};

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

struct Element {
    name: String,
    count: usize,
    properties: Vec<(String, Scalar)>,
}

struct Header {
    binary: bool,
    elements: Vec<Element>,
    body_offset: usize,
    /// The text after `comment ` of every comment line, in order.
    comments: Vec<String>,
}

fn parse_header(source: &str, bytes: &[u8]) -> Result<Header, SplatError> {
    let bad = |problem: String| SplatError::Header {
        file: source.to_string(),
        problem,
    };
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .ok_or_else(|| bad("no end_header line (not a PLY file, or truncated)".into()))?;
    let mut body_offset = end + 10;
    // The header ends with "end_header\n" (or "\r\n").
    if bytes.get(body_offset) == Some(&b'\r') {
        body_offset += 1;
    }
    if bytes.get(body_offset) == Some(&b'\n') {
        body_offset += 1;
    }
    let text = std::str::from_utf8(&bytes[..end]).map_err(|_| bad("header is not text".into()))?;
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(bad("does not start with `ply`".into()));
    }
    let mut binary = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut comments = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["comment", ..] => {
                let text = line.trim().strip_prefix("comment").unwrap_or_default();
                comments.push(text.strip_prefix(' ').unwrap_or(text).to_string());
            }
            [] | ["obj_info", ..] => {}
            ["format", "binary_little_endian", _] => binary = Some(true),
            ["format", "ascii", _] => binary = Some(false),
            ["format", other, _] => {
                return Err(bad(format!(
                    "format {other} is not supported (binary_little_endian or ascii)"
                )));
            }
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| bad(format!("bad element count {count:?}")))?,
                properties: Vec::new(),
            }),
            ["property", "list", ..] => {
                return Err(bad(
                    "list properties are not supported in Gaussian PLYs".into()
                ));
            }
            ["property", ty, name] => {
                let ty = Scalar::parse(ty)
                    .ok_or_else(|| bad(format!("unknown property type {ty:?}")))?;
                elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element".into()))?
                    .properties
                    .push((name.to_string(), ty));
            }
            _ => return Err(bad(format!("unexpected header line {line:?}"))),
        }
    }
    Ok(Header {
        binary: binary.ok_or_else(|| bad("no format line".into()))?,
        elements,
        body_offset,
        comments,
    })
}

/// The header's `comment` lines (text after `comment `), in order; `source` names it in errors.
pub fn ply_comments(source: &str, bytes: &[u8]) -> Result<Vec<String>, SplatError> {
    Ok(parse_header(source, bytes)?.comments)
}

/// Reads a Gaussian PLY from memory; `source` names it in errors.
pub fn read_ply_bytes(source: &str, bytes: &[u8]) -> Result<GaussianCloud, SplatError> {
    let header = parse_header(source, bytes)?;
    let vertex_index = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| SplatError::Header {
            file: source.into(),
            problem: "no `vertex` element".into(),
        })?;
    if header.elements[vertex_index]
        .properties
        .iter()
        .any(|(n, _)| n == "packed_position")
    {
        return read_compressed(source, bytes, &header);
    }
    let vertex = &header.elements[vertex_index];
    let column: HashMap<&str, usize> = vertex
        .properties
        .iter()
        .enumerate()
        .map(|(i, (n, _))| (n.as_str(), i))
        .collect();
    let missing = |name: &str| SplatError::MissingProperty {
        file: source.to_string(),
        property: name.to_string(),
    };
    let need = |name: &str| column.get(name).copied().ok_or_else(|| missing(name));
    let xyz = [need("x")?, need("y")?, need("z")?];
    let dc = [need("f_dc_0")?, need("f_dc_1")?, need("f_dc_2")?];
    let opacity = need("opacity")?;
    let rot = [
        need("rot_0")?,
        need("rot_1")?,
        need("rot_2")?,
        need("rot_3")?,
    ];
    let (kind, scales) = match (
        column.get("scale_0"),
        column.get("scale_1"),
        column.get("scale_2"),
    ) {
        (Some(&a), Some(&b), Some(&c)) => (SplatKind::Gaussian3d, vec![a, b, c]),
        (Some(&a), Some(&b), None) => (SplatKind::Surfel2d, vec![a, b]),
        _ => return Err(missing("scale_0")),
    };
    let rest_count = (0..)
        .take_while(|i| column.contains_key(format!("f_rest_{i}").as_str()))
        .count();
    let extra_rest = vertex
        .properties
        .iter()
        .filter(|(n, _)| n.starts_with("f_rest_"))
        .count();
    let degree = if rest_count % 3 == 0 && rest_count == extra_rest {
        degree_of(rest_count / 3 + 1)
    } else {
        None
    };
    let degree = degree.ok_or_else(|| SplatError::InconsistentSh {
        file: source.to_string(),
        count: extra_rest,
    })?;
    let rest: Vec<usize> = (0..rest_count)
        .map(|i| column[format!("f_rest_{i}").as_str()])
        .collect();
    let label = column.get("label").copied();

    // Decode the vertex rows as f64 values.
    let width = vertex.properties.len();
    let mut values = vec![0.0f64; vertex.count * width];
    let body = &bytes[header.body_offset..];
    if header.binary {
        let offset: usize = header.elements[..vertex_index]
            .iter()
            .map(|e| e.count * e.properties.iter().map(|(_, t)| t.size()).sum::<usize>())
            .sum();
        let row: usize = vertex.properties.iter().map(|(_, t)| t.size()).sum();
        values = element_values(vertex, body, offset).ok_or(SplatError::Truncated {
            file: source.to_string(),
            expected: offset + row * vertex.count,
            actual: body.len(),
        })?;
    } else {
        let text = std::str::from_utf8(body).map_err(|_| SplatError::Header {
            file: source.into(),
            problem: "ASCII body is not text".into(),
        })?;
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        for e in &header.elements[..vertex_index] {
            for _ in 0..e.count {
                lines.next();
            }
        }
        for i in 0..vertex.count {
            let line = lines.next().ok_or_else(|| SplatError::Truncated {
                file: source.to_string(),
                expected: vertex.count,
                actual: i,
            })?;
            let parsed: Vec<f64> = line
                .split_whitespace()
                .map(|w| w.parse::<f64>().unwrap_or(f64::NAN))
                .collect();
            if parsed.len() != width {
                return Err(SplatError::Invalid {
                    file: source.to_string(),
                    problem: format!(
                        "vertex {i} has {} values, the header declares {width}",
                        parsed.len()
                    ),
                });
            }
            values[i * width..(i + 1) * width].copy_from_slice(&parsed);
        }
    }

    let mut cloud = GaussianCloud::new(kind, degree);
    let k = coefficient_count(degree);
    let has_labels = label.is_some();
    if has_labels {
        cloud.labels = Some(Vec::with_capacity(vertex.count));
    }
    for i in 0..vertex.count {
        let v = &values[i * width..(i + 1) * width];
        let f = |j: usize| v[j] as f32;
        let mut scale = [0.0f32; 3];
        for (a, &j) in scales.iter().enumerate() {
            scale[a] = f(j);
        }
        // rot_0..3 are w, x, y, z in the PLY; drema stores x, y, z, w.
        let q = [f(rot[1]), f(rot[2]), f(rot[3]), f(rot[0])];
        let norm = q.iter().map(|c| c * c).sum::<f32>().sqrt();
        let mut sh = vec![[f(dc[0]), f(dc[1]), f(dc[2])]];
        for c in 1..k {
            sh.push([0, 1, 2].map(|ch| f(rest[ch * (k - 1) + (c - 1)])));
        }
        // Renormalise only what is not unit already, so drema's own files round-trip exactly.
        let rotation = if norm > 0.0 && (norm - 1.0).abs() > 1e-6 {
            q.map(|c| c / norm)
        } else {
            q
        };
        cloud.push(
            [f(xyz[0]), f(xyz[1]), f(xyz[2])],
            scale,
            rotation,
            f(opacity),
            &sh,
            label.map(|j| v[j] as u16),
        );
    }
    cloud.validate(source)?;
    Ok(cloud)
}

/// Decodes every row of element `e` (binary) starting at `offset` into f64s.
fn element_values(e: &Element, body: &[u8], offset: usize) -> Option<Vec<f64>> {
    let row: usize = e.properties.iter().map(|(_, t)| t.size()).sum();
    let data = body.get(offset..offset + row * e.count)?;
    let mut out = Vec::with_capacity(e.count * e.properties.len());
    for r in 0..e.count {
        let mut at = r * row;
        for (_, ty) in &e.properties {
            out.push(ty.read_le(&data[at..at + ty.size()]));
            at += ty.size();
        }
    }
    Some(out)
}

/// The per-chunk bounds of a compressed PLY, in file order.
const CHUNK_BOUNDS: [&str; 12] = [
    "min_x",
    "min_y",
    "min_z",
    "max_x",
    "max_y",
    "max_z",
    "min_scale_x",
    "min_scale_y",
    "min_scale_z",
    "max_scale_x",
    "max_scale_y",
    "max_scale_z",
];

/// SuperSplat / splat-transform "compressed.ply": 256-Gaussian chunks with min/max bounds,
/// positions and log-scales packed 11-10-11 bits, rotations as the three smallest components in
/// 10 bits each with a 2-bit index of the largest, colour and opacity 8-8-8-8, optional SH in
/// one byte each (bucket centres: (byte + ½) / 32 − 4, as splat-transform 2.7 decodes them).
fn read_compressed(
    source: &str,
    bytes: &[u8],
    header: &Header,
) -> Result<GaussianCloud, SplatError> {
    let bad = |problem: String| SplatError::Header {
        file: source.to_string(),
        problem,
    };
    if !header.binary {
        return Err(bad("a compressed PLY must be binary".into()));
    }
    let body = &bytes[header.body_offset..];
    let mut offset = 0;
    let mut chunk = None;
    let mut vertex = None;
    let mut sh_element = None;
    for e in &header.elements {
        let size = e.count * e.properties.iter().map(|(_, t)| t.size()).sum::<usize>();
        let values = element_values(e, body, offset).ok_or(SplatError::Truncated {
            file: source.to_string(),
            expected: offset + size,
            actual: body.len(),
        })?;
        match e.name.as_str() {
            "chunk" => chunk = Some((e, values)),
            "vertex" => vertex = Some((e, values)),
            "sh" => sh_element = Some((e, values)),
            _ => {}
        }
        offset += size;
    }
    let (chunk_e, chunks) =
        chunk.ok_or_else(|| bad("compressed PLY without a `chunk` element".into()))?;
    let (vertex_e, packed) = vertex.ok_or_else(|| bad("no `vertex` element".into()))?;
    let col = |e: &Element, name: &str| {
        e.properties
            .iter()
            .position(|(n, _)| n == name)
            .ok_or_else(|| SplatError::MissingProperty {
                file: source.to_string(),
                property: name.to_string(),
            })
    };
    let cw = chunk_e.properties.len();
    let mut bounds = [0usize; 12];
    for (slot, name) in bounds.iter_mut().zip(CHUNK_BOUNDS) {
        *slot = col(chunk_e, name)?;
    }
    let colour_bounds: Option<[usize; 6]> = ["min_r", "min_g", "min_b", "max_r", "max_g", "max_b"]
        .iter()
        .map(|n| col(chunk_e, n).ok())
        .collect::<Option<Vec<_>>>()
        .map(|v| [v[0], v[1], v[2], v[3], v[4], v[5]]);
    let vw = vertex_e.properties.len();
    let packed_cols = [
        col(vertex_e, "packed_position")?,
        col(vertex_e, "packed_rotation")?,
        col(vertex_e, "packed_scale")?,
        col(vertex_e, "packed_color")?,
    ];
    if chunk_e.count * 256 < vertex_e.count {
        return Err(bad(format!(
            "{} chunks cannot hold {} Gaussians",
            chunk_e.count, vertex_e.count
        )));
    }
    let (degree, sh_values, sh_width) = match &sh_element {
        Some((e, values)) => {
            let n = e.properties.len();
            let degree = if n % 3 == 0 {
                degree_of(n / 3 + 1)
            } else {
                None
            };
            let degree = degree.ok_or_else(|| SplatError::InconsistentSh {
                file: source.to_string(),
                count: n,
            })?;
            if e.count != vertex_e.count {
                return Err(bad(
                    "the sh element's count differs from the vertex count".into()
                ));
            }
            (degree, values.as_slice(), n)
        }
        None => (0, &[][..], 0),
    };
    let unorm = |v: u32, bits: u32| (v & ((1 << bits) - 1)) as f64 / ((1u32 << bits) - 1) as f64;
    let unpack_111011 = |v: u32| [unorm(v >> 21, 11), unorm(v >> 11, 10), unorm(v, 11)];
    let lerp = |a: f64, b: f64, t: f64| a * (1.0 - t) + b * t;
    let k = coefficient_count(degree);
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, degree);
    for i in 0..vertex_e.count {
        let c = &chunks[(i / 256) * cw..(i / 256 + 1) * cw];
        let p = |j: usize| packed[i * vw + packed_cols[j]] as u32;
        let pos = unpack_111011(p(0));
        let mean = [0, 1, 2].map(|a| lerp(c[bounds[a]], c[bounds[a + 3]], pos[a]) as f32);
        let sc = unpack_111011(p(2));
        let log_scale = [0, 1, 2].map(|a| lerp(c[bounds[a + 6]], c[bounds[a + 9]], sc[a]) as f32);
        // Rotation: three components in [−1/√2, 1/√2] and the largest recovered; the decoded
        // order is the file's rot_0..3 (w, x, y, z).
        let r = p(1);
        let norm = std::f64::consts::SQRT_2;
        let (a, b, cc) = (
            (unorm(r >> 20, 10) - 0.5) * norm,
            (unorm(r >> 10, 10) - 0.5) * norm,
            (unorm(r, 10) - 0.5) * norm,
        );
        let m = (1.0 - (a * a + b * b + cc * cc)).max(0.0).sqrt();
        let wxyz = match r >> 30 {
            0 => [m, a, b, cc],
            1 => [a, m, b, cc],
            2 => [a, b, m, cc],
            _ => [a, b, cc, m],
        };
        let col8 = p(3);
        let mut rgba = [
            unorm(col8 >> 24, 8),
            unorm(col8 >> 16, 8),
            unorm(col8 >> 8, 8),
            unorm(col8, 8),
        ];
        if let Some(cb) = colour_bounds {
            for ch in 0..3 {
                rgba[ch] = lerp(c[cb[ch]], c[cb[ch + 3]], rgba[ch]);
            }
        }
        let opacity = if rgba[3] <= 0.0 {
            -40.0
        } else if rgba[3] >= 1.0 {
            40.0
        } else {
            -(1.0 / rgba[3] - 1.0).ln()
        };
        let c0 = crate::sh::coefficient_count(0) as f64 * 0.282_094_791_773_878_14;
        let mut sh = vec![[0, 1, 2].map(|ch| ((rgba[ch] - 0.5) / c0) as f32)];
        for coeff in 1..k {
            sh.push([0, 1, 2].map(|ch| {
                ((sh_values[i * sh_width + ch * (k - 1) + (coeff - 1)] + 0.5) / 32.0 - 4.0) as f32
            }));
        }
        let rotation = [wxyz[1], wxyz[2], wxyz[3], wxyz[0]].map(|v| v as f32);
        cloud.push(mean, log_scale, rotation, opacity as f32, &sh, None);
    }
    cloud.validate(source)?;
    Ok(cloud)
}

/// Reads a Gaussian PLY file (binary little-endian or ASCII, 3DGS or 2DGS).
pub fn read_ply(path: &Path) -> Result<GaussianCloud, SplatError> {
    let bytes = std::fs::read(path).map_err(|e| SplatError::Io {
        file: path.display().to_string(),
        problem: e.to_string(),
    })?;
    read_ply_bytes(&path.display().to_string(), &bytes)
}

/// The cloud as binary little-endian PLY bytes in the INRIA layout.
pub fn ply_bytes(cloud: &GaussianCloud) -> Vec<u8> {
    ply_bytes_with_comments(cloud, &[])
}

/// [`ply_bytes`] with extra `comment` lines in the header (one per entry; newlines are
/// replaced by spaces). Other readers skip comments; [`ply_comments`] reads them back.
pub fn ply_bytes_with_comments(cloud: &GaussianCloud, comments: &[String]) -> Vec<u8> {
    let k = cloud.coefficients();
    let scales = if cloud.kind == SplatKind::Gaussian3d {
        3
    } else {
        2
    };
    let mut header =
        String::from("ply\nformat binary_little_endian 1.0\ncomment written by drema\n");
    for c in comments {
        header += &format!("comment {}\n", c.replace(['\n', '\r'], " "));
    }
    header += &format!("element vertex {}\n", cloud.len());
    for name in [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
    ] {
        header += &format!("property float {name}\n");
    }
    for i in 0..3 * (k - 1) {
        header += &format!("property float f_rest_{i}\n");
    }
    header += "property float opacity\n";
    for i in 0..scales {
        header += &format!("property float scale_{i}\n");
    }
    for i in 0..4 {
        header += &format!("property float rot_{i}\n");
    }
    if cloud.labels.is_some() {
        header += "property ushort label\n";
    }
    header += "end_header\n";
    let mut out = header.into_bytes();
    for i in 0..cloud.len() {
        let mut put = |v: f32| out.extend_from_slice(&v.to_le_bytes());
        for v in cloud.means[i] {
            put(v);
        }
        for _ in 0..3 {
            put(0.0);
        }
        let sh = cloud.sh_of(i);
        for v in sh[0] {
            put(v);
        }
        for ch in 0..3 {
            for c in sh.iter().skip(1) {
                put(c[ch]);
            }
        }
        put(cloud.opacity_logits[i]);
        for v in &cloud.log_scales[i][..scales] {
            put(*v);
        }
        let [x, y, z, w] = cloud.rotations[i];
        for v in [w, x, y, z] {
            put(v);
        }
        if let Some(labels) = &cloud.labels {
            out.extend_from_slice(&labels[i].to_le_bytes());
        }
    }
    out
}

/// Writes the cloud to `path` atomically (temporary file in the same folder, then rename),
/// after validating it.
pub fn write_ply(path: &Path, cloud: &GaussianCloud) -> Result<(), SplatError> {
    write_ply_with_comments(path, cloud, &[])
}

/// [`write_ply`] with extra header comments (see [`ply_bytes_with_comments`]).
pub fn write_ply_with_comments(
    path: &Path,
    cloud: &GaussianCloud,
    comments: &[String],
) -> Result<(), SplatError> {
    let io = |e: std::io::Error| SplatError::Io {
        file: path.display().to_string(),
        problem: e.to_string(),
    };
    cloud.validate(&path.display().to_string())?;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut builder = tempfile::Builder::new();
    builder.prefix(".drema-splats-").suffix(".ply.tmp");
    // tempfile creates 0600 files; a PLY is an ordinary output file.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o644));
    let mut tmp = builder.tempfile_in(dir).map_err(io)?;
    tmp.write_all(&ply_bytes_with_comments(cloud, comments))
        .map_err(io)?;
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(kind: SplatKind, degree: usize) -> GaussianCloud {
        let mut c = GaussianCloud::new(kind, degree);
        let k = coefficient_count(degree);
        for i in 0..5 {
            let f = i as f32;
            let sh: Vec<[f32; 3]> = (0..k)
                .map(|j| [f * 0.1 + j as f32, -(j as f32) * 0.01, 0.5])
                .collect();
            let s = std::f32::consts::FRAC_1_SQRT_2;
            c.push(
                [f, 2.0 * f, -f],
                [
                    -2.0 - f * 0.1,
                    -3.0,
                    if kind == SplatKind::Gaussian3d {
                        -4.0
                    } else {
                        0.0
                    },
                ],
                [0.0, 0.0, s, s],
                f - 2.0,
                &sh,
                Some(i as u16),
            );
        }
        c
    }

    #[test]
    fn binary_round_trip_for_every_degree_and_kind() {
        for kind in [SplatKind::Gaussian3d, SplatKind::Surfel2d] {
            for degree in 0..=3 {
                let c = cloud(kind, degree);
                let back = read_ply_bytes("mem", &ply_bytes(&c)).unwrap();
                assert_eq!(back, c, "{kind:?} degree {degree}");
            }
        }
    }

    #[test]
    fn ascii_is_read_and_rot_is_wxyz_in_the_file() {
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
            property float f_dc_0\nproperty float f_dc_1\nproperty float f_dc_2\nproperty float opacity\n\
            property float scale_0\nproperty float scale_1\nproperty float scale_2\n\
            property float rot_0\nproperty float rot_1\nproperty float rot_2\nproperty float rot_3\nend_header\n\
            1 2 3 0.1 0.2 0.3 0.5 -1 -2 -3 2 0 0 0\n";
        let c = read_ply_bytes("ascii", text.as_bytes()).unwrap();
        assert_eq!(c.means[0], [1.0, 2.0, 3.0]);
        // rot (w, x, y, z) = (2, 0, 0, 0) → identity, normalised, stored x, y, z, w.
        assert_eq!(c.rotations[0], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(c.sh_degree, 0);
    }

    #[test]
    fn bad_files_are_typed_errors() {
        let good = ply_bytes(&cloud(SplatKind::Gaussian3d, 1));
        let truncated = &good[..good.len() - 7];
        assert!(matches!(
            read_ply_bytes("t", truncated),
            Err(SplatError::Truncated { .. })
        ));
        assert!(matches!(
            read_ply_bytes("t", b"hello"),
            Err(SplatError::Header { .. })
        ));
        // Remove one f_rest property from the header: 8 instead of 9.
        let text = String::from_utf8_lossy(&good).replacen("property float f_rest_8\n", "", 1);
        let err = read_ply_bytes("t", text.as_bytes()).unwrap_err();
        assert!(
            matches!(err, SplatError::InconsistentSh { count: 8, .. }),
            "{err:?}"
        );
        // A NaN mean and a zero quaternion.
        let mut c = cloud(SplatKind::Gaussian3d, 0);
        c.means[2][1] = f32::NAN;
        let err = read_ply_bytes("t", &ply_bytes(&c)).unwrap_err();
        assert!(
            err.to_string().contains("Gaussian 2") && err.to_string().contains("NaN"),
            "{err}"
        );
        let mut c = cloud(SplatKind::Gaussian3d, 0);
        c.rotations[1] = [0.0; 4];
        assert!(
            read_ply_bytes("t", &ply_bytes(&c))
                .unwrap_err()
                .to_string()
                .contains("zero quaternion")
        );
    }

    #[test]
    fn compressed_ply_bits_decode_as_documented() {
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement chunk 1\n".to_vec();
        for n in CHUNK_BOUNDS {
            bytes.extend(format!("property float {n}\n").bytes());
        }
        bytes.extend(b"element vertex 1\nproperty uint packed_position\nproperty uint packed_rotation\nproperty uint packed_scale\nproperty uint packed_color\nend_header\n");
        for v in [
            -1.0f32, 0.0, 1.0, 1.0, 2.0, 3.0, -5.0, -5.0, -5.0, -3.0, -3.0, -3.0,
        ] {
            bytes.extend(v.to_le_bytes());
        }
        // Position: x at the top of its 11 bits (max), y 0 (min), z at the top (max).
        let position: u32 = (2047 << 21) | 2047;
        // Rotation: largest is rot_3 (z), the other three at mid-scale (0).
        let rotation: u32 = (3 << 30) | (511 << 20) | (511 << 10) | 511;
        let scale: u32 = 0; // all at their minimum
        let colour: u32 = (255 << 24) | (128 << 8) | 255; // r = 1, g = 0, b ≈ 0.5, opaque
        for v in [position, rotation, scale, colour] {
            bytes.extend(v.to_le_bytes());
        }
        let c = read_ply_bytes("c", &bytes).unwrap();
        assert_eq!(c.means[0], [1.0, 0.0, 3.0]);
        assert_eq!(c.log_scales[0], [-5.0; 3]);
        let q = c.rotations[0];
        assert!(
            q[0].abs() < 2e-3
                && q[1].abs() < 2e-3
                && (q[2] - 1.0).abs() < 1e-5
                && q[3].abs() < 2e-3,
            "{q:?}"
        );
        assert_eq!(c.opacity_logits[0], 40.0);
        assert!((c.sh[0][0] - 0.5 / 0.282_094_8).abs() < 1e-4);
        // Truncated: the vertex data is cut short.
        let err = read_ply_bytes("c", &bytes[..bytes.len() - 3]).unwrap_err();
        assert!(matches!(err, SplatError::Truncated { .. }), "{err:?}");
    }
}
