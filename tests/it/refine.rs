//! `ttl refine` on real KITTI tracks and on a demo sequence.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;

use std::path::Path;
use time_to_label::eval::{self, input::LoadOptions};
use time_to_label::kitti::Dataset;
use time_to_label::pipeline::batch::{
    PosesChoice, refine_dataset, select_sequences, with_detections,
};
use time_to_label::pipeline::{MotionRule, RefineConfig};
use time_to_label::scene::{NoiseModel, noise::perturb_path};

fn bev_mod(gt: &Path, det: &Path) -> f64 {
    eval::evaluate_dirs(gt, det, "Car", &LoadOptions::default())
        .unwrap()
        .settings[1]
        .1
        .bev
        .r40[1]
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn temporal_refinement_on_real_tracks_default_noise() {
    let k = common::kitti();
    let root = k.join("tracking");
    let gt = root.join("training/label_02");
    let t = tempfile::tempdir().unwrap();
    perturb_path(
        &gt,
        &t.path().join("det"),
        1,
        &NoiseModel::default(),
        Default::default(),
    )
    .unwrap();
    let ds = Dataset::open(&root).unwrap();
    let seqs = with_detections(select_sequences(&ds, "all").unwrap(), &t.path().join("det"))
        .unwrap()
        .0;
    let truth = eval::tracking_truth(&gt, &[]).unwrap();
    let noisy = bev_mod(&gt, &t.path().join("det"));
    let out = t.path().join("out");
    refine_dataset(
        &ds,
        &seqs,
        &t.path().join("det"),
        &PosesChoice::Auto,
        &RefineConfig::default(),
        &out,
        false,
        None,
    )
    .unwrap();
    let refined = bev_mod(&gt, &out.join("label_02"));
    let table =
        eval::motion_table(&eval::motion::read_reports(&out).unwrap(), &truth, "Car").unwrap();
    println!(
        "default noise: AP BEV@0.5 Moderate R40 {noisy:.2} → {refined:.2}; {}",
        table.format().replace('\n', " | ")
    );
    // Measured: 28.20 → 35.15, static 96.65 % of 10791, moving 96.39 % of 7780 (the
    // defaults link fragments, fill moving gaps and call tracks leaning static static:
    // more boxes get a state, a little less surely; before, 33.20, 97.15 % of 7535 and
    // 95.40 % of 6146).
    assert!(refined - noisy >= 6.5, "{noisy} → {refined}");
    assert!(
        table.static_.boxes >= 10400 && table.moving.boxes >= 7500,
        "{table:?}"
    );
    assert!(
        table.static_.precision >= 96.3 && table.moving.precision >= 96.0,
        "{table:?}"
    );
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn temporal_refinement_on_real_tracks() {
    let k = common::kitti();
    let root = k.join("tracking");
    let gt = root.join("training/label_02");
    let t = tempfile::tempdir().unwrap();
    // Monocular-like noise as measured in the tracks issue: depth σ 4 %, per frame.
    let noise = NoiseModel::preset(time_to_label::scene::noise::NoisePreset::PerFrame);
    perturb_path(&gt, &t.path().join("det"), 1, &noise, Default::default()).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let seqs = with_detections(select_sequences(&ds, "all").unwrap(), &t.path().join("det"))
        .unwrap()
        .0;
    assert_eq!(seqs.len(), 21);
    let truth = eval::tracking_truth(&gt, &[]).unwrap();
    let noisy = bev_mod(&gt, &t.path().join("det"));
    let mut static_precision = Vec::new();
    for rule in [MotionRule::Robust, MotionRule::Paper] {
        let cfg = RefineConfig {
            motion_rule: rule,
            ..RefineConfig::default()
        };
        let out = t.path().join(format!("{rule:?}"));
        refine_dataset(
            &ds,
            &seqs,
            &t.path().join("det"),
            &PosesChoice::Auto,
            &cfg,
            &out,
            false,
            None,
        )
        .unwrap();
        let refined = bev_mod(&gt, &out.join("label_02"));
        let reports = eval::motion::read_reports(&out).unwrap();
        let table = eval::motion_table(&reports, &truth, "Car").unwrap();
        println!(
            "{rule:?}: AP BEV@0.5 Moderate R40 {noisy:.2} → {refined:.2}; {}",
            table.format().replace('\n', " | ")
        );
        if rule == MotionRule::Robust {
            // Measured: 43.54 → 68.03, static 96.57 % of 12944, moving 98.42 % of 9254.
            assert!(refined - noisy >= 24.0, "{noisy} → {refined}");
            assert!(
                table.static_.boxes >= 12500 && table.moving.boxes >= 8900,
                "{table:?}"
            );
            assert!(
                table.static_.precision >= 96.2 && table.moving.precision >= 98.0,
                "{table:?}"
            );
        }
        static_precision.push(table.static_.precision);
    }
    // The paper's zero-crossing rule calls noisy moving cars static.
    assert!(
        static_precision[1] < static_precision[0] - 5.0,
        "{static_precision:?}"
    );
}

/// On demo sequences the temporal term alone helps on some seeds and hurts on others
/// (dense parked rows defeat the association; see the README), so this checks what holds
/// on every seed: the report's shape and the static precision.
#[test]
fn refine_reports_on_a_demo_sequence() {
    let t = tempfile::tempdir().unwrap();
    common::write_demo_at(t.path(), 2, 100);
    let ds = Dataset::open(t.path()).unwrap();
    let gt = t.path().join("training/label_02");
    let det = t.path().join("training/detections");
    let seqs = vec!["0000".to_string()];
    let truth = eval::tracking_truth(&gt, &[]).unwrap();
    for mode in [
        time_to_label::pipeline::Mode::None,
        time_to_label::pipeline::Mode::Temporal,
    ] {
        let rc = RefineConfig {
            mode,
            ..RefineConfig::default()
        };
        let out = t.path().join(format!("{mode:?}"));
        refine_dataset(&ds, &seqs, &det, &PosesChoice::Oxts, &rc, &out, false, None).unwrap();
        let table =
            eval::motion_table(&eval::motion::read_reports(&out).unwrap(), &truth, "Car").unwrap();
        println!(
            "demo seed 2, {mode:?}: AP BEV@0.5 Moderate R40 {:.2}; {}",
            bev_mod(&gt, &out.join("label_02")),
            table.format().replace('\n', " | ")
        );
        assert!(
            table.static_.boxes > 200 && table.static_.precision >= 97.0,
            "{table:?}"
        );
        // The report has the documented shape and names the rule that ran.
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("report/0000.json")).unwrap())
                .unwrap();
        assert_eq!(v["schema"], "time-to-label/refine-report");
        assert_eq!(v["config"]["motion_rule"], "robust");
        // The demo's detector adds σ 0.35 to each code component; the tracker's estimate
        // from the tracks by position alone is near it.
        assert_eq!(v["config"]["tracker"]["code_sigma"], "auto");
        let sigma = v["code_sigma"].as_f64().unwrap();
        assert!((0.3..0.5).contains(&sigma), "{sigma}");
        let tr = &v["tracks"][0];
        assert!(
            tr["id"].is_u64()
                && tr["state"].is_string()
                && tr["evidence"]["zero_crossing_rate"].is_f64()
        );
        let o = &tr["observations"][0];
        assert!(
            o["frame"].is_u64()
                && o["refined"]["location"].is_array()
                && o["propagated"].is_boolean()
        );
        assert!(o["loss_before"]["temporal"].is_f64() && o["loss_after"]["temporal"].is_f64());
        if matches!(mode, time_to_label::pipeline::Mode::Temporal) {
            lidar_fields_agree(&v, rc.chamfer_min_points);
        }
    }
}

