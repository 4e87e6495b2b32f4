//! One test per kind of malformed input: each asserts the specific error and its location.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;

use std::path::Path;
use time_to_label::error::{Error, ParseKind};
use time_to_label::kitti::labels::{read_label_02, read_label_2};
use time_to_label::kitti::{Calib, Dataset, FrameIdx};

use common::{CALIB, LINE, refinable_root as refinable};

fn write(dir: &Path, rel: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(&p, text).unwrap();
    p
}

fn oxts_lines(n: usize) -> String {
    let line = "49.011 8.4228 112.8 0.02 0.00001 -1.22 -3.3 1.1 3.5 0.03 -0.03 -0.29 0.03 9.99 -0.30 -0.19 9.99 -0.01 0.02 0.14 -0.01 0.02 0.14 0.49 0.06 4 10 4 4 0\n";
    line.repeat(n)
}

#[test]
fn wrong_column_count() {
    let t = tempfile::tempdir().unwrap();
    let p = write(
        t.path(),
        "l.txt",
        &format!("{LINE}\n{LINE} 0.5 extra-not-a-number\n0 1 Car 0 0\n"),
    );
    match read_label_02(&p, None) {
        Err(Error::Parse {
            path,
            line: 2,
            kind: ParseKind::NotANumber { column: 19, .. },
        }) => assert_eq!(path, p),
        other => panic!("{other:?}"),
    }
    let p = write(t.path(), "m.txt", &format!("{LINE}\n0 1 Car 0 0\n"));
    let e = read_label_02(&p, None).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Parse {
                line: 2,
                kind: ParseKind::ColumnCount { found: 5, .. },
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("m.txt:2: expected 17 or 18"), "{e}");
}

#[test]
fn not_a_number() {
    let t = tempfile::tempdir().unwrap();
    let p = write(
        t.path(),
        "000000.txt",
        "Car 0.00 0 -1.57 599.41 156.40 629.75 189.25 2.85 2.63 abc 0.47 1.49 69.44 -1.56\n",
    );
    let e = read_label_2(&p).unwrap_err();
    assert!(
        matches!(&e, Error::Parse { line: 1, kind: ParseKind::NotANumber { column: 11, token }, .. } if token == "abc"),
        "{e:?}"
    );
}

#[test]
fn nan_and_infinity() {
    let t = tempfile::tempdir().unwrap();
    let p = write(
        t.path(),
        "l.txt",
        &format!("{LINE}\n{LINE}\n{}\n", LINE.replace("13.41", "inf")),
    );
    let e = read_label_02(&p, None).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Parse {
                line: 3,
                kind: ParseKind::NotFinite { column: 16, .. },
                ..
            }
        ),
        "{e:?}"
    );
    let poses = write(t.path(), "poses.txt", "1 0 0 0 0 1 0 0 0 0 1 NaN\n");
    let e = time_to_label::ego::read_poses_file(&poses).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Parse {
                line: 1,
                kind: ParseKind::NotFinite { column: 12, .. },
                ..
            }
        ),
        "{e:?}"
    );
    let ox = write(
        t.path(),
        "oxts.txt",
        &oxts_lines(2).replacen("112.8", "nan", 2),
    );
    let e = time_to_label::kitti::oxts::read_oxts_file(&ox).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Parse {
                line: 1,
                kind: ParseKind::NotFinite { column: 3, .. },
                ..
            }
        ),
        "{e:?}"
    );
}

#[test]
fn velodyne_size_not_a_multiple_of_16() {
    let t = tempfile::tempdir().unwrap();
    let p = t.path().join("000000.bin");
    std::fs::write(&p, vec![0u8; 16 * 3 + 5]).unwrap();
    let e = time_to_label::kitti::velodyne::read_velodyne(&p).unwrap_err();
    match &e {
        Error::Velodyne { path, what } => {
            assert_eq!(path, &p);
            assert!(what.contains("53 bytes is not a multiple of 16"), "{what}");
        }
        other => panic!("{other:?}"),
    }
    // And a NaN coordinate names its record.
    let mut bytes = vec![0u8; 32];
    bytes[16..20].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&p, bytes).unwrap();
    let e = time_to_label::kitti::velodyne::read_velodyne(&p).unwrap_err();
    assert!(e.to_string().contains("record 1"), "{e}");
}

