//! `drema-cli inspect` and `drema-cli schema`: an episode's or a world's summary, text or JSON.

use std::path::PathBuf;

use std::path::Path;

use drema_core::format::{EpisodeReader, EpisodeSummary};
use drema_sim::world::WorldModel;

/// `drema-cli inspect`: validate an episode file or a world directory and print its summary.
pub(crate) fn inspect(file: &PathBuf, json: bool) -> anyhow::Result<()> {
    if file.is_dir() {
        let world = WorldModel::load(file)?;
        if json {
            println!("{}", serde_json::to_string_pretty(&world.manifest)?);
        } else {
            print!("{}", world_summary(file, &world));
        }
        return Ok(());
    }
    let reader = EpisodeReader::open(file)?;
    let summary = EpisodeSummary::of(&reader)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", summary_text(&summary));
    }
    Ok(())
}

/// The text summary of an episode.
fn summary_text(s: &EpisodeSummary) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let m = &s.metadata;
    let _ = writeln!(
        out,
        "{}{}",
        s.path,
        if m.kind == drema_core::episode::EpisodeKind::Scan {
            "  (scan)"
        } else {
            ""
        }
    );
    let _ = writeln!(
        out,
        "  task         {} (variation {}): {:?}",
        m.task, m.variation, m.instruction
    );
    let _ = writeln!(
        out,
        "  format       {} (written by drema {})",
        m.format_version,
        if m.drema_version.is_empty() {
            "?"
        } else {
            &m.drema_version
        }
    );
    let _ = writeln!(
        out,
        "  duration     {:.3} s, {} steps",
        s.duration_s, s.steps
    );
    if let Some(source) = &m.source_demo {
        let _ = writeln!(out, "  source demo  {source}");
    }
    if let Some(t) = &m.transform {
        let _ = writeln!(
            out,
            "  transform    {}",
            serde_json::to_string(t).unwrap_or_default()
        );
    }
    if let Some(e) = m.verification_error {
        let _ = writeln!(out, "  verified     max object error {:.4} m", e);
    }
    let _ = writeln!(out, "  objects      {}", s.objects.join(", "));
    let _ = writeln!(
        out,
        "  robot URDF   {}",
        if s.robot_urdf { "attached" } else { "none" }
    );
    let _ = writeln!(
        out,
        "  robot        {}",
        s.robot_description
            .as_deref()
            .unwrap_or("no description (inferred from the URDF, or the bundled Panda)")
    );
    let _ = writeln!(out, "topics ({}):", s.topics.len());
    for t in &s.topics {
        let _ = writeln!(
            out,
            "  {:<32} {:<26} {:>6} msgs",
            t.topic, t.schema, t.messages
        );
    }
    let _ = writeln!(out, "cameras ({}):", s.cameras.len());
    for c in &s.cameras {
        let streams: Vec<&str> = [(c.rgb, "rgb"), (c.depth, "depth"), (c.mask, "mask")]
            .iter()
            .filter(|(on, _)| *on)
            .map(|(_, n)| *n)
            .collect();
        let [fx, fy, cx, cy] = c.fx_fy_cx_cy;
        let _ = writeln!(
            out,
            "  {:<16} {}×{}  fx {fx:.1} fy {fy:.1} cx {cx:.1} cy {cy:.1}  {} obs  [{}]",
            c.name,
            c.width,
            c.height,
            c.observations,
            streams.join(", ")
        );
    }
    let _ = writeln!(out, "keyframes ({}):", s.keyframes.len());
    for k in &s.keyframes {
        let [x, y, z] = k.ee_pose.position;
        let _ = writeln!(
            out,
            "  #{:<3} t={:>7.3} s  tcp ({x:+.3}, {y:+.3}, {z:+.3}) m  gripper {}{}{}",
            k.index,
            k.time_s,
            if k.gripper_open { "open" } else { "closed" },
            if k.ignore_collisions {
                "  (ignore collisions)"
            } else {
                ""
            },
            k.reason
                .as_deref()
                .map_or(String::new(), |r| format!("  — {r}"))
        );
    }
    out
}