/// Every observation of a report made with lidar and masks says how many points it had and
/// which path chose them: a detected one by the mask (or the frustum where no instance
/// covers its box), with the Chamfer loss before and after, or, under `min_points`, flagged
/// `lidar_fallback` without one; a propagated one has none.
fn lidar_fields_agree(report: &serde_json::Value, min_points: usize) {
    let mut paths = std::collections::BTreeMap::new();
    for o in report["tracks"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|t| t["observations"].as_array().unwrap())
    {
        let n = o["points"].as_u64().unwrap() as usize;
        let fallback = o["lidar_fallback"].as_bool().unwrap();
        let chamfer = [&o["loss_before"]["chamfer"], &o["loss_after"]["chamfer"]];
        if o["propagated"].as_bool().unwrap() {
            assert!(o["point_path"].is_null() && n == 0 && !fallback, "{o}");
            continue;
        }
        let path = o["point_path"].as_str().unwrap();
        assert!(["mask", "frustum"].contains(&path), "{o}");
        *paths.entry((path, fallback)).or_insert(0) += 1;
        assert_eq!(fallback, n < min_points, "{o}");
        assert!(chamfer.iter().all(|c| c.is_f64() != fallback), "{o}");
    }
    println!("demo seed 2, temporal: observations by point path and fallback {paths:?}");
    // The demo writes masks: most detections take their points from them, most with enough.
    let by = |k| paths.get(&k).copied().unwrap_or(0);
    assert!(by(("mask", false)) > by(("frustum", false)) + by(("frustum", true)));
    assert!(by(("mask", false)) > by(("mask", true)), "{paths:?}");
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn chamfer_on_single_object_frames() {
    let k = common::kitti();
    let root = k.join("object");
    let t = tempfile::tempdir().unwrap();
    let det = t.path().join("det");
    std::fs::create_dir_all(&det).unwrap();
    // The ground truth as detections, every Car moved 0.6 m right and 0.8 m further away.
    let mut shifted = Vec::new();
    for f in ["000000", "000001", "000002"] {
        let mut labels = time_to_label::kitti::labels::read_label_2(
            &root.join(format!("training/label_2/{f}.txt")),
        )
        .unwrap();
        for l in &mut labels {
            l.score = Some(0.9);
            if l.class == time_to_label::kitti::ObjectClass::Car {
                l.box3d.location.x += 0.6;
                l.box3d.location.z += 0.8;
                shifted.push((f, l.box3d));
            }
        }
        time_to_label::kitti::labels::write_label_2(&det.join(format!("{f}.txt")), &labels)
            .unwrap();
    }
    let ds = Dataset::open(&root).unwrap();
    let cfg = RefineConfig {
        mode: time_to_label::pipeline::Mode::Chamfer,
        chamfer_variant: time_to_label::pipeline::chamfer::ChamferVariant::Visible,
        ..RefineConfig::default()
    };
    let out = t.path().join("out");
    let s = time_to_label::pipeline::batch::refine_object_layout(&ds, &det, &cfg, &out).unwrap();
    assert_eq!((s.frames, s.refined), (3, 1), "{s:?}");
    // The near car (34 m, 67 points) comes back towards the truth.
    let gt = time_to_label::kitti::labels::read_label_2(&root.join("training/label_2/000002.txt"))
        .unwrap();
    let refined =
        time_to_label::kitti::labels::read_label_2(&out.join("label_2/000002.txt")).unwrap();
    let car = |v: &[time_to_label::kitti::Label]| {
        v.iter()
            .find(|l| l.class == time_to_label::kitti::ObjectClass::Car)
            .unwrap()
            .box3d
    };
    let (g, r) = (car(&gt), car(&refined));
    let before = ((0.6f64).powi(2) + (0.8f64).powi(2)).sqrt();
    let after =
        ((g.location.x - r.location.x).powi(2) + (g.location.z - r.location.z).powi(2)).sqrt();
    println!("object 000002: ground-plane error {before:.2} m → {after:.2} m");
    assert!(after < 0.6 * before, "{after}");
    // Fields that were not edited are written back as read.
    let text = std::fs::read_to_string(out.join("label_2/000001.txt")).unwrap();
    assert!(
        text.contains("DontCare -1 -1 -10 503.89 169.71 590.61 190.13"),
        "{text}"
    );
}

/// `--poses auto` on a sequence with scans but no oxts and no poses file falls back to lidar
/// odometry (recorded in the report), and detections past the last scan are reported and
/// left out instead of failing the run.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn auto_poses_fall_back_to_lidar_and_partial_detections_are_left_out() {
    let k = common::kitti();
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("o");
    let o = common::ttl()
        .arg("refine")
        .arg(k.join("tracking/testing"))
        .args(["--seq", "0000", "--detections"])
        .arg(k.join("detections/pointrcnn_ab3dmot/testing/Car"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("have no ego pose and are left out"),
        "{stdout}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/0000.json")).unwrap())
            .unwrap();
    assert!(
        r["poses"].as_str().unwrap().starts_with("lidar odometry"),
        "{}",
        r["poses"]
    );
    let frames = r["left_out"]["frames"].as_array().unwrap();
    assert_eq!(
        frames.first().and_then(|f| f.as_u64()),
        Some(21),
        "the scans end at frame 20"
    );
    assert!(r["left_out"]["detections"].as_u64().unwrap() > 0);
    assert!(r["detections"].as_u64().unwrap() > 0, "the rest is refined");
}

