//! Evaluation: KITTI object AP exactly as the official evaluator's Python port computes it,
//! and (with ground-truth tracks) motion-state metrics and AP stratified by motion state.

pub mod ap;
pub mod input;
pub mod motion;
pub mod tracking;

pub use ap::{
    ApTriple, ClassResult, Difficulty, EvalFrame, OverlapSetting, SettingResult, evaluate_class,
};

use crate::error::Result;
use std::path::Path;

/// Evaluates one detection set against ground truth folders (see [`input::load`]).
pub fn evaluate_dirs(
    gt: &Path,
    det: &Path,
    class: &str,
    opts: &input::LoadOptions,
) -> Result<ClassResult> {
    let frames: Vec<EvalFrame> = input::load(gt, det, opts)?
        .into_iter()
        .map(|(_, f)| f)
        .collect();
    Ok(evaluate_class(&frames, class))
}

/// The paper's "pseudo-labels per iteration" table: one row per detection set, AP 2D and
/// AP BEV for Easy / Moderate / Hard in one overlap setting.
pub fn format_sets_table(
    rows: &[(String, ClassResult)],
    setting: OverlapSetting,
    r40: bool,
) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let name_w = rows.iter().map(|(n, _)| n.len()).max().unwrap_or(4).max(10);
    let recall = if r40 { "R40" } else { "R11" };
    let (o2, ob) = (
        setting.min_overlap(ap::Metric::Bbox2d),
        setting.min_overlap(ap::Metric::Bev),
    );
    let _ = writeln!(
        s,
        "{:<name_w$}  {:^23}  {:^23}",
        format!(
            "{} {recall}",
            rows.first().map_or("", |r| r.1.class.as_str())
        ),
        format!("AP 2D@{o2:.2}"),
        format!("AP BEV@{ob:.2}")
    );
    let _ = writeln!(
        s,
        "{:<name_w$}  {:>7} {:>7} {:>7}  {:>7} {:>7} {:>7}",
        "", "Easy", "Mod", "Hard", "Easy", "Mod", "Hard"
    );
    for (name, r) in rows {
        let Some(res) = r.setting(setting) else {
            continue;
        };
        let pick = |t: &ApTriple| if r40 { t.r40 } else { t.r11 };
        let (a, b) = (pick(&res.bbox), pick(&res.bev));
        let _ = writeln!(
            s,
            "{name:<name_w$}  {:>7.2} {:>7.2} {:>7.2}  {:>7.2} {:>7.2} {:>7.2}",
            a[0], a[1], a[2], b[0], b[1], b[2]
        );
    }
    s
}

#[cfg(test)]
mod tests;

use crate::ego::{EgoPoses, PoseSource};
use crate::kitti::labels::{Label, ObjectClass, read_label_02};
use motion::MotionState;
use std::collections::BTreeMap;

/// One sequence's ground-truth tracks and ego poses (for motion metrics).
#[derive(Debug, Clone)]
pub struct SequenceTruth {
    /// All ground-truth labels of the sequence.
    pub labels: Vec<Label>,
    /// Its ego poses (oxts where the dataset has them, else its first poses file).
    pub poses: EgoPoses,
}

