//! Tests of the data layer on the real KITTI files in `../shared/data/kitti`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;

use nalgebra::Point3;
use std::collections::BTreeMap;
use time_to_label::ego::{EgoPoses, PoseSource};
use time_to_label::geometry::{ImageSize, project_box_unclipped};
use time_to_label::kitti::labels::{LabelFormat, read_label_02, read_label_2};
use time_to_label::kitti::{Dataset, FrameIdx, ObjectClass};

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn projected_3d_boxes_match_labelled_2d_boxes() {
    let k = common::kitti();
    let ds = Dataset::open(&k.join("tracking")).unwrap();
    let mut ious = Vec::new();
    for name in (0..21).map(|i| format!("training/{i:04}")) {
        let seq = ds.sequence(&name).unwrap();
        let calib = seq.calib(FrameIdx(0)).unwrap();
        // Sequences 0014–0017 have 1224×370 images; the others 1242×375.
        let size = match seq.name.as_str() {
            "0014" | "0015" | "0016" | "0017" => ImageSize {
                width: 1224,
                height: 370,
            },
            _ => ImageSize::KITTI,
        };
        for l in seq.ground_truth_all().unwrap().iter() {
            if l.class != ObjectClass::Car || l.occluded != 0 || l.truncated != 0.0 {
                continue;
            }
            let Some(r) = project_box_unclipped(calib.p2(), &l.box3d) else {
                continue;
            };
            let inside = r.x1 >= 0.0
                && r.y1 >= 0.0
                && r.x2 <= size.width as f64
                && r.y2 <= size.height as f64;
            if inside {
                ious.push(r.iou(&l.bbox));
            }
        }
    }
    let median = common::quantile(&ious, 0.5);
    let p5 = common::quantile(&ious, 0.05);
    println!(
        "projected-box IoU over {} cars: median {median:.4}, 5th percentile {p5:.4}",
        ious.len()
    );
    assert!(ious.len() > 1000, "only {} cars", ious.len());
    assert!(median >= 0.85, "median {median}");
}

/// World positions (frame 0's camera) per ground-truth Car track.
fn car_tracks_world(ds: &Dataset, seq: &str, poses: &EgoPoses) -> BTreeMap<u32, Vec<Point3<f64>>> {
    let s = ds.sequence(seq).unwrap();
    let mut tracks: BTreeMap<u32, Vec<Point3<f64>>> = BTreeMap::new();
    for l in s.ground_truth_all().unwrap().iter() {
        let (Some(t), Some(f)) = (l.track_id, l.frame) else {
            continue;
        };
        if l.class != ObjectClass::Car {
            continue;
        }
        // the box centre, not its bottom
        let mut c = l.box3d.location;
        c.y -= l.box3d.dims.h / 2.0;
        tracks
            .entry(t.0)
            .or_default()
            .push(poses.to_world(f.0 as usize, &c).unwrap());
    }
    tracks
}

fn median_point(ps: &[Point3<f64>]) -> Point3<f64> {
    let m =
        |f: fn(&Point3<f64>) -> f64| common::quantile(&ps.iter().map(f).collect::<Vec<_>>(), 0.5);
    Point3::new(m(|p| p.x), m(|p| p.y), m(|p| p.z))
}

/// Max ground-plane (x–z) distance of a track's positions from their median.
fn spread(ps: &[Point3<f64>]) -> f64 {
    let med = median_point(ps);
    ps.iter()
        .map(|p| ((p.x - med.x).powi(2) + (p.z - med.z).powi(2)).sqrt())
        .fold(0.0, f64::max)
}

