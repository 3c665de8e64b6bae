//! The human-readable report of a generated dataset: `report.md` with acceptance per transform
//! kind and rejection reasons, and three plots (PNG): the error histogram, a top-down plot of
//! keyframe coverage (original vs generated) and a contact sheet of a few episodes' frames.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use drema_core::format::EpisodeReader;
use drema_core::image::RgbImage;

use super::generate::write_atomically;
use super::manifest::{DatasetManifest, GenerateError};

/// A blank canvas with a plain fill.
fn canvas(w: u32, h: u32, fill: [u8; 3]) -> RgbImage {
    let mut img = RgbImage::zeros(w, h);
    for px in img.data_mut().chunks_exact_mut(3) {
        px.copy_from_slice(&fill);
    }
    img
}

fn rect(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
    for y in y0.max(0)..y1.min(img.height() as i64) {
        for x in x0.max(0)..x1.min(img.width() as i64) {
            if let Some(p) = img.pixel_mut(x as u32, y as u32) {
                p.copy_from_slice(&c);
            }
        }
    }
}

/// Histogram of the largest final error per candidate that ran to the end: 1 mm bins up to
/// 40 mm (the last bin holds everything above), green below τ, red above; the white line is τ.
fn error_histogram(manifest: &DatasetManifest) -> RgbImage {
    let bins = 41usize;
    let mut counts = vec![0usize; bins];
    for r in &manifest.candidates {
        if let Some(e) = r.max_error {
            counts[((e * 1e3) as usize).min(bins - 1)] += 1;
        }
    }
    let (w, h) = (bins as u32 * 10 + 20, 200u32);
    let mut img = canvas(w, h, [30, 30, 36]);
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let tau_mm = manifest.options.tau * 1e3;
    for (i, &n) in counts.iter().enumerate() {
        let bar = (n as f64 / top * (h as f64 - 30.0)) as i64;
        let color = if (i as f64) < tau_mm {
            [80, 200, 110]
        } else {
            [220, 80, 70]
        };
        let x = 10 + i as i64 * 10;
        rect(
            &mut img,
            x + 1,
            h as i64 - 10 - bar,
            x + 9,
            h as i64 - 10,
            color,
        );
    }
    let x = 10 + (tau_mm * 10.0) as i64;
    rect(&mut img, x, 5, x + 1, h as i64 - 10, [240, 240, 240]);
    rect(
        &mut img,
        10,
        h as i64 - 10,
        w as i64 - 10,
        h as i64 - 9,
        [160, 160, 160],
    );
    img
}

/// Top-down view (x 0.1…0.9 m up the image, y −0.5…0.5 m to the left): generated keyframe TCP
/// positions (accepted green, rejected dim red), object start positions of accepted candidates
/// (blue), and the original demos' keyframes (white, on top).
fn coverage_plot(manifest: &DatasetManifest) -> RgbImage {
    let (w, h) = (400u32, 320u32);
    let mut img = canvas(w, h, [30, 30, 36]);
    let to_px = |p: &[f64; 3]| {
        let u = ((0.5 - p[1]) / 1.0 * w as f64) as i64;
        let v = ((0.9 - p[0]) / 0.8 * h as f64) as i64;
        (u, v)
    };
    let dot = |img: &mut RgbImage, p: &[f64; 3], r: i64, c: [u8; 3]| {
        let (u, v) = to_px(p);
        rect(img, u - r, v - r, u + r + 1, v + r + 1, c);
    };
    // The robot base at the origin.
    dot(&mut img, &[0.1, 0.0, 0.0], 4, [120, 120, 120]);
    for r in manifest.candidates.iter().filter(|r| !r.accepted) {
        for p in &r.tcp {
            dot(&mut img, p, 0, [140, 60, 55]);
        }
    }
    for r in manifest.candidates.iter().filter(|r| r.accepted) {
        for p in r.objects.values() {
            dot(&mut img, p, 1, [70, 110, 230]);
        }
        for p in &r.tcp {
            dot(&mut img, p, 1, [80, 200, 110]);
        }
    }
    for r in manifest.candidates.iter().filter(|r| r.candidate == 0) {
        for p in &r.tcp {
            dot(&mut img, p, 2, [245, 245, 245]);
        }
    }
    img
}

