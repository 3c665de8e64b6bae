//! drema-tasks: drema's reference suite, its RLBench — kept apart from the product so that a
//! user's `generate` never carries the test bench. It builds on `drema-sim` and `drema-sim` never
//! imports it.
//!
//! Modules: [`tasks`] (ground-truth table-top scenes with variations, in- and
//! out-of-distribution placements, scripted experts and success checks), [`reality`] (an
//! independent triangle-mesh renderer of those scenes, the "real camera"), [`record`] (demos and
//! scans in drema's episode format), [`sensor`] (real cameras' depth noise, holes, calibration
//! error, colour shifts and imperfect masks on top of its frames), [`evaluate`] (closed-loop policy evaluation), [`quality`]
//! (world models and imagined episodes against the ground truth) and [`bench`](mod@bench) (the
//! generate benchmark on the built-in sample).

pub mod bench;
pub mod evaluate;
pub mod fidelity;
pub mod quality;
pub mod reality;
pub mod record;
pub mod sensor;
pub mod tasks;
