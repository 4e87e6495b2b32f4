//! Velodyne scans: `.bin` files of little-endian float32 `x y z reflectance` records.

use crate::error::{Error, Result};
use std::path::Path;

/// One lidar return in the velodyne frame (x forward, y left, z up), metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VeloPoint {
    /// Forward.
    pub x: f32,
    /// Left.
    pub y: f32,
    /// Up.
    pub z: f32,
    /// Reflectance 0..1.
    pub reflectance: f32,
}

/// Bytes per record.
pub const RECORD_BYTES: u64 = 16;

/// The largest scan the tool reads (a real HDL-64E scan is about 2 MB).
pub const MAX_SCAN_BYTES: u64 = 64 << 20;

/// Checks a `.bin` file's size without reading it: a multiple of 16 bytes and not absurd.
/// Returns the number of points.
pub fn check_size(path: &Path) -> Result<u64> {
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    if len % RECORD_BYTES != 0 {
        return Err(Error::Velodyne {
            path: path.to_path_buf(),
            what: format!(
                "size {len} bytes is not a multiple of 16 (x, y, z, reflectance as float32): the file is truncated or not a velodyne scan"
            ),
        });
    }
    if len > MAX_SCAN_BYTES {
        return Err(Error::Velodyne {
            path: path.to_path_buf(),
            what: format!(
                "size {len} bytes is over the {} MiB limit for one scan",
                MAX_SCAN_BYTES >> 20
            ),
        });
    }
    Ok(len / RECORD_BYTES)
}

/// Reads a scan. Records with a non-finite coordinate are an error naming the record.
pub fn read_velodyne(path: &Path) -> Result<Vec<VeloPoint>> {
    check_size(path)?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_velodyne(path, &bytes)
}

/// Decodes the bytes of a scan.
pub fn parse_velodyne(path: &Path, bytes: &[u8]) -> Result<Vec<VeloPoint>> {
    if !(bytes.len() as u64).is_multiple_of(RECORD_BYTES) {
        return Err(Error::Velodyne {
            path: path.to_path_buf(),
            what: format!("size {} bytes is not a multiple of 16", bytes.len()),
        });
    }
    let f = |c: &[u8], i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
    // Decoded into a vector of the right size, then checked: a `Result` per record
    // collected into a vector grew it by doubling, and took a tenth of a 200-frame
    // refinement's time.
    let out: Vec<VeloPoint> = bytes
        .chunks_exact(16)
        .map(|c| VeloPoint {
            x: f(c, 0),
            y: f(c, 4),
            z: f(c, 8),
            reflectance: f(c, 12),
        })
        .collect();
    let finite = |p: &VeloPoint| {
        p.x.is_finite() && p.y.is_finite() && p.z.is_finite() && p.reflectance.is_finite()
    };
    if let Some(k) = out.iter().position(|p| !finite(p)) {
        return Err(Error::Velodyne {
            path: path.to_path_buf(),
            what: format!("record {k} (byte {}) has a non-finite value", k * 16),
        });
    }
    Ok(out)
}

/// Encodes points as KITTI writes them.
pub fn encode_velodyne(points: &[VeloPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in [p.x, p.y, p.z, p.reflectance] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}
