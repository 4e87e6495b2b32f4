//! KITTI object AP (2D, BEV, 3D, AOS; Easy/Moderate/Hard; R11 and R40), computed exactly as
//! the Python port of the official evaluator (`kitti_object_eval_python/eval.py`) does,
//! with exact f64 overlaps. Each of the official evaluator's rules (difficulty filters,
//! ignored classes, DontCare, the recall points) has a test below.

use crate::geometry::Rect;
use crate::kitti::labels::Label;
use rayon::prelude::*;
use serde::Serialize;

/// Number of recall sample points (41: 0, 1/40, …, 1).
pub const N_SAMPLE_PTS: usize = 41;

/// Difficulty levels, cumulative.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Difficulty {
    /// min height 40 px, occlusion ≤ 0, truncation ≤ 0.15.
    Easy,
    /// min height 25 px, occlusion ≤ 1, truncation ≤ 0.30.
    Moderate,
    /// min height 25 px, occlusion ≤ 2, truncation ≤ 0.50.
    Hard,
}

impl Difficulty {
    /// All three, in table order.
    pub const ALL: [Difficulty; 3] = [Self::Easy, Self::Moderate, Self::Hard];
    fn min_height(self) -> f64 {
        match self {
            Self::Easy => 40.0,
            _ => 25.0,
        }
    }
    fn max_occlusion(self) -> i32 {
        match self {
            Self::Easy => 0,
            Self::Moderate => 1,
            Self::Hard => 2,
        }
    }
    fn max_truncation(self) -> f64 {
        match self {
            Self::Easy => 0.15,
            Self::Moderate => 0.3,
            Self::Hard => 0.5,
        }
    }
}

/// Which overlap a metric uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum Metric {
    /// 2D image boxes (and AOS).
    Bbox2d,
    /// Rotated boxes in the ground plane.
    Bev,
    /// 3D boxes.
    Box3d,
}

/// One frame's ground truth and detections (any classes; DontCare included).
#[derive(Debug, Clone, Default)]
pub struct EvalFrame {
    /// Ground truth.
    pub gt: Vec<Label>,
    /// Detections (with scores; a missing score counts as 0).
    pub dt: Vec<Label>,
    /// Ground truth to treat as ignored whatever its class (stratified AP).
    pub gt_ignored: Vec<bool>,
}

/// Per-GT status for one class and difficulty: 0 valid, 1 ignored, −1 skipped.
fn clean_data(
    frame: &EvalFrame,
    class: &str,
    d: Difficulty,
) -> (Vec<i8>, Vec<i8>, Vec<Rect>, usize) {
    let class = class.to_ascii_lowercase();
    let mut ignored_gt = Vec::with_capacity(frame.gt.len());
    let mut dc = Vec::new();
    let mut num_valid = 0;
    for (i, g) in frame.gt.iter().enumerate() {
        let name = g.class.as_str().to_ascii_lowercase();
        let height = g.bbox.y2 - g.bbox.y1;
        let mut valid_class: i8 = if name == class {
            1
        } else if (class == "pedestrian" && name == "person_sitting")
            || (class == "car" && name == "van")
        {
            0
        } else {
            -1
        };
        if valid_class == 1 && frame.gt_ignored.get(i).copied().unwrap_or(false) {
            valid_class = 0;
        }
        // Python port: a GT is ignored when its height is <= the minimum.
        let ignore = g.occluded > d.max_occlusion()
            || g.truncated > d.max_truncation()
            || height <= d.min_height();
        ignored_gt.push(if valid_class == 1 && !ignore {
            num_valid += 1;
            0
        } else if valid_class == 0 || (ignore && valid_class == 1) {
            1
        } else {
            -1
        });
        if g.class.as_str() == "DontCare" {
            dc.push(g.bbox);
        }
    }
    let ignored_dt = frame
        .dt
        .iter()
        .map(|t| {
            let height = (t.bbox.y2 - t.bbox.y1).abs();
            if height < d.min_height() {
                1
            } else if t.class.as_str().to_ascii_lowercase() == class {
                0
            } else {
                -1
            }
        })
        .collect();
    (ignored_gt, ignored_dt, dc, num_valid)
}

/// Overlap matrix `[dt][gt]` for a metric.
fn overlaps(frame: &EvalFrame, metric: Metric) -> Vec<Vec<f64>> {
    frame
        .dt
        .iter()
        .map(|d| {
            frame
                .gt
                .iter()
                .map(|g| match metric {
                    Metric::Bbox2d => g.bbox.iou(&d.bbox),
                    Metric::Bev => g.box3d.bev_iou(&d.box3d),
                    Metric::Box3d => g.box3d.iou_3d(&d.box3d),
                })
                .collect()
        })
        .collect()
}

