//! Hand-worked cases, one per behaviour of `../shared/docs/kitti-eval-behaviour.md`.

use super::ap::*;
use crate::geometry::{Box3d, Dimensions, Rect};
use crate::kitti::labels::{Label, ObjectClass};
use nalgebra::Point3;

fn label(class: &str, bbox: [f64; 4], x: f64, z: f64, score: Option<f64>) -> Label {
    Label::new(
        None,
        None,
        ObjectClass::parse(class),
        0.0,
        0,
        0.0,
        Rect {
            x1: bbox[0],
            y1: bbox[1],
            x2: bbox[2],
            y2: bbox[3],
        },
        Box3d {
            location: Point3::new(x, 1.6, z),
            dims: Dimensions {
                h: 1.5,
                w: 1.8,
                l: 4.0,
            },
            rotation_y: 0.0,
        },
        score,
    )
}

/// A car 100 px tall at lateral position `x` (each frame its own place).
fn car(x: f64, score: Option<f64>) -> Label {
    label("Car", [100.0, 100.0, 200.0, 200.0], x, 20.0, score)
}

/// `n` frames each with one Car found perfectly, scores descending.
fn perfect(n: usize) -> Vec<EvalFrame> {
    (0..n)
        .map(|i| EvalFrame {
            gt: vec![car(0.0, None)],
            dt: vec![car(0.0, Some(1.0 - i as f64 * 0.01))],
            gt_ignored: vec![false],
        })
        .collect()
}

