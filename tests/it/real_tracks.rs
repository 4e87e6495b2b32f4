//! docs/benchmarks.md's tables of the real KITTI tracks, as checks: all 21 training
//! sequences, no lidar (oxts on 0000, ORB-SLAM3 poses elsewhere), detections from the ground
//! truth by `ttl perturb --seed 1` under the three noise models, refined by `ttl refine`.
//! Settings were chosen on the tune split (0000–0010) and are reported on the held-out split
//! (0011–0020). Every figure has a bound just under it (the margins are in [`Bounds`]); a
//! bound moves only with a reason in the commit. `tools/held-out-tracks.sh` prints the same
//! rows.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use time_to_label::eval::motion::{MotionReport, MotionTable};
use time_to_label::eval::{self, SequenceTruth, input::LoadOptions};
use time_to_label::state::MotionState;

/// The split every setting was chosen on.
const TUNE: std::ops::RangeInclusive<u32> = 0..=10;
/// The split nothing was chosen on.
const HELD: std::ops::RangeInclusive<u32> = 11..=20;

fn names(r: std::ops::RangeInclusive<u32>) -> Vec<String> {
    r.map(|s| format!("{s:04}")).collect()
}

/// How far under (or over) its figure a check lets a result go.
struct Bounds;
impl Bounds {
    /// AP points.
    const AP: f64 = 0.5;
    /// Precision points.
    const PRECISION: f64 = 0.4;
    /// Share of the boxes counted, at least.
    const BOXES: f64 = 0.97;
    /// Undecided share, points over.
    const UNDECIDED: f64 = 0.5;
    /// Tracks per ground-truth track, over.
    const TRACKS: f64 = 0.04;
    /// Mostly-tracked share, points under.
    const MOSTLY: f64 = 1.0;
}

/// What docs/benchmarks.md reports for one refinement on one split. `None` where a table
/// does not report it.
#[derive(Clone, Copy)]
struct Expect {
    ap_in: Option<f64>,
    ap: f64,
    static_: (f64, Option<usize>),
    moving: (f64, Option<usize>),
    undecided: Option<f64>,
    /// Boxes in undecided tracks (the all-21 table's column), at most 3 % over.
    undecided_boxes: Option<usize>,
    tracks: Option<f64>,
    mostly: Option<f64>,
}

/// A row reported in full (the held-out table's columns): input and refined AP, static and
/// moving precision with their boxes, undecided %, tracks per car, mostly tracked %.
#[allow(clippy::too_many_arguments)]
fn full_row(
    ap_in: f64,
    ap: f64,
    st: f64,
    sn: usize,
    mv: f64,
    mn: usize,
    undecided: f64,
    tracks: f64,
    mostly: f64,
) -> Expect {
    Expect {
        ap_in: Some(ap_in),
        ap,
        static_: (st, Some(sn)),
        moving: (mv, Some(mn)),
        undecided: Some(undecided),
        undecided_boxes: None,
        tracks: Some(tracks),
        mostly: Some(mostly),
    }
}

/// One refinement's figures on one split.
#[derive(Debug, Clone, PartialEq)]
struct Measured {
    ap_in: f64,
    ap: f64,
    table: MotionTable,
    undecided: f64,
    tracks: f64,
    mostly: f64,
}

impl Measured {
    fn line(&self) -> String {
        format!(
            "AP BEV {:.2} → {:.2} | static {:.2} % ({}) | moving {:.2} % ({}) | undecided {:.1} % | {:.2} tracks/GT | {:.1} % mostly tracked",
            self.ap_in,
            self.ap,
            self.table.static_.precision,
            self.table.static_.boxes,
            self.table.moving.precision,
            self.table.moving.boxes,
            self.undecided,
            self.tracks,
            self.mostly
        )
    }