/// Up to `rows` accepted episodes, one row each: the first camera's frames side by side.
fn contact_sheet(manifest: &DatasetManifest, dir: &Path, rows: usize) -> Option<RgbImage> {
    let mut strips: Vec<Vec<RgbImage>> = Vec::new();
    for r in manifest.candidates.iter().filter(|r| r.accepted) {
        if strips.len() == rows {
            break;
        }
        let file = r.file.as_ref()?;
        let reader = EpisodeReader::open(dir.join(file)).ok()?;
        let camera = reader.camera_names().into_iter().next()?;
        let frames: Vec<RgbImage> = reader
            .read_camera(&camera)
            .ok()?
            .into_iter()
            .filter_map(|o| o.rgb)
            .collect();
        strips.push(frames);
    }
    let first = strips.first()?.first()?;
    let (fw, fh) = (first.width(), first.height());
    let cols = strips.iter().map(|s| s.len()).max()?;
    let mut img = canvas(
        cols as u32 * (fw + 2),
        strips.len() as u32 * (fh + 2),
        [0, 0, 0],
    );
    for (row, strip) in strips.iter().enumerate() {
        for (col, frame) in strip.iter().enumerate() {
            for y in 0..fh.min(frame.height()) {
                for x in 0..fw.min(frame.width()) {
                    let (Some(src), ox, oy) = (
                        frame.pixel(x, y).map(|p| [p[0], p[1], p[2]]),
                        col as u32 * (fw + 2) + x,
                        row as u32 * (fh + 2) + y,
                    ) else {
                        continue;
                    };
                    if let Some(d) = img.pixel_mut(ox, oy) {
                        d.copy_from_slice(&src);
                    }
                }
            }
        }
    }
    Some(img)
}

/// Writes `report.md`, `errors.png`, `coverage.png` and `contact_sheet.png` into `dir`.
pub fn write_report(manifest: &DatasetManifest, dir: &Path) -> Result<(), GenerateError> {
    let io = |path: &Path, e: std::io::Error| GenerateError::Io {
        path: path.to_path_buf(),
        problem: e.to_string(),
    };
    let save = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        write_atomically(&p, bytes).map_err(|e| io(&p, e))
    };
    save("errors.png", &error_histogram(manifest).to_png())?;
    save("coverage.png", &coverage_plot(manifest).to_png())?;
    let sheet = contact_sheet(manifest, dir, 4);
    if let Some(s) = &sheet {
        save("contact_sheet.png", &s.to_png())?;
    }
    let mut md = String::new();
    let total = manifest.candidates.len();
    let accepted = manifest.candidates.iter().filter(|r| r.accepted).count();
    let _ = writeln!(md, "# Generated dataset\n");
    let _ = writeln!(
        md,
        "World `{}`, {} demo(s), τ = {:.1} mm: **{accepted} of {total} candidates accepted** ({:.0} %).\n",
        manifest.world,
        manifest.demos.len(),
        manifest.options.tau * 1e3,
        100.0 * accepted as f64 / total.max(1) as f64
    );
    let _ = writeln!(
        md,
        "| transform | candidates | accepted | rate |\n|---|---|---|---|"
    );
    for (kind, (n, a)) in &manifest.acceptance {
        let _ = writeln!(
            md,
            "| {kind} | {n} | {a} | {:.0} % |",
            100.0 * *a as f64 / (*n).max(1) as f64
        );
    }
    let mut reasons: BTreeMap<&str, usize> = BTreeMap::new();
    for r in &manifest.candidates {
        *reasons
            .entry(r.reason.as_deref().unwrap_or("accepted"))
            .or_default() += 1;
    }
    let _ = writeln!(md, "\n| outcome | candidates |\n|---|---|");
    for (reason, n) in reasons {
        let _ = writeln!(md, "| {reason} | {n} |");
    }
    let _ = writeln!(
        md,
        "\n## Final error\n\nLargest final object error per candidate that ran to the end, 1 mm bins (0–40 mm, the last bin holds the rest); green below τ (white line), red above.\n\n![](errors.png)\n"
    );
    let _ = writeln!(
        md,
        "## Keyframe coverage (top-down)\n\nx from 0.1 m (bottom, the robot base in grey) to 0.9 m (top), y from +0.5 m (left) to −0.5 m (right). White: the original demos' keyframe TCP positions; green: accepted candidates' keyframes; blue: their objects' start positions; dim red: rejected candidates' keyframes.\n\n![](coverage.png)\n"
    );
    if sheet.is_some() {
        let _ = writeln!(
            md,
            "## Contact sheet\n\nThe first camera of up to four accepted episodes, one per row: the start and the frame after each keyframe.\n\n![](contact_sheet.png)\n"
        );
    }
    save("report.md", md.as_bytes())
}
