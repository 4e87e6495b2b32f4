//! The fuzz targets: one per reader of outside data, each with valid seeds. Shared by the
//! cargo-fuzz binaries (`fuzz/fuzz_targets/`, coverage-guided, `tools/fuzz.sh`) and the
//! mutation fuzzer that runs under `cargo test` (`tests/it/fuzz.rs` includes this file).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, dead_code)]

use std::path::Path;

const CALIB_TRACKING: &str = "P0: 721.5 0 609.5 0 0 721.5 172.8 0 0 0 1 0\nP1: 721.5 0 609.5 -387.5 0 721.5 172.8 0 0 0 1 0\nP2: 721.5 0 609.5 44.8 0 721.5 172.8 0.21 0 0 1 0.0027\nP3: 721.5 0 609.5 -339.5 0 721.5 172.8 2.19 0 0 1 0.0027\nR_rect 0.9999 0.0098 -0.0074 -0.0098 0.9999 -0.0042 0.0074 0.0043 0.9999\nTr_velo_cam 0.0075 -0.9999 -0.0006 -0.0040 0.0148 0.0007 -0.9998 -0.0763 0.9998 0.0075 0.0148 -0.2717\nTr_imu_velo 0.9999 0.0007 -0.0020 -0.8086 -0.0007 0.9998 -0.0148 0.3195 0.0020 0.0148 0.9998 -0.7997\n";
const CALIB_OBJECT: &str = "P0: 707.0 0 604.0 0 0 707.0 180.5 0 0 0 1 0\nP1: 707.0 0 604.0 -379.7 0 707.0 180.5 0 0 0 1 0\nP2: 707.0 0 604.0 45.7 0 707.0 180.5 -0.34 0 0 1 0.0049\nP3: 707.0 0 604.0 -334.1 0 707.0 180.5 2.33 0 0 1 0.0034\nR0_rect: 0.9999 0.0098 -0.0074 -0.0098 0.9999 -0.0042 0.0074 0.0043 0.9999\nTr_velo_to_cam: 0.0075 -0.9999 -0.0006 -0.0040 0.0148 0.0007 -0.9998 -0.0763 0.9998 0.0075 0.0148 -0.2717\nTr_imu_to_velo: 0.9999 0.0007 -0.0020 -0.8086 -0.0007 0.9998 -0.0148 0.3195 0.0020 0.0148 0.9998 -0.7997\n";
const RAW_C2C: &str = "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nR_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01\nP_rect_00: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0\nP_rect_02: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03\n";
const RAW_V2C: &str = "calib_time: 15-Mar-2012 11:37:16\nR: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02\nT: -4.069766e-03 -7.631618e-02 -2.717806e-01\n";
const LABEL_2: &str = "Car 0.00 0 -1.79 296.74 161.75 455.22 292.37 2.00 1.82 4.43 -4.55 1.85 13.41 -2.11\nDontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\nPedestrian 0.00 0 0.21 423.17 173.67 433.17 224.03 1.60 0.38 0.30 -5.84 1.59 23.38 0.01\n";
const LABEL_02: &str = "0 0 Car 0 0 -1.79 296.74 161.75 455.22 292.37 2.00 1.82 4.43 -4.55 1.85 13.41 -2.11\n0 -1 DontCare -1 -1 -10 219.31 188.49 245.50 218.56 -1 -1 -1 -1000 -1000 -1000 -10\n1 0 Car 0 0 -1.80 290.1 160.2 450.3 291.0 2.00 1.82 4.43 -4.50 1.85 13.30 -2.12 0.93\n";
const OXTS: &str = "49.011 8.4228 112.8 0.02 0.00001 -1.22 -3.3 1.1 3.5 0.03 -0.03 -0.29 0.03 9.99 -0.30 -0.19 9.99 -0.01 0.02 0.14 -0.01 0.02 0.14 0.49 0.06 4 10 4 4 0\n49.0111 8.4229 112.8 0.02 0.00001 -1.22 -3.3 1.1 3.5 0.03 -0.03 -0.29 0.03 9.99 -0.30 -0.19 9.99 -0.01 0.02 0.14 -0.01 0.02 0.14 0.49 0.06 4 10 4 4 0\n";
const POSES: &str = "1 0 0 0 0 1 0 0 0 0 1 0\n0.9999 0.0100 0 0.05 -0.0100 0.9999 0 0 0 0 1 0.9\n";
const AB3DMOT: &str = "0,2,296.7,161.8,455.2,292.4,0.9,2.0,1.8,4.4,-4.6,1.9,13.4,-2.1,-1.8\n1,2,290.7,160.8,450.2,290.4,0.8,2.0,1.8,4.4,-4.5,1.9,13.3,-2.1,-1.8\n";
const CSV_2D: &str = "0,296.7,161.8,455.2,292.4,0.9\n1,290.7,160.8,450.2,290.4,0.8\n";
const COCO: &str = r#"[{"size": [4, 6], "counts": "04408"}, {"segmentation": {"size": [4, 6], "counts": [2, 3, 19]}}]"#;
const RUN_RECORD: &str = r#"{"schema": "time-to-label/refine-run", "shard": [1, 2], "sequences": ["0000", "training/0001"], "dataset": "/d", "config": {"mode": "none"}, "detections": "/d/det", "poses": "auto", "version": "0.1.0", "inputs": {"0000": {"version": "0.1.0", "dataset": "/d", "sequence": "0000", "detections": "ab", "poses": "oxts", "data": "cd", "config": "ef"}}}"#;
const CONFIG: &str = r#"{"mode": "temporal", "lambda_t": 0.25, "steps": 100, "tracker": {"min_hits": 3, "min_score": null}, "robust": {"moving_speed": 1.5}}"#;