#[test]
fn missing_calibration_key() {
    let t = tempfile::tempdir().unwrap();
    let p = write(
        t.path(),
        "0000.txt",
        &CALIB.replace("Tr_velo_cam", "Tr_cam_velo"),
    );
    match Calib::read(&p) {
        Err(Error::MissingKey {
            path,
            key: "Tr_velo_to_cam",
            tried,
        }) => {
            assert_eq!(path, p);
            assert!(tried.contains("Tr_velo_cam"));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn frames_out_of_order() {
    let t = tempfile::tempdir().unwrap();
    let p = write(
        t.path(),
        "l.txt",
        &format!("{}\n{LINE}\n", LINE.replacen("0 0 Car", "5 0 Car", 1)),
    );
    match read_label_02(&p, None) {
        Err(Error::Parse {
            line: 2,
            kind:
                ParseKind::FramesOutOfOrder {
                    previous: 5,
                    found: 0,
                },
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn label_on_a_frame_the_sequence_does_not_have() {
    // A tracking sequence with 3 oxts packets and a label on frame 7.
    let t = tempfile::tempdir().unwrap();
    let root = t.path();
    write(root, "training/calib/0000.txt", CALIB);
    write(root, "training/oxts/0000.txt", &oxts_lines(3));
    write(
        root,
        "training/label_02/0000.txt",
        &format!("{LINE}\n{}\n", LINE.replacen("0 0 Car", "7 0 Car", 1)),
    );
    let ds = Dataset::open(root).unwrap();
    let seq = ds.sequence("0000").unwrap();
    match seq.ground_truth_all() {
        Err(Error::Parse {
            line: 2,
            kind:
                ParseKind::FrameOutOfRange {
                    frame: 7,
                    frames: 3,
                },
            path,
        }) => {
            assert!(path.ends_with("label_02/0000.txt"));
        }
        other => panic!("{other:?}"),
    }
    // `ttl info` reports it as a problem.
    let r = time_to_label::info::inspect(&ds);
    let problems: Vec<_> = r.problems().collect();
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(
        problems[0].contains("0000.txt:2: frame 7 is past the end"),
        "{}",
        problems[0]
    );
}

#[test]
fn missing_optional_inputs_turn_off_what_needs_them() {
    // Labels and calibration only: no oxts, no poses, no scans, no images.
    let t = tempfile::tempdir().unwrap();
    let root = t.path();
    write(root, "training/calib/0000.txt", CALIB);
    write(root, "training/label_02/0000.txt", &format!("{LINE}\n"));
    let ds = Dataset::open(root).unwrap();
    let seq = ds.sequence("0000").unwrap();
    let frame = seq.frame(FrameIdx(0));
    assert!(frame.points().unwrap().is_none());
    assert!(frame.image().unwrap().is_none());
    assert_eq!(frame.ground_truth().unwrap().len(), 1);
    let e = time_to_label::ego::sequence_poses(seq, time_to_label::ego::PoseSource::Oxts, None)
        .unwrap_err();
    assert!(e.to_string().contains("has no oxts"), "{e}");
    let r = time_to_label::info::inspect(&ds);
    assert_eq!(r.problems().count(), 0);
    // A detection set without a file for this sequence is "none", not a crash.
    let mut ds = ds;
    std::fs::create_dir_all(root.join("dets")).unwrap();
    ds.add_detections("empty", root.join("dets")).unwrap();
    let seq = ds.sequence("0000").unwrap();
    assert!(seq.detections(&ds.detection_sets[0]).unwrap().is_none());
}

#[test]
fn not_a_dataset() {
    let t = tempfile::tempdir().unwrap();
    let e = Dataset::open(t.path()).unwrap_err();
    assert!(e.to_string().contains("not a KITTI dataset"), "{e}");
}

/// `ttl info … | head`: the reader goes away before the output is written; the command ends
/// quietly (141, as SIGPIPE would) instead of printing a panic.
#[test]
fn a_closed_stdout_ends_quietly() {
    let sample = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/sample");
    let mut child = common::ttl()
        .args(["info", sample.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        matches!(out.status.code(), Some(0 | 1 | 141)),
        "{:?}: {err}",
        out.status
    );
}

/// A UTF-8 byte-order mark (Windows editors write one) is not part of the first line: the
/// label_02, oxts and detection readers take the file as without it.
#[test]
fn a_byte_order_mark_is_accepted() {
    use time_to_label::kitti::detections::{Detections, read_detections};
    use time_to_label::kitti::oxts::read_oxts_file;
    let t = tempfile::tempdir().unwrap();
    let bom = "\u{feff}";
    let plain = read_label_02(&write(t.path(), "a.txt", &format!("{LINE}\n")), None).unwrap();
    let marked = read_label_02(&write(t.path(), "b.txt", &format!("{bom}{LINE}\n")), None).unwrap();
    assert_eq!(plain, marked);
    let ox = read_oxts_file(&write(
        t.path(),
        "o.txt",
        &format!("{bom}{}", oxts_lines(2)),
    ))
    .unwrap();
    assert_eq!(ox.len(), 2);
    let det = format!("{bom}{LINE} 0.9\n");
    match read_detections(&write(t.path(), "d.txt", &det)).unwrap().1 {
        Detections::Boxes3d(v) => {
            assert_eq!(v.len(), 1);
            assert_eq!(v[0].score, Some(0.9));
        }
        other => panic!("{other:?}"),
    }
}

fn os(p: &Path) -> &std::ffi::OsStr {
    p.as_os_str()
}

/// `--force` redoes a finished sequence with the report as the commit point: the old
/// report is gone before the new labels are written, so a redo that fails leaves the
/// sequence unfinished (never new labels beside an old report counted as finished).
#[test]
fn a_forced_redo_that_fails_leaves_the_sequence_unfinished() {
    use time_to_label::pipeline::batch::{
        PosesChoice, fingerprints, finished_inputs, is_finished, refine_dataset,
    };
    use time_to_label::pipeline::{Mode, RefineConfig};
    let t = tempfile::tempdir().unwrap();
    let (root, det) = refinable(t.path(), 6);
    let ds = Dataset::open(&root).unwrap();
    let seqs = vec!["0000".to_string()];
    let cfg = RefineConfig {
        mode: Mode::None,
        ..Default::default()
    };
    let out = t.path().join("out");
    let inputs = fingerprints(&ds, &seqs, &det, &PosesChoice::Auto, &cfg).unwrap();
    refine_dataset(
        &ds,
        &seqs,
        &det,
        &PosesChoice::Auto,
        &cfg,
        &out,
        false,
        Some(&inputs),
    )
    .unwrap();
    assert_eq!(
        finished_inputs(&out, "0000"),
        Some(inputs.get("0000").cloned())
    );
    // The new report cannot be written (a folder in the way of its temporary file), while
    // the old one is still there and would say "finished".
    let blocker = out
        .join("report")
        .join(format!(".0000.json.tmp-{}", std::process::id()));
    std::fs::create_dir_all(&blocker).unwrap();
    let r = refine_dataset(
        &ds,
        &seqs,
        &det,
        &PosesChoice::Auto,
        &cfg,
        &out,
        false,
        Some(&inputs),
    );
    assert!(r.is_err());
    assert!(!is_finished(&out, "0000"), "a failed redo is not finished");
}

/// A resume compares the inputs: the same inputs skip, other inputs are refused (naming what
/// differs) and `--force` redoes; the run record says what the folder holds.
#[test]
fn a_resume_skips_only_what_the_same_inputs_made() {
    let t = tempfile::tempdir().unwrap();
    let (root, det) = refinable(t.path(), 6);
    let out = t.path().join("out");
    let base = [
        os(Path::new("refine")),
        os(&root),
        "--detections".as_ref(),
        os(&det),
        "--out".as_ref(),
        os(&out),
    ];
    let with = |extra: &[&str]| {
        let mut a: Vec<&std::ffi::OsStr> = base.to_vec();
        a.extend(extra.iter().map(|s| std::ffi::OsStr::new(*s)));
        common::ttl_out(&a)
    };
    assert!(with(&["--mode", "none"]).status.success());
    let again = with(&["--mode", "none"]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("1 sequences already finished"));
    let other = with(&[]);
    assert_eq!(other.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&other.stderr).contains("configuration differ"));
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(
        run["config"]["mode"], "none",
        "a refused resume leaves the record alone"
    );
    assert!(with(&["--force"]).status.success());
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["config"]["mode"], "temporal");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/0000.json")).unwrap())
            .unwrap();
    assert_eq!(report["config"]["mode"], "temporal");
    assert_eq!(report["inputs"]["sequence"], "0000");
}

/// `ttl merge` refuses shards made from other detections, and leaves no temporary folder.
#[test]
fn merge_checks_the_inputs_and_leaves_nothing_behind() {
    let t = tempfile::tempdir().unwrap();
    let (root, det) = refinable(t.path(), 6);
    let det2 = t.path().join("det2");
    std::fs::create_dir_all(&det2).unwrap();
    std::fs::copy(det.join("0000.txt"), det2.join("0000.txt")).unwrap();
    let shard = |d: &Path, i: &str, out: &Path| {
        let o = common::ttl_out(&[
            os(Path::new("refine")),
            os(&root),
            "--detections".as_ref(),
            os(d),
            "--out".as_ref(),
            os(out),
            "--mode".as_ref(),
            "none".as_ref(),
            "--shard".as_ref(),
            i.as_ref(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let (a, b) = (t.path().join("a"), t.path().join("b"));
    shard(&det, "0/2", &a);
    shard(&det2, "1/2", &b);
    let merged = t.path().join("m");
    let o = common::ttl_out(&[
        "merge".as_ref(),
        os(&a),
        os(&b),
        "--out".as_ref(),
        os(&merged),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("detections differ"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // The same detections: merged, with nothing else left beside it.
    let b2 = t.path().join("b2");
    shard(&det, "1/2", &b2);
    let o = common::ttl_out(&[
        "merge".as_ref(),
        os(&a),
        os(&b2),
        "--out".as_ref(),
        os(&merged),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let left: Vec<String> = std::fs::read_dir(t.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("merge-tmp"))
        .collect();
    assert!(left.is_empty(), "temporary folders left: {left:?}");
}

/// A calibration whose P2 cannot project is a problem `ttl info` lists (once, although the
/// oxts poses read it too) with exit code 1, and `ttl refine` stops on it: never a refinement
/// that silently gives no observation a lidar point.
#[test]
fn a_calibration_that_cannot_project_is_reported() {
    let t = tempfile::tempdir().unwrap();
    let (root, det) = refinable(t.path(), 6);
    let calib = root.join("training/calib/0000.txt");
    let text = std::fs::read_to_string(&calib).unwrap();
    let zero = text
        .lines()
        .map(|l| {
            if l.starts_with("P2") {
                "P2: 0 0 0 0 0 0 0 0 0 0 0 0".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&calib, zero).unwrap();
    let info = common::ttl_out(&["info".as_ref(), os(&root)]);
    let out = String::from_utf8_lossy(&info.stdout);
    assert_eq!(info.status.code(), Some(1), "{out}");
    assert_eq!(out.matches("the camera cannot project").count(), 1, "{out}");
    let refine = common::ttl_out(&[
        "refine".as_ref(),
        os(&root),
        "--detections".as_ref(),
        os(&det),
        "--out".as_ref(),
        os(&t.path().join("o")),
    ]);
    assert_eq!(refine.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refine.stderr).contains("the camera cannot project"));
}