/// Parked cars: tracks seen in at least 10 frames whose camera-frame positions move a lot
/// (the ego car passes them) but whose net world displacement, judged by the *other* pose
/// source, is small. Returns (track, spread with `poses`).
fn parked_spreads(ds: &Dataset, seq: &str, poses: &EgoPoses, judge: &EgoPoses) -> Vec<(u32, f64)> {
    let world = car_tracks_world(ds, seq, poses);
    let judged = car_tracks_world(ds, seq, judge);
    world
        .iter()
        .filter(|(id, ps)| ps.len() >= 10 && spread(&judged[id]) < 2.0)
        .map(|(id, ps)| (*id, spread(ps)))
        .collect()
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn parked_cars_stay_put_with_oxts_and_orbslam_poses() {
    let k = common::kitti();
    let ds = Dataset::open(&k.join("tracking")).unwrap();
    let s0 = ds.sequence("0000").unwrap();
    let oxts = time_to_label::ego::sequence_poses(s0, PoseSource::Oxts, None).unwrap();
    let orb = time_to_label::ego::sequence_poses(s0, PoseSource::Poses, None).unwrap();
    let ego_path = oxts.path_length();
    println!(
        "sequence 0000: ego path {ego_path:.1} m (oxts), {:.1} m (ORB-SLAM3)",
        orb.path_length()
    );
    assert!((60.0..80.0).contains(&ego_path));
    let parked = parked_spreads(&ds, "0000", &oxts, &orb);
    println!("0000 oxts: parked cars (track, max distance from median, m): {parked:.3?}");
    assert!(parked.len() >= 3, "{parked:?}");
    let with_orb: Vec<(u32, f64)> = parked_spreads(&ds, "0000", &orb, &oxts);
    println!("0000 ORB-SLAM3: the same cars: {with_orb:.3?}");
    for (id, s) in &parked {
        assert!(*s < 0.5, "track {id} spreads {s} m with oxts");
    }
    // ORB-SLAM3 on other sequences where the ego car drives, judged against itself only
    // through tracks that are long and whose world spread stays small.
    let mut worst = Vec::new();
    for seq in ["0001", "0003", "0005", "0011", "0020"] {
        let s = ds.sequence(seq).unwrap();
        let orb = time_to_label::ego::sequence_poses(s, PoseSource::Poses, None).unwrap();
        let ident = EgoPoses {
            source: PoseSource::Poses,
            cam0_from_cami: vec![nalgebra::Matrix4::identity(); orb.cam0_from_cami.len()],
        };
        let world = car_tracks_world(&ds, seq, &orb);
        let cam = car_tracks_world(&ds, seq, &ident);
        // parked: seen ≥ 10 frames, moves ≥ 10 m through the camera frame, and its world
        // positions stay within 1.5 m of the median in 90 % of the frames (robust to the
        // bound under test).
        let parked: Vec<(u32, f64)> = world
            .iter()
            .filter(|(id, ps)| {
                let med = median_point(ps);
                let d: Vec<f64> = ps
                    .iter()
                    .map(|p| ((p.x - med.x).powi(2) + (p.z - med.z).powi(2)).sqrt())
                    .collect();
                ps.len() >= 10 && spread(&cam[id]) > 10.0 && common::quantile(&d, 0.9) < 1.5
            })
            .map(|(id, ps)| (*id, spread(ps)))
            .collect();
        let spreads: Vec<f64> = parked.iter().map(|p| p.1).collect();
        assert!(parked.len() >= 3, "{seq}: {parked:?}");
        let max = spreads.iter().copied().fold(0.0, f64::max);
        let med = common::quantile(&spreads, 0.5);
        println!(
            "{seq} ORB-SLAM3: ego path {:.1} m, {} parked cars, spread from median: median {med:.3} m, max {max:.3} m",
            orb.path_length(),
            parked.len()
        );
        worst.push(max);
        // Measured bounds; ORB-SLAM3's scale is a few per cent off (73.9 m against the oxts
        // 69.4 m on 0000), so a parked car smears along the path while the ego car passes.
        assert!(med < 1.0, "{seq}: median spread {med} m");
        assert!(max < 2.5, "{seq}: a parked car spreads {max} m");
    }
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn object_cars_within_40m_hold_lidar_points() {
    let k = common::kitti();
    let ds = Dataset::open(&k.join("object")).unwrap();
    let seq = &ds.sequences[0];
    let (mut near, mut hit) = (0, 0);
    for f in seq.frames().unwrap() {
        let frame = seq.frame(f);
        let calib = frame.calib().unwrap();
        let points = frame.points().unwrap().unwrap();
        let cam: Vec<Point3<f64>> = points
            .iter()
            .map(|p| calib.velo_to_cam(&Point3::new(p.x as f64, p.y as f64, p.z as f64)))
            .collect();
        for l in frame.ground_truth().unwrap() {
            if l.class != ObjectClass::Car || l.box3d.location.z > 40.0 {
                continue;
            }
            near += 1;
            let n = cam.iter().filter(|p| l.box3d.contains(p)).count();
            println!(
                "sample {f}: car at {:.1} m holds {n} points",
                l.box3d.location.z
            );
            if n >= 10 {
                hit += 1;
            }
        }
    }
    assert!(near >= 1);
    assert!(hit as f64 >= 0.9 * near as f64, "{hit} of {near}");
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn every_shared_label_file_round_trips() {
    let k = common::kitti();
    let mut files = 0;
    let check = |path: &std::path::Path, written: &str| {
        let orig = std::fs::read_to_string(path).unwrap();
        let a: Vec<Vec<&str>> = orig
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.split_whitespace().collect())
            .collect();
        let b: Vec<Vec<&str>> = written
            .lines()
            .map(|l| l.split_whitespace().collect())
            .collect();
        assert_eq!(a, b, "{}", path.display());
    };
    for dir in [
        "tracking/training/label_02",
        "detections/pvrcnn/training",
        "detections/second_iou/training",
    ] {
        for e in std::fs::read_dir(k.join(dir)).unwrap() {
            let p = e.unwrap().path();
            let labels = read_label_02(&p, None).unwrap();
            check(
                &p,
                &time_to_label::kitti::labels::format_labels(&labels, LabelFormat::Tracking),
            );
            files += 1;
        }
    }
    for e in std::fs::read_dir(k.join("object/training/label_2")).unwrap() {
        let p = e.unwrap().path();
        let labels = read_label_2(&p).unwrap();
        check(
            &p,
            &time_to_label::kitti::labels::format_labels(&labels, LabelFormat::Object),
        );
        files += 1;
    }
    // And through the atomic writer on disk.
    let tmp = tempfile::tempdir().unwrap();
    let src = k.join("tracking/training/label_02/0004.txt");
    let out = tmp.path().join("0004.txt");
    time_to_label::kitti::labels::write_label_02(&out, &read_label_02(&src, None).unwrap())
        .unwrap();
    assert_eq!(
        std::fs::read(&src).unwrap(),
        std::fs::read(&out).unwrap(),
        "byte-identical"
    );
    println!("{files} label files round-trip field-identical");
    // 21 tracking sequences, 3 + 3 detection sets, object samples 000000–000005.
    assert_eq!(files, 21 + 3 + 3 + 6);
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn all_detection_sets_read() {
    let k = common::kitti();
    use time_to_label::kitti::detections::{DetectionFormat, read_detections};
    let cases = [
        (
            "detections/pointrcnn_ab3dmot/training/Car/0000.txt",
            DetectionFormat::Ab3dmotCsv,
        ),
        (
            "detections/rrc_2d_deepfusionmot/training/Car/0000.txt",
            DetectionFormat::Csv2d,
        ),
        (
            "detections/pvrcnn/training/0000.txt",
            DetectionFormat::KittiTracking,
        ),
        (
            "detections/second_iou/training/0016.txt",
            DetectionFormat::KittiTracking,
        ),
    ];
    for (p, fmt) in cases {
        let (f, d) = read_detections(&k.join(p)).unwrap();
        assert_eq!(f, fmt, "{p}");
        assert!(d.len() > 100, "{p}: {}", d.len());
        if let time_to_label::kitti::detections::Detections::Boxes3d(v) = d {
            assert!(
                v.iter()
                    .all(|l| l.box3d.rotation_y.abs() <= std::f64::consts::PI),
                "{p}: angles wrapped"
            );
        }
    }
    // The dataset API serves named detection sets per frame.
    let mut ds = Dataset::open(&k.join("tracking")).unwrap();
    ds.add_detections(
        "pointrcnn",
        k.join("detections/pointrcnn_ab3dmot/training/Car"),
    )
    .unwrap();
    let seq = ds.sequence("0000").unwrap();
    let d = seq
        .frame(FrameIdx(0))
        .detections(&ds.detection_sets[0])
        .unwrap()
        .unwrap();
    assert!(!d.is_empty());
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn info_finds_no_false_problems() {
    let k = common::kitti();
    for sub in ["tracking", "object", "raw"] {
        let ds = Dataset::open(&k.join(sub)).unwrap();
        let r = time_to_label::info::inspect(&ds);
        let problems: Vec<_> = r.problems().collect();
        assert!(problems.is_empty(), "{sub}: {problems:?}");
    }
    let ds = Dataset::open(&k.join("tracking")).unwrap();
    let r = time_to_label::info::inspect(&ds);
    assert_eq!(r.sequences.len(), 21 + 29);
    assert_eq!(r.objects()["Car"], 27300);
    assert_eq!(r.sequences[0].frames, 154);
}

/// Every ground-truth Car within 60 m of object samples 000000–000005, perturbed by the
/// default noise model with `seeds` seeds, with its frustum-selected points (no masks, ≥ 10):
/// (sample, detection, its ground truth, points, calibration).
type ObjectCase = (
    u32,
    time_to_label::kitti::Label,
    time_to_label::kitti::Label,
    Vec<[f64; 3]>,
    time_to_label::kitti::Calib,
);

fn object_cases(seeds: u64) -> Vec<ObjectCase> {
    use time_to_label::kitti::TrackId;
    use time_to_label::pipeline::points::{fit_ground, select};
    use time_to_label::scene::NoiseModel;
    let k = common::kitti();
    let ds = Dataset::open(&k.join("object")).unwrap();
    let seq = &ds.sequences[0];
    let mut cases = Vec::new();
    for f in seq.frames().unwrap() {
        let frame = seq.frame(f);
        let calib = frame.calib().unwrap();
        let points = frame.points().unwrap().unwrap();
        let ground = fit_ground(&points, u64::from(f.0));
        let mut gt: Vec<_> = frame
            .ground_truth()
            .unwrap()
            .into_iter()
            .filter(|l| l.class == ObjectClass::Car && l.box3d.location.z < 60.0)
            .collect();
        for (i, g) in gt.iter_mut().enumerate() {
            g.frame = Some(FrameIdx(0));
            g.track_id = Some(TrackId(i as u32));
        }
        for seed in 0..seeds {
            let noisy = time_to_label::scene::noise::perturb(
                &gt,
                &NoiseModel::default(),
                seed * 7 + u64::from(f.0),
                None,
                Some(calib.p2()),
            );
            for n in noisy.into_iter().filter(|n| n.class == ObjectClass::Car) {
                // Its ground truth: the nearest Car within 5 m (else a false positive).
                let dist = |g: &time_to_label::kitti::Label| {
                    (g.box3d.location.x - n.box3d.location.x)
                        .hypot(g.box3d.location.z - n.box3d.location.z)
                };
                let Some(g) = gt
                    .iter()
                    .filter(|g| dist(g) < 5.0)
                    .min_by(|a, b| dist(a).total_cmp(&dist(b)))
                    .cloned()
                else {
                    continue;
                };
                let (pts, _) = select(
                    &points,
                    &calib,
                    &n.bbox,
                    n.box3d.location.z,
                    None,
                    ground.as_ref(),
                );
                if pts.len() >= 10 {
                    cases.push((f.0, n, g, pts, (*calib).clone()));
                }
            }
        }
    }
    cases
}

/// Median BEV IoU, centre error (m) and yaw error (°, up to the box's π symmetry) of the
/// detections and of their Chamfer-only fits under `cfg`: ((before), (after)).
fn chamfer_only_medians(
    cases: &[&ObjectCase],
    cfg: &time_to_label::pipeline::config::RefineConfig,
) -> ([f64; 3], [f64; 3]) {
    use time_to_label::geometry::angle_diff;
    use time_to_label::pipeline::refine::chamfer_single;
    let space = time_to_label::shape::ShapeSpace::builtin().unwrap();
    let mut m: [[Vec<f64>; 3]; 2] = Default::default();
    for (_, n, g, pts, calib) in cases.iter().copied() {
        let r = chamfer_single(&space, n, pts, calib, ImageSize::KITTI, cfg, 0).unwrap();
        for (k, b) in [n.box3d, r].iter().enumerate() {
            m[k][0].push(b.bev_iou(&g.box3d));
            m[k][1]
                .push((b.location.x - g.box3d.location.x).hypot(b.location.z - g.box3d.location.z));
            let d = angle_diff(b.rotation_y, g.box3d.rotation_y).abs();
            m[k][2].push(d.min(std::f64::consts::PI - d).to_degrees());
        }
    }
    let q = |v: &Vec<f64>| common::quantile(v, 0.5);
    (
        [q(&m[0][0]), q(&m[0][1]), q(&m[0][2])],
        [q(&m[1][0]), q(&m[1][1]), q(&m[1][2])],
    )
}

/// Chamfer only on real lidar, default settings (the visibility-aware term with the
/// detector prior, chosen on samples 000000–000002) against the paper's symmetric term:
/// docs/benchmarks.md's table, each default figure with a bound near it.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn chamfer_only_on_real_object_lidar_improves_bev_iou() {
    use time_to_label::pipeline::config::{Mode, Preset, RefineConfig};
    let cases = object_cases(60);
    let default = RefineConfig {
        mode: Mode::Chamfer,
        ..Default::default()
    };
    let paper = RefineConfig {
        mode: Mode::Chamfer,
        ..RefineConfig::preset(Preset::Paper)
    };
    let mut rows = Vec::new();
    for (part, keep) in [
        ("000000–000002", (0u32..3)),
        ("000003–000005", (3u32..6)),
        ("all", (0u32..6)),
    ] {
        let sel: Vec<&ObjectCase> = cases.iter().filter(|c| keep.contains(&c.0)).collect();
        for (name, cfg) in [("default", &default), ("paper", &paper)] {
            let (b, a) = chamfer_only_medians(&sel, cfg);
            println!(
                "{part}, {name}: {} fits, BEV IoU {:.3} → {:.3}, centre {:.2} → {:.2} m, yaw {:.1} → {:.1}°",
                sel.len(),
                b[0],
                a[0],
                b[1],
                a[1],
                b[2],
                a[2]
            );
            rows.push((part, name, sel.len(), b, a));
        }
    }
    // docs/benchmarks.md, "Chamfer only on real object samples": (part, setting, fits,
    // median BEV IoU, centre error (m), yaw error (°), before → after), measured.
    type Figures = (&'static str, &'static str, usize, [f64; 3], [f64; 3]);
    let table: [Figures; 6] = [
        (
            "000000–000002",
            "default",
            50,
            [0.347, 1.81, 6.1],
            [0.732, 0.29, 6.4],
        ),
        (
            "000000–000002",
            "paper",
            50,
            [0.347, 1.81, 6.1],
            [0.279, 0.60, 55.3],
        ),
        (
            "000003–000005",
            "default",
            128,
            [0.507, 1.04, 4.6],
            [0.737, 0.29, 3.8],
        ),
        (
            "000003–000005",
            "paper",
            128,
            [0.507, 1.04, 4.6],
            [0.501, 0.63, 15.9],
        ),
        (
            "all",
            "default",
            178,
            [0.474, 1.16, 5.0],
            [0.736, 0.29, 4.3],
        ),
        ("all", "paper", 178, [0.474, 1.16, 5.0], [0.454, 0.61, 21.6]),
    ];
    for (part, name, fits, before, after) in table {
        let r = rows.iter().find(|r| r.0 == part && r.1 == name).unwrap();
        let (n, b, a) = (r.2, r.3, r.4);
        let row = format!("{part}, {name}: {n} fits, {b:.3?} → {a:.3?}");
        // The input is the noise model's: to rounding.
        assert_eq!(n, fits, "{row}");
        for k in 0..3 {
            assert!(
                (b[k] - before[k]).abs() <= [0.0051, 0.051, 0.051][k],
                "{row}"
            );
        }
        if name == "default" {
            // The default: BEV IoU at most 0.02 under, centre 5 cm and yaw 1° over.
            assert!(a[0] >= after[0] - 0.02, "{row}: BEV IoU");
            assert!(a[1] <= after[1] + 0.05, "{row}: centre");
            assert!(a[2] <= after[2] + 1.0, "{row}: yaw");
        } else {
            // The paper's term, reproduced: within 0.02, 5 cm and 3° either way.
            assert!((a[0] - after[0]).abs() <= 0.02, "{row}: BEV IoU");
            assert!((a[1] - after[1]).abs() <= 0.05, "{row}: centre");
            assert!((a[2] - after[2]).abs() <= 3.0, "{row}: yaw");
        }
    }
}

/// Tracking testing sequence 0000: 21 consecutive scans, no oxts, no poses. The ego motion
/// comes from the lidar (`--poses lidar`); the PointRCNN detections, tracked as they are,
/// stand in for the truth: perturbed by the noise model and refined with lidar and time,
/// how close do they come back (median BEV IoU with the unperturbed boxes)?
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn lidar_and_time_on_testing_0000_with_lidar_odometry() {
    use time_to_label::kitti::detections::{Detections, read_detections};
    use time_to_label::kitti::labels::write_label_02;
    use time_to_label::pipeline::batch::{LidarPoints, PosesChoice, load_sequence};
    use time_to_label::pipeline::config::{Mode, RefineConfig};
    use time_to_label::pipeline::refine::refine_sequence;
    use time_to_label::scene::NoiseModel;
    let k = common::kitti();
    let ds = Dataset::open(&k.join("tracking")).unwrap();
    let name = "testing/0000";
    let seq = ds.sequence(name).unwrap();
    let frames = seq.frames().unwrap().len() as u32;
    assert_eq!(frames, 21);
    let det_file = k.join("detections/pointrcnn_ab3dmot/testing/Car/0000.txt");
    let Detections::Boxes3d(all) = read_detections(&det_file).unwrap().1 else {
        panic!("3D detections expected");
    };
    let clean: Vec<_> = all
        .into_iter()
        .filter(|d| d.frame.is_some_and(|f| f.0 < frames))
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let clean_file = tmp.path().join("clean.txt");
    write_label_02(&clean_file, &clean).unwrap();
    // The odometry: 21 frames, and how far it says the car went.
    let t0 = std::time::Instant::now();
    let odo = time_to_label::ego::icp::sequence_odometry(seq, &Default::default(), &clean).unwrap();
    println!(
        "testing 0000: lidar odometry over {} scans in {:.2} s: ego path {:.1} m, median {} inliers, median rms {:.3} m",
        frames,
        t0.elapsed().as_secs_f64(),
        odo.poses.path_length(),
        {
            let mut v: Vec<usize> = odo.pairs.iter().map(|p| p.inliers).collect();
            v.sort_unstable();
            v[v.len() / 2]
        },
        common::quantile(&odo.pairs.iter().map(|p| p.rms_m).collect::<Vec<_>>(), 0.5)
    );
    // docs/benchmarks.md: a 14.7 m ego path.
    let path = odo.poses.path_length();
    assert!((path - 14.7).abs() < 0.2, "ego path {path:.2} m");
    assert!(
        odo.pairs.iter().all(|p| p.inliers > 1000),
        "{:?}",
        odo.pairs
    );
    // Track the clean detections (mode none passes them through with track ids).
    let input = load_sequence(
        &ds,
        name,
        &clean_file,
        &PosesChoice::Lidar,
        LidarPoints::Off,
    )
    .unwrap();
    let reference: Vec<_> = refine_sequence(
        &input,
        &RefineConfig {
            mode: Mode::None,
            ..Default::default()
        },
    )
    .unwrap()
    .labels
    .into_iter()
    .filter(|l| l.track_id.is_some() && l.box3d.location.z < 40.0)
    .collect();
    assert!(reference.len() > 100, "{} tracked boxes", reference.len());
    let p2 = *seq.calib(FrameIdx(0)).unwrap().p2();
    let nearest = |pool: &[time_to_label::kitti::Label], r: &time_to_label::kitti::Label| {
        pool.iter()
            .filter(|d| d.frame == r.frame)
            .map(|d| {
                let dist = (d.box3d.location.x - r.box3d.location.x)
                    .hypot(d.box3d.location.z - r.box3d.location.z);
                (dist, d.box3d.bev_iou(&r.box3d))
            })
            .filter(|(dist, _)| *dist < 3.0)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, iou)| iou)
    };
    let (mut before, mut after) = (Vec::new(), Vec::new());
    for seed in 0..4u64 {
        let noisy = time_to_label::scene::noise::perturb(
            &reference,
            &NoiseModel::default(),
            1000 + seed,
            None,
            Some(&p2),
        );
        let noisy_file = tmp.path().join(format!("noisy-{seed}.txt"));
        write_label_02(&noisy_file, &noisy).unwrap();
        let input = load_sequence(
            &ds,
            name,
            &noisy_file,
            &PosesChoice::Lidar,
            LidarPoints::MasksWhereAvailable,
        )
        .unwrap();
        let refined = refine_sequence(&input, &RefineConfig::default()).unwrap();
        for r in &reference {
            if let (Some(b), Some(a)) = (nearest(&noisy, r), nearest(&refined.labels, r)) {
                before.push(b);
                after.push(a);
            }
        }
    }
    let (b, a) = (
        common::quantile(&before, 0.5),
        common::quantile(&after, 0.5),
    );
    println!(
        "testing 0000, PointRCNN perturbed (4 seeds, {} boxes within 40 m), refined with lidar (frustum path) and time, poses from lidar odometry: median BEV IoU with the unperturbed boxes {b:.3} → {a:.3}",
        before.len()
    );
    // docs/benchmarks.md: 630 boxes, 0.528 → 0.661.
    assert!(before.len() >= 620, "{} boxes", before.len());
    assert!((b - 0.528).abs() < 0.01, "input {b:.3}");
    assert!(a >= 0.661 - 0.02, "{b:.3} → {a:.3}");
}

/// The Chamfer-only fit on the real object samples under several settings: median BEV IoU,
/// centre error and yaw error before → after, on samples 000000–000002 (where settings are
/// chosen), 000003–000005 (held out) and all. `TTL_SWEEP_SEEDS` seeds (default 40). A
/// measuring tool:
/// `cargo test --release --test it real_data::sweep_chamfer -- --ignored --nocapture`.
#[test]
#[ignore = "a measuring tool (prints a table), not a check"]
fn sweep_chamfer_fits_on_object_samples() {
    use time_to_label::pipeline::chamfer::ChamferVariant;
    use time_to_label::pipeline::config::{ChamferPrior, Mode, RefineConfig};
    let seeds: u64 = std::env::var("TTL_SWEEP_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(40);
    let cases = object_cases(seeds);
    let mut configs = Vec::new();
    for variant in [ChamferVariant::Symmetric, ChamferVariant::Visible] {
        configs.push((format!("{variant:?}, no prior"), variant, None));
        for (w, full) in [
            (0.03, 0.0),
            (0.1, 0.0),
            (0.1, 100.0),
            (0.3, 100.0),
            (1.0, 100.0),
        ] {
            let prior = ChamferPrior {
                weight: w,
                full_weight_points: full,
                ..Default::default()
            };
            configs.push((
                format!("{variant:?}, prior {w} (full to {full} points)"),
                variant,
                Some(prior),
            ));
        }
    }
    println!("{} fits per setting", cases.len());
    println!("setting | samples 0–2: BEV IoU, centre m, yaw ° | 3–5 | all");
    for (name, variant, prior) in configs {
        let cfg = RefineConfig {
            mode: Mode::Chamfer,
            chamfer_variant: variant,
            chamfer_prior: prior,
            ..Default::default()
        };
        let mut row = name;
        for keep in [0u32..3, 3..6, 0..6] {
            let sel: Vec<&ObjectCase> = cases.iter().filter(|c| keep.contains(&c.0)).collect();
            let (b, a) = chamfer_only_medians(&sel, &cfg);
            row += &format!(
                " | n {} {:.3} → {:.3}, {:.2} → {:.2}, {:.1} → {:.1}",
                sel.len(),
                b[0],
                a[0],
                b[1],
                a[1],
                b[2],
                a[2]
            );
        }
        println!("{row}");
    }
}