/// Intersection over the *detection's* area (DontCare criterion).
fn overlap_over_det(det: &Rect, dc: &Rect) -> f64 {
    let iw = det.x2.min(dc.x2) - det.x1.max(dc.x1);
    if iw <= 0.0 {
        return 0.0;
    }
    let ih = det.y2.min(dc.y2) - det.y1.max(dc.y1);
    if ih <= 0.0 {
        return 0.0;
    }
    iw * ih / ((det.x2 - det.x1) * (det.y2 - det.y1))
}

/// Everything the statistics of one frame need, prepared once per class and difficulty.
struct Prepared {
    overlaps: Vec<Vec<f64>>,
    ignored_gt: Vec<i8>,
    ignored_dt: Vec<i8>,
    dc: Vec<Rect>,
    dt_scores: Vec<f64>,
    dt_alpha: Vec<f64>,
    gt_alpha: Vec<f64>,
    dt_boxes: Vec<Rect>,
}

#[derive(Default, Clone, Copy)]
struct Stats {
    tp: usize,
    fp: usize,
    fn_: usize,
    similarity: Option<f64>,
}

const NO_DETECTION: f64 = -10_000_000.0;

/// `compute_statistics_jit`: the two greedy passes over GT in file order.
fn compute_statistics(
    p: &Prepared,
    metric: Metric,
    min_overlap: f64,
    thresh: f64,
    compute_fp: bool,
    compute_aos: bool,
    thresholds_out: Option<&mut Vec<f64>>,
) -> Stats {
    let det_size = p.dt_scores.len();
    let mut assigned = vec![false; det_size];
    let ignored_threshold: Vec<bool> = (0..det_size)
        .map(|j| compute_fp && p.dt_scores[j] < thresh)
        .collect();
    let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
    let mut thresholds = Vec::new();
    let mut delta = Vec::new();
    for i in 0..p.ignored_gt.len() {
        if p.ignored_gt[i] == -1 {
            continue;
        }
        let mut det_idx: Option<usize> = None;
        let mut valid_detection = NO_DETECTION;
        let mut max_overlap = 0.0;
        let mut assigned_ignored_det = false;
        for j in 0..det_size {
            if p.ignored_dt[j] == -1 || assigned[j] || ignored_threshold[j] {
                continue;
            }
            let overlap = p.overlaps[j][i];
            let score = p.dt_scores[j];
            if !compute_fp && overlap > min_overlap && score > valid_detection {
                det_idx = Some(j);
                valid_detection = score;
            } else if compute_fp
                && overlap > min_overlap
                && (overlap > max_overlap || assigned_ignored_det)
                && p.ignored_dt[j] == 0
            {
                max_overlap = overlap;
                det_idx = Some(j);
                valid_detection = 1.0;
                assigned_ignored_det = false;
            } else if compute_fp
                && overlap > min_overlap
                && valid_detection == NO_DETECTION
                && p.ignored_dt[j] == 1
            {
                det_idx = Some(j);
                valid_detection = 1.0;
                assigned_ignored_det = true;
            }
        }
        match det_idx {
            None => {
                if p.ignored_gt[i] == 0 {
                    fn_ += 1;
                }
            }
            Some(j) if p.ignored_gt[i] == 1 || p.ignored_dt[j] == 1 => assigned[j] = true,
            Some(j) => {
                tp += 1;
                thresholds.push(p.dt_scores[j]);
                if compute_aos {
                    delta.push(p.gt_alpha[i] - p.dt_alpha[j]);
                }
                assigned[j] = true;
            }
        }
    }
    let mut similarity = None;
    if compute_fp {
        for j in 0..det_size {
            if !(assigned[j]
                || p.ignored_dt[j] == -1
                || p.ignored_dt[j] == 1
                || ignored_threshold[j])
            {
                fp += 1;
            }
        }
        let mut nstuff = 0;
        if metric == Metric::Bbox2d {
            for dc in &p.dc {
                for j in 0..det_size {
                    if assigned[j] || p.ignored_dt[j] != 0 || ignored_threshold[j] {
                        continue;
                    }
                    if overlap_over_det(&p.dt_boxes[j], dc) > min_overlap {
                        assigned[j] = true;
                        nstuff += 1;
                    }
                }
            }
        }
        fp -= nstuff;
        if compute_aos {
            let s: f64 = delta.iter().map(|d| (1.0 + d.cos()) / 2.0).sum();
            similarity = if tp > 0 || fp > 0 { Some(s) } else { None };
        }
    }
    if let Some(out) = thresholds_out {
        out.extend(thresholds);
    }
    Stats {
        tp,
        fp,
        fn_,
        similarity,
    }
}