/// One fuzz target: a name, its seeds, and the reader under test (given the bytes and a
/// scratch folder).
pub struct Target {
    /// A short identifier: the cargo-fuzz target's name and its seed folder.
    pub id: &'static str,
    /// What it reads, for reports.
    pub name: &'static str,
    /// Valid inputs to start from.
    pub seeds: Vec<Vec<u8>>,
    /// The reader under test, given the bytes and a scratch folder: whether it accepted
    /// them (every seed must be accepted, so a reader that refuses everything fails).
    pub run: fn(&[u8], &Path) -> bool,
}

/// Writes `bytes` to `dir/name` (the readers that take a path read it back).
pub fn file(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    // A full disk is the harness's failure, not the reader's.
    if let Err(e) = std::fs::write(&p, bytes) {
        panic!("fuzz harness: cannot write {}: {e}", p.display());
    }
    p
}

/// The bytes as text, invalid UTF-8 replaced (the readers take `&str`).
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Every target, in the order of the reports.
pub fn targets() -> Vec<Target> {
    use time_to_label::kitti::Calib;
    use time_to_label::kitti::labels::{parse_label_02, parse_label_2};
    let session = {
        // A real session of one refined track (6 frames), with decisions and history:
        // every field the reader checks holds something valid to mutate.
        use time_to_label::pipeline::refine::{SequenceInput, refine_sequence};
        use time_to_label::pipeline::{Mode, RefineConfig};
        use time_to_label::review::{Action, Session, session::SessionKey};
        let line = LABEL_02.lines().next().unwrap_or_default();
        let dets: String = (0..6)
            .map(|f| {
                format!(
                    "{} 0.9\n",
                    line.replacen("0 0 Car", &format!("{f} -1 Car"), 1)
                )
            })
            .collect();
        let detections = parse_label_02(Path::new("0000.txt"), &dets, None).unwrap();
        let cfg = RefineConfig {
            mode: Mode::None,
            ..Default::default()
        };
        let input = SequenceInput {
            name: "0000".into(),
            left_out: Default::default(),
            detections,
            poses: {
                // One file per call: tests of one process build the targets at once.
                static CALLS: std::sync::atomic::AtomicUsize =
                    std::sync::atomic::AtomicUsize::new(0);
                let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let p = std::env::temp_dir().join(format!(
                    "ttl-fuzz-seed-poses-{}-{n}.txt",
                    std::process::id()
                ));
                std::fs::write(&p, "1 0 0 0 0 1 0 0 0 0 1 0\n".repeat(6)).unwrap();
                let poses = time_to_label::ego::read_poses_file(&p).unwrap();
                let _ = std::fs::remove_file(&p);
                poses
            },
            poses_source: "identity".into(),
            p2: None,
            calib: None,
            lidar: Vec::new(),
            shape_space: None,
            image_size: time_to_label::geometry::ImageSize::KITTI,
        };
        let refined = refine_sequence(&input, &cfg).unwrap();
        let key = SessionKey {
            dataset: "/d".into(),
            sequence: "0000".into(),
            detections: "/d/0000.txt".into(),
        };
        let mut s = Session::new(key, cfg, 6, &refined);
        let t = s.tracks[0].id();
        s.decisions.apply(Action::Accept { track: t }, 5);
        s.decisions.apply(
            Action::RejectBox {
                track: t,
                frame: time_to_label::kitti::FrameIdx(2),
            },
            6,
        );
        s.decisions.undo(7);
        serde_json::to_vec(&s).unwrap()
    };
    let png = {
        let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(8, 4, |x, y| {
            image::Luma([((x + y) % 3) as u16])
        });
        let mut buf = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
            .unwrap();
        buf
    };
    let velo: Vec<u8> = [1.0f32, 2.0, -1.5, 0.3, 10.0, -3.0, 0.2, 0.9]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let space = {
        // A small space: the built-in JSON with its arrays cut short keeps runs fast.
        let s = time_to_label::shape::ShapeSpace::builtin()
            .unwrap()
            .to_json();
        s.into_bytes()
    };
    vec![
        Target {
            id: "label_2",
            name: "label_2",
            seeds: vec![LABEL_2.into()],
            run: |b, _| parse_label_2(Path::new("000000.txt"), &text(b)).is_ok(),
        },
        Target {
            id: "label_02",
            name: "label_02",
            seeds: vec![LABEL_02.into()],
            run: |b, _| parse_label_02(Path::new("0000.txt"), &text(b), Some(50)).is_ok(),
        },
        Target {
            id: "calib_tracking",
            name: "calib (tracking keys)",
            seeds: vec![CALIB_TRACKING.into()],
            run: |b, _| Calib::parse(Path::new("0000.txt"), &text(b)).is_ok(),
        },
        Target {
            id: "calib_object",
            name: "calib (object keys)",
            seeds: vec![CALIB_OBJECT.into()],
            run: |b, _| Calib::parse(Path::new("000000.txt"), &text(b)).is_ok(),
        },
        Target {
            id: "raw_calib",
            name: "raw calib",
            seeds: vec![RAW_C2C.into(), RAW_V2C.into()],
            run: |b, d| {
                // The mutated bytes go to one of the two files, the other stays valid.
                let (c2c, v2c) = if b.starts_with(b"calib_time: 15") {
                    (RAW_C2C.as_bytes(), b)
                } else {
                    (b, RAW_V2C.as_bytes())
                };
                file(d, "calib_cam_to_cam.txt", c2c);
                file(d, "calib_velo_to_cam.txt", v2c);
                Calib::read_raw(d).is_ok()
            },
        },
        Target {
            id: "oxts",
            name: "oxts",
            seeds: vec![OXTS.into()],
            run: |b, d| time_to_label::kitti::oxts::read_oxts_file(&file(d, "oxts.txt", b)).is_ok(),
        },
        Target {
            id: "poses",
            name: "poses file",
            seeds: vec![POSES.into()],
            run: |b, d| time_to_label::ego::read_poses_file(&file(d, "poses.txt", b)).is_ok(),
        },
        Target {
            id: "velodyne",
            name: "velodyne .bin",
            seeds: vec![velo],
            run: |b, _| {
                time_to_label::kitti::velodyne::parse_velodyne(Path::new("0.bin"), b).is_ok()
            },
        },
        Target {
            id: "mask_png",
            name: "mask PNG",
            seeds: vec![png],
            run: |b, d| time_to_label::pipeline::points::Mask::read(&file(d, "m.png", b)).is_ok(),
        },
        Target {
            id: "mask_coco",
            name: "mask COCO RLE",
            seeds: vec![COCO.into()],
            run: |b, d| time_to_label::pipeline::points::Mask::read(&file(d, "m.json", b)).is_ok(),
        },
        Target {
            id: "detections",
            name: "detections (KITTI, AB3DMOT CSV, 2D CSV)",
            seeds: vec![LABEL_02.into(), AB3DMOT.into(), CSV_2D.into()],
            run: |b, _| {
                time_to_label::kitti::detections::parse_detections(Path::new("0000.txt"), &text(b))
                    .is_ok()
            },
        },
        Target {
            id: "session",
            name: "review session JSON",
            seeds: vec![session],
            run: |b, d| time_to_label::review::Session::load(&file(d, "s.json", b)).is_ok(),
        },
        Target {
            id: "shape_space",
            name: "shape space JSON",
            seeds: vec![space],
            run: |b, d| time_to_label::shape::ShapeSpace::read(&file(d, "space.json", b)).is_ok(),
        },
        Target {
            id: "run_record",
            name: "ttl refine run record (run.json)",
            seeds: vec![RUN_RECORD.into()],
            run: |b, d| {
                time_to_label::pipeline::batch::read_run_record(&file(d, "run.json", b)).is_ok()
            },
        },
        Target {
            id: "refine_config",
            name: "RefineConfig JSON",
            seeds: vec![CONFIG.into()],
            run: |b, d| {
                time_to_label::pipeline::config::RefineConfig::read(&file(d, "c.json", b)).is_ok()
            },
        },
    ]
}