/// In `--mode chamfer` every Car detection with enough lidar points is refined, tracked or
/// not: one in no confirmed track used to pass through unchanged.
#[test]
fn chamfer_mode_refines_untracked_detections_too() {
    use time_to_label::kitti::ObjectClass;
    use time_to_label::pipeline::batch::{LidarPoints, load_sequence};
    use time_to_label::pipeline::refine::refine_sequence;
    let t = tempfile::tempdir().unwrap();
    common::write_demo_at(t.path(), 61, 40);
    let ds = Dataset::open(t.path()).unwrap();
    let cfg = RefineConfig {
        mode: time_to_label::pipeline::Mode::Chamfer,
        ..RefineConfig::default()
    };
    let mut input = load_sequence(
        &ds,
        "0000",
        &t.path().join("training/detections"),
        &PosesChoice::Oxts,
        LidarPoints::for_config(&cfg),
    )
    .unwrap();
    input.shape_space = Some(std::sync::Arc::new(
        time_to_label::shape::ShapeSpace::builtin().unwrap(),
    ));
    let out = refine_sequence(&input, &cfg).unwrap();
    let (mut with_points, mut changed, mut without) = (0, 0, 0);
    for l in out
        .labels
        .iter()
        .filter(|l| l.track_id.is_none() && l.class == ObjectClass::Car)
    {
        let i = input
            .detections
            .iter()
            .position(|d| d.frame == l.frame && d.bbox == l.bbox)
            .unwrap();
        let enough = input.lidar[i]
            .as_ref()
            .is_some_and(|(p, _)| p.len() >= cfg.chamfer_min_points);
        if enough {
            with_points += 1;
            changed += usize::from(l.box3d != input.detections[i].box3d);
        } else {
            without += 1;
            assert_eq!(l.box3d, input.detections[i].box3d, "no points, no change");
        }
    }
    println!("untracked Cars: {with_points} with points, {without} without");
    assert!(with_points >= 3, "{with_points} untracked Cars with points");
    assert_eq!(changed, with_points, "every one with points is refined");
}

