//! The integration tests that need no window: one binary, a module per area (the CLI, the
//! bad-input catalogue, the demo, errors, evaluation, fuzzing, the heavy figures, the
//! layering, the real KITTI data and its tracks, refinement, scale-out).
//! `cargo test --test it MODULE::` runs one area.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[path = "../common/mod.rs"]
mod common;

mod catalogue;
mod cli;
mod demo;
mod errors;
mod eval;
mod fuzz;
mod heavy;
mod layers;
mod real_data;
mod real_tracks;
mod refine;
mod scale;
