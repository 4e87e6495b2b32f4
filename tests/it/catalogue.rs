//! The bad-input catalogue: every row is a malformed input and the exact error the tool
//! gives. `docs/bad-input.md` is generated from these rows (`UPDATE_CATALOGUE=1 cargo test
//! --test it catalogue::`) and checked against them on every run.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;

use std::path::{Path, PathBuf};
use time_to_label::kitti::labels::{read_label_02, read_label_2};

use common::{CALIB, LINE, refinable_root, ttl_ok};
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
    let o = common::ttl_out(args);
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

fn s(p: &Path) -> &str {
    p.to_str().unwrap_or("(not UTF-8)")
}

/// A valid session of [`refinable_root`]'s sequence (one track, boxes on frames 0–5),
/// changed by `edit` and written to `DIR/s.json`.
fn session_fixture(d: &Path, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    use time_to_label::pipeline::{Mode, RefineConfig, refine::refine_sequence};
    use time_to_label::review::Session;
    use time_to_label::review::source::ReviewSource;
    let (r, det) = refinable_root(d, 6);
    let src = ReviewSource::open(&r, Some("0000"), Some(&det), &Default::default()).unwrap();
    let cfg = RefineConfig {
        mode: Mode::None,
        ..Default::default()
    };
    let refined = refine_sequence(&src.refine_input(&cfg).unwrap(), &cfg).unwrap();
    let session = Session::new(src.key(), cfg, src.frames, &refined);
    assert_eq!(session.tracks.len(), 1, "the fixture has one track");
    let mut v = serde_json::to_value(&session).unwrap();
    edit(&mut v);
    let p = d.join("s.json");
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    p
}

/// A shard folder whose run record says `shard`.
fn shard_record(d: &Path, shard: &str) -> PathBuf {
    let out = d.join("shard");
    let rec = format!(
        r#"{{"schema": "time-to-label/refine-run", "shard": {shard}, "sequences": [], "dataset": "/d", "config": {{}}}}"#
    );
    write(&out, "run.json", rec.as_bytes());
    out
}

/// Hand-written oracles: what each row's message must say (rows added with the output
/// guard; the older rows' messages are the table itself).
const EXPECT: &[(&str, &str)] = &[
    (
        "ttl refine: --out the dataset's own split",
        "training: it holds ground truth or dataset folders",
    ),
    (
        "ttl refine: --out a link to the dataset's label_02",
        "training: it holds ground truth or dataset folders",
    ),
    (
        "ttl refine, object layout",
        "refusing to write into DIR/obj/training: it holds the input",
    ),
    (
        "ttl refine: --out an existing folder",
        "was not made by ttl refine",
    ),
    (
        "ttl perturb: --out the very label_02",
        "refusing to write into the input",
    ),
    (
        "ttl perturb: --out a file inside",
        "holds ground truth or dataset folders",
    ),
    (
        "ttl demo: into an existing dataset",
        "refusing to write into DIR/ds/training: it holds ground truth",
    ),
    (
        "resumed with another configuration",
        "0000 (configuration differ)",
    ),
    ("resumed on another dataset", "0000 (dataset differ)"),
    (
        "one detections file for two sequences",
        "2 sequences are selected (0000, 0001)",
    ),
    ("shard [5, 2]", "shard [5, 2] is not a shard"),
    ("shard [0, 0]", "shard [0, 0] is not a shard"),
    ("P2 of twelve zeros", "the camera cannot project"),
    ("a score of 1e308", "column 18: 1e308 is too large"),
    ("a longitude of 1e308", "column 2: 1e308 is too large"),
    ("a longitude of 200", "longitude 200 is outside"),
    (
        "a negative frame on line 1",
        "column 1: frame -1 is negative",
    ),
    ("not UTF-8", "is not UTF-8 text"),
    (
        "ttl review / ttl render: a dataset under",
        "a review session (JSON) cannot record it",
    ),
    ("`../../x`", "\"../../x\" is not a sequence name"),
    ("an absolute path", "\"/tmp/x\" is not a sequence name"),
    (
        "fewer frames than its boxes",
        "a box on frame 3, but the sequence has 3 frames",
    ),
    (
        "frames 4294967295",
        "frames 4294967295 is not a frame count",
    ),
    ("a track listed twice", "track 0 is listed twice"),
    ("version 0", "session version 0 is not one this build knows"),
    ("a decision about a track", "a decision about track 77"),
    (
        "frames that do not match",
        "says sequence 0000 has 7 frames, the dataset",
    ),
    (
        "another process has the session open",
        "open in another process (pid PID, ttl review)",
    ),
    ("`undo:2`", "expected undo (1 part, found 2)"),
    ("`undo:x`", "expected undo (1 part, found 2)"),
    ("`accept:1:2:3`", "expected accept:ID (2 parts, found 4)"),
    ("`reject-box:0:9999`", "track 0 has no box on frame 9999"),
    (
        "holds a user's file",
        "holds 1 file(s) an export does not write (my-notes.txt)",
    ),
    ("a bad --shard", "--shard 3/3: expected I/N with 0 ≤ I < N"),
    (
        "counts is a number",
        "\"counts\" is 17, neither a compressed RLE string nor a list of run lengths",
    ),
    (
        "raw tracklets: a box height",
        "tracklet_labels.xml:9: <h>: \"tall\" is not a number",
    ),
    (
        "raw tracklets: cut off",
        "the file ends inside <item> opened on line 7",
    ),
    (
        "raw tracklets: a pose count",
        "<poses> says 3 poses but holds 1",
    ),
    (
        "`accept-confident:1.5`",
        "\"1.5\" is not a confidence between 0 and 1",
    ),
    (
        "--seq all, and no sequence has detections",
        "no detections for any selected sequence",
    ),
    (
        "shape codes of another length",
        "has 5 columns after its score, but the shape space has 6 components",
    ),
];

