//! File helpers: atomic writes, reading with the path in the error.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The largest text input read (labels, calibration, oxts, poses, detections, sessions,
/// configs): far above any real file (a KITTI `label_02` is under 1 MiB), far below what
/// would exhaust memory.
pub const MAX_TEXT_BYTES: u64 = 256 << 20;

/// Reads a whole text file (for the small text formats only; never points or images).
/// Files over [`MAX_TEXT_BYTES`] are refused before anything is read.
pub fn read_text(path: &Path) -> Result<String> {
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    if len > MAX_TEXT_BYTES {
        return Err(Error::dataset(
            path,
            format!(
                "the file is {} MiB; text inputs over {} MiB are refused (is it the right file?)",
                len >> 20,
                MAX_TEXT_BYTES >> 20
            ),
        ));
    }
    let mut bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    // A UTF-8 byte-order mark (common Windows editors write one) is not part of the text.
    if bytes.starts_with(b"\xef\xbb\xbf") {
        bytes.drain(..3);
    }
    String::from_utf8(bytes).map_err(|e| {
        let upto = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line = upto.iter().filter(|&&b| b == b'\n').count() + 1;
        Error::parse(
            path,
            line,
            crate::error::ParseKind::BadLine("the file is not UTF-8 text".into()),
        )
    })
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, flushed and
/// synced, then renamed over the target. A reader sees the old file or the new one, never
/// a partial one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Ok(d) = std::fs::File::open(&dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    result.map_err(|e: std::io::Error| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// FNV-1a, 64 bits: a stable hash of a name (session file names, per-sequence seeds), the
/// same on every machine and build.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}
