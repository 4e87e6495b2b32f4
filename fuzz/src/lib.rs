//! Glue between libFuzzer and the shared targets (`targets.rs`): a per-process scratch
//! folder for the readers that take a path, and the lookup of a target by id.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

pub mod targets;

use std::path::PathBuf;
use std::sync::OnceLock;

/// The scratch folder of this process (under the system temp folder, one per pid).
fn scratch() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("ttl-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("fuzz harness: scratch folder");
        d
    })
}

/// Runs target `id` on `data` (called by every `fuzz_targets/*.rs`).
pub fn run(id: &str, data: &[u8]) {
    static TARGETS: OnceLock<Vec<targets::Target>> = OnceLock::new();
    let all = TARGETS.get_or_init(targets::targets);
    let t = all
        .iter()
        .find(|t| t.id == id)
        .unwrap_or_else(|| panic!("fuzz harness: no target {id}"));
    let _accepted = (t.run)(data, scratch());
}