/// A one-object, one-pose `tracklet_labels.xml` as the raw devkit writes it.
const TRACKLET: &str = r#"<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>
<!DOCTYPE boost_serialization>
<boost_serialization signature="serialization::archive" version="9">
<tracklets class_id="0" tracking_level="0" version="0">
	<count>1</count>
	<item_version>1</item_version>
	<item class_id="1" tracking_level="0" version="1">
		<objectType>Car</objectType>
		<h>1.5</h>
		<w>1.6</w>
		<l>4.0</l>
		<first_frame>0</first_frame>
		<poses class_id="2" tracking_level="0" version="0">
			<count>1</count>
			<item_version>2</item_version>
			<item class_id="3" tracking_level="0" version="2">
				<tx>20.0</tx><ty>1.0</ty><tz>-1.7</tz>
				<rx>0</rx><ry>0</ry><rz>0</rz>
				<state>2</state><occlusion>0</occlusion><truncation>0</truncation>
			</item>
		</poses>
		<finished>1</finished>
	</item>
</tracklets>
</boost_serialization>
"#;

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
            "mask: COCO RLE JSON whose counts is a number",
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
        (
            "ttl refine: --out the dataset's own split (its label_02 would be replaced)",
            Box::new(|d| {
                let (r, det) = refinable_root(d, 6);
                ttl_err(&[
                    "refine",
                    s(&r),
                    "--detections",
                    s(&det),
                    "--out",
                    s(&r.join("training")),
                ])
            }),
        ),
        (
            "ttl refine: --out a link to the dataset's label_02",
            Box::new(|d| {
                let (r, det) = refinable_root(d, 6);
                let link = d.join("link");
                std::os::unix::fs::symlink(r.join("training/label_02"), &link).unwrap();
                ttl_err(&["refine", s(&r), "--detections", s(&det), "--out", s(&link)])
            }),
        ),
        (
            "ttl refine, object layout: --out OBJECT_ROOT/training (its label_2 would be replaced)",
            Box::new(|d| {
                let r = d.join("obj");
                write(&r, "training/calib/000000.txt", CALIB.as_bytes());
                write(
                    &r,
                    "training/label_2/000000.txt",
                    format!("{OBJ}\n").as_bytes(),
                );
                ttl_err(&[
                    "refine",
                    s(&r),
                    "--mode",
                    "chamfer",
                    "--detections",
                    s(&r.join("training/label_2")),
                    "--out",
                    s(&r.join("training")),
                ])
            }),
        ),
        (
            "ttl refine: --out an existing folder time-to-label did not make",
            Box::new(|d| {
                let (r, det) = refinable_root(d, 6);
                write(d, "mine/notes.txt", b"my notes");
                ttl_err(&[
                    "refine",
                    s(&r),
                    "--detections",
                    s(&det),
                    "--out",
                    s(&d.join("mine")),
                ])
            }),
        ),
        (
            "ttl perturb: --out the very label_02 folder it reads",
            Box::new(|d| {
                let r = tracking_root(d, 3);
                let gt = r.join("training/label_02");
                ttl_err(&["perturb", "--gt", s(&gt), "--out", s(&gt)])
            }),
        ),
        (
            "ttl perturb: --out a file inside a dataset's label_02",
            Box::new(|d| {
                let r = tracking_root(d, 3);
                let gt = r.join("training/label_02/0000.txt");
                ttl_err(&[
                    "perturb",
                    "--gt",
                    s(&gt),
                    "--out",
                    s(&r.join("training/label_02/0001.txt")),
                ])
            }),
        ),
        (
            "ttl demo: into an existing dataset",
            Box::new(|d| {
                let r = tracking_root(d, 3);
                ttl_err(&["demo", s(&r), "--frames", "3"])
            }),
        ),
        (
            "ttl refine: a finished sequence, resumed with another configuration",
            Box::new(|d| {
                let (r, det) = refinable_root(d, 6);
                let out = d.join("o");
                let base = ["refine", s(&r), "--detections", s(&det), "--out", s(&out)];
                let mut first = base.to_vec();
                first.extend(["--mode", "none"]);
                ttl_ok(&first);
                ttl_err(&base)
            }),
        ),
        (
            "ttl refine: a finished sequence, resumed on another dataset",
            Box::new(|d| {
                let (r, det) = refinable_root(d, 6);
                let other = d.join("other");
                let (r2, _) = refinable_root(&other, 6);
                let out = d.join("o");
                ttl_ok(&[
                    "refine",
                    s(&r),
                    "--detections",
                    s(&det),
                    "--out",
                    s(&out),
                    "--mode",
                    "none",
                ]);
                ttl_err(&[
                    "refine",
                    s(&r2),
                    "--detections",
                    s(&det),
                    "--out",
                    s(&out),
                    "--mode",
                    "none",
                ])
            }),
        ),
        (
            "ttl refine: one detections file for two sequences",
            Box::new(|d| {
                let (r, det) = refinable_root(d, 6);
                write(&r, "training/calib/0001.txt", CALIB.as_bytes());
                let ox: String = (0..6).map(|_| format!("{OXTS}\n")).collect();
                write(&r, "training/oxts/0001.txt", ox.as_bytes());
                write(
                    &r,
                    "training/label_02/0001.txt",
                    format!("{LINE}\n").as_bytes(),
                );
                ttl_err(&[
                    "refine",
                    s(&r),
                    "--seq",
                    "0000,0001",
                    "--detections",
                    s(&det.join("0000.txt")),
                    "--out",
                    s(&d.join("o")),
                ])
            }),
        ),
        (
            "ttl merge: a run record saying shard [5, 2]",
            Box::new(|d| {
                let out = shard_record(d, "[5, 2]");
                ttl_err(&["merge", s(&out), "--out", s(&d.join("m"))])
            }),
        ),
        (
            "ttl merge: a run record saying shard [0, 0]",
            Box::new(|d| {
                let out = shard_record(d, "[0, 0]");
                ttl_err(&["merge", s(&out), "--out", s(&d.join("m"))])
            }),
        ),
        (
            "calibration: P2 of twelve zeros (the camera cannot project)",
            Box::new(|d| {
                let bad = CALIB.replace(
                    "P2: 721.5 0 609.5 44.8 0 721.5 172.8 0.21 0 0 1 0.0027",
                    "P2: 0 0 0 0 0 0 0 0 0 0 0 0",
                );
                err(Calib::read(&write(d, "calib.txt", bad.as_bytes())))
            }),
        ),
        (
            "label_02: a score of 1e308 (finite, but no sum of it is)",
            Box::new(|d| {
                err(read_label_02(
                    &write(d, "l.txt", format!("{LINE} 1e308\n").as_bytes()),
                    None,
                ))
            }),
        ),
        (
            "oxts: a longitude of 1e308",
            Box::new(|d| {
                err(read_oxts_file(&write(
                    d,
                    "oxts.txt",
                    OXTS.replacen("8.4228", "1e308", 1).as_bytes(),
                )))
            }),
        ),
        (
            "oxts: a longitude of 200°",
            Box::new(|d| {
                err(read_oxts_file(&write(
                    d,
                    "oxts.txt",
                    OXTS.replacen("8.4228", "200", 1).as_bytes(),
                )))
            }),
        ),
        (
            "detections: a negative frame on line 1",
            Box::new(|d| {
                let t = format!("{} 0.9\n", LINE.replacen("0 0 Car", "-1 0 Car", 1));
                err(read_detections(&write(d, "0000.txt", t.as_bytes())).map(|_| ()))
            }),
        ),
        (
            "ttl refine: a dataset path that is not UTF-8",
            Box::new(|d| {
                use std::os::unix::ffi::OsStrExt;
                let odd = d.join(std::ffi::OsStr::from_bytes(b"caf\xe9"));
                let (r, det) = refinable_root(&odd, 6);
                let o = common::ttl()
                    .arg("refine")
                    .arg(&r)
                    .arg("--detections")
                    .arg(&det)
                    .arg("--out")
                    .arg(d.join("o"))
                    .output()
                    .unwrap();
                assert_eq!(o.status.code(), Some(2));
                assert!(!d.join("o").exists(), "nothing may be written");
                String::from_utf8_lossy(&o.stderr)
                    .trim()
                    .trim_start_matches("error: ")
                    .replace('\u{fffd}', "?")
            }),
        ),
        (
            "ttl review / ttl render: a dataset under a path that is not UTF-8",
            Box::new(|d| {
                use std::os::unix::ffi::OsStrExt;
                let odd = d.join(std::ffi::OsStr::from_bytes(b"caf\xe9"));
                let (r, det) = refinable_root(&odd, 6);
                let e = time_to_label::review::source::ReviewSource::open(
                    &r,
                    None,
                    Some(&det),
                    &Default::default(),
                );
                err(e.map(|_| ())).replace('\u{fffd}', "?")
            }),
        ),
        (
            "review session: the sequence is a path out of the export (`../../x`)",
            Box::new(|d| {
                let p = session_fixture(d, |v| v["sequence"] = "../../x".into());
                err(Session::load(&p))
            }),
        ),
        (
            "review session: the sequence is an absolute path",
            Box::new(|d| {
                let p = session_fixture(d, |v| v["sequence"] = "/tmp/x".into());
                err(Session::load(&p))
            }),
        ),
        (
            "review session: fewer frames than its boxes are on (frames 3, boxes on frames 0–5)",
            Box::new(|d| {
                let p = session_fixture(d, |v| v["frames"] = 3.into());
                err(Session::load(&p))
            }),
        ),
        (
            "review session: frames 4294967295",
            Box::new(|d| {
                let p = session_fixture(d, |v| v["frames"] = 4_294_967_295u64.into());
                err(Session::load(&p))
            }),
        ),
        (
            "review session: a track listed twice",
            Box::new(|d| {
                let p = session_fixture(d, |v| {
                    let t = v["tracks"][0].clone();
                    v["tracks"].as_array_mut().unwrap().push(t);
                });
                err(Session::load(&p))
            }),
        ),
        (
            "review session: version 0",
            Box::new(|d| {
                let p = session_fixture(d, |v| v["version"] = 0.into());
                err(Session::load(&p))
            }),
        ),
        (
            "review session: a decision about a track it does not have",
            Box::new(|d| {
                let p = session_fixture(d, |v| {
                    v["decisions"]["tracks"] = serde_json::json!([
                        {"track": 77, "state": null, "verdict": "accepted", "rejected_frames": [], "time_ms": 1}
                    ]);
                });
                err(Session::load(&p))
            }),
        ),
        (
            "review session: frames that do not match the dataset's (6 frames, the session says 7)",
            Box::new(|d| {
                let p = session_fixture(d, |v| v["frames"] = 7.into());
                ttl_err(&["export", s(&p), "--out", s(&d.join("e"))])
            }),
        ),
        (
            "ttl decide: another process has the session open",
            Box::new(|d| {
                let p = session_fixture(d, |_| {});
                let _held =
                    time_to_label::review::session::SessionLock::acquire(&p, "ttl review").unwrap();
                let msg = ttl_err(&["decide", s(&p), "accept:0"]);
                msg.replace(&std::process::id().to_string(), "PID")
            }),
        ),
        (
            "ttl decide: `undo:2`",
            Box::new(|d| ttl_err(&["decide", s(&session_fixture(d, |_| {})), "undo:2"])),
        ),
        (
            "ttl decide: `undo:x`",
            Box::new(|d| ttl_err(&["decide", s(&session_fixture(d, |_| {})), "undo:x"])),
        ),
        (
            "ttl decide: `accept:1:2:3`",
            Box::new(|d| ttl_err(&["decide", s(&session_fixture(d, |_| {})), "accept:1:2:3"])),
        ),
        (
            "ttl decide: `reject-box:0:9999` (no box there)",
            Box::new(|d| {
                ttl_err(&[
                    "decide",
                    s(&session_fixture(d, |_| {})),
                    "reject-box:0:9999",
                ])
            }),
        ),
        (
            "raw tracklets: a box height that is not a number",
            Box::new(|d| {
                let p = write(
                    d,
                    "tracklet_labels.xml",
                    TRACKLET.replace("<h>1.5</h>", "<h>tall</h>").as_bytes(),
                );
                err(time_to_label::kitti::tracklets::read_tracklets(&p))
            }),
        ),
        (
            "raw tracklets: cut off in the middle of an object",
            Box::new(|d| {
                let cut = &TRACKLET[..TRACKLET.find("<finished>").unwrap()];
                let p = write(d, "tracklet_labels.xml", cut.as_bytes());
                err(time_to_label::kitti::tracklets::read_tracklets(&p))
            }),
        ),
        (
            "raw tracklets: a pose count that does not match the poses",
            Box::new(|d| {
                let p = write(
                    d,
                    "tracklet_labels.xml",
                    TRACKLET
                        .replace(
                            "<count>1</count>\n\t\t\t<item_version>2",
                            "<count>3</count>\n\t\t\t<item_version>2",
                        )
                        .as_bytes(),
                );
                err(time_to_label::kitti::tracklets::read_tracklets(&p))
            }),
        ),
        (
            "ttl decide: `accept-confident:1.5`",
            Box::new(|d| {
                ttl_err(&[
                    "decide",
                    s(&session_fixture(d, |_| {})),
                    "accept-confident:1.5",
                ])
            }),
        ),
        (
            "ttl refine: --seq all, and no sequence has detections",
            Box::new(|d| {
                let r = tracking_root(d, 3);
                let det = d.join("det");
                std::fs::create_dir_all(&det).unwrap();
                ttl_err(&[
                    "refine",
                    s(&r),
                    "--detections",
                    s(&det),
                    "--out",
                    s(&d.join("o")),
                ])
            }),
        ),
        (
            "ttl refine: detections with shape codes of another length than the space's",
            Box::new(|d| {
                let line = "0 -1 Car 0 0 -1.5 100 150 200 220 1.5 1.6 4.0 1.0 1.7 20.0 -1.5 0.9 0.1 0.2 0.3 0.4 0.5\n";
                let p = write(d, "det/0000.txt", line.as_bytes());
                let (_, dets) = read_detections(&p).unwrap();
                let time_to_label::kitti::detections::Detections::Boxes3d(dets) = dets else {
                    panic!("3D detections")
                };
                err(time_to_label::pipeline::refine::check_codes(
                    "0000", &dets, 6,
                ))
            }),
        ),
        (
            "ttl export --force: over an old export that holds a user's file",
            Box::new(|d| {
                let p = session_fixture(d, |_| {});
                let e = d.join("e");
                ttl_ok(&["export", s(&p), "--out", s(&e)]);
                write(&e, "my-notes.txt", b"mine");
                let msg = ttl_err(&["export", s(&p), "--out", s(&e), "--force"]);
                assert!(e.join("my-notes.txt").is_file(), "the user's file is kept");
                msg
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
        for (key, want) in EXPECT {
            if what.contains(key) && !what.starts_with("label file") {
                assert!(msg.contains(want), "{what}: expected {want:?} in {msg:?}");
            }
        }
        rows.push((what, msg));
    }
    for (key, _) in EXPECT {
        assert!(
            rows.iter().any(|(w, _)| w.contains(key)),
            "no catalogue row for {key:?}"
        );
    }
    assert!(rows.len() >= 20);
    let mut doc = String::from(
        "# Bad-input catalogue\n\nEvery row is a test (`tests/it/catalogue.rs`): the malformed input, and the exact message the\ntool gives (the command line prints it after `error: ` and exits with 2; `DIR` stands for\nthe folder the input was in). No input makes the tool panic, hang or read a file whole that\nit need not: scans over 64 MiB and text inputs over 256 MiB are refused before reading.\nRegenerate with `UPDATE_CATALOGUE=1 cargo test --test it catalogue::`.\n\n| # | input | error |\n| --- | --- | --- |\n",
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
        "docs/bad-input.md is out of date: UPDATE_CATALOGUE=1 cargo test --test it catalogue::"
    );
}
