//! What a `generate` run is asked to do: [`GenerateOptions`] (candidates, τ, rendering, depth
//! filter, augmentations, shards) and their defaults from the paper.

use drema_core::verify::DEFAULT_TAU;
use serde::{Deserialize, Serialize};

/// Where the candidates of a demo come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum CandidateSource {
    /// The paper's grid (DESIGN.md): 36 transforms + the original replay.
    Grid,
    /// `count` seeded random transforms (plus the original replay as candidate 0).
    Random {
        /// Random candidates per demo.
        count: usize,
    },
    /// The original replayed `count` times (candidates 0..count, all the identity), each with
    /// its own seeded augmentations: the invariant-augmentation baseline of the paper's
    /// comparison (`[augment]`), rendered through the same path as imagined episodes.
    Replays {
        /// Replays per demo.
        count: usize,
    },
}

/// How rendered depth is cleaned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthFilter {
    /// No filter.
    None,
    /// Radius outlier removal on the back-projected points: 16 neighbours within 0.05 m.
    Radius,
    /// Drop pixels whose depth jumps by more than 5 % to a neighbour (fast).
    Gradient,
}

/// The invariant augmentations of the paper's comparison (off by default).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Augmentations {
    /// Random colour patches on the table (this many, 4–12 cm squares).
    pub patches: usize,
    /// A random table colour.
    pub table_color: bool,
    /// Distractor cubes (3–5 cm, random colour) placed where the demo does not go.
    pub distractors: usize,
}

/// Robust verification: a candidate is accepted only if it also succeeds when the world's
/// physics and initial poses are perturbed `trials` times, seeded (off when 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Robustness {
    /// Perturbed re-simulations per accepted candidate (0 = off).
    pub trials: usize,
    /// Friction is scaled by a factor drawn log-uniformly from [1/f, f] (2: ×0.5–2).
    pub friction_factor: f64,
    /// Mass is scaled by 1 + u, u uniform in ±this (0.3: ±30 %).
    pub mass_fraction: f64,
    /// Each object's initial position moves by up to this in x and y, metres.
    pub position: f64,
    /// Each object's initial yaw turns by up to this, radians.
    pub yaw: f64,
}

impl Default for Robustness {
    fn default() -> Self {
        Self {
            trials: 0,
            friction_factor: 2.0,
            mass_fraction: 0.3,
            position: 0.003,
            yaw: 0.05,
        }
    }
}

/// Everything `generate` can be told (the `gen.toml` of the CLI, field for field).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenerateOptions {
    /// Candidate transforms per demo.
    pub candidates: CandidateSource,
    /// Verification threshold on final object positions, metres.
    pub tau: f64,
    /// Render observations (off: physics and verification only, for fidelity checks).
    pub render: bool,
    /// Supersampling factor of the renders.
    pub supersample: u32,
    /// Post-filter of rendered depth.
    pub depth_filter: DepthFilter,
    /// Seed of every random step (random candidates, augmentations).
    pub seed: u64,
    /// Augmentations.
    pub augment: Augmentations,
    /// Run only the candidates with `index % shard.1 == shard.0`.
    pub shard: (usize, usize),
    /// Record every n-th physics step in the episodes (4 = 60 Hz at 240 Hz physics).
    pub step_stride: usize,
    /// Robust verification under perturbed physics (off by default).
    pub robust: Robustness,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            candidates: CandidateSource::Grid,
            tau: DEFAULT_TAU,
            render: true,
            supersample: 4,
            depth_filter: DepthFilter::Radius,
            seed: 0,
            augment: Augmentations::default(),
            shard: (0, 1),
            step_stride: 4,
            robust: Robustness::default(),
        }
    }
}