/// A frame with a mask file still gets a ground plane: a detection no instance covers takes
/// the frustum path, with the road removed, exactly as without masks.
#[test]
fn a_detection_without_an_instance_falls_back_to_the_frustum_with_the_road_removed() {
    use time_to_label::kitti::FrameIdx;
    use time_to_label::pipeline::batch::select_points;
    use time_to_label::pipeline::points::PointPath;
    let t = tempfile::tempdir().unwrap();
    common::write_demo_at(t.path(), 62, 3);
    // Frame 0's mask holds no instance at all.
    let mask = t.path().join("training/masks/0000/000000.png");
    let m = image::ImageReader::open(&mask).unwrap().decode().unwrap();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(m.width(), m.height())
        .save(&mask)
        .unwrap();
    let ds = Dataset::open(t.path()).unwrap();
    let seq = ds.sequence("0000").unwrap();
    let calib = seq.calib(FrameIdx(0)).unwrap();
    let (_, dets) = time_to_label::kitti::detections::read_detections(
        &t.path().join("training/detections/0000.txt"),
    )
    .unwrap();
    let time_to_label::kitti::detections::Detections::Boxes3d(dets) = dets else {
        panic!("3D detections")
    };
    let dets: Vec<_> = dets
        .into_iter()
        .filter(|d| d.frame == Some(FrameIdx(0)))
        .collect();
    assert!(dets.len() >= 3, "{} detections on frame 0", dets.len());
    let with_mask = select_points(seq, &dets, Some(&calib), true).unwrap();
    let frustum = select_points(seq, &dets, Some(&calib), false).unwrap();
    assert_eq!(with_mask, frustum);
    let sel: Vec<_> = with_mask.iter().flatten().collect();
    assert!(sel.iter().all(|s| s.1 == PointPath::Frustum));
    assert!(sel.iter().any(|s| !s.0.is_empty()));
    // None of the chosen points is road: the demo's ground is 1.73 m below the sensor.
    for s in &sel {
        assert!(s.0.iter().all(|p| p[2] > -1.73 + 0.1), "road points taken");
    }
}

