//! Reading ground truth and detections for evaluation: per-frame label folders (object
//! layout) or per-sequence files (tracking layout).
//!
//! Tracking truncation is an integer level (0 not, 1 partly, 2 heavily truncated). For the
//! object benchmark's thresholds (Easy ≤ 0.15, Moderate ≤ 0.30, Hard ≤ 0.50) it maps to
//! 0 → 0.0 (Easy and up), 1 → 0.30 (Moderate and Hard), 2 → 0.50 (Hard only).

use super::ap::EvalFrame;
use crate::error::{Error, Result};
use crate::kitti::detections::{Detections, read_detections};
use crate::kitti::labels::{FrameIdx, Label, read_label_02, read_label_2};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// How a label folder is organised.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LabelDir {
    /// `NNNNNN.txt` per frame.
    PerFrame(PathBuf),
    /// `SSSS.txt` per sequence.
    PerSequence(PathBuf),
    /// A raw root, date folder or drive whose drives hold `tracklet_labels.xml`.
    Raw(PathBuf),
}

/// A frame's key: sequence (empty for the object layout) and frame.
pub type FrameKey = (String, FrameIdx);

fn stems(dir: &Path) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut v: Vec<String> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "txt"))
        .filter_map(|p| p.file_stem()?.to_str().map(str::to_string))
        .filter(|s| s.parse::<u32>().is_ok())
        .collect();
    v.sort();
    Ok(v)
}

/// Finds the label folder under `path`: `path` itself, or its `label_2` / `label_02`, or
/// `training/label_2` / `training/label_02`. The organisation is told by the file names
/// (6 digits per frame, 4 digits per sequence).
pub fn find_label_dir(path: &Path) -> Result<LabelDir> {
    for sub in ["label_02", "training/label_02"] {
        let p = path.join(sub);
        if p.is_dir() {
            return Ok(LabelDir::PerSequence(p));
        }
    }
    for sub in ["label_2", "training/label_2"] {
        let p = path.join(sub);
        if p.is_dir() {
            return Ok(LabelDir::PerFrame(p));
        }
    }
    let s = stems(path)?;
    if s.is_empty() && is_raw(path) {
        return Ok(LabelDir::Raw(path.to_path_buf()));
    }
    match s.first().map(String::len) {
        Some(6) => Ok(LabelDir::PerFrame(path.to_path_buf())),
        Some(4) => Ok(LabelDir::PerSequence(path.to_path_buf())),
        Some(_) => Err(Error::dataset(
            path,
            "label file names must be NNNNNN.txt (per frame) or SSSS.txt (per sequence)",
        )),
        None => Err(Error::dataset(
            path,
            "no label files (NNNNNN.txt or SSSS.txt) in this folder",
        )),
    }
}

fn is_raw(path: &Path) -> bool {
    let day_like = crate::kitti::dataset::is_raw_day;
    day_like(path)
        || path.parent().is_some_and(day_like)
        || std::fs::read_dir(path)
            .is_ok_and(|rd| rd.filter_map(|e| e.ok()).any(|e| day_like(&e.path())))
}

/// Ground-truth labels by sequence name.
pub type NamedTruth = Vec<(String, Vec<Label>)>;

/// The ground truth of every drive under a raw root, date folder or drive that has
/// tracklets, by drive name (the name its detection and label files carry).
pub fn raw_truth(path: &Path) -> Result<NamedTruth> {
    raw_truth_of(&crate::kitti::Dataset::open(path)?)
}

/// [`raw_truth`] of a dataset already open.
pub fn raw_truth_of(ds: &crate::kitti::Dataset) -> Result<NamedTruth> {
    let path = &ds.root;
    let mut out = Vec::new();
    for seq in ds.sequences.iter().filter(|s| s.has_labels()) {
        out.push((seq.name.clone(), seq.ground_truth_all()?.as_ref().clone()));
    }
    if out.is_empty() {
        return Err(Error::dataset(
            path,
            format!(
                "no ground truth: no drive here has a {}",
                crate::kitti::tracklets::TRACKLETS_FILE
            ),
        ));
    }
    Ok(out)
}

/// Every ground-truth sequence of a per-sequence label folder or a raw dataset, by name,
/// with the labels read (`None` for other folders); only those in `wanted` unless it is
/// empty.
pub fn sequence_truth(dir: &LabelDir, wanted: &[String]) -> Result<Option<NamedTruth>> {
    let keep = |s: &String| wanted.is_empty() || wanted.contains(s);
    match dir {
        LabelDir::PerFrame(_) => Ok(None),
        LabelDir::Raw(r) => Ok(Some(
            raw_truth(r)?.into_iter().filter(|(s, _)| keep(s)).collect(),
        )),
        LabelDir::PerSequence(g) => {
            let mut out = Vec::new();
            for s in stems(g)?.into_iter().filter(keep) {
                let labels = read_label_02(&g.join(format!("{s}.txt")), None)?;
                out.push((s, labels));
            }
            Ok(Some(out))
        }
    }
}