/// Loads the ground-truth tracks and ego poses of every (requested) sequence of a tracking
/// ground-truth folder. The poses come from the split folder around `label_02`: its oxts
/// where present, else its first `ego_poses*` folder.
pub fn tracking_truth(gt: &Path, sequences: &[String]) -> Result<BTreeMap<String, SequenceTruth>> {
    let (split, raw) = match input::find_label_dir(gt)? {
        input::LabelDir::PerSequence(dir) => (dir.parent().unwrap_or(&dir).to_path_buf(), false),
        input::LabelDir::Raw(root) => (root, true),
        input::LabelDir::PerFrame(_) => {
            return Err(crate::Error::dataset(
                gt,
                "motion metrics need ground-truth tracks: a tracking label_02 folder (or its dataset root) or a raw drive with tracklets",
            ));
        }
    };
    let ds = crate::kitti::Dataset::open(&split)?;
    let mut out = BTreeMap::new();
    for seq in &ds.sequences {
        if !sequences.is_empty() && !sequences.contains(&seq.name) {
            continue;
        }
        let source = if seq.inputs().oxts {
            PoseSource::Oxts
        } else {
            PoseSource::Poses
        };
        let file = seq.label_file().filter(|_| !raw);
        if !seq.has_labels() || (!raw && file.is_none()) {
            continue;
        }
        let poses = crate::ego::sequence_poses(seq, source, None)?;
        let labels = match file {
            Some(f) => read_label_02(f, Some(poses.cam0_from_cami.len() as u32))?,
            None => seq.ground_truth_all()?.as_ref().clone(),
        };
        out.insert(seq.name.clone(), SequenceTruth { labels, poses });
    }
    Ok(out)
}

/// AP over ground-truth tracks of one motion state only (see [`motion::stratify`]).
pub fn evaluate_dirs_stratified(
    gt: &Path,
    det: &Path,
    class: &str,
    opts: &input::LoadOptions,
    keep: MotionState,
    truth: &BTreeMap<String, SequenceTruth>,
) -> Result<ClassResult> {
    let cls = ObjectClass::parse(class);
    let states: BTreeMap<&str, _> = truth
        .iter()
        .map(|(s, t)| (s.as_str(), motion::gt_states(&t.labels, &t.poses, &cls)))
        .collect();
    let mut frames = Vec::new();
    for ((seq, _), mut f) in input::load(gt, det, opts)? {
        if let Some(st) = states.get(seq.as_str()) {
            motion::stratify(&mut f, st, keep, &cls);
        }
        frames.push(f);
    }
    Ok(evaluate_class(&frames, class))
}

/// The paper's motion table for refinement reports against ground-truth tracks (ground
/// truth judged over each predicted track's interval, see [`motion::GtScope`]).
pub fn motion_table(
    reports: &[motion::MotionReport],
    truth: &BTreeMap<String, SequenceTruth>,
    class: &str,
) -> Result<motion::MotionTable> {
    motion_table_scoped(reports, truth, class, motion::GtScope::Interval)
}

/// [`motion_table`] with the ground-truth scope chosen.
pub fn motion_table_scoped(
    reports: &[motion::MotionReport],
    truth: &BTreeMap<String, SequenceTruth>,
    class: &str,
    scope: motion::GtScope,
) -> Result<motion::MotionTable> {
    let cls = ObjectClass::parse(class);
    let mut table = motion::MotionTable::default();
    for r in reports {
        let t = truth.get(&r.sequence).ok_or_else(|| {
            crate::Error::Inputs(format!(
                "the report of sequence {} has no ground truth to compare with",
                r.sequence
            ))
        })?;
        motion::motion_table_add_scoped(&mut table, r, &t.labels, &t.poses, &cls, scope);
    }
    Ok(table)
}

/// Tracking figures of a tracked detection set (per-sequence `label_02` with track ids).
pub fn tracking_stats(
    gt: &Path,
    det: &Path,
    class: &str,
    opts: &input::LoadOptions,
) -> Result<tracking::TrackingStats> {
    let gdir = input::find_label_dir(gt)?;
    let Some(truth) = input::sequence_truth(&gdir, &opts.sequences)? else {
        return Err(crate::Error::dataset(
            gt,
            "tracking figures need per-sequence ground truth: label_02 or raw tracklets",
        ));
    };
    let ddir = match input::find_label_dir(det) {
        Ok(input::LabelDir::PerSequence(d)) => d,
        _ => det.to_path_buf(),
    };
    let cls = ObjectClass::parse(class);
    let mut stats = tracking::TrackingStats::default();
    for (s, g) in truth {
        let d = ddir.join(format!("{s}.txt"));
        if !d.is_file() {
            continue;
        }
        let p = read_label_02(&d, None)?;
        tracking::add_sequence(&mut stats, &g, &p, &cls);
    }
    Ok(stats)
}