/// A raw drive end to end with its tracklets as the ground truth: `ttl perturb --gt DRIVE`,
/// `ttl refine DRIVE` with the default `--seq all` (a raw drive is a sequence like any
/// other), `ttl eval --gt DRIVE`, `ttl info DRIVE`.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn a_raw_drive_is_perturbed_refined_and_evaluated_against_its_tracklets() {
    let drive = common::kitti().join("raw/2011_09_26/2011_09_26_drive_0001_sync");
    let t = tempfile::tempdir().unwrap();
    let ttl = |args: &[&std::ffi::OsStr]| common::ttl_ok(args);
    let (det, out) = (t.path().join("det"), t.path().join("out"));
    let info = ttl(&["info".as_ref(), drive.as_os_str()]);
    assert!(info.contains("objects: Car 338"), "{info}");
    ttl(&[
        "perturb".as_ref(),
        "--gt".as_ref(),
        drive.as_os_str(),
        "--out".as_ref(),
        det.as_os_str(),
    ]);
    let refined = ttl(&[
        "refine".as_ref(),
        drive.as_os_str(),
        "--detections".as_ref(),
        det.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert!(refined.contains("1 sequences refined"), "{refined}");
    let run = |name: &str, extra: &[&str]| {
        let dir = t.path().join(name);
        let mut a = vec![
            "refine".as_ref(),
            drive.as_os_str(),
            "--detections".as_ref(),
            det.as_os_str(),
            "--out".as_ref(),
            dir.as_os_str(),
        ];
        a.extend(extra.iter().map(std::ffi::OsStr::new));
        ttl(&a);
        dir
    };
    let none = run("none", &["--mode", "none"]);
    let chamfer = run("chamfer", &["--mode", "chamfer"]);
    let paper_chamfer = run("paper-chamfer", &["--preset", "paper", "--mode", "chamfer"]);
    let paper_temporal = run(
        "paper-temporal",
        &["--preset", "paper", "--mode", "temporal"],
    );
    let labels = out.join("label_02/2011_09_26_drive_0001_sync.txt");
    assert!(std::fs::metadata(&labels).unwrap().len() > 0);
    let ev = ttl(&[
        "eval".as_ref(),
        "--gt".as_ref(),
        drive.as_os_str(),
        "--det".as_ref(),
        out.as_os_str(),
        "--tracks".as_ref(),
    ]);
    assert!(
        ev.contains("Car AP_R40@0.50") && ev.contains("12 ground-truth tracks"),
        "{ev}"
    );
    // docs/benchmarks.md's raw-drive tables: AP R40 at IoU 0.5, Easy / Moderate / Hard, BEV
    // and 3D; then static boxes (all at 100 %), Cars ≥ 80 % / ≥ 50 % covered by one track,
    // identity switches. Measured.
    type Row<'a> = (
        &'a str,
        &'a Path,
        [f64; 3],
        [f64; 3],
        Option<(usize, usize, usize, usize)>,
    );
    let table: [Row; 5] = [
        (
            "none",
            &none,
            [19.90, 13.40, 13.52],
            [16.44, 10.51, 10.78],
            Some((114, 1, 4, 2)),
        ),
        (
            "chamfer",
            &chamfer,
            [62.27, 47.13, 42.11],
            [61.57, 40.91, 36.35],
            Some((173, 2, 7, 4)),
        ),
        (
            "temporal",
            &out,
            [97.50, 87.24, 80.06],
            [83.06, 66.10, 61.88],
            Some((285, 10, 10, 1)),
        ),
        (
            "paper chamfer",
            &paper_chamfer,
            [37.67, 23.39, 17.27],
            [35.49, 21.59, 15.30],
            None,
        ),
        (
            "paper temporal",
            &paper_temporal,
            [30.75, 25.85, 21.15],
            [26.85, 23.25, 18.49],
            None,
        ),
    ];
    let truth = eval::tracking_truth(&drive, &[]).unwrap();
    for (name, dir, bev, box3d, motion) in table {
        let r = eval::evaluate_dirs(
            &drive,
            &dir.join("label_02"),
            "Car",
            &LoadOptions::default(),
        )
        .unwrap();
        let s = &r.settings[1].1;
        let (got_bev, got_3d) = (s.bev.r40, s.box3d.r40);
        println!("raw drive 0001, {name}: AP BEV {got_bev:.2?}, AP 3D {got_3d:.2?}");
        for k in 0..3 {
            if name == "none" || name.starts_with("paper") {
                // The input as the noise model made it, and the paper's settings reproduced:
                // to rounding, and within a point either way.
                let tol = if name == "none" { 0.01 } else { 1.0 };
                assert!(
                    (got_bev[k] - bev[k]).abs() <= tol,
                    "{name}: AP BEV {got_bev:?}"
                );
                assert!(
                    (got_3d[k] - box3d[k]).abs() <= tol,
                    "{name}: AP 3D {got_3d:?}"
                );
            } else {
                // The tool's own modes: at most half a point under.
                assert!(got_bev[k] >= bev[k] - 0.5, "{name}: AP BEV {got_bev:?}");
                assert!(got_3d[k] >= box3d[k] - 0.5, "{name}: AP 3D {got_3d:?}");
            }
        }
        let motion_table =
            eval::motion_table(&eval::motion::read_reports(dir).unwrap(), &truth, "Car").unwrap();
        let tracks = eval::tracking_stats(
            &drive,
            &dir.join("label_02"),
            "Car",
            &LoadOptions::default(),
        )
        .unwrap();
        println!(
            "raw drive 0001, {name}: {}; {}",
            motion_table.format().replace('\n', " | "),
            tracks.format().trim()
        );
        if name == "paper temporal" {
            // 244 static boxes at 100 %, 13 undecided.
            assert!(
                motion_table.static_.boxes * 100 >= 244 * 97
                    && motion_table.static_.precision >= 99.5
                    && motion_table.undecided <= 13 + 3,
                "{name}: {motion_table:?}"
            );
        }
        if let Some((static_boxes, mostly, half, switches)) = motion {
            assert!(
                motion_table.static_.boxes * 100 >= static_boxes * 97
                    && motion_table.static_.precision >= 99.5
                    && motion_table.moving.boxes == 0,
                "{name}: {motion_table:?}"
            );
            assert!(
                tracks.mostly_tracked >= mostly
                    && tracks.half_tracked + 1 >= half
                    && tracks.id_switches <= switches + 1,
                "{name}: {} mostly, {} half tracked, {} switches",
                tracks.mostly_tracked,
                tracks.half_tracked,
                tracks.id_switches
            );
        }
    }
}

