//! `generate` (imagination): for every demonstration and every equivariant transform, imagine
//! the transformed episode in the world model — objects, table and background Gaussians moved,
//! keyframes transformed, executed with IK in physics, RGB-D rendered by splatting at the start
//! and after every reached keyframe, final object positions verified against the transformed
//! goal (τ) — and write the accepted ones as episodes.
//!
//! Runs are deterministic (same inputs and seed → byte-identical files), parallel over
//! candidates, flat in memory (each candidate is written and dropped) and resumable: each
//! candidate leaves `records/NNNNNN.json` after its episode file, so a killed run started again
//! skips what is done and ends with exactly the files an uninterrupted run writes; `dataset.json`
//! is rebuilt from the records.
//!
//! Files, each one job, imported one way only: `options` ← `manifest` ← `context` (the data
//! passed between steps) ← `augment` ← `simulate` ← `candidates`, `observe` ← `episode` ←
//! `generate`; [`report`] writes the human-readable report from the manifest.

mod augment;
mod candidates;
mod context;
mod episode;
mod generate;
mod manifest;
mod observe;
mod options;
pub mod report;
mod robust;
mod simulate;

pub use candidates::{candidates, prepare_demo};
pub use context::{DemoContext, PolicyCamera, policy_cameras};
pub use episode::imagine_candidate;
pub use generate::generate;
pub use manifest::{CandidateRecord, DatasetManifest, GenerateError, GenerateEvent};
pub use options::{Augmentations, CandidateSource, DepthFilter, GenerateOptions, Robustness};