    /// Every reported figure within its bound; the message names the row.
    fn check(&self, row: &str, e: &Expect) {
        let m = format!("{row}: {}", self.line());
        if let Some(a) = e.ap_in {
            // The input is not refined: it matches to rounding.
            assert!((self.ap_in - a).abs() < 0.05, "{m}: input AP, reported {a}");
        }
        assert!(self.ap >= e.ap - Bounds::AP, "{m}: AP, reported {}", e.ap);
        for (what, got, (p, n)) in [
            ("static", &self.table.static_, e.static_),
            ("moving", &self.table.moving, e.moving),
        ] {
            assert!(
                got.precision >= p - Bounds::PRECISION,
                "{m}: {what} precision, reported {p}"
            );
            if let Some(n) = n {
                assert!(
                    got.boxes as f64 >= n as f64 * Bounds::BOXES,
                    "{m}: {what} boxes, reported {n}"
                );
            }
        }
        if let Some(u) = e.undecided {
            assert!(
                self.undecided <= u + Bounds::UNDECIDED,
                "{m}: undecided, reported {u} %"
            );
        }
        if let Some(u) = e.undecided_boxes {
            assert!(
                self.table.undecided as f64 <= u as f64 * (2.0 - Bounds::BOXES),
                "{m}: boxes in undecided tracks, reported {u}"
            );
        }
        if let Some(tr) = e.tracks {
            assert!(
                self.tracks <= tr + Bounds::TRACKS,
                "{m}: tracks per GT track, reported {tr}"
            );
        }
        if let Some(p) = e.mostly {
            assert!(
                self.mostly >= p - Bounds::MOSTLY,
                "{m}: mostly tracked, reported {p} %"
            );
        }
    }
}

/// The ground truth of all 21 sequences with their poses, read once.
struct Truth {
    gt: PathBuf,
    tracks: BTreeMap<String, SequenceTruth>,
}

impl Truth {
    fn read() -> Self {
        let gt = common::kitti().join("tracking/training/label_02");
        let tracks = eval::tracking_truth(&gt, &[]).unwrap();
        assert_eq!(tracks.len(), 21, "the 21 training sequences' ground truth");
        Truth { gt, tracks }
    }

    fn opts(seqs: &[String]) -> LoadOptions {
        LoadOptions {
            sequences: seqs.to_vec(),
            ..Default::default()
        }
    }

    /// AP BEV@0.5, Moderate, R40 of a detection folder on `seqs`.
    fn ap(&self, det: &Path, seqs: &[String]) -> f64 {
        eval::evaluate_dirs(&self.gt, det, "Car", &Self::opts(seqs))
            .unwrap()
            .settings[1]
            .1
            .bev
            .r40[1]
    }

    /// AP BEV@0.5, Moderate, R40 over the ground-truth tracks in `state` only (`ttl eval
    /// --only`).
    fn ap_only(&self, det: &Path, seqs: &[String], state: MotionState) -> f64 {
        eval::evaluate_dirs_stratified(&self.gt, det, "Car", &Self::opts(seqs), state, &self.tracks)
            .unwrap()
            .settings[1]
            .1
            .bev
            .r40[1]
    }

    /// A refinement's figures on `seqs`: `det` its input, `out` its output folder.
    fn measure(&self, det: &Path, out: &Path, seqs: &[String]) -> Measured {
        let labels = out.join("label_02");
        let reports: Vec<MotionReport> = eval::motion::read_reports(out)
            .unwrap()
            .into_iter()
            .filter(|r| seqs.contains(&r.sequence))
            .collect();
        assert_eq!(reports.len(), seqs.len(), "a report per sequence");
        let table = eval::motion_table(&reports, &self.tracks, "Car").unwrap();
        let (mut boxes, mut untracked) = (0usize, 0usize);
        for s in seqs {
            let text = std::fs::read_to_string(labels.join(format!("{s}.txt"))).unwrap();
            for l in text.lines() {
                boxes += 1;
                untracked += usize::from(l.split_whitespace().nth(1) == Some("-1"));
            }
        }
        let tracks = eval::tracking_stats(&self.gt, &labels, "Car", &Self::opts(seqs)).unwrap();
        Measured {
            ap_in: self.ap(det, seqs),
            ap: self.ap(&labels, seqs),
            undecided: 100.0 * (table.undecided + untracked) as f64 / boxes as f64,
            table,
            tracks: tracks.tracks_per_gt_track(),
            mostly: 100.0 * tracks.mostly_tracked as f64 / tracks.gt_tracks as f64,
        }
    }
}