fn ap(frames: &[EvalFrame], metric: Metric, d: Difficulty, o: f64) -> (f64, f64) {
    let ov: Vec<Vec<Vec<f64>>> = frames
        .iter()
        .map(|f| {
            f.dt.iter()
                .map(|t| {
                    f.gt.iter()
                        .map(|g| match metric {
                            Metric::Bbox2d => g.bbox.iou(&t.bbox),
                            Metric::Bev => g.box3d.bev_iou(&t.box3d),
                            Metric::Box3d => g.box3d.iou_3d(&t.box3d),
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    let c = eval_curve(frames, &ov, "Car", d, metric, o, false);
    (Curve::ap_r11(&c.precision), Curve::ap_r40(&c.precision))
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

// Behaviour 1: AP by threshold index; quantised with few GT.
#[test]
fn one_perfect_car_gives_r11_9_09_and_r40_0() {
    let (r11, r40) = ap(&perfect(1), Metric::Bbox2d, Difficulty::Easy, 0.7);
    assert!(close(r11, 100.0 / 11.0), "{r11}");
    assert_eq!(r40, 0.0);
}

#[test]
fn thresholds_follow_the_recall_sample_points_and_keep_ties() {
    // 4 GT, TP scores 0.9 0.8 0.6: all three are kept.
    let mut s = vec![0.6, 0.9, 0.8];
    assert_eq!(get_thresholds(&mut s, 4), vec![0.9, 0.8, 0.6]);
    // 100 GT, 3 TPs: i=0 kept (current 0 → 0.025); i=1: r − c = 0.03 − 0.025 and
    // c − l = 0.025 − 0.02 are both 0.005 on paper, but in f64 the first is
    // 0.004999999999999999 and the second 0.005000000000000001, so it is skipped (as in the
    // reference); i=2 is the last and kept.
    let mut s = vec![0.9, 0.8, 0.6];
    assert_eq!(get_thresholds(&mut s, 100), vec![0.9, 0.6]);
    // 1000 GT, 5 TPs: i=1: r=0.003, l=0.002, current 0.025: 0.003−0.025 < 0.025−0.002 → skip.
    let mut s = vec![0.9, 0.8, 0.7, 0.6, 0.5];
    assert_eq!(get_thresholds(&mut s, 1000), vec![0.9, 0.5]);
    // Ties are kept, not de-duplicated.
    let mut s = vec![0.5, 0.5];
    assert_eq!(get_thresholds(&mut s, 2), vec![0.5, 0.5]);
    // Two cars found with the same score: precision 1 at indices 0 and 1.
    let mut f = perfect(2);
    f[1].dt[0].score = Some(1.0);
    let (r11, r40) = ap(&f, Metric::Bbox2d, Difficulty::Easy, 0.7);
    assert!(close(r11, 100.0 / 11.0) && close(r40, 2.5), "{r11} {r40}");
}

#[test]
fn forty_perfect_cars_and_one_false_positive_by_hand() {
    // 40 thresholds, precision 1 at indices 0..39, 0 at 40: R40 = 39/40, R11 = 10/11.
    let f = perfect(40);
    let (r11, r40) = ap(&f, Metric::Bbox2d, Difficulty::Easy, 0.7);
    assert!(close(r40, 97.5) && close(r11, 1000.0 / 11.0), "{r11} {r40}");
    // A false positive with the top score: precision (k+1)/(k+2), made monotone → 40/41.
    let mut f = perfect(40);
    f[0].dt.push(car(8.0, Some(2.0)));
    let (r11, r40) = ap(&f, Metric::Bev, Difficulty::Easy, 0.7);
    assert!(close(r40, 39.0 / 40.0 * 40.0 / 41.0 * 100.0), "{r40}");
    assert!(close(r11, 10.0 / 11.0 * 40.0 / 41.0 * 100.0), "{r11}");
}

fn prepared_stats(
    f: &EvalFrame,
    metric: Metric,
    thresh: f64,
    compute_fp: bool,
) -> (usize, usize, usize, Vec<f64>) {
    let r = super::ap::test_statistics(f, "Car", Difficulty::Easy, metric, 0.7, thresh, compute_fp);
    (r.0, r.1, r.2, r.3)
}

// Behaviour 2: two greedy passes.
#[test]
fn threshold_pass_takes_the_highest_score_precision_pass_the_largest_overlap() {
    // GT1 at x=0, GT2 at x=0.3; det A (score 0.9) on both (BEV IoU > 0.7),
    // det B (score 0.5) exactly on GT1.
    let g1 = car(0.0, None);
    let g2 = car(0.3, None);
    let a = car(0.15, Some(0.9));
    let b = car(0.0, Some(0.5));
    assert!(g1.box3d.bev_iou(&a.box3d) > 0.7 && g2.box3d.bev_iou(&a.box3d) > 0.7);
    assert!(g2.box3d.bev_iou(&b.box3d) > 0.7); // B also overlaps GT2
    let f = EvalFrame {
        gt: vec![g1, g2],
        dt: vec![a, b],
        gt_ignored: vec![false; 2],
    };
    // Threshold pass: GT1 takes A (score), GT2 takes B → thresholds 0.9 and 0.5.
    let (tp, _, _, th) = prepared_stats(&f, Metric::Bev, 0.0, false);
    assert_eq!((tp, th), (2, vec![0.9, 0.5]));
    // Precision pass at 0: GT1 takes B (IoU 1 > IoU of A), GT2 takes A.
    let (tp, fp, fn_, _) = prepared_stats(&f, Metric::Bev, 0.0, true);
    assert_eq!((tp, fp, fn_), (2, 0, 0));
    // At threshold 0.9 only A is eligible: GT1 takes it, GT2 is missed.
    let (tp, fp, fn_, _) = prepared_stats(&f, Metric::Bev, 0.9, true);
    assert_eq!((tp, fp, fn_), (1, 0, 1));
}

#[test]
fn precision_pass_prefers_a_valid_detection_over_an_ignored_one() {
    let g = car(0.0, None);
    // An ignored detection (2D height 10 px < 40) with perfect BEV overlap, listed first,
    // and a valid one with IoU ≈ 0.9.
    let small = label("Car", [100.0, 100.0, 200.0, 110.0], 0.0, 20.0, Some(0.8));
    let valid = car(0.2, Some(0.7));
    let f = EvalFrame {
        gt: vec![g.clone()],
        dt: vec![small.clone(), valid],
        gt_ignored: vec![false],
    };
    let (tp, fp, fn_, _) = prepared_stats(&f, Metric::Bev, 0.0, true);
    assert_eq!((tp, fp, fn_), (1, 0, 0));
    // Alone, the ignored detection absorbs the valid Car: neither TP nor FN...
    let f = EvalFrame {
        gt: vec![g],
        dt: vec![small],
        gt_ignored: vec![false],
    };
    let (tp, fp, fn_, _) = prepared_stats(&f, Metric::Bev, 0.0, true);
    assert_eq!((tp, fp, fn_), (0, 0, 0));
    // ...but the Car still counts as a valid GT for the thresholds.
    let (_, _, _, nv) = super::ap::test_clean(&f, "Car", Difficulty::Easy);
    assert_eq!(nv, 1);
}

// Behaviour 3: strictly greater; 2D IoU without +1.
#[test]
fn overlap_exactly_at_the_minimum_is_no_match() {
    let g = label("Car", [0.0, 100.0, 100.0, 200.0], 0.0, 20.0, None);
    let at = label("Car", [0.0, 100.0, 70.0, 200.0], 0.0, 20.0, Some(0.9));
    assert_eq!(g.bbox.iou(&at.bbox), 0.7);
    let f = vec![EvalFrame {
        gt: vec![g.clone()],
        dt: vec![at],
        gt_ignored: vec![false],
    }];
    assert_eq!(ap(&f, Metric::Bbox2d, Difficulty::Easy, 0.7).0, 0.0);
    let above = label("Car", [0.0, 100.0, 70.01, 200.0], 0.0, 20.0, Some(0.9));
    let f = vec![EvalFrame {
        gt: vec![g],
        dt: vec![above],
        gt_ignored: vec![false],
    }];
    assert!(close(
        ap(&f, Metric::Bbox2d, Difficulty::Easy, 0.7).0,
        100.0 / 11.0
    ));
}

// Behaviour 4: Van ignored, other classes skipped, small detections ignored, case.
#[test]
fn van_is_ignored_pedestrian_is_skipped() {
    let base = ap(&perfect(40), Metric::Bev, Difficulty::Easy, 0.7);
    // A Car detection with the top score on a Van: neither TP nor FP.
    let mut f = perfect(40);
    f[0].gt
        .push(label("Van", [300.0, 100.0, 400.0, 200.0], 8.0, 20.0, None));
    f[0].gt_ignored.push(false);
    f[0].dt.push(label(
        "car",
        [300.0, 100.0, 400.0, 200.0],
        8.0,
        20.0,
        Some(2.0),
    ));
    assert_eq!(ap(&f, Metric::Bev, Difficulty::Easy, 0.7), base);
    // The same on a Pedestrian: a false positive.
    f[0].gt[1].class = ObjectClass::Pedestrian;
    let fp = ap(&f, Metric::Bev, Difficulty::Easy, 0.7);
    assert!(close(fp.1, 39.0 / 40.0 * 40.0 / 41.0 * 100.0), "{fp:?}");
}

// Behaviour 5: difficulty thresholds; `<=` for GT height, `<` for detections.
#[test]
fn difficulty_boundaries() {
    let mut g40 = car(0.0, None);
    g40.bbox.y2 = g40.bbox.y1 + 40.0;
    let mut t15 = car(0.0, None);
    t15.truncated = 0.15;
    let mut occ1 = car(0.0, None);
    occ1.occluded = 1;
    let mut d25 = car(0.0, Some(1.0));
    d25.bbox.y2 = d25.bbox.y1 + 25.0;
    let mut d24 = d25.clone();
    d24.bbox.y2 -= 0.01;
    let f = EvalFrame {
        gt: vec![g40, t15, occ1],
        dt: vec![d25, d24],
        gt_ignored: vec![false; 3],
    };
    let (ig, idt, _, _) = super::ap::test_clean(&f, "Car", Difficulty::Easy);
    assert_eq!(ig, vec![1, 0, 1]); // height 40 <= 40 ignored; truncation 0.15 stays Easy
    assert_eq!(idt, vec![1, 1]); // both below 40 px
    let (ig, idt, _, _) = super::ap::test_clean(&f, "Car", Difficulty::Moderate);
    assert_eq!(ig, vec![0, 0, 0]);
    assert_eq!(idt, vec![0, 1]); // 25 is not < 25; 24.99 is
}

// Behaviour 6: DontCare swallows detections only in 2D (and AOS).
#[test]
fn dont_care_removes_false_positives_only_in_2d() {
    let mut f = perfect(40);
    f[0].gt.push(label(
        "DontCare",
        [500.0, 100.0, 700.0, 200.0],
        -1000.0,
        -1000.0,
        None,
    ));
    f[0].gt_ignored.push(false);
    // A detection with the top score inside the region; its 3D box far from anything.
    f[0].dt.push(label(
        "Car",
        [520.0, 110.0, 600.0, 190.0],
        10.0,
        40.0,
        Some(2.0),
    ));
    let d2 = ap(&f, Metric::Bbox2d, Difficulty::Easy, 0.7);
    assert!(close(d2.1, 97.5), "2D unchanged: {d2:?}");
    let bev = ap(&f, Metric::Bev, Difficulty::Easy, 0.7);
    assert!(
        close(bev.1, 39.0 / 40.0 * 40.0 / 41.0 * 100.0),
        "BEV counts it: {bev:?}"
    );
}

// Behaviours 7 and 8 (exact rotated BEV IoU, 3D height overlap) are covered in
// `geometry::tests`; here through the evaluator: identical rotated boxes match at 0.7.
#[test]
fn identical_rotated_boxes_match_in_bev_and_3d() {
    let mut f = perfect(1);
    f[0].gt[0].box3d.rotation_y = std::f64::consts::FRAC_PI_4;
    f[0].dt[0].box3d.rotation_y = std::f64::consts::FRAC_PI_4;
    assert!(close(
        ap(&f, Metric::Bev, Difficulty::Easy, 0.7).0,
        100.0 / 11.0
    ));
    assert!(close(
        ap(&f, Metric::Box3d, Difficulty::Easy, 0.7).0,
        100.0 / 11.0
    ));
}

// Behaviour 9: AOS from alpha; FPs add 0; switched off when alpha is −10.
#[test]
fn aos_by_hand() {
    let mut f = perfect(40);
    for fr in &mut f {
        fr.dt[0].alpha = std::f64::consts::FRAC_PI_2; // similarity (1 + cos 90°)/2 = 0.5
    }
    let r = evaluate_class(&f, "Car");
    let aos = r.setting(OverlapSetting::Iou07).unwrap().aos.unwrap();
    assert!(close(aos.r40[0], 97.5 * 0.5), "{aos:?}");
    f[0].dt[0].alpha = -10.0;
    assert!(!aos_enabled(&f));
    let r = evaluate_class(&f, "Car");
    assert!(r.setting(OverlapSetting::Iou07).unwrap().aos.is_none());
    // The rule looks at the first non-empty frame only.
    let mut g = perfect(3);
    g[0].dt.clear();
    g[2].dt[0].alpha = -10.0;
    assert!(aos_enabled(&g));
}

// Behaviour 10: frames pooled; the official 0.5 row keeps 2D at 0.7.
#[test]
fn official_half_setting_keeps_2d_at_0_7() {
    // A detection with 2D IoU 0.6 and BEV IoU 0.6.
    let g = label("Car", [0.0, 100.0, 100.0, 200.0], 0.0, 20.0, None);
    let d = label("Car", [0.0, 100.0, 60.0, 200.0], 1.0, 20.0, Some(0.9)); // (4−1)/(4+1)
    let bev = g.box3d.bev_iou(&d.box3d);
    assert!((bev - 0.6).abs() < 1e-12 && (g.bbox.iou(&d.bbox) - 0.6).abs() < 1e-12);
    // Pooled over frames: the same pair in two frames.
    let f = vec![
        EvalFrame {
            gt: vec![g.clone()],
            dt: vec![d.clone()],
            gt_ignored: vec![false]
        };
        2
    ];
    let r = evaluate_class(&f, "Car");
    let half = r.setting(OverlapSetting::Iou05).unwrap();
    let all = r.setting(OverlapSetting::Iou05All).unwrap();
    assert_eq!(half.bbox.r11[0], 0.0);
    assert!(close(half.bev.r11[0], 100.0 / 11.0) && close(all.bbox.r11[0], 100.0 / 11.0));
    assert!(close(half.bev.r40[0], 2.5), "two GT pooled: {:?}", half.bev);
}
