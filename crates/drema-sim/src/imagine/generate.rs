//! The run over every demo × candidate: parallel, resumable from per-candidate records, sharded,
//! written atomically; `dataset.json` rebuilt from the records.

use std::collections::BTreeMap;
use std::path::Path;

use rayon::prelude::*;

use crate::world::WorldModel;

use super::candidates::*;
use super::context::*;
use super::episode::*;
use super::manifest::*;
use super::options::*;

/// Runs `generate`: every demo × candidate of this shard, in parallel, skipping candidates
/// whose record is on disk; writes `dataset.json` at the end and returns it.
pub fn generate(
    world: &WorldModel,
    world_name: &str,
    demos: &[DemoContext],
    options: &GenerateOptions,
    out: &Path,
    progress: &(dyn Fn(GenerateEvent) + Sync),
) -> Result<DatasetManifest, GenerateError> {
    let io = |path: &Path, e: std::io::Error| GenerateError::Io {
        path: path.to_path_buf(),
        problem: e.to_string(),
    };
    for sub in ["episodes", "records"] {
        let d = out.join(sub);
        std::fs::create_dir_all(&d).map_err(|e| io(&d, e))?;
        // Temporary files a killed run left behind (their targets were never renamed into
        // place, so those candidates run again).
        for entry in std::fs::read_dir(&d).map_err(|e| io(&d, e))?.flatten() {
            if entry.file_name().to_string_lossy().starts_with(".drema-") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    let (shard, shards) = (options.shard.0, options.shard.1.max(1));
    let mut jobs = Vec::new();
    let mut index = 0usize;
    for (d, demo) in demos.iter().enumerate() {
        for c in candidates(demo, options, d) {
            if index % shards == shard {
                jobs.push((index, d, c));
            }
            index += 1;
        }
    }
    let total = jobs.len();
    let read_record = |i: usize| -> Option<CandidateRecord> {
        let text = std::fs::read_to_string(out.join(format!("records/{i:06}.json"))).ok()?;
        serde_json::from_str(&text).ok()
    };
    let done = std::sync::atomic::AtomicUsize::new(0);
    let accepted = std::sync::atomic::AtomicUsize::new(0);
    let records: Vec<Result<CandidateRecord, GenerateError>> = jobs
        .par_iter()
        .map(|(i, d, c)| {
            let record = match read_record(*i) {
                Some(r) if r.accepted == r.file.as_ref().is_some_and(|f| out.join(f).is_file()) => {
                    r
                }
                _ => {
                    let r = imagine_candidate(world, &demos[*d], c, *i, options, out)?;
                    let path = out.join(format!("records/{i:06}.json"));
                    let json = serde_json::to_vec_pretty(&r).map_err(|e| GenerateError::Io {
                        path: path.clone(),
                        problem: e.to_string(),
                    })?;
                    write_atomically(&path, &json).map_err(|e| io(&path, e))?;
                    r
                }
            };
            let n = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
            let a = accepted.fetch_add(
                usize::from(record.accepted),
                std::sync::atomic::Ordering::SeqCst,
            ) + usize::from(record.accepted);
            progress(GenerateEvent {
                done: n,
                total,
                accepted: a,
                last: Some(record.clone()),
            });
            Ok(record)
        })
        .collect();
    let mut candidates = Vec::with_capacity(records.len());
    for r in records {
        candidates.push(r?);
    }
    candidates.sort_by_key(|r| r.index);
    let mut acceptance: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for r in &candidates {
        let e = acceptance
            .entry(kind_name(&r.transform).into())
            .or_default();
        e.0 += 1;
        e.1 += usize::from(r.accepted);
    }
    let manifest = DatasetManifest {
        format: "drema.dataset".into(),
        version: 1,
        drema_version: env!("CARGO_PKG_VERSION").into(),
        world: world_name.into(),
        demos: demos
            .iter()
            .map(|d| (d.name.clone(), d.goal_source.clone()))
            .collect(),
        options: options.clone(),
        acceptance,
        candidates,
        failed_replays: demos
            .iter()
            .filter_map(|d| Some((d.name.clone(), d.replay_failure.clone()?)))
            .collect(),
    };
    let path = out.join(if shards > 1 {
        format!("dataset.shard{shard}of{shards}.json")
    } else {
        "dataset.json".into()
    });
    let json = serde_json::to_vec_pretty(&manifest).map_err(|e| GenerateError::Io {
        path: path.clone(),
        problem: e.to_string(),
    })?;
    write_atomically(&path, &json).map_err(|e| io(&path, e))?;
    Ok(manifest)
}

/// Writes through a temporary file in the same folder, then renames.
pub(super) fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut builder = tempfile::Builder::new();
    builder.prefix(".drema-").suffix(".tmp");
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o644));
    let mut tmp = builder.tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}