/// `ttl perturb --seed 1 --noise-model NAME` of the 21 sequences' ground truth into
/// `dir/NAME-det`.
fn perturb(dir: &Path, name: &str) -> PathBuf {
    perturb_as(dir, name, 1, &["--noise-model".as_ref(), name.as_ref()])
}

/// `ttl perturb --seed 7 --noise assets/noise/NAME.json` of the 21 sequences' ground truth
/// into `dir/NAME-det`.
fn perturb_file(dir: &Path, name: &str) -> PathBuf {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("assets/noise/{name}.json"));
    perturb_as(dir, name, 7, &["--noise".as_ref(), model.as_os_str()])
}

/// `ttl perturb --seed SEED MODEL…` of the 21 sequences' ground truth into `dir/NAME-det`.
fn perturb_as(dir: &Path, name: &str, seed: u64, model: &[&OsStr]) -> PathBuf {
    let det = dir.join(format!("{name}-det"));
    let gt = common::kitti().join("tracking/training/label_02");
    let seed = seed.to_string();
    let mut a = vec![
        OsStr::new("perturb"),
        "--gt".as_ref(),
        gt.as_os_str(),
        "--out".as_ref(),
        det.as_os_str(),
        "--seed".as_ref(),
        seed.as_ref(),
    ];
    a.extend_from_slice(model);
    common::ttl_ok(&a);
    det
}

/// "Two noise models written after the defaults" (docs/benchmarks.md): nothing was chosen
/// on them. Per model one refinement of all 21 sequences with the defaults, measured on the
/// tune and the held-out split.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn noise_models_written_after_the_defaults() {
    let truth = Truth::read();
    let t = tempfile::tempdir().unwrap();
    let (tune, held) = (names(TUNE), names(HELD));
    let all: Vec<String> = tune.iter().chain(&held).cloned().collect();
    let row = |ap_in, ap, st, sn, mv, mn, und, tr| Expect {
        ap_in: Some(ap_in),
        ap,
        static_: (st, Some(sn)),
        moving: (mv, Some(mn)),
        undecided: Some(und),
        undecided_boxes: None,
        tracks: Some(tr),
        mostly: None,
    };
    // All 21: AP, precisions and tracks per car (the share undecided is not reported).
    let all21 = |ap_in, ap, st, sn, mv, mn, tr| Expect {
        undecided: None,
        ..row(ap_in, ap, st, sn, mv, mn, 0.0, tr)
    };
    let rows = [
        (
            "bias-either-way",
            row(10.02, 42.37, 100.00, 6223, 95.31, 2389, 7.3, 1.05),
            row(11.36, 21.31, 92.28, 3927, 96.71, 3648, 8.6, 1.13),
            all21(10.71, 29.95, 97.01, 10150, 96.16, 6037, 1.08),
        ),
        (
            "normal-bias",
            row(17.79, 45.82, 100.00, 6764, 95.78, 2940, 3.9, 1.05),
            row(20.19, 44.46, 94.03, 4172, 98.43, 4966, 8.8, 1.16),
            all21(19.28, 45.78, 97.72, 10936, 97.44, 7906, 1.09),
        ),
    ];
    for (name, e_tune, e_held, e_all) in rows {
        let det = perturb_file(t.path(), name);
        let out = t.path().join(name);
        refine(&det, &out, &all, &[]);
        for (split, seqs, e) in [
            ("tune", &tune, e_tune),
            ("held out", &held, e_held),
            ("all 21", &all, e_all),
        ] {
            let m = truth.measure(&det, &out, seqs);
            println!("{name}, {split}: {}", m.line());
            m.check(&format!("{name}, {split}"), &e);
        }
    }
}