/// Label quality on a demo no other test uses (seed 41, 80 frames, masks): the default
/// refinement orders temporal > chamfer > none in AP BEV@0.5 Moderate R40 with margins, its
/// motion precision is high, and the tracker covers most cars with one track. Each bound
/// sits just under the figure measured when it was set (printed by `--nocapture`).
#[test]
fn demo_label_quality_with_the_defaults() {
    let t = tempfile::tempdir().unwrap();
    common::write_demo_at(t.path(), 41, 80);
    let ds = Dataset::open(t.path()).unwrap();
    let gt = t.path().join("training/label_02");
    let det = t.path().join("training/detections");
    let seqs = vec!["0000".to_string()];
    let mut ap = Vec::new();
    for mode in [
        time_to_label::pipeline::Mode::None,
        time_to_label::pipeline::Mode::Chamfer,
        time_to_label::pipeline::Mode::Temporal,
    ] {
        let rc = RefineConfig {
            mode,
            ..RefineConfig::default()
        };
        let out = t.path().join(format!("{mode:?}"));
        refine_dataset(&ds, &seqs, &det, &PosesChoice::Oxts, &rc, &out, false, None).unwrap();
        ap.push(bev_mod(&gt, &out.join("label_02")));
    }
    let out = t.path().join("Temporal");
    let truth = eval::tracking_truth(&gt, &[]).unwrap();
    let table =
        eval::motion_table(&eval::motion::read_reports(&out).unwrap(), &truth, "Car").unwrap();
    let tracks = eval::tracking_stats(&gt, &out, "Car", &LoadOptions::default()).unwrap();
    println!(
        "demo seed 41, 80 frames: AP BEV none {:.2}, chamfer {:.2}, temporal {:.2}; {}; {}",
        ap[0],
        ap[1],
        ap[2],
        table.format().replace('\n', " | "),
        tracks.format().replace('\n', " ")
    );
    // Measured: none 31.98, chamfer 66.49, temporal 85.16; static 582 boxes at 100 %,
    // moving 191 at 100 %; of 25 cars 12 mostly and 20 half tracked, 52 identity switches
    // (temporal 82.41 with every score as detected and filled boxes at 0.8 of the track's;
    // 80.71 with the unplaced boxes' scores halved alone; 84.68 with the detections in no
    // track kept).
    // Each AP near its figure: the input to rounding, the refinements 0.5 under.
    assert!((ap[0] - 31.98).abs() < 0.05, "none {:.2}", ap[0]);
    assert!(ap[1] >= 66.49 - 0.5, "chamfer {:.2}", ap[1]);
    assert!(ap[2] >= 85.16 - 0.5, "temporal {:.2}", ap[2]);
    assert!(
        ap[1] >= ap[0] + 32.0,
        "chamfer {:.2} vs none {:.2}",
        ap[1],
        ap[0]
    );
    assert!(
        ap[2] >= ap[1] + 14.0,
        "temporal {:.2} vs chamfer {:.2}",
        ap[2],
        ap[1]
    );
    assert!(
        table.static_.boxes >= 540 && table.static_.precision >= 99.5,
        "{table:?}"
    );
    assert!(
        table.moving.boxes >= 165 && table.moving.precision >= 95.0,
        "{table:?}"
    );
    assert_eq!(tracks.gt_tracks, 25);
    assert!(
        tracks.mostly_tracked >= 11 && tracks.half_tracked >= 18,
        "{} mostly, {} half tracked of 25",
        tracks.mostly_tracked,
        tracks.half_tracked
    );
    assert!(
        tracks.id_switches <= 68,
        "{} identity switches",
        tracks.id_switches
    );
    // Measured: 1.68 tracks per car.
    assert!(
        tracks.tracks_per_gt_track() <= 1.72,
        "{:.2} tracks per car",
        tracks.tracks_per_gt_track()
    );
}

