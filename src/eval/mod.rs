//! Evaluation: KITTI object AP exactly as the official evaluator's Python port computes it,
//! and (with ground-truth tracks) motion-state metrics and AP stratified by motion state.

pub mod ap;
pub mod input;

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
