//! What a sequence's refinement was made from, as digests: `ttl refine` records it in each
//! report and compares it before it skips a finished sequence, and `ttl merge` compares the
//! shards', so that output made from other inputs is never taken for this run's.

use super::batch::PosesChoice;
use super::config::RefineConfig;
use crate::error::{Error, Result};
use crate::kitti::{FrameIdx, Sequence};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

/// The inputs of one sequence's refinement, each as a SHA-256 digest (hex) or a name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputFingerprint {
    /// The version of time-to-label.
    pub version: String,
    /// The dataset root (resolved).
    pub dataset: String,
    /// The sequence.
    pub sequence: String,
    /// The detections file's bytes.
    pub detections: String,
    /// Where the poses come from and what they are (the oxts or poses file's bytes, or the
    /// scans' names and sizes for lidar odometry).
    pub poses: String,
    /// The calibration file's bytes and the scans' and masks' names and sizes.
    pub data: String,
    /// The refinement configuration.
    pub config: String,
}

impl InputFingerprint {
    /// The names of the fields that differ from `other` (empty when none).
    pub fn differences(&self, other: &Self) -> Vec<&'static str> {
        let mut d = Vec::new();
        let pairs = [
            ("version", &self.version, &other.version),
            ("dataset", &self.dataset, &other.dataset),
            ("sequence", &self.sequence, &other.sequence),
            ("detections", &self.detections, &other.detections),
            ("poses", &self.poses, &other.poses),
            ("calibration or scans", &self.data, &other.data),
            ("configuration", &self.config, &other.config),
        ];
        for (name, a, b) in pairs {
            if a != b {
                d.push(name);
            }
        }
        d
    }
}

fn hex(h: Sha256) -> String {
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

fn file_digest(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let mut h = Sha256::new();
    h.update(&bytes);
    Ok(hex(h))
}

/// The names and sizes of a sequence's per-frame files (scans, masks).
fn listing(h: &mut Sha256, files: impl Iterator<Item = std::path::PathBuf>) {
    for p in files {
        let len = std::fs::metadata(&p).map_or(0, |m| m.len());
        h.update(p.to_string_lossy().as_bytes());
        h.update(len.to_le_bytes());
    }
}

/// The fingerprint of refining `seq` of the dataset at `root` from `detections` (the
/// sequence's file) with `poses` and `cfg`.
pub fn fingerprint(
    root: &Path,
    seq: &Sequence,
    detections: &Path,
    poses: &PosesChoice,
    cfg: &RefineConfig,
) -> Result<InputFingerprint> {
    let frames = seq.frames()?;
    let mut data = Sha256::new();
    if seq.inputs().calib {
        // A calibration that does not parse is reported where it is used.
        if let Ok(c) = seq.calib(FrameIdx(0)) {
            data.update(file_digest(&c.source)?.as_bytes());
        }
    }
    listing(
        &mut data,
        frames.iter().filter_map(|&f| seq.velodyne_file(f)),
    );
    listing(&mut data, frames.iter().filter_map(|&f| seq.mask_file(f)));
    let poses = match poses {
        PosesChoice::Oxts => oxts_digest(seq)?,
        PosesChoice::Auto if seq.inputs().oxts => oxts_digest(seq)?,
        PosesChoice::Auto => match seq.poses_files.first() {
            Some(p) => format!("file {}", file_digest(&p.path)?),
            None => "none".into(),
        },
        PosesChoice::Lidar => "lidar".into(),
        PosesChoice::Dir(d) => {
            let p = d.join(format!("{}.txt", seq.name));
            if p.is_file() {
                format!("file {}", file_digest(&p)?)
            } else {
                "none".into()
            }
        }
    };
    let config = serde_json::to_vec(cfg).map_err(|e| Error::Internal(e.to_string()))?;
    let mut c = Sha256::new();
    c.update(&config);
    Ok(InputFingerprint {
        version: env!("CARGO_PKG_VERSION").into(),
        dataset: crate::guard::resolve(root).to_string_lossy().into_owned(),
        sequence: seq.name.clone(),
        detections: file_digest(detections)?,
        poses,
        data: hex(data),
        config: hex(c),
    })
}

/// The oxts poses as a digest of their matrices (one read of the packets).
fn oxts_digest(seq: &Sequence) -> Result<String> {
    let mut h = Sha256::new();
    match crate::ego::sequence_poses(seq, crate::ego::PoseSource::Oxts, None) {
        Ok(p) => {
            for m in &p.cam0_from_cami {
                for v in m.iter() {
                    h.update(v.to_bits().to_le_bytes());
                }
            }
            Ok(format!("oxts {}", hex(h)))
        }
        // Reported where the poses are used.
        Err(_) => Ok("oxts unreadable".into()),
    }
}