/// Detections whose shape codes do not fit the shape space are refused, naming the
/// detection; `--shape-space` names the detector's space, `--ignore-codes` takes none.
#[test]
fn shape_codes_of_another_space_are_refused_or_named() {
    let t = tempfile::tempdir().unwrap();
    common::write_demo_at(t.path(), 63, 12);
    // A detector with 5 components: the last code column dropped from every line.
    let det_dir = t.path().join("det5");
    std::fs::create_dir_all(&det_dir).unwrap();
    let text = std::fs::read_to_string(t.path().join("training/detections/0000.txt")).unwrap();
    let five: String = text
        .lines()
        .map(|l| {
            let mut v: Vec<&str> = l.split_whitespace().collect();
            assert_eq!(v.len(), 18 + 6, "{l}");
            v.pop();
            v.join(" ") + "\n"
        })
        .collect();
    std::fs::write(det_dir.join("0000.txt"), five).unwrap();
    let ttl = |extra: &[&str], out: &str| {
        common::ttl()
            .arg("refine")
            .arg(t.path())
            .arg("--detections")
            .arg(&det_dir)
            .arg("--out")
            .arg(t.path().join(out))
            .args(extra)
            .output()
            .unwrap()
    };
    let o = ttl(&[], "o1");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("has 5 columns after its score, but the shape space has 6 components")
            && err.contains("--shape-space FILE")
            && err.contains("--ignore-codes"),
        "{err}"
    );
    let o = ttl(&["--ignore-codes"], "o2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s5 = t.path().join("space5.json");
    let b = common::ttl()
        .args(["shape-space", "build", "--components", "5", "--out"])
        .arg(&s5)
        .output()
        .unwrap();
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    let o = ttl(&["--shape-space", s5.to_str().unwrap()], "o3");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(t.path().join("o3/report/0000.json")).unwrap(),
    )
    .unwrap();
    assert!(
        report["config"]["shape_space"]
            .as_str()
            .unwrap()
            .ends_with("space5.json")
    );
}

