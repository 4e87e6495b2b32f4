//! `ttl eval` end to end, against numbers of the reference evaluator.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;

use time_to_label::eval::{evaluate_dirs, input::LoadOptions};

fn assert_json_close(a: &serde_json::Value, b: &serde_json::Value, path: &str) {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            let kx: Vec<_> = x.keys().collect();
            let ky: Vec<_> = y.keys().collect();
            assert_eq!(kx, ky, "{path}");
            for k in x.keys() {
                assert_json_close(&x[k], &y[k], &format!("{path}/{k}"));
            }
        }
        (serde_json::Value::Array(x), serde_json::Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                assert_json_close(p, q, &format!("{path}[{i}]"));
            }
        }
        (serde_json::Value::Number(p), serde_json::Value::Number(q)) => {
            let (p, q) = (p.as_f64().unwrap(), q.as_f64().unwrap());
            assert!((p - q).abs() < 1e-9, "{path}: {p} vs {q}");
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

/// The reference numbers were produced by the official evaluator's Python port
/// (`kitti_object_eval_python/eval.py`, run with numba and an exact f64 rotated IoU in
/// place of its CUDA kernel) on the same frames, with tracking truncation mapped
/// 0 → 0.0, 1 → 0.30, 2 → 0.50.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn real_lidar_detections_match_the_reference_evaluator() {
    let k = common::kitti();
    let opts = LoadOptions {
        sequences: vec!["0000".into(), "0001".into(), "0016".into()],
        missing_as_empty: false,
    };
    for set in ["pvrcnn", "second_iou"] {
        let r = evaluate_dirs(
            &k.join("tracking/training/label_02"),
            &k.join(format!("detections/{set}/training")),
            "Car",
            &opts,
        )
        .unwrap();
        let ours = serde_json::json!({ "Car": r.to_json() });
        let path = format!(
            "{}/tests/data/eval_reference_{set}_0000_0001_0016.json",
            env!("CARGO_MANIFEST_DIR")
        );
        let reference: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        assert_json_close(&ours, &reference, set);
        let mod_bev = r.settings[1].1.bev.r40[1];
        println!("{set}: AP BEV@0.5 R40 Moderate {mod_bev:.4} (matches the reference)");
    }
}

fn write_frames(dir: &std::path::Path, frames: &[&str]) {
    std::fs::create_dir_all(dir).unwrap();
    for (i, text) in frames.iter().enumerate() {
        std::fs::write(dir.join(format!("{i:06}.txt")), text).unwrap();
    }
}