/// Maps tracking truncation levels to object-benchmark fractions (see the module doc).
pub fn tracking_truncation(level: f64) -> f64 {
    match level {
        l if l <= 0.0 => l,
        l if l <= 1.0 => 0.30,
        _ => 0.50,
    }
}

fn det_boxes(path: &Path) -> Result<Vec<Label>> {
    match read_detections(path)?.1 {
        Detections::Boxes3d(v) => Ok(v),
        Detections::Boxes2d(_) => Err(Error::dataset(
            path,
            "2D-only detections (frame,x1,y1,x2,y2,score) have no 3D boxes to evaluate",
        )),
    }
}

/// The detections of a file, none for a missing one with `--missing-as-empty`, else an
/// error naming it.
fn detections_or_empty(
    dp: &Path,
    opts: &LoadOptions,
    what: &str,
    name: &str,
) -> Result<Vec<Label>> {
    if dp.is_file() {
        det_boxes(dp)
    } else if opts.missing_as_empty {
        Ok(Vec::new())
    } else {
        Err(Error::dataset(
            dp,
            format!(
                "ground-truth {what} {name} has no detection file (pass --missing-as-empty to count it as no detections)"
            ),
        ))
    }
}

/// Options for loading.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// Sequences to use (tracking layout); all when empty.
    pub sequences: Vec<String>,
    /// Treat a ground-truth frame or sequence without a detection file as having none.
    pub missing_as_empty: bool,
}

/// Loads ground truth and one detection set, pooled per frame, in key order.
pub fn load(gt: &Path, det: &Path, opts: &LoadOptions) -> Result<Vec<(FrameKey, EvalFrame)>> {
    match find_label_dir(gt)? {
        LabelDir::PerFrame(g) => {
            let mut out = Vec::new();
            for s in stems(&g)? {
                let frame = FrameIdx(s.parse().unwrap_or(0));
                let gp = g.join(format!("{s}.txt"));
                let dp = det.join(format!("{s}.txt"));
                let dt = detections_or_empty(&dp, opts, "frame", &s)?;
                let gt = read_label_2(&gp)?;
                out.push((
                    (String::new(), frame),
                    EvalFrame {
                        gt_ignored: vec![false; gt.len()],
                        gt,
                        dt,
                    },
                ));
            }
            Ok(out)
        }
        dir @ (LabelDir::PerSequence(_) | LabelDir::Raw(_)) => {
            let mut out = Vec::new();
            let det_dir = match find_label_dir(det) {
                Ok(LabelDir::PerSequence(d)) => d,
                _ => det.to_path_buf(),
            };
            let where_ = match &dir {
                LabelDir::PerSequence(g) | LabelDir::Raw(g) | LabelDir::PerFrame(g) => g.clone(),
            };
            for (s, gt) in sequence_truth(&dir, &opts.sequences)?.unwrap_or_default() {
                let dp = det_dir.join(format!("{s}.txt"));
                let dt = detections_or_empty(&dp, opts, "sequence", &s)?;
                out.extend(pool_sequence(&s, gt, dt));
            }
            let g = where_;
            for want in &opts.sequences {
                if !out.iter().any(|((s, _), _)| s == want)
                    && !g.join(format!("{want}.txt")).is_file()
                {
                    return Err(Error::Usage(format!(
                        "no ground truth for sequence {want} in {}",
                        g.display()
                    )));
                }
            }
            Ok(out)
        }
    }
}

/// Splits one sequence's labels into frames (every frame that has ground truth or a
/// detection), mapping tracking truncation levels.
pub fn pool_sequence(seq: &str, gt: Vec<Label>, dt: Vec<Label>) -> Vec<(FrameKey, EvalFrame)> {
    let mut frames: BTreeMap<FrameIdx, EvalFrame> = BTreeMap::new();
    for mut g in gt {
        g.truncated = tracking_truncation(g.truncated);
        let f = frames.entry(g.frame.unwrap_or(FrameIdx(0))).or_default();
        f.gt.push(g);
        f.gt_ignored.push(false);
    }
    for d in dt {
        frames
            .entry(d.frame.unwrap_or(FrameIdx(0)))
            .or_default()
            .dt
            .push(d);
    }
    frames
        .into_iter()
        .map(|(f, e)| ((seq.to_string(), f), e))
        .collect()
}