/// `get_thresholds`: walk the TP scores in descending order and keep one whenever the
/// recall passes the next of the 41 sample points (ties kept).
pub fn get_thresholds(scores: &mut [f64], num_gt: usize) -> Vec<f64> {
    scores.sort_by(|a, b| b.total_cmp(a));
    let n = scores.len();
    let mut current_recall = 0.0;
    let mut out = Vec::new();
    for (i, &score) in scores.iter().enumerate() {
        let l_recall = (i + 1) as f64 / num_gt as f64;
        let r_recall = if i < n - 1 {
            (i + 2) as f64 / num_gt as f64
        } else {
            l_recall
        };
        if (r_recall - current_recall) < (current_recall - l_recall) && i < n - 1 {
            continue;
        }
        out.push(score);
        current_recall += 1.0 / (N_SAMPLE_PTS as f64 - 1.0);
    }
    out
}

/// Precision (and AOS) at the 41 recall sample points, made monotone.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Curve {
    /// Precision per threshold index (41).
    pub precision: Vec<f64>,
    /// Recall per threshold index (41).
    pub recall: Vec<f64>,
    /// Orientation similarity per threshold index (41), when computed.
    pub aos: Option<Vec<f64>>,
}

impl Curve {
    /// AP|R11 in percent: indices 0, 4, …, 40.
    pub fn ap_r11(v: &[f64]) -> f64 {
        let s: f64 = (0..N_SAMPLE_PTS).step_by(4).map(|i| v[i]).sum();
        s / 11.0 * 100.0
    }
    /// AP|R40 in percent: indices 1…40.
    pub fn ap_r40(v: &[f64]) -> f64 {
        let s: f64 = (1..N_SAMPLE_PTS).map(|i| v[i]).sum();
        s / 40.0 * 100.0
    }
}

/// The curve of one class, difficulty, metric and minimum overlap over pooled frames.
pub fn eval_curve(
    frames: &[EvalFrame],
    overlaps_per_frame: &[Vec<Vec<f64>>],
    class: &str,
    difficulty: Difficulty,
    metric: Metric,
    min_overlap: f64,
    compute_aos: bool,
) -> Curve {
    let mut total_valid = 0;
    let prepared: Vec<Prepared> = frames
        .iter()
        .zip(overlaps_per_frame)
        .map(|(f, ov)| {
            let (ignored_gt, ignored_dt, dc, nv) = clean_data(f, class, difficulty);
            total_valid += nv;
            Prepared {
                overlaps: ov.clone(),
                ignored_gt,
                ignored_dt,
                dc,
                dt_scores: f.dt.iter().map(|d| d.score.unwrap_or(0.0)).collect(),
                dt_alpha: f.dt.iter().map(|d| d.alpha).collect(),
                gt_alpha: f.gt.iter().map(|g| g.alpha).collect(),
                dt_boxes: f.dt.iter().map(|d| d.bbox).collect(),
            }
        })
        .collect();
    let mut scores = Vec::new();
    for p in &prepared {
        compute_statistics(p, metric, min_overlap, 0.0, false, false, Some(&mut scores));
    }
    let thresholds = get_thresholds(&mut scores, total_valid);
    let mut precision = vec![0.0; N_SAMPLE_PTS];
    let mut recall = vec![0.0; N_SAMPLE_PTS];
    let mut aos = vec![0.0; N_SAMPLE_PTS];
    let pr: Vec<[f64; 4]> = thresholds
        .par_iter()
        .map(|&t| {
            let mut acc = [0.0; 4];
            for p in &prepared {
                let s = compute_statistics(p, metric, min_overlap, t, true, compute_aos, None);
                acc[0] += s.tp as f64;
                acc[1] += s.fp as f64;
                acc[2] += s.fn_ as f64;
                if let Some(sim) = s.similarity {
                    acc[3] += sim;
                }
            }
            acc
        })
        .collect();
    for (i, a) in pr.iter().enumerate() {
        recall[i] = a[0] / (a[0] + a[2]);
        precision[i] = a[0] / (a[0] + a[1]);
        if compute_aos {
            aos[i] = a[3] / (a[0] + a[1]);
        }
    }
    for i in 0..thresholds.len() {
        precision[i] = precision[i..]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        recall[i] = recall[i..]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        if compute_aos {
            aos[i] = aos[i..].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        }
    }
    // NaN (0/0) entries behave as numpy's max does: propagate. Replace with 0 for output.
    for v in precision
        .iter_mut()
        .chain(recall.iter_mut())
        .chain(aos.iter_mut())
    {
        if v.is_nan() {
            *v = 0.0;
        }
    }
    Curve {
        precision,
        recall,
        aos: compute_aos.then_some(aos),
    }
}