#[test]
fn cli_json_shape_missing_files_and_several_sets() {
    let t = tempfile::tempdir().unwrap();
    let gt = t.path().join("gt");
    let det = t.path().join("det");
    let car = "Car 0.00 0 -1.50 100.00 100.00 200.00 200.00 1.50 1.80 4.00 1.00 1.60 20.00 0.00";
    write_frames(&gt, &[car, car, ""]);
    write_frames(&det, &[&format!("{car} 0.9"), &format!("{car} 0.8")]);
    // Frame 2 has no detection file: an error naming it.
    let out = common::ttl()
        .args(["eval", "--gt"])
        .arg(&gt)
        .arg("--det")
        .arg(&det)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("000002.txt") && err.contains("--missing-as-empty"),
        "{err}"
    );
    // With --missing-as-empty it runs; the JSON has the documented shape.
    let json = t.path().join("r.json");
    let out = common::ttl()
        .args(["eval", "--missing-as-empty", "--gt"])
        .arg(&gt)
        .arg("--det")
        .arg(&det)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("Car AP@0.70, 0.70, 0.70:") && text.contains("bev  AP:"),
        "{text}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for setting in ["iou_0.7", "iou_0.5", "iou_0.5_all"] {
        for metric in ["2d", "bev", "3d", "aos"] {
            for recall in ["r11", "r40"] {
                assert_eq!(
                    v["Car"][setting][metric][recall].as_array().unwrap().len(),
                    3,
                    "{setting} {metric} {recall}"
                );
            }
        }
    }
    // Two perfect cars: R11 2/11 → 9.09 (one threshold per sample point: 0 and 0.025).
    assert!((v["Car"]["iou_0.7"]["3d"]["r40"][0].as_f64().unwrap() - 2.5).abs() < 1e-9);
    // Several sets: one row each.
    let out = common::ttl()
        .args(["eval", "--missing-as-empty", "--gt"])
        .arg(&gt)
        .arg("--det")
        .arg(&det)
        .arg("--det")
        .arg(&gt)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("AP 2D@0.70") && text.contains("AP BEV@0.50") && text.lines().count() >= 8,
        "{text}"
    );
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn motion_table_and_stratified_ap_on_real_tracks() {
    use time_to_label::eval::motion::{
        self, MotionReport, MotionState, ReportObservation, ReportTrack,
    };
    use time_to_label::kitti::ObjectClass;
    let k = common::kitti();
    let gt_dir = k.join("tracking/training/label_02");
    let seqs = vec!["0000".to_string(), "0001".to_string(), "0005".to_string()];
    let truth = time_to_label::eval::tracking_truth(&gt_dir, &seqs).unwrap();
    assert_eq!(truth.len(), 3);
    // A report that is the ground truth itself: every decided box is right.
    let mut reports = Vec::new();
    let mut counts = [0usize; 3];
    for (seq, t) in &truth {
        let states = motion::gt_states(&t.labels, &t.poses, &ObjectClass::Car);
        for s in states.values() {
            counts[*s as usize] += 1;
        }
        let mut tracks: std::collections::BTreeMap<u32, ReportTrack> = Default::default();
        for l in t.labels.iter().filter(|l| l.class == ObjectClass::Car) {
            let id = l.track_id.unwrap();
            let tr = tracks.entry(id.0).or_insert(ReportTrack {
                id: id.0,
                state: states[&id],
                observations: vec![],
            });
            tr.observations.push(ReportObservation {
                frame: l.frame.unwrap(),
                refined: l.box3d,
            });
        }
        reports.push(MotionReport {
            sequence: seq.clone(),
            tracks: tracks.into_values().collect(),
        });
    }
    println!(
        "ground-truth Car tracks in 0000, 0001, 0005: {} static, {} moving, {} ambiguous",
        counts[0], counts[1], counts[2]
    );
    assert!(counts[0] >= 20 && counts[1] >= 10, "{counts:?}");
    let table = time_to_label::eval::motion_table(&reports, &truth, "Car").unwrap();
    assert_eq!(table.static_.precision, 100.0);
    assert_eq!(table.moving.precision, 100.0);
    assert!(
        table.static_.boxes > 500 && table.moving.boxes > 300,
        "{table:?}"
    );
    assert_eq!(table.static_.unmatched + table.moving.unmatched, 0);
    // Calling everything static: static precision is the share of static boxes.
    let all_static: Vec<MotionReport> = reports
        .iter()
        .map(|r| MotionReport {
            sequence: r.sequence.clone(),
            tracks: r
                .tracks
                .iter()
                .map(|t| ReportTrack {
                    state: MotionState::Static,
                    ..t.clone()
                })
                .collect(),
        })
        .collect();
    let t2 = time_to_label::eval::motion_table(&all_static, &truth, "Car").unwrap();
    let expect =
        100.0 * table.static_.boxes as f64 / (table.static_.boxes + table.moving.boxes) as f64;
    assert!((t2.static_.precision - expect).abs() < 1e-9, "{t2:?}");
    assert_eq!(t2.moving.boxes, 0);

    // Through the CLI: the report folder, the table and the JSON "motion" key.
    let tmp = tempfile::tempdir().unwrap();
    let rep = tmp.path().join("report");
    std::fs::create_dir_all(&rep).unwrap();
    for r in &reports {
        std::fs::write(
            rep.join(format!("{}.json", r.sequence)),
            serde_json::to_string(r).unwrap(),
        )
        .unwrap();
    }
    let json = tmp.path().join("m.json");
    let out = common::ttl()
        .args(["eval", "--gt"])
        .arg(&gt_dir)
        .arg("--det")
        .arg(k.join("detections/pvrcnn/training"))
        .args(["--seq", "0000,0001", "--motion"])
        .arg(tmp.path())
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    // The report holds 0005, which is not among --seq: a clear error.
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("sequence 0005"), "{err}");
    std::fs::remove_file(rep.join("0005.json")).unwrap();
    let out = common::ttl()
        .args(["eval", "--gt"])
        .arg(&gt_dir)
        .arg("--det")
        .arg(k.join("detections/pvrcnn/training"))
        .args(["--seq", "0000,0001", "--motion"])
        .arg(tmp.path())
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("motion state") && text.contains("100.00 %"),
        "{text}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["motion"]["static"]["precision"], 100.0);

    // Stratified AP of the lidar detections: static and moving differ from the whole.
    let opts = LoadOptions {
        sequences: vec!["0000".into(), "0001".into()],
        missing_as_empty: false,
    };
    let det = k.join("detections/pvrcnn/training");
    let all = evaluate_dirs(&gt_dir, &det, "Car", &opts).unwrap();
    let st = time_to_label::eval::evaluate_dirs_stratified(
        &gt_dir,
        &det,
        "Car",
        &opts,
        MotionState::Static,
        &truth,
    )
    .unwrap();
    let mv = time_to_label::eval::evaluate_dirs_stratified(
        &gt_dir,
        &det,
        "Car",
        &opts,
        MotionState::Moving,
        &truth,
    )
    .unwrap();
    let m = |r: &time_to_label::eval::ClassResult| r.settings[1].1.bev.r40[1];
    println!(
        "pvrcnn 0000+0001 AP BEV@0.5 R40 Moderate: all {:.2}, static only {:.2}, moving only {:.2}",
        m(&all),
        m(&st),
        m(&mv)
    );
    assert!(m(&st) > 0.0 && m(&mv) > 0.0);
    assert!((m(&st) - m(&all)).abs() > 1e-6 && (m(&mv) - m(&all)).abs() > 1e-6);
}
