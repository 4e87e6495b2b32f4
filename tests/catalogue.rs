//! The bad-input catalogue: every row is a malformed input and the exact error the tool
//! gives. `docs/bad-input.md` is generated from these rows (`UPDATE_CATALOGUE=1 cargo test
//! --test catalogue`) and checked against them on every run.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use time_to_label::kitti::labels::{read_label_02, read_label_2};

use common::{CALIB, LINE};
const OBJ: &str =
    "Car 0.00 0 -1.79 296.74 161.75 455.22 292.37 2.00 1.82 4.43 -4.55 1.85 13.41 -2.11";
const OXTS: &str = "49.011 8.4228 112.8 0.02 0.00001 -1.22 -3.3 1.1 3.5 0.03 -0.03 -0.29 0.03 9.99 -0.30 -0.19 9.99 -0.01 0.02 0.14 -0.01 0.02 0.14 0.49 0.06 4 10 4 4 0";
const POSE: &str = "1 0 0 0 0 1 0 0 0 0 1 0";

fn write(dir: &Path, rel: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(&p, bytes).unwrap();
    p
}

fn err<T: std::fmt::Debug>(r: time_to_label::Result<T>) -> String {
    match r {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(e) => e.to_string(),
    }
}

/// One row: what is wrong, and a function producing the tool's message for it.
type Case = (&'static str, Box<dyn Fn(&Path) -> String>);

fn ttl_err(args: &[&str]) -> String {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_ttl"))
        .args(args)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{args:?}");
    String::from_utf8_lossy(&o.stderr)
        .trim()
        .trim_start_matches("error: ")
        .to_string()
}

fn tracking_root(d: &Path, frames: usize) -> PathBuf {
    let r = d.join("ds");
    write(&r, "training/calib/0000.txt", CALIB.as_bytes());
    write(
        &r,
        "training/label_02/0000.txt",
        format!("{LINE}\n").as_bytes(),
    );
    let ox: String = (0..frames).map(|_| format!("{OXTS}\n")).collect();
    write(&r, "training/oxts/0000.txt", ox.as_bytes());
    r
}

fn cases() -> Vec<Case> {
    use time_to_label::ego::read_poses_file;
    use time_to_label::kitti::Calib;
    use time_to_label::kitti::detections::read_detections;
    use time_to_label::kitti::oxts::read_oxts_file;
    use time_to_label::kitti::velodyne::read_velodyne;
    use time_to_label::pipeline::config::RefineConfig;
    use time_to_label::pipeline::points::Mask;
    use time_to_label::review::Session;
    use time_to_label::shape::ShapeSpace;
    vec![
        (
            "label_02: a truncated line (too few columns)",
            Box::new(|d| {
                err(read_label_02(
                    &write(d, "l.txt", format!("{LINE}\n0 1 Car 0 0\n").as_bytes()),
                    None,
                ))
            }),
        ),
        (
            "label_2: a column that is not a number",
            Box::new(|d| {
                err(read_label_2(&write(
                    d,
                    "000000.txt",
                    OBJ.replace("296.74", "29x.74").as_bytes(),
                )))
            }),
        ),
        (
            "label_2: NaN in a box dimension",
            Box::new(|d| {
                err(read_label_2(&write(
                    d,
                    "000000.txt",
                    OBJ.replace("2.00", "nan").as_bytes(),
                )))
            }),
        ),
        (
            "label_02: an infinite location",
            Box::new(|d| {
                err(read_label_02(
                    &write(d, "l.txt", LINE.replace("13.41", "inf").as_bytes()),
                    None,
                ))
            }),
        ),
        (
            "label_02: frames that go backwards",
            Box::new(|d| {
                let t = format!(
                    "{LINE}\n{}\n{LINE}\n",
                    LINE.replacen("0 0 Car", "3 0 Car", 1)
                );
                err(read_label_02(&write(d, "l.txt", t.as_bytes()), None))
            }),
        ),
        (
            "label_02: a label on a frame past the sequence's end",
            Box::new(|d| {
                let t = LINE.replacen("0 0 Car", "120 0 Car", 1);
                err(read_label_02(&write(d, "l.txt", t.as_bytes()), Some(100)))
            }),
        ),
        (
            "label_2: a negative dimension",
            Box::new(|d| {
                err(read_label_2(&write(
                    d,
                    "000000.txt",
                    OBJ.replace("1.82", "-1.82").as_bytes(),
                )))
            }),
        ),
        (
            "label file: not UTF-8",
            Box::new(|d| err(read_label_2(&write(d, "000000.txt", b"Car 0 0 \xff\xfe\n")))),
        ),
        (
            "calibration: P2 missing",
            Box::new(|d| {
                let t: String = CALIB
                    .lines()
                    .filter(|l| !l.starts_with("P2"))
                    .map(|l| format!("{l}\n"))
                    .collect();
                err(Calib::read(&write(d, "calib.txt", t.as_bytes())))
            }),
        ),
        (
            "calibration: a non-invertible Tr_velo_cam",
            Box::new(|d| {
                let t: String = CALIB
                    .lines()
                    .map(|l| {
                        if l.starts_with("Tr_velo_cam") {
                            "Tr_velo_cam 0 0 0 0 0 0 0 0 0 0 0 0".to_string()
                        } else {
                            l.to_string()
                        }
                    })
                    .map(|l| l + "\n")
                    .collect();
                err(Calib::read(&write(d, "calib.txt", t.as_bytes())))
            }),
        ),
        (
            "calibration: a matrix with too few numbers",
            Box::new(|d| {
                let t = CALIB.replace("R_rect 0.9999 0.0098 -0.0074", "R_rect 0.9999");
                err(Calib::read(&write(d, "calib.txt", t.as_bytes())))
            }),
        ),
        (
            "oxts: a packet with 29 values",
            Box::new(|d| {
                let t = OXTS.rsplit_once(' ').unwrap().0.to_string();
                err(read_oxts_file(&write(d, "oxts.txt", t.as_bytes())))
            }),
        ),
        (
            "oxts: a NaN pose (latitude)",
            Box::new(|d| {
                err(read_oxts_file(&write(
                    d,
                    "oxts.txt",
                    OXTS.replacen("49.011", "NaN", 1).as_bytes(),
                )))
            }),
        ),
        (
            "poses file: 11 numbers on a line",
            Box::new(|d| {
                err(read_poses_file(&write(
                    d,
                    "0000.txt",
                    format!("{POSE}\n1 0 0 0 0 1 0 0 0 0 1\n").as_bytes(),
                )))
            }),
        ),
        (
            "poses file: a NaN translation",
            Box::new(|d| {
                err(read_poses_file(&write(
                    d,
                    "0000.txt",
                    POSE.replacen(" 0 0 0 0 1", " NaN 0 0 0 1", 1).as_bytes(),
                )))
            }),
        ),
        (
            "velodyne: a truncated scan (size not a multiple of 16)",
            Box::new(|d| err(read_velodyne(&write(d, "000000.bin", &[0u8; 100])))),
        ),
        (
            "velodyne: a 2 GB file (refused before reading)",
            Box::new(|d| {
                let p = d.join("big.bin");
                let f = std::fs::File::create(&p).unwrap();
                f.set_len(2 << 30).unwrap(); // sparse: no disk, no memory
                err(read_velodyne(&p))
            }),
        ),
        (
            "velodyne: a NaN coordinate",
            Box::new(|d| {
                let mut b = Vec::new();
                for v in [1.0f32, f32::NAN, 0.5, 0.2] {
                    b.extend_from_slice(&v.to_le_bytes());
                }
                err(read_velodyne(&write(d, "000000.bin", &b)))
            }),
        ),
        (
            "mask: a PNG that is not a PNG",
            Box::new(|d| err(Mask::read(&write(d, "000000.png", b"not a png")))),
        ),
        (
            "mask: a 68-byte PNG whose header claims 4 259 848 × 20 pixels (found by cargo-fuzz)",
            Box::new(|d| {
                let png: [u8; 68] = [
                    0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49,
                    0x48, 0x44, 0x52, 0x00, 0x41, 0x00, 0x08, 0x00, 0x00, 0x00, 0x14, 0x10, 0x00,
                    0x00, 0x00, 0x00, 0x6e, 0x26, 0x04, 0x6b, 0x00, 0x00, 0x00, 0x0b, 0x49, 0x44,
                    0x41, 0x54, 0x78, 0x9c, 0x63, 0x60, 0x80, 0x00, 0x00, 0x00, 0x08, 0x00, 0x01,
                    0xb7, 0x58, 0x73, 0x95, 0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4e, 0x44, 0xae,
                    0x42, 0x60, 0x82,
                ];
                err(Mask::read(&write(d, "000000.png", &png)))
            }),
        ),
        (
            "mask: a colour PNG instead of greyscale instance ids",
            Box::new(|d| {
                let p = d.join("000000.png");
                image::RgbImage::new(8, 4).save(&p).unwrap();
                err(Mask::read(&p))
            }),
        ),
        (
            "mask: COCO RLE JSON with a broken counts string",
            Box::new(|d| {
                err(Mask::read(&write(
                    d,
                    "000000.json",
                    br#"[{"size": [4, 4], "counts": 17}]"#,
                )))
            }),
        ),
        (
            "mask: of the wrong size for the camera image",
            Box::new(|d| {
                let root = d.join("m");
                let space = time_to_label::shape::ShapeSpace::builtin().unwrap();
                let cfg = time_to_label::scene::DemoConfig {
                    seed: 9,
                    frames: 2,
                    parked: 2,
                    moving: 1,
                    ..Default::default()
                };
                time_to_label::scene::write_demo(&root, &cfg, &space).unwrap();
                let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(100, 50);
                img.save(root.join("training/masks/0000/000000.png"))
                    .unwrap();
                let ds = time_to_label::kitti::Dataset::open(&root).unwrap();
                err(time_to_label::pipeline::batch::load_sequence(
                    &ds,
                    "0000",
                    &root.join("training/detections"),
                    &time_to_label::pipeline::batch::PosesChoice::Auto,
                    time_to_label::pipeline::batch::LidarPoints::MasksWhereAvailable,
                )
                .map(|_| ()))
            }),
        ),
        (
            "detections CSV: a row with 14 values (AB3DMOT needs 15)",
            Box::new(|d| {
                let t = "0,2,296.7,161.8,455.2,292.4,0.9,2.0,1.8,4.4,-4.6,1.9,13.4,-2.1,-1.8\n0,2,296.7,161.8,455.2,292.4,0.9,2.0,1.8,4.4,-4.6,1.9,13.4,-2.1\n";
                err(read_detections(&write(d, "0000.txt", t.as_bytes())).map(|_| ()))
            }),
        ),
        (
            "a 300 MiB label file (ten million lines; over the text size limit)",
            Box::new(|d| {
                let p = d.join("huge.txt");
                let f = std::fs::File::create(&p).unwrap();
                f.set_len(300 << 20).unwrap();
                err(read_label_02(&p, None))
            }),
        ),
        (
            "review session: cut in half",
            Box::new(|d| {
                let p = write(d, "s.json", br#"{"schema": "time-to-label/review-session", "version": 1, "dataset": "/d", "sequ"#);
                err(Session::load(&p))
            }),
        ),
        (
            "review session: from a newer version",
            Box::new(|d| {
                let p = write(
                    d,
                    "s.json",
                    br#"{"schema": "time-to-label/review-session", "version": 7}"#,
                );
                err(Session::load(&p))
            }),
        ),
        (
            "review session: another JSON file",
            Box::new(|d| err(Session::load(&write(d, "s.json", br#"{"frames": 3}"#)))),
        ),
        (
            "shape space JSON: malformed",
            Box::new(|d| {
                err(ShapeSpace::read(&write(
                    d,
                    "space.json",
                    br#"{"schema": "x", "mean": [1, 2"#,
                )))
            }),
        ),
        (
            "RefineConfig JSON: an unknown field",
            Box::new(|d| {
                err(RefineConfig::read(&write(
                    d,
                    "c.json",
                    br#"{"lamda_t": 0.5}"#,
                )))
            }),
        ),
        (
            "RefineConfig JSON: a negative weight",
            Box::new(|d| {
                err(RefineConfig::read(&write(
                    d,
                    "c.json",
                    br#"{"lambda_t": -1}"#,
                )))
            }),
        ),
        (
            "a folder that is not a dataset",
            Box::new(|d| {
                std::fs::create_dir_all(d.join("empty")).unwrap();
                err(time_to_label::kitti::Dataset::open(&d.join("empty")).map(|_| ()))
            }),
        ),
        (
            "ttl refine: an unknown sequence",
            Box::new(|d| {
                let r = tracking_root(d, 3);
                ttl_err(&[
                    "refine",
                    r.to_str().unwrap(),
                    "--seq",
                    "0042",
                    "--detections",
                    r.to_str().unwrap(),
                    "--out",
                    d.join("o").to_str().unwrap(),
                ])
            }),
        ),
        (
            "ttl refine: a bad --shard",
            Box::new(|d| {
                let r = tracking_root(d, 3);
                ttl_err(&[
                    "refine",
                    r.to_str().unwrap(),
                    "--detections",
                    r.to_str().unwrap(),
                    "--out",
                    d.join("o").to_str().unwrap(),
                    "--shard",
                    "3/3",
                ])
            }),
        ),
        (
            "ttl export: into the dataset's ground truth",
            Box::new(|d| {
                let r = tracking_root(d, 3);
                let s = d.join("s.json");
                let text = serde_json::json!({
                    "schema": "time-to-label/review-session", "version": 1,
                    "dataset": r, "sequence": "0000", "detections": r.join("d.txt"),
                    "config": {}, "frames": 3, "created_ms": 0, "modified_ms": 0, "tracks": [],
                    "untracked": 0, "decisions": {"tracks": [], "undo": []}
                });
                std::fs::write(&s, text.to_string()).unwrap();
                ttl_err(&[
                    "export",
                    s.to_str().unwrap(),
                    "--out",
                    r.join("training/label_02").to_str().unwrap(),
                ])
            }),
        ),
    ]
}

fn normalise(msg: &str, dir: &Path) -> String {
    let d = dir.display().to_string();
    let canon = std::fs::canonicalize(dir)
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    msg.replace(&canon, "DIR")
        .replace(&d, "DIR")
        .replace('\n', " ")
}

#[test]
fn every_bad_input_gives_its_error() {
    let mut rows = Vec::new();
    for (what, f) in cases() {
        let dir = tempfile::tempdir().unwrap();
        let msg = normalise(&f(dir.path()), dir.path());
        assert!(
            !msg.is_empty() && !msg.contains("panicked"),
            "{what}: {msg}"
        );
        rows.push((what, msg));
    }
    assert!(rows.len() >= 20);
    let mut doc = String::from(
        "# Bad-input catalogue\n\nEvery row is a test (`tests/catalogue.rs`): the malformed input, and the exact message the\ntool gives (the command line prints it after `error: ` and exits with 2; `DIR` stands for\nthe folder the input was in). No input makes the tool panic, hang or read a file whole that\nit need not: scans over 64 MiB and text inputs over 256 MiB are refused before reading.\nRegenerate with `UPDATE_CATALOGUE=1 cargo test --test catalogue`.\n\n| # | input | error |\n| --- | --- | --- |\n",
    );
    for (i, (what, msg)) in rows.iter().enumerate() {
        doc += &format!(
            "| {} | {what} | `` {} `` |\n",
            i + 1,
            msg.replace('|', "\\|")
        );
    }
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/bad-input.md");
    if std::env::var_os("UPDATE_CATALOGUE").is_some() {
        std::fs::write(&path, &doc).unwrap();
    }
    let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
    assert_eq!(
        on_disk, doc,
        "docs/bad-input.md is out of date: UPDATE_CATALOGUE=1 cargo test --test catalogue"
    );
}