/// `ttl refine` of `seqs` from `det` into `out`, with `extra` arguments.
fn refine(det: &Path, out: &Path, seqs: &[String], extra: &[&OsStr]) {
    let tracking = common::kitti().join("tracking");
    let seq = seqs.join(",");
    let mut a = vec![
        OsStr::new("refine"),
        tracking.as_os_str(),
        "--detections".as_ref(),
        det.as_os_str(),
        "--seq".as_ref(),
        seq.as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    a.extend_from_slice(extra);
    common::ttl_ok(&a);
}

/// "Refinement on the real KITTI tracks": per noise model one refinement of all 21
/// sequences with the defaults, measured on the tune split, the held-out split and all 21;
/// the moving-only AP of the held-out half (piecewise linear, the default); and the
/// tracker on the PointRCNN detections per split.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn real_tracks_figures() {
    let truth = Truth::read();
    let t = tempfile::tempdir().unwrap();
    let (tune, held) = (names(TUNE), names(HELD));
    let all: Vec<String> = tune.iter().chain(&held).cloned().collect();
    // All 21: the table reports the boxes in undecided tracks, not the share or the tracks.
    let e21 = |ap_in, ap, st, sn, mv, mn, und_boxes| Expect {
        ap_in: Some(ap_in),
        ap,
        static_: (st, Some(sn)),
        moving: (mv, Some(mn)),
        undecided: None,
        undecided_boxes: Some(und_boxes),
        tracks: None,
        mostly: None,
    };
    // (noise, tune, held out, all 21, held-out moving-only AP input → refined, held-out
    // static precision without sequence 0020).
    let rows = [
        (
            "default",
            full_row(26.77, 55.56, 100.00, 7164, 96.21, 3138, 4.5, 1.06, 61.5),
            full_row(28.69, 46.41, 94.42, 5068, 99.47, 4693, 5.0, 1.04, 45.7),
            e21(28.20, 51.55, 97.69, 12232, 98.16, 7831, 1372),
            Some((31.80, 36.14)),
            100.0,
        ),
        (
            "runs",
            full_row(22.54, 48.27, 100.00, 7000, 98.15, 2916, 3.8, 1.00, 61.5),
            full_row(22.89, 39.36, 92.29, 4669, 99.58, 4956, 4.8, 1.09, 50.7),
            e21(22.69, 43.58, 96.91, 11669, 99.05, 7872, 1210),
            Some((28.20, 41.17)),
            100.0,
        ),
        (
            "per-frame",
            full_row(41.14, 73.11, 100.00, 7689, 98.23, 3777, 2.8, 1.05, 73.2),
            full_row(44.63, 70.19, 92.07, 5438, 99.96, 5586, 2.6, 0.98, 67.9),
            e21(43.54, 70.76, 96.72, 13127, 99.26, 9363, 805),
            None,
            100.0,
        ),
    ];
    for (noise, e_tune, e_held, e_all, moving_only, static_without_0020) in rows {
        let det = perturb(t.path(), noise);
        let out = t.path().join(noise);
        refine(&det, &out, &all, &[]);
        for (split, seqs, e) in [
            ("tune", &tune, e_tune),
            ("held out", &held, e_held),
            ("all 21", &all, e_all),
        ] {
            let m = truth.measure(&det, &out, seqs);
            println!("{noise}, {split}: {}", m.line());
            m.check(&format!("{noise}, {split}"), &e);
        }
        // The held-out static errors are sequence 0020's (stop-and-go traffic that a per-car
        // depth bias makes look parked): the other nine's static boxes.
        let nine: Vec<String> = held.iter().filter(|s| *s != "0020").cloned().collect();
        let reports: Vec<MotionReport> = eval::motion::read_reports(&out)
            .unwrap()
            .into_iter()
            .filter(|r| nine.contains(&r.sequence))
            .collect();
        let t9 = eval::motion_table(&reports, &truth.tracks, "Car").unwrap();
        println!(
            "{noise}, held out without 0020: static {:.2} % ({})",
            t9.static_.precision, t9.static_.boxes
        );
        assert!(
            t9.static_.precision >= static_without_0020 - Bounds::PRECISION,
            "{noise}, held out without 0020: static {:.2} %",
            t9.static_.precision
        );
        if let Some((a_in, a_out)) = moving_only {
            let labels = out.join("label_02");
            let (got_in, got) = (
                truth.ap_only(&det, &held, MotionState::Moving),
                truth.ap_only(&labels, &held, MotionState::Moving),
            );
            println!("{noise}, held out, moving only: AP BEV {got_in:.2} → {got:.2}");
            assert!(
                (got_in - a_in).abs() < 0.05,
                "{noise}: moving-only input {got_in}"
            );
            assert!(got >= a_out - Bounds::AP, "{noise}: moving-only {got}");
        }
    }
    // The tracker on PointRCNN (`--mode none`): 471 of 579 Cars mostly tracked (tune
    // 82.4 %, held out 79.6 %), 547 half tracked, 1.02 tracks per car, 33 switches.
    let s = pointrcnn_figures(
        &truth,
        t.path(),
        "the tracker alone",
        &["--mode", "none"],
        PointRcnnRow {
            ap: 95.09,
            ap07: 92.40,
            mostly: 471,
            half: 547,
            switches: 33,
            tracks: 1.02,
            tune: 82.4,
            held: 79.6,
        },
    );
    // What the detections themselves cover (`--mode none` passes every one through): the
    // bound on what any tracking of them can cover.
    assert_eq!((s.detected, s.spanned), (482, 532), "{}", s.format());
    // The default refinement (gaps filled, moving tracks extended 6 frames past their ends,
    // the detector's own noise estimated, its per-car depth-scale spread and the poses'
    // common scale measured over the run): 529 mostly tracked (tune 92.2 %, held out
    // 90.0 %), 555 half, 1.01 tracks per car, 29 switches.
    pointrcnn_figures(
        &truth,
        t.path(),
        "the default refinement",
        &[],
        PointRcnnRow {
            ap: 93.08,
            ap07: 86.20,
            mostly: 529,
            half: 555,
            switches: 29,
            tracks: 1.01,
            tune: 92.2,
            held: 90.0,
        },
    );
    // Over a configuration file: without the depth-scale fit (a lidar detector's boxes have
    // no per-car scale; 0020's slow traffic called static is rescaled by the one its motion
    // imitates): 531 mostly tracked (tune 92.2 %, held out 91.0 %), 555 half, 1.01 tracks
    // per car, 30 switches; moving tracks not extended past their ends (`extrapolate_moving`
    // 0, the paper): 521 (tune 90.5 %, held out 89.1 %), 554 half, 1.01 tracks per car, 31
    // switches, AP 93.13.
    let rows = [
        (
            "no depth-scale fit",
            r#"{"static_depth_scale_sigma": 0}"#,
            PointRcnnRow {
                ap: 94.28,
                ap07: 87.80,
                mostly: 531,
                half: 555,
                switches: 30,
                tracks: 1.01,
                tune: 92.2,
                held: 91.0,
            },
        ),
        (
            "moving tracks not extended",
            r#"{"extrapolate_moving": 0}"#,
            PointRcnnRow {
                ap: 93.13,
                ap07: 86.26,
                mostly: 521,
                half: 554,
                switches: 31,
                tracks: 1.01,
                tune: 90.5,
                held: 89.1,
            },
        ),
    ];
    for (name, json, row) in rows {
        let cfg = t.path().join(format!("{}.json", name.replace(' ', "-")));
        std::fs::write(&cfg, json).unwrap();
        pointrcnn_figures(
            &truth,
            t.path(),
            name,
            &["--config", cfg.to_str().unwrap()],
            row,
        );
    }
}

