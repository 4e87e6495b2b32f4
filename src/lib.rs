//! time-to-label: make and curate 3D pseudo-labels for cars in driving sequences, refined
//! with lidar and temporal consistency (Time-to-Label, see `ARCHITECTURE.md`).

#[cfg(feature = "app")]
pub mod app;
pub mod bench;
pub mod cpu;
pub mod ego;
pub mod error;
pub mod eval;
pub mod fsutil;
pub mod geometry;
pub mod guard;
pub mod info;
pub mod kitti;
pub mod pipeline;
pub mod review;
pub mod scene;
pub mod shape;
pub mod state;

pub use error::{Error, ParseKind, Result};
