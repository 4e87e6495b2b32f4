//! The figures too slow for the quick suite, each a check with bounds just under the figure
//! `docs/benchmarks.md` reports. They need no shared data. Ignored by a plain `cargo test`;
//! the README's test command (and so CI) runs them:
//! `cargo test --locked --test it heavy:: -- --ignored`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;

use std::path::Path;
use time_to_label::eval::{self, input::LoadOptions};
use time_to_label::kitti::Dataset;
use time_to_label::pipeline::batch::{PosesChoice, refine_dataset};
use time_to_label::pipeline::config::Preset;
use time_to_label::pipeline::{Mode, RefineConfig};

/// AP BEV and AP 3D at IoU 0.5, Moderate, R40.
fn ap_mod(gt: &Path, det: &Path) -> (f64, f64) {
    let r = eval::evaluate_dirs(gt, det, "Car", &LoadOptions::default()).unwrap();
    let s = &r.settings[1].1;
    (s.bev.r40[1], s.box3d.r40[1])
}

/// One seed's row of the table: AP BEV / AP 3D per run, the default run's motion precision.
struct Row {
    none: (f64, f64),
    chamfer: (f64, f64),
    temporal: (f64, f64),
    paper_chamfer: (f64, f64),
    paper_temporal: (f64, f64),
    static_precision: f64,
    static_boxes: usize,
    moving_precision: f64,
    moving_boxes: usize,
}

fn row(seed: u64) -> Row {
    let t = tempfile::tempdir().unwrap();
    common::write_demo_at(t.path(), seed, 200);
    let ds = Dataset::open(t.path()).unwrap();
    let gt = t.path().join("training/label_02");
    let det = t.path().join("training/detections");
    let seqs = vec!["0000".to_string()];
    let run = |name: &str, cfg: RefineConfig| {
        let out = t.path().join(name);
        refine_dataset(
            &ds,
            &seqs,
            &det,
            &PosesChoice::Oxts,
            &cfg,
            &out,
            false,
            None,
        )
        .unwrap();
        (ap_mod(&gt, &out.join("label_02")), out)
    };
    let with_mode = |base: Preset, mode| RefineConfig {
        mode,
        ..RefineConfig::preset(base)
    };
    let (none, _) = run("none", with_mode(Preset::Default, Mode::None));
    let (chamfer, _) = run("chamfer", with_mode(Preset::Default, Mode::Chamfer));
    let (temporal, out) = run("temporal", with_mode(Preset::Default, Mode::Temporal));
    let (paper_chamfer, _) = run("paper-chamfer", with_mode(Preset::Paper, Mode::Chamfer));
    let (paper_temporal, _) = run("paper-temporal", with_mode(Preset::Paper, Mode::Temporal));
    let truth = eval::tracking_truth(&gt, &[]).unwrap();
    let table =
        eval::motion_table(&eval::motion::read_reports(&out).unwrap(), &truth, "Car").unwrap();
    Row {
        none,
        chamfer,
        temporal,
        paper_chamfer,
        paper_temporal,
        static_precision: table.static_.precision,
        static_boxes: table.static_.boxes,
        moving_precision: table.moving.precision,
        moving_boxes: table.moving.boxes,
    }
}