/// A sequence whose scans break off (no oxts, no poses file, frame 8's scan missing):
/// `--poses auto` takes lidar odometry over the frames up to the gap, and the detections
/// past it are reported and left out, not a failure.
#[test]
fn a_gap_in_the_scans_ends_the_lidar_poses_and_leaves_the_rest_out() {
    let t = tempfile::tempdir().unwrap();
    let space = time_to_label::shape::ShapeSpace::builtin().unwrap();
    let demo = time_to_label::scene::DemoConfig {
        seed: 64,
        frames: 14,
        ..Default::default()
    };
    let root = t.path().join("ds");
    time_to_label::scene::write_demo(&root, &demo, &space).unwrap();
    std::fs::remove_file(root.join("training/oxts/0000.txt")).unwrap();
    std::fs::remove_file(root.join("training/velodyne/0000/000008.bin")).unwrap();
    let out = t.path().join("o");
    let o = common::ttl()
        .arg("refine")
        .arg(&root)
        .arg("--detections")
        .arg(root.join("training/detections"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("left out"), "{stdout}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/0000.json")).unwrap())
            .unwrap();
    assert!(r["poses"].as_str().unwrap().starts_with("lidar odometry"));
    assert_eq!(
        r["left_out"]["frames"][0].as_u64(),
        Some(8),
        "{}",
        r["left_out"]
    );
    assert!(r["detections"].as_u64().unwrap() > 0);
}
