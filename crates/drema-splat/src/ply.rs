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
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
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
    })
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
        let mut offset = 0;
        for e in &header.elements[..vertex_index] {
            offset += e.count * e.properties.iter().map(|(_, t)| t.size()).sum::<usize>();
        }
        let row: usize = vertex.properties.iter().map(|(_, t)| t.size()).sum();
        let needed = offset + row * vertex.count;
        if body.len() < needed {
            return Err(SplatError::Truncated {
                file: source.to_string(),
                expected: needed,
                actual: body.len(),
            });
        }
        for i in 0..vertex.count {
            let mut at = offset + i * row;
            for (j, (_, ty)) in vertex.properties.iter().enumerate() {
                values[i * width + j] = ty.read_le(&body[at..at + ty.size()]);
                at += ty.size();
            }
        }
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
    let k = cloud.coefficients();
    let scales = if cloud.kind == SplatKind::Gaussian3d {
        3
    } else {
        2
    };
    let mut header =
        String::from("ply\nformat binary_little_endian 1.0\ncomment written by drema\n");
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
    let io = |e: std::io::Error| SplatError::Io {
        file: path.display().to_string(),
        problem: e.to_string(),
    };
    cloud.validate(&path.display().to_string())?;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::Builder::new()
        .prefix(".drema-splats-")
        .suffix(".ply.tmp")
        .tempfile_in(dir)
        .map_err(io)?;
    tmp.write_all(&ply_bytes(cloud)).map_err(io)?;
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
}
