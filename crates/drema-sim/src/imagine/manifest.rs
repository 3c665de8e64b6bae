//! What a run records and reports: per-candidate records, `dataset.json`, progress events and
//! errors.

use std::collections::BTreeMap;
use std::path::PathBuf;

use drema_core::transform::EquivariantTransform;
use serde::{Deserialize, Serialize};

use crate::SimError;

use super::options::*;

/// What happened to one candidate (a line of `dataset.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CandidateRecord {
    /// Global index (demo order, then candidate id): the episode is `episodes/{index:06}.mcap`.
    pub index: usize,
    /// Source demo file name.
    pub demo: String,
    /// Candidate id within the demo (0 = the original replay).
    pub candidate: u32,
    /// The transform.
    pub transform: EquivariantTransform,
    /// Accepted and written.
    pub accepted: bool,
    /// Why not: `unreachable`, `timeout`, `dropped_object`, `error_above_tau`,
    /// `missing_object`, `non_finite`; `None` when accepted.
    pub reason: Option<String>,
    /// Human-readable detail of the outcome.
    pub detail: String,
    /// Final position error per object, metres (empty when execution stopped early).
    pub errors: BTreeMap<String, f64>,
    /// Largest of `errors`, metres.
    pub max_error: Option<f64>,
    /// Keyframes reached, of `keyframes`.
    pub keyframes_reached: usize,
    /// Keyframes in the demo.
    pub keyframes: usize,
    /// Transformed keyframe TCP positions (world, metres), for the coverage plot.
    pub tcp: Vec<[f64; 3]>,
    /// Initial positions of the objects in this candidate (world, metres).
    pub objects: BTreeMap<String, [f64; 3]>,
    /// Episode file relative to the dataset directory, when accepted.
    pub file: Option<String>,
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetManifest {
    /// Always `drema.dataset`.
    pub format: String,
    /// 1.
    pub version: u32,
    /// drema version that wrote it.
    pub drema_version: String,
    /// The world model directory as given.
    pub world: String,
    /// The demos, in order, with their goal source.
    pub demos: Vec<(String, String)>,
    /// The options.
    pub options: GenerateOptions,
    /// Candidates per transform kind: (total, accepted).
    pub acceptance: BTreeMap<String, (usize, usize)>,
    /// Every candidate of this shard, accepted or rejected, by index.
    pub candidates: Vec<CandidateRecord>,
    /// Demos whose own untransformed replay fails in the world model, with the reason (their
    /// candidates mostly fail for the same one).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub failed_replays: BTreeMap<String, String>,
}

/// Progress of a run.
#[derive(Debug, Clone, Serialize)]
pub struct GenerateEvent {
    /// Candidates finished (including those found done on disk).
    pub done: usize,
    /// Candidates in this run.
    pub total: usize,
    /// Accepted so far.
    pub accepted: usize,
    /// The candidate just finished.
    pub last: Option<CandidateRecord>,
}

/// Why `generate` cannot run.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// A demo cannot be used.
    #[error("{file}: {problem}")]
    Demo {
        /// The demo.
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// Files could not be written.
    #[error("{path}: {problem}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        problem: String,
    },
    /// Simulation failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Writing an episode failed.
    #[error(transparent)]
    Format(#[from] drema_core::format::FormatError),
}