pub(crate) fn world_summary(dir: &Path, world: &WorldModel) -> String {
    use std::fmt::Write;
    let m = &world.manifest;
    let mut s = String::new();
    let _ = writeln!(s, "world      {}", dir.display());
    let _ = writeln!(
        s,
        "source     {} (task {}, {} views{}, objects from {})",
        m.source.scan,
        m.source.task,
        m.build.views,
        if m.build.robot_postures > 1 {
            format!(
                " with the robot moving: each posed at its own joint state, {} postures",
                m.build.robot_postures
            )
        } else {
            String::new()
        },
        if m.source.splats.is_some() {
            "trained splats split by mask voting"
        } else if m.build.from_masks {
            "instance masks"
        } else {
            "clustering"
        }
    );
    let p = m.table.plane;
    let _ = writeln!(
        s,
        "table      plane {:.3}x {:+.3}y {:+.3}z {:+.4} = 0, {}-gon outline, {:.0} % inliers",
        p[0],
        p[1],
        p[2],
        p[3],
        m.table.hull.len(),
        m.table.inlier_fraction * 100.0
    );
    let _ = writeln!(s, "objects    {}", world.objects.len());
    for o in &world.objects {
        let t = o.pose.translation.vector;
        let _ = writeln!(
            s,
            "  {:>2} {:<16} at ({:.3}, {:.3}, {:.3}) m  {:7.1} cm³  {:6.3} kg  {:>6} Gaussians  {:>5} triangles  {} collider parts{}{}",
            o.record.label,
            o.record.name,
            t.x,
            t.y,
            t.z,
            o.record.volume * 1e6,
            o.record.mass,
            o.gaussians.len(),
            o.mesh.triangles.len(),
            o.collider.len(),
            match (o.record.fixed, o.record.collidable) {
                (_, false) => ", flat marker (fixed, no contacts)",
                (true, true) => ", fixed",
                _ => "",
            },
            o.record
                .observed_fraction
                .map_or(String::new(), |f| format!(", {:.0} % observed", f * 100.0))
        );
    }
    let _ = writeln!(s, "background {} Gaussians", world.background.len());
    if let Some(r) = &world.robot {
        let _ = writeln!(
            s,
            "robot      {} Gaussians on {} links",
            r.gaussians.len(),
            r.record.links.len()
        );
        for c in &r.record.link_coverage {
            let _ = writeln!(
                s,
                "  {:<18} {:5.1} % seen  {:>6} Gaussians from the scan{}",
                c.link,
                c.seen_fraction * 100.0,
                c.seen_gaussians,
                if c.urdf_gaussians > 0 {
                    format!(
                        ", {} from the URDF (colour: {})",
                        c.urdf_gaussians, c.fill_color
                    )
                } else {
                    String::new()
                }
            );
        }
    } else {
        let _ = writeln!(s, "robot      none");
    }
    for c in &m.coverage {
        let _ = writeln!(
            s,
            "coverage   {:<16} {:5.1} %",
            c.camera,
            c.fraction * 100.0
        );
    }
    for c in &m.build.still_cameras {
        let _ = writeln!(s, "still      {}", c.summary());
    }
    for c in &m.build.camera_corrections {
        let _ = writeln!(s, "camera     {}", c.summary());
    }
    if let Some(h) = &m.build.hand_eye {
        let _ = writeln!(s, "hand–eye   {}", h.summary());
    }
    if let Some(o) = &m.build.optimize {
        let _ = writeln!(
            s,
            "optimised  {} iterations on {} views (1/{} resolution, SH degree {}) in {:.1} s, {} → {} Gaussians",
            o.iterations,
            o.train_views,
            o.downscale,
            o.sh_degree,
            o.seconds,
            o.gaussians.0,
            o.gaussians.1
        );
        if !o.compositor.is_empty() {
            let _ = writeln!(s, "  composited on {}", o.compositor);
        }
        if let Some(line) = o.held_out_summary() {
            let _ = writeln!(s, "  {line}");
        }
    }
    for w in &m.build.warnings {
        let _ = writeln!(s, "warning    {w}");
    }
    s
}

/// `drema-cli schema`: the JSON Schemas of drema's own MCAP records.
pub(crate) fn schema() -> anyhow::Result<()> {
    for (name, schema) in drema_core::format::record_schemas() {
        println!("// {name}\n{}\n", String::from_utf8_lossy(&schema));
    }
    Ok(())
}
