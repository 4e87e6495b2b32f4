//! `ttl demo` output as a KITTI tracking dataset, checked by the project's own readers.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;
use time_to_label::ego::PoseSource;
use time_to_label::geometry::{ImageSize, project_box};
use time_to_label::kitti::{Dataset, FrameIdx};
use time_to_label::scene::{DemoConfig, Scene};
use time_to_label::shape::ShapeSpace;

fn demo(dir: &std::path::Path, seed: u64, frames: usize) {
    let out = common::ttl()
        .args(["demo"])
        .arg(dir)
        .args(["--seed", &seed.to_string(), "--frames", &frames.to_string()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn demo_sequence_is_a_clean_kitti_dataset() {
    let t = tempfile::tempdir().unwrap();
    let seed = 1;
    demo(t.path(), seed, 100);
    let ds = Dataset::open(t.path()).unwrap();
    let report = time_to_label::info::inspect(&ds);
    let problems: Vec<_> = report.problems().collect();
    assert!(problems.is_empty(), "{problems:?}");
    let seq = ds.sequence("0000").unwrap();
    let inputs = seq.inputs();
    assert!(
        inputs.oxts
            && inputs.calib
            && inputs.labels
            && inputs.velodyne == 100
            && inputs.images == 100
    );
    assert_eq!(seq.frames().unwrap().len(), 100);

    // Ground-truth 2D boxes are the clipped projections of the 3D boxes.
    let calib = seq.calib(FrameIdx(0)).unwrap();
    let labels = seq.ground_truth_all().unwrap();
    assert!(labels.len() > 500);
    let mut worst: f64 = 0.0;
    for l in labels.iter() {
        let p = project_box(calib.p2(), &l.box3d, ImageSize::KITTI).unwrap();
        for (a, b) in [
            (p.x1, l.bbox.x1),
            (p.y1, l.bbox.y1),
            (p.x2, l.bbox.x2),
            (p.y2, l.bbox.y2),
        ] {
            worst = worst.max((a - b).abs());
        }
    }
    println!("2D boxes vs projected 3D boxes: worst difference {worst:.2e} px");
    // The files hold 6 decimals; the calibration file 7 significant digits of P2.
    assert!(worst < 0.01, "{worst}");
    // Both truncation and occlusion levels come from the render.
    assert!(labels.iter().any(|l| l.truncated > 0.0) && labels.iter().any(|l| l.occluded > 0));
    assert!(labels.iter().any(|l| l.truncated == 0.0 && l.occluded == 0));

    // oxts → poses gives the ego path back within 1 cm.
    let poses = time_to_label::ego::sequence_poses(seq, PoseSource::Oxts, None).unwrap();
    let space = ShapeSpace::builtin().unwrap();
    let cfg = DemoConfig {
        seed,
        frames: 100,
        ..DemoConfig::default()
    };
    let truth = Scene::new(&cfg, &space)
        .unwrap()
        .true_camera_poses()
        .unwrap();
    let worst = poses
        .cam0_from_cami
        .iter()
        .zip(&truth)
        .map(|(a, b)| (a.fixed_view::<3, 1>(0, 3) - b.fixed_view::<3, 1>(0, 3)).norm())
        .fold(0.0, f64::max);
    println!(
        "oxts → poses: worst camera position error {worst:.2e} m over a {:.1} m path",
        poses.path_length()
    );
    assert!(worst < 0.01, "{worst}");

    // The masks hold instance ids of labelled tracks.
    let mask = image::open(t.path().join("training/masks/0000/000050.png"))
        .unwrap()
        .into_luma16();
    let ids: std::collections::BTreeSet<u16> = mask.pixels().map(|p| p.0[0]).collect();
    let tracks: std::collections::BTreeSet<u16> = labels
        .iter()
        .filter(|l| l.frame == Some(FrameIdx(50)))
        .map(|l| l.track_id.unwrap().0 as u16 + 1)
        .collect();
    assert!(
        tracks.iter().all(|t| ids.contains(t)),
        "{tracks:?} vs {ids:?}"
    );

    // The default noise model's detections: initial AP BEV@0.5 Moderate in the paper's range.
    let r = time_to_label::eval::evaluate_dirs(
        &t.path().join("training/label_02"),
        &t.path().join("training/detections"),
        "Car",
        &Default::default(),
    )
    .unwrap();
    let bev = r.settings[1].1.bev;
    println!(
        "demo seed {seed}: initial AP BEV@0.5 Moderate R40 {:.2}, R11 {:.2}",
        bev.r40[1], bev.r11[1]
    );
    assert!((15.0..=35.0).contains(&bev.r40[1]), "{bev:?}");
    // Detections carry the shape code after the score.
    let (_, d) = time_to_label::kitti::detections::read_detections(
        &t.path().join("training/detections/0000.txt"),
    )
    .unwrap();
    let time_to_label::kitti::detections::Detections::Boxes3d(d) = d else {
        panic!()
    };
    assert!(d.iter().all(|x| x.extra.len() == space.k()));
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn perturb_turns_real_kitti_ground_truth_into_detections() {
    let k = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/kitti/tracking/training/label_02");
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("0000.txt");
    let status = common::ttl()
        .args(["perturb", "--gt"])
        .arg(k.join("0000.txt"))
        .arg("--out")
        .arg(&out)
        .args(["--seed", "1"])
        .status()
        .unwrap();
    assert!(status.success());
    let r = time_to_label::eval::evaluate_dirs(
        &k,
        t.path(),
        "Car",
        &time_to_label::eval::input::LoadOptions {
            sequences: vec!["0000".into()],
            missing_as_empty: false,
        },
    )
    .unwrap();
    let bev = r.settings[1].1.bev.r40[1];
    println!("perturbed KITTI 0000: AP BEV@0.5 Moderate R40 {bev:.2}");
    assert!(bev > 5.0 && bev < 60.0, "{bev}");
    // Same seed, same output.
    let again = t.path().join("again.txt");
    common::ttl()
        .args(["perturb", "--gt"])
        .arg(k.join("0000.txt"))
        .arg("--out")
        .arg(&again)
        .args(["--seed", "1"])
        .status()
        .unwrap();
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&again).unwrap());
}

/// `--poses lidar` against the demo's oxts: scan-to-scan point-to-plane ICP over a
/// 120-frame sequence (the ego car drives, slows, stops and drives on), drift per 100 m
/// KITTI-odometry style, through `ttl poses --against`.
#[test]
fn lidar_odometry_follows_the_oxts_path() {
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path(), 4, 120);
    let ds = Dataset::open(dir.path()).unwrap();
    let seq = &ds.sequences[0];
    let oxts = time_to_label::ego::sequence_poses(seq, PoseSource::Oxts, None).unwrap();
    let t0 = std::time::Instant::now();
    let lidar = time_to_label::ego::sequence_poses(seq, PoseSource::Lidar, None).unwrap();
    let took = t0.elapsed().as_secs_f64();
    let d = time_to_label::ego::icp::drift(&lidar, &oxts, 100.0).unwrap();
    println!(
        "demo seed 4, 120 frames: lidar odometry in {took:.1} s; against oxts ({:.1} m path, {} segments of {:.0} m): {:.2} % translation, {:.3}°/100 m, last frame {:.2} m off",
        d.path_m,
        d.segments,
        d.segment_m,
        d.translation_pct,
        d.rotation_deg_per_100m,
        d.final_error_m
    );
    // docs/benchmarks.md: a 51.2 m path, 5.62 % translation, 0.540°/100 m.
    assert!((d.path_m - 51.2).abs() < 0.5, "{d:?}");
    assert!(
        d.translation_pct < 5.62 + 0.5 && d.rotation_deg_per_100m < 0.54 + 0.25,
        "{d:?}"
    );
    // The same through the command line.
    let json = dir.path().join("poses.json");
    let out = common::ttl()
        .args(["poses", dir.path().to_str().unwrap(), "--seq", "0000"])
        .args(["--source", "lidar", "--against", "oxts", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("per 100 m") && json.is_file(), "{text}");
}