/// The three overlap settings the tool reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
pub enum OverlapSetting {
    /// 0.7 for every metric.
    #[value(name = "iou-0.7")]
    Iou07,
    /// The official second row: 2D and AOS at 0.7, BEV and 3D at 0.5.
    #[value(name = "iou-0.5")]
    Iou05,
    /// 0.5 for every metric.
    #[value(name = "iou-0.5-all")]
    Iou05All,
}

impl OverlapSetting {
    /// All three, in output order.
    pub const ALL: [OverlapSetting; 3] = [Self::Iou07, Self::Iou05, Self::Iou05All];
    /// The JSON key.
    pub fn key(self) -> &'static str {
        match self {
            Self::Iou07 => "iou_0.7",
            Self::Iou05 => "iou_0.5",
            Self::Iou05All => "iou_0.5_all",
        }
    }
    /// The minimum overlap of a metric.
    pub fn min_overlap(self, m: Metric) -> f64 {
        match (self, m) {
            (Self::Iou07, _) | (Self::Iou05, Metric::Bbox2d) => 0.7,
            _ => 0.5,
        }
    }
}

/// R11 and R40 AP for Easy, Moderate, Hard, in percent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ApTriple {
    /// AP|R11 [easy, moderate, hard].
    pub r11: [f64; 3],
    /// AP|R40 [easy, moderate, hard].
    pub r40: [f64; 3],
}

/// All metrics of one overlap setting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SettingResult {
    /// 2D boxes.
    #[serde(rename = "2d")]
    pub bbox: ApTriple,
    /// Bird's-eye view.
    pub bev: ApTriple,
    /// 3D.
    #[serde(rename = "3d")]
    pub box3d: ApTriple,
    /// Average orientation similarity (`None` when the detections carry no alpha).
    pub aos: Option<ApTriple>,
}

/// The evaluation of one class in all three settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassResult {
    /// The class name as asked for.
    pub class: String,
    /// Per setting, in [`OverlapSetting::ALL`] order.
    pub settings: Vec<(OverlapSetting, SettingResult)>,
}

/// Whether AOS is computed: the first detection of the first non-empty detection frame
/// has alpha ≠ −10 (the Python port's rule).
pub fn aos_enabled(frames: &[EvalFrame]) -> bool {
    frames
        .iter()
        .find(|f| !f.dt.is_empty())
        .is_some_and(|f| f.dt[0].alpha != -10.0)
}

/// Evaluates one class over pooled frames in all three settings.
pub fn evaluate_class(frames: &[EvalFrame], class: &str) -> ClassResult {
    let compute_aos = aos_enabled(frames);
    let metrics = [Metric::Bbox2d, Metric::Bev, Metric::Box3d];
    let overlaps: Vec<Vec<Vec<Vec<f64>>>> = metrics
        .par_iter()
        .map(|&m| frames.iter().map(|f| overlaps(f, m)).collect())
        .collect();
    // The distinct (metric, min overlap) pairs, each with all difficulties.
    let mut jobs: Vec<(usize, f64, Difficulty)> = Vec::new();
    for (mi, &m) in metrics.iter().enumerate() {
        let mut seen: Vec<f64> = Vec::new();
        for s in OverlapSetting::ALL {
            let o = s.min_overlap(m);
            if !seen.contains(&o) {
                seen.push(o);
                for d in Difficulty::ALL {
                    jobs.push((mi, o, d));
                }
            }
        }
    }
    let curves: Vec<Curve> = jobs
        .par_iter()
        .map(|&(mi, o, d)| {
            eval_curve(
                frames,
                &overlaps[mi],
                class,
                d,
                metrics[mi],
                o,
                compute_aos && mi == 0,
            )
        })
        .collect();
    let find = |mi: usize, o: f64, d: Difficulty| -> &Curve {
        let k = jobs
            .iter()
            .position(|&(a, b, c)| a == mi && b == o && c == d)
            .unwrap_or(0);
        &curves[k]
    };
    let triple = |mi: usize, o: f64, aos: bool| -> Option<ApTriple> {
        let mut t = ApTriple {
            r11: [0.0; 3],
            r40: [0.0; 3],
        };
        for (k, d) in Difficulty::ALL.into_iter().enumerate() {
            let c = find(mi, o, d);
            let v = if aos { c.aos.as_ref()? } else { &c.precision };
            t.r11[k] = Curve::ap_r11(v);
            t.r40[k] = Curve::ap_r40(v);
        }
        Some(t)
    };
    let zero = ApTriple {
        r11: [0.0; 3],
        r40: [0.0; 3],
    };
    let settings = OverlapSetting::ALL
        .into_iter()
        .map(|s| {
            let o2 = s.min_overlap(Metric::Bbox2d);
            let r = SettingResult {
                bbox: triple(0, o2, false).unwrap_or(zero),
                bev: triple(1, s.min_overlap(Metric::Bev), false).unwrap_or(zero),
                box3d: triple(2, s.min_overlap(Metric::Box3d), false).unwrap_or(zero),
                aos: triple(0, o2, true),
            };
            (s, r)
        })
        .collect();
    ClassResult {
        class: class.to_string(),
        settings,
    }
}

