//! Synthetic driving sequences with known truth (`ttl demo`) and the detector noise model
//! (`ttl perturb`).

pub mod generate;
pub mod noise;
pub mod raster;
pub mod road;

pub use generate::{DemoConfig, DemoSummary, FrameWritten, Scene, write_demo, write_demo_with};
pub use noise::{NoiseModel, perturb};