/// One PointRCNN row as measured over all 21 sequences: AP BEV@0.5 and @0.7 Moderate R40, Cars
/// mostly and half tracked of 579, identity switches, tracks per car, and the tune and
/// held-out shares mostly tracked (%).
struct PointRcnnRow {
    ap: f64,
    ap07: f64,
    mostly: usize,
    half: usize,
    switches: usize,
    tracks: f64,
    tune: f64,
    held: f64,
}

/// Refines the PointRCNN detections of all 21 sequences with `flags` and checks the
/// figures against `e` (AP 0.5 points, 1 % of the cars, 5 % of the switches, 0.04 tracks
/// per car, the split shares 1 point); returns the all-21 tracking figures.
fn pointrcnn_figures(
    truth: &Truth,
    dir: &Path,
    name: &str,
    flags: &[&str],
    e: PointRcnnRow,
) -> eval::tracking::TrackingStats {
    let (tune, held) = (names(TUNE), names(HELD));
    let all: Vec<String> = tune.iter().chain(&held).cloned().collect();
    let out = dir.join(format!("pointrcnn-{}", name.replace(' ', "-")));
    let flags: Vec<&OsStr> = flags.iter().map(OsStr::new).collect();
    refine(
        &common::kitti().join("detections/pointrcnn_ab3dmot/training/Car"),
        &out,
        &all,
        &flags,
    );
    let labels = out.join("label_02");
    let stats = |seqs: &[String]| {
        eval::tracking_stats(&truth.gt, &labels, "Car", &Truth::opts(seqs)).unwrap()
    };
    let s = stats(&all);
    let ap = truth.ap(&labels, &all);
    let ap07 = eval::evaluate_dirs(&truth.gt, &labels, "Car", &Truth::opts(&all))
        .unwrap()
        .settings[0]
        .1
        .bev
        .r40[1];
    println!(
        "PointRCNN, {name}: AP BEV@0.5 {ap:.2}, @0.7 {ap07:.2}; {}",
        s.format().trim()
    );
    assert_eq!(s.gt_tracks, 579);
    assert!(ap >= e.ap - Bounds::AP, "PointRCNN, {name}: AP BEV {ap}");
    assert!(
        ap07 >= e.ap07 - Bounds::AP,
        "PointRCNN, {name}: AP BEV@0.7 {ap07}"
    );
    let m = format!("PointRCNN, {name}: {}", s.format());
    assert!(s.mostly_tracked * 100 >= e.mostly * 99, "{m}");
    assert!(s.half_tracked * 100 >= e.half * 99, "{m}");
    assert!(s.id_switches * 100 <= e.switches * 105, "{m}");
    assert!(s.tracks_per_gt_track() <= e.tracks + Bounds::TRACKS, "{m}");
    for (split, seqs, share) in [("tune", &tune, e.tune), ("held out", &held, e.held)] {
        let s = stats(seqs);
        let got = 100.0 * s.mostly_tracked as f64 / s.gt_tracks as f64;
        println!("PointRCNN, {name}, {split}: {got:.1} % mostly tracked");
        assert!(
            got >= share - Bounds::MOSTLY,
            "PointRCNN, {name}, {split}: {got:.1} % mostly tracked"
        );
    }
    s
}