/// `docs/benchmarks.md`, "Lidar on demo sequences": seeds 11–15 (no default was chosen on
/// them), 200 frames, masks. Per seed the measured AP BEV / AP 3D of none, chamfer,
/// temporal, and the moving precision; every bound sits at most 2 points under its figure.
#[test]
#[ignore = "heavy (five 200-frame demos, about 4 min in a debug build): run by the README's test command"]
fn heavy_lidar_table_on_demo_seeds_11_to_15() {
    // seed, AP BEV none / chamfer / temporal, AP 3D temporal, moving precision (measured).
    let measured: [(u64, [f64; 3], f64, f64); 5] = [
        (11, [28.4, 61.1, 80.6], 62.8, 100.0),
        (12, [21.3, 69.2, 92.7], 88.5, 97.7),
        (13, [23.9, 72.5, 89.9], 83.3, 93.0),
        (14, [26.4, 67.2, 83.7], 82.0, 97.7),
        (15, [25.1, 66.8, 93.5], 90.6, 100.0),
    ];
    let mut failures = Vec::new();
    for (seed, bev, d3, moving) in measured {
        let r = row(seed);
        println!(
            "seed {seed}: none {:.1} / {:.1}, chamfer {:.1} / {:.1}, temporal {:.1} / {:.1}, \
             static {:.1} % ({}), moving {:.1} % ({}); paper chamfer {:.1} / {:.1}, temporal {:.1} / {:.1}",
            r.none.0,
            r.none.1,
            r.chamfer.0,
            r.chamfer.1,
            r.temporal.0,
            r.temporal.1,
            r.static_precision,
            r.static_boxes,
            r.moving_precision,
            r.moving_boxes,
            r.paper_chamfer.0,
            r.paper_chamfer.1,
            r.paper_temporal.0,
            r.paper_temporal.1,
        );
        let mut check = |ok: bool, what: String| {
            if !ok {
                failures.push(format!("seed {seed}: {what}"));
            }
        };
        // The input is what the noise model made: within 2 points either way.
        check(
            (r.none.0 - bev[0]).abs() <= 2.0,
            format!("input AP BEV {:.1}, measured {}", r.none.0, bev[0]),
        );
        check(
            r.chamfer.0 >= bev[1] - 2.0,
            format!("chamfer AP BEV {:.1} < {} − 2", r.chamfer.0, bev[1]),
        );
        check(
            r.temporal.0 >= bev[2] - 2.0,
            format!("temporal AP BEV {:.1} < {} − 2", r.temporal.0, bev[2]),
        );
        check(
            r.temporal.1 >= d3 - 2.0,
            format!("temporal AP 3D {:.1} < {d3} − 2", r.temporal.1),
        );
        // The ordering the table states: temporal > chamfer by ≥ 6.6, chamfer > none by
        // ≥ 32.8 on every seed (bounds 1 point under).
        check(
            r.temporal.0 >= r.chamfer.0 + 5.6,
            format!("temporal {:.1} vs chamfer {:.1}", r.temporal.0, r.chamfer.0),
        );
        check(
            r.chamfer.0 >= r.none.0 + 31.8,
            format!("chamfer {:.1} vs none {:.1}", r.chamfer.0, r.none.0),
        );
        // Measured: static 100 % of 1308–1498 boxes, moving 460–505 boxes.
        check(
            r.static_precision >= 99.5 && r.static_boxes >= 1300,
            format!(
                "static {:.2} % of {} boxes",
                r.static_precision, r.static_boxes
            ),
        );
        check(
            r.moving_precision >= moving - 1.5 && r.moving_boxes >= 450,
            format!(
                "moving {:.2} % of {} boxes, measured {moving}",
                r.moving_precision, r.moving_boxes
            ),
        );
        // The paper preset loses to the defaults by far (≥ 53.2 points measured).
        check(
            r.paper_temporal.0 <= r.temporal.0 - 50.0 && r.paper_chamfer.0 <= r.chamfer.0 - 40.0,
            format!(
                "paper chamfer {:.1}, temporal {:.1}",
                r.paper_chamfer.0, r.paper_temporal.0
            ),
        );
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// `docs/benchmarks.md`, "Review effort on the default demo": `ttl demo --seed 1` (200
/// frames, 32 cars) refined with the defaults has 45 tracks, of which 35 have an automatic
/// state at least [`BULK_ACCEPT_CONFIDENCE`] sure (25 static, 10 moving) and 10 are
/// undecided; the key presses the table counts follow from these.
///
/// [`BULK_ACCEPT_CONFIDENCE`]: time_to_label::review::queue::BULK_ACCEPT_CONFIDENCE
#[test]
#[ignore = "heavy (a 200-frame demo refined with lidar, about 1 min in a debug build): run by the README's test command"]
fn heavy_review_effort_on_the_default_demo() {
    use time_to_label::pipeline::refine::RefineReport;
    use time_to_label::review::queue::BULK_ACCEPT_CONFIDENCE;
    use time_to_label::state::MotionState;
    let t = tempfile::tempdir().unwrap();
    common::write_demo_at(t.path(), 1, 200);
    let ds = Dataset::open(t.path()).unwrap();
    let out = t.path().join("refined");
    refine_dataset(
        &ds,
        &["0000".to_string()],
        &t.path().join("training/detections"),
        &PosesChoice::Oxts,
        &RefineConfig::default(),
        &out,
        false,
        None,
    )
    .unwrap();
    let text = std::fs::read_to_string(out.join("report/0000.json")).unwrap();
    let report: RefineReport = serde_json::from_str(&text).unwrap();
    let sure = |state| {
        report
            .tracks
            .iter()
            .filter(|t| t.state == state && t.evidence.confidence() >= BULK_ACCEPT_CONFIDENCE)
            .count()
    };
    let (tracks, sure_static, sure_moving) = (
        report.tracks.len(),
        sure(MotionState::Static),
        sure(MotionState::Moving),
    );
    let undecided = report
        .tracks
        .iter()
        .filter(|t| t.state == MotionState::Undecided)
        .count();
    println!(
        "{tracks} tracks: {sure_static} static and {sure_moving} moving ≥ {BULK_ACCEPT_CONFIDENCE} sure, {undecided} undecided"
    );
    // Measured: 45 tracks, 25 + 10 sure, 10 undecided (43, 24 + 11, 8 before the
    // association's log-det term). One track more or less of each.
    assert!((44..=46).contains(&tracks), "{tracks} tracks");
    assert!(
        sure_static >= 24 && sure_moving >= 9,
        "{sure_static} + {sure_moving} sure"
    );
    assert!(undecided <= 11, "{undecided} undecided");
}
