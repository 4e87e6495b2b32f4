//! Reading and writing KITTI's object, tracking and raw layouts.

pub mod calib;
pub mod dataset;
pub mod detections;
pub mod labels;
pub mod oxts;
pub(crate) mod text;
pub mod velodyne;

pub use calib::Calib;
pub use dataset::{Dataset, DetectionSet, Frame, Layout, Sequence};
pub use labels::{FrameIdx, Label, LabelFormat, ObjectClass, TrackId};
