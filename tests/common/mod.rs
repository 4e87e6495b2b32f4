//! Helpers shared by the integration tests.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(dead_code)]

use std::path::PathBuf;

/// The shared KITTI data, or `None` (with a printed reason) when it is absent.
pub fn kitti() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti");
    if p.join("tracking").is_dir() {
        Some(p)
    } else {
        eprintln!(
            "SKIPPED: the shared KITTI data is not at {} (a fresh clone without ../shared); CI always has it",
            p.display()
        );
        None
    }
}

/// The q-quantile (0..1) of `v` (sorted copy, nearest rank).
pub fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}
