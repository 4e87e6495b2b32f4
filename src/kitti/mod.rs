//! Reading and writing KITTI's object, tracking and raw layouts.

pub mod calib;
pub mod dataset;
pub mod detections;
pub mod labels;
pub mod oxts;
pub mod poses;
pub(crate) mod text;
pub mod tracklets;
pub mod velodyne;

pub use calib::Calib;
pub use dataset::{Dataset, DetectionSet, Frame, Layout, Sequence};
pub use labels::{FrameIdx, Label, LabelFormat, ObjectClass, TrackId};

/// Whether `name` can name a sequence in a file path: `name` or `split/name`, each part of
/// ASCII letters, digits, `_`, `-` and `.`, neither `.` nor `..` (so a name read from a
/// session or record file can never lead a writer outside its folder).
pub fn is_plain_sequence_name(name: &str) -> bool {
    let parts: Vec<&str> = name.split('/').collect();
    parts.len() <= 2
        && parts.iter().all(|p| {
            !p.is_empty()
                && *p != "."
                && *p != ".."
                && p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        })
}

#[cfg(test)]
mod tests {
    #[test]
    fn plain_sequence_names() {
        for ok in [
            "0000",
            "training/0000",
            "2011_09_26/2011_09_26_drive_0001_sync",
        ] {
            assert!(super::is_plain_sequence_name(ok), "{ok}");
        }
        for bad in [
            "", "..", "../../x", "/etc/x", "a/b/c", "a\\b", "a b", "./0000", "0000/",
        ] {
            assert!(!super::is_plain_sequence_name(bad), "{bad}");
        }
    }
}
