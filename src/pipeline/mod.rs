//! The refinement pipeline: tracking in the world frame, motion classification, the
//! temporal terms, and `refine_sequence` that ties them together.

pub mod batch;
pub mod chamfer;
pub mod config;
pub mod fingerprint;
pub mod kdtree;
pub mod link;
pub mod motion;
pub mod noise;
pub mod points;
pub mod refine;
pub mod split;
pub mod temporal;
pub mod track;

pub use config::{Mode, MotionModel, MotionRule, Preset, RefineConfig};
pub use refine::{RefineReport, RefinedSequence, SequenceInput, refine_sequence};