/// One change from the defaults, in `ttl refine` arguments (a config file's JSON, or flags).
enum Change {
    Config(&'static str),
    Flags(&'static [&'static str]),
}

/// "Each default beside the paper's setting": one change at a time on the held-out half,
/// default and runs noise; the moving-only AP of the other motion models; the paper preset
/// under the three noise models. The rows whose change touches neither tracks nor states
/// (yaw fusion, size smoothing) must leave the tracks and the states as the defaults have
/// them.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn held_out_one_change_at_a_time() {
    let truth = Truth::read();
    let t = tempfile::tempdir().unwrap();
    let held = names(HELD);
    let x = |ap, st, mv, und, tr| Expect {
        ap_in: None,
        ap,
        static_: (st, None),
        moving: (mv, None),
        undecided: Some(und),
        undecided_boxes: None,
        tracks: Some(tr),
        mostly: None,
    };
    // (change, its row for default noise, for runs noise).
    type Row = (&'static str, Change, Expect, Expect);
    let rows: Vec<Row> = vec![
        (
            "the defaults",
            Change::Flags(&[]),
            x(42.11, 94.99, 99.49, 4.3, 1.04),
            x(34.90, 92.41, 99.56, 4.9, 1.08),
        ),
        (
            "filled boxes at 0.8 of the track's score",
            Change::Config(r#"{"filled_score_factor": 0.8}"#),
            x(41.75, 94.99, 99.49, 4.3, 1.04),
            x(33.78, 92.41, 99.56, 4.9, 1.08),
        ),
        (
            "the detector's scores kept",
            Change::Config(r#"{"unplaced_score_factor": 1}"#),
            x(41.33, 94.99, 99.49, 4.3, 1.04),
            x(34.27, 92.41, 99.56, 4.9, 1.08),
        ),
        (
            "untracked detections kept",
            Change::Config(r#"{"keep_untracked": true}"#),
            x(42.03, 94.99, 99.49, 11.9, 1.04),
            x(34.84, 92.41, 99.56, 11.3, 1.08),
        ),
        (
            "one static pose",
            Change::Config(r#"{"static_drift": 0}"#),
            x(39.00, 95.00, 99.47, 4.3, 1.04),
            x(35.19, 92.42, 99.58, 4.9, 1.07),
        ),
        (
            "the configured noise",
            Change::Config(r#"{"tracker": {"estimate_noise": false}}"#),
            x(37.43, 94.28, 99.34, 4.5, 1.04),
            x(34.82, 92.61, 96.38, 5.6, 1.09),
        ),
        (
            "no fragment linking",
            Change::Config(r#"{"tracker": {"link_gap_frames": 0}}"#),
            x(41.80, 94.79, 98.57, 5.3, 1.10),
            x(32.91, 94.97, 99.35, 11.6, 1.64),
        ),
        (
            "moving gaps not filled",
            Change::Config(r#"{"interpolate_moving": false}"#),
            x(40.71, 95.00, 99.45, 4.7, 1.03),
            x(33.50, 92.41, 99.56, 5.3, 1.08),
        ),
        (
            "no static lean",
            Change::Config(r#"{"robust": {"static_lean": 2}}"#),
            x(35.08, 94.76, 99.25, 9.6, 1.05),
            x(34.25, 91.68, 99.47, 8.3, 1.09),
        ),
        (
            "depth-bias allowance 0.08",
            Change::Config(r#"{"robust": {"depth_bias": 0.08}}"#),
            x(41.73, 96.17, 99.50, 6.0, 1.03),
            x(32.63, 91.94, 99.47, 6.2, 1.08),
        ),
        (
            "no yaw fusion",
            Change::Config(r#"{"fuse_detected_yaw": false}"#),
            x(41.27, 94.99, 99.49, 4.3, 1.04),
            x(31.82, 92.41, 99.56, 4.9, 1.08),
        ),
        (
            "no size smoothing",
            Change::Config(r#"{"smooth_size": false}"#),
            x(42.06, 94.99, 99.49, 4.3, 1.04),
            x(34.75, 92.41, 99.56, 4.9, 1.08),
        ),
        (
            "moving tracks not extended",
            Change::Config(r#"{"extrapolate_moving": 0}"#),
            x(42.16, 95.00, 99.50, 4.4, 1.03),
            x(34.95, 92.41, 99.57, 5.1, 1.07),
        ),
        (
            "association by distance alone",
            Change::Config(r#"{"tracker": {"association_log_det": false}}"#),
            x(38.56, 93.67, 98.31, 5.5, 1.16),
            x(34.32, 90.44, 94.83, 6.6, 1.26),
        ),
        (
            "death after 2 misses",
            Change::Config(r#"{"tracker": {"max_age": 2}}"#),
            x(33.30, 93.65, 98.29, 5.7, 1.08),
            x(35.21, 91.74, 99.82, 4.5, 1.08),
        ),
        (
            "2D boxes in association",
            Change::Config(r#"{"tracker": {"box2d_in_association": true}}"#),
            x(46.35, 94.82, 99.85, 4.6, 1.01),
            x(35.85, 91.70, 99.82, 5.0, 1.05),
        ),
        (
            "hopping tracks split",
            Change::Config(r#"{"tracker": {"split_min_switches": 4}}"#),
            x(41.36, 94.94, 99.47, 5.1, 1.05),
            x(34.55, 92.41, 99.56, 4.9, 1.08),
        ),
        (
            "no hop test",
            Change::Config(r#"{"robust": {"hop_chi2": 0}}"#),
            x(42.00, 94.99, 99.30, 4.1, 1.04),
            x(34.81, 92.41, 99.22, 3.9, 1.08),
        ),
        (
            "no depth from the 2D boxes",
            Change::Config(r#"{"box2d_depth_scale": false}"#),
            x(40.82, 95.21, 99.39, 4.9, 1.05),
            x(29.16, 92.34, 99.21, 4.9, 1.09),
        ),
        (
            "unconfirmed tracks live 5 misses",
            Change::Config(r#"{"tracker": {"tentative_max_age": 5}}"#),
            x(42.36, 94.99, 99.89, 5.0, 1.05),
            x(37.99, 91.49, 99.30, 5.5, 1.17),
        ),
        (
            "no depth-scale fit",
            Change::Config(r#"{"static_depth_scale_sigma": 0}"#),
            x(38.63, 93.43, 99.39, 4.9, 1.07),
            x(25.21, 90.44, 99.21, 4.9, 1.08),
        ),
        (
            "the paper's motion rule",
            Change::Flags(&["--motion-rule", "paper"]),
            x(14.01, 84.46, 99.50, 0.6, 0.94),
            x(14.18, 88.18, 99.37, 1.0, 0.96),
        ),
        (
            "all of the paper",
            Change::Flags(&["--preset", "paper"]),
            full_row(28.69, 15.56, 72.45, 6610, 99.80, 501, 3.1, 1.97, 27.6),
            full_row(22.89, 16.63, 74.93, 5679, 99.71, 1752, 3.3, 2.05, 23.1),
        ),
    ];
    let same_as_defaults = [
        "untracked detections kept",
        "no yaw fusion",
        "no size smoothing",
    ];
    for (n, noise) in ["default", "runs"].into_iter().enumerate() {
        let det = perturb(t.path(), noise);
        let mut defaults: Option<Measured> = None;
        for (i, (name, change, e_default, e_runs)) in rows.iter().enumerate() {
            let out = t.path().join(format!("{noise}-{i}"));
            let cfg = t.path().join(format!("{noise}-{i}.json"));
            let flags: Vec<&OsStr> = match change {
                Change::Config(json) => {
                    std::fs::write(&cfg, json).unwrap();
                    vec!["--config".as_ref(), cfg.as_os_str()]
                }
                Change::Flags(f) => f.iter().map(OsStr::new).collect(),
            };
            refine(&det, &out, &held, &flags);
            let m = truth.measure(&det, &out, &held);
            println!("{noise}, {name}: {}", m.line());
            m.check(
                &format!("{noise}, {name}"),
                if n == 0 { e_default } else { e_runs },
            );
            if let Some(d) = &defaults
                && same_as_defaults.contains(name)
            {
                // The same tracks and states; a filled gap's box may land on another side of
                // the 2 m match (one box of 9000 did, measured).
                let near = |a: usize, b: usize| a.abs_diff(b) <= 1 + b / 1000;
                assert!(
                    m.tracks == d.tracks
                        && m.table.gt_tracks == d.table.gt_tracks
                        && m.table.undecided == d.table.undecided
                        && near(m.table.static_.boxes, d.table.static_.boxes)
                        && near(m.table.moving.boxes, d.table.moving.boxes),
                    "{noise}, {name}: tracks and states as the defaults': {} against {}",
                    m.line(),
                    d.line()
                );
            }
            if i == 0 {
                defaults = Some(m);
            }
        }
        // Moving cars only: piecewise linear (the defaults, in real_tracks_figures) beats
        // one line and the spline.
        for (model, default_ap, runs_ap) in [("linear", 16.35, 20.08), ("spline", 16.68, 12.57)] {
            let out = t.path().join(format!("{noise}-{model}"));
            refine(
                &det,
                &out,
                &held,
                &["--motion-model".as_ref(), model.as_ref()],
            );
            let got = truth.ap_only(&out.join("label_02"), &held, MotionState::Moving);
            let want = if n == 0 { default_ap } else { runs_ap };
            println!("{noise}, moving only, {model}: AP BEV {got:.2}");
            assert!(
                got >= want - Bounds::AP,
                "{noise}, {model}: moving-only {got}"
            );
        }
    }
    // The paper preset under per-frame noise (the other two are rows above).
    let det = perturb(t.path(), "per-frame");
    let out = t.path().join("per-frame-paper");
    refine(&det, &out, &held, &["--preset".as_ref(), "paper".as_ref()]);
    let m = truth.measure(&det, &out, &held);
    println!("per-frame, --preset paper: {}", m.line());
    m.check(
        "per-frame, --preset paper",
        &full_row(44.63, 28.24, 74.09, 7168, 98.98, 684, 3.0, 1.99, 32.6),
    );
}