impl ClassResult {
    /// The JSON value `{"iou_0.7": {"2d": {"r11": […], "r40": […]}, …}, …}`.
    pub fn to_json(&self) -> serde_json::Value {
        let mut m = serde_json::Map::new();
        for (s, r) in &self.settings {
            m.insert(
                s.key().to_string(),
                serde_json::to_value(r).unwrap_or_default(),
            );
        }
        serde_json::Value::Object(m)
    }

    /// The result of one setting.
    pub fn setting(&self, s: OverlapSetting) -> Option<&SettingResult> {
        self.settings.iter().find(|(k, _)| *k == s).map(|(_, r)| r)
    }

    /// The devkit-style table.
    pub fn format_table(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        for (s, r) in &self.settings {
            let o = [Metric::Bbox2d, Metric::Bev, Metric::Box3d].map(|m| s.min_overlap(m));
            for (label, r40) in [("AP", false), ("AP_R40", true)] {
                let _ = writeln!(
                    out,
                    "{} {label}@{:.2}, {:.2}, {:.2}:",
                    self.class, o[0], o[1], o[2]
                );
                let pick = |t: &ApTriple| if r40 { t.r40 } else { t.r11 };
                let rows = [
                    ("bbox", Some(r.bbox)),
                    ("bev ", Some(r.bev)),
                    ("3d  ", Some(r.box3d)),
                    ("aos ", r.aos),
                ];
                for (name, t) in rows {
                    if let Some(t) = t {
                        let v = pick(&t);
                        let _ = writeln!(out, "{name} AP:{:.4}, {:.4}, {:.4}", v[0], v[1], v[2]);
                    }
                }
            }
        }
        out
    }
}

/// Test access to `clean_data`: (ignored GT, ignored detections, DontCare boxes, valid GT).
#[cfg(test)]
pub(crate) fn test_clean(
    f: &EvalFrame,
    class: &str,
    d: Difficulty,
) -> (Vec<i8>, Vec<i8>, Vec<Rect>, usize) {
    clean_data(f, class, d)
}

/// Test access to one frame's statistics: (tp, fp, fn, thresholds).
#[cfg(test)]
pub(crate) fn test_statistics(
    f: &EvalFrame,
    class: &str,
    d: Difficulty,
    metric: Metric,
    min_overlap: f64,
    thresh: f64,
    compute_fp: bool,
) -> (usize, usize, usize, Vec<f64>) {
    let (ignored_gt, ignored_dt, dc, _) = clean_data(f, class, d);
    let p = Prepared {
        overlaps: overlaps(f, metric),
        ignored_gt,
        ignored_dt,
        dc,
        dt_scores: f.dt.iter().map(|t| t.score.unwrap_or(0.0)).collect(),
        dt_alpha: f.dt.iter().map(|t| t.alpha).collect(),
        gt_alpha: f.gt.iter().map(|g| g.alpha).collect(),
        dt_boxes: f.dt.iter().map(|t| t.bbox).collect(),
    };
    let mut th = Vec::new();
    let s = compute_statistics(
        &p,
        metric,
        min_overlap,
        thresh,
        compute_fp,
        false,
        Some(&mut th),
    );
    (s.tp, s.fp, s.fn_, th)
}
