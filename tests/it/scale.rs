//! Scale-out: sharded, resumable `ttl refine` and `ttl merge`; refine outputs survive SIGKILL
//! (per sequence complete or absent).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common;

use std::path::Path;

fn refine(root: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let det = root.join("training/detections");
    let mut a = vec![
        "refine",
        root.to_str().unwrap(),
        "--detections",
        det.to_str().unwrap(),
        "--mode",
        "none",
        "--out",
        out.to_str().unwrap(),
    ];
    a.extend_from_slice(extra);
    common::ttl_out(&a)
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn shard_merge_round_trip_equals_one_run() {
    let root = common::multi_sequence_dataset(5, 12);
    let tmp = tempfile::tempdir().unwrap();
    let whole = tmp.path().join("whole");
    let o = refine(&root, &whole, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut shard_dirs = Vec::new();
    let mut counts = Vec::new();
    for i in 0..3 {
        let d = tmp.path().join(format!("shard{i}"));
        let o = refine(&root, &d, &["--shard", &format!("{i}/3")]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        counts.push(std::fs::read_dir(d.join("label_02")).unwrap().count());
        shard_dirs.push(d);
    }
    assert_eq!(counts, vec![2, 2, 1], "sequences 0,3 / 1,4 / 2");
    let merged = tmp.path().join("merged");
    let mut a: Vec<&str> = vec!["merge"];
    a.extend(shard_dirs.iter().map(|d| d.to_str().unwrap()));
    a.extend(["--out", merged.to_str().unwrap()]);
    let o = common::ttl_out(&a);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        files(&merged.join("label_02")),
        files(&whole.join("label_02"))
    );
    assert_eq!(files(&merged.join("report")).len(), 5);
    // A missing shard, a doubled shard, an existing merge: refused.
    let o = common::ttl_out(&[
        "merge",
        shard_dirs[0].to_str().unwrap(),
        shard_dirs[1].to_str().unwrap(),
        "--out",
        tmp.path().join("m2").to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("shards missing: 2/3"));
    let o = common::ttl_out(&[
        "merge",
        shard_dirs[0].to_str().unwrap(),
        shard_dirs[0].to_str().unwrap(),
        shard_dirs[1].to_str().unwrap(),
        shard_dirs[2].to_str().unwrap(),
        "--out",
        tmp.path().join("m3").to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("given twice"));
    let o = common::ttl_out(&a);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    // An unfinished sequence in a shard is caught.
    std::fs::remove_file(shard_dirs[2].join("report/0002.json")).unwrap();
    let mut a2 = a.clone();
    a2.push("--force");
    let o = common::ttl_out(&a2);
    assert!(String::from_utf8_lossy(&o.stderr).contains("0002 of shard 2/3 is not finished"));
}

#[test]
fn refine_is_resumable() {
    let root = common::multi_sequence_dataset(5, 12);
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    assert!(refine(&root, &out, &[]).status.success());
    let o = refine(&root, &out, &[]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("5 sequences already finished"), "{text}");
    assert!(text.contains("0 sequences refined"), "{text}");
    std::fs::remove_file(out.join("report/0003.json")).unwrap();
    let o = refine(&root, &out, &[]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("4 sequences already finished") && text.contains("1 sequences refined"),
        "{text}"
    );
    let o = refine(&root, &out, &["--force"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("5 sequences refined"));
}

#[test]
fn a_killed_refine_leaves_each_sequence_complete_or_absent() {
    use time_to_label::kitti::labels::read_label_02;
    use time_to_label::pipeline::refine::RefineReport;
    let root = common::multi_sequence_dataset(5, 12);
    let det = root.join("training/detections");
    // One run uninterrupted, timed: the kills are drawn over 1.5 times its length, so some
    // land before any sequence is finished and some after, however loaded the machine is.
    let timed = tempfile::tempdir().unwrap();
    let t0 = std::time::Instant::now();
    let o = common::ttl()
        .args([
            "refine",
            root.to_str().unwrap(),
            "--detections",
            det.to_str().unwrap(),
        ])
        .args(["--mode", "none", "--out"])
        .arg(timed.path().join("out"))
        .output()
        .unwrap();
    assert!(o.status.success());
    let span_ms = (t0.elapsed().as_millis() as u64 * 3 / 2).max(1);
    let (mut none_finished, mut some_finished) = (0, 0);
    let mut rng: u64 = 0x2545_f491_4f6c_dd1d;
    for i in 0..100 {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        let mut child = common::ttl()
            .args([
                "refine",
                root.to_str().unwrap(),
                "--detections",
                det.to_str().unwrap(),
                "--mode",
                "none",
                "--out",
                out.to_str().unwrap(),
            ])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        common::xorshift(&mut rng);
        std::thread::sleep(std::time::Duration::from_millis(rng % span_ms));
        let _ = child.kill();
        child.wait().unwrap();
        let reports: Vec<_> = std::fs::read_dir(out.join("report"))
            .map(|rd| rd.map(|e| e.unwrap()).collect())
            .unwrap_or_default();
        if reports
            .iter()
            .all(|e| e.file_name().to_string_lossy().starts_with('.'))
        {
            none_finished += 1;
        } else {
            some_finished += 1;
        }
        for e in reports {
            let p = e.path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.starts_with('.') {
                continue; // a temporary file of an interrupted write
            }
            let r: RefineReport = serde_json::from_str(&std::fs::read_to_string(&p).unwrap())
                .unwrap_or_else(|e| panic!("kill {i}: {name}: {e}"));
            let labels = read_label_02(
                &out.join("label_02").join(format!("{}.txt", r.sequence)),
                None,
            )
            .unwrap_or_else(|e| {
                panic!("kill {i}: the report of {} has no labels: {e}", r.sequence)
            });
            let tracked: usize = r.tracks.iter().map(|t| t.observations.len()).sum();
            assert_eq!(
                labels.len(),
                tracked + r.untracked_detections,
                "kill {i}: {}",
                r.sequence
            );
        }
    }
    eprintln!("100 kills: {none_finished} before any sequence finished, {some_finished} after");
    assert!(
        none_finished > 0 && some_finished > 0,
        "the kills did not span the run: {none_finished} / {some_finished}"
    );
}

#[test]
fn the_slurm_array_script_shards_and_merges() {
    let root = common::multi_sequence_dataset(5, 12);
    let tmp = tempfile::tempdir().unwrap();
    let bin = Path::new(env!("CARGO_BIN_EXE_ttl"))
        .parent()
        .unwrap()
        .to_path_buf();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/slurm-refine.sh");
    for i in 0..2 {
        let o = std::process::Command::new("bash")
            .arg(&script)
            .args([
                root.to_str().unwrap(),
                root.join("training/detections").to_str().unwrap(),
                tmp.path().to_str().unwrap(),
            ])
            .env("PATH", &path)
            .env("N", "2")
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .env("TTL_REFINE_ARGS", "--mode none")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let o = common::ttl_out(&[
        "merge",
        tmp.path().join("shard-0-of-2").to_str().unwrap(),
        tmp.path().join("shard-1-of-2").to_str().unwrap(),
        "--out",
        tmp.path().join("merged").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read_dir(tmp.path().join("merged/label_02"))
            .unwrap()
            .count(),
        5
    );
}

/// Monocular detections of four real tracking sequences (ORB-SLAM3 poses, the `runs` noise
/// model's per-car depth bias): the detector's depth-scale spread is measured over all four
/// and written into every report's configuration, and the shards of the run (and a resumed
/// run) refine with that same value, so merged shards equal one run.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn shards_of_a_monocular_run_share_its_depth_scales() {
    let tracking = common::kitti().join("tracking");
    let tmp = tempfile::tempdir().unwrap();
    let det = tmp.path().join("det");
    let gt = tracking.join("training/label_02");
    common::ttl_ok(&[
        "perturb",
        "--gt",
        gt.to_str().unwrap(),
        "--out",
        det.to_str().unwrap(),
        "--noise-model",
        "runs",
    ]);
    let run = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "refine",
            tracking.to_str().unwrap(),
            "--detections",
            det.to_str().unwrap(),
            "--seq",
            "0001,0002,0005,0007",
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        common::ttl_ok(&a)
    };
    let whole = tmp.path().join("whole");
    let said = run(&whole, &[]);
    let spread = |dir: &Path, seq: &str| -> Option<f64> {
        let r: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(format!("report/{seq}.json"))).unwrap())
                .unwrap();
        r["config"]["static_depth_scale_spread"].as_f64()
    };
    let s = spread(&whole, "0001").expect("the spread measured over the run");
    // The model's per-car bias is uniform in magnitude on 0–10 %: σ ≈ 0.058.
    assert!((0.03..0.09).contains(&s), "{s}");
    // The scale its static cars share under the ORB-SLAM3 poses, one for the run.
    let common = |dir: &Path, seq: &str| -> Option<f64> {
        let r: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(format!("report/{seq}.json"))).unwrap())
                .unwrap();
        r["config"]["static_depth_scale_common"]["ego_poses_orbslam3_stereo"].as_f64()
    };
    let c = common(&whole, "0001").expect("the common scale measured over the run");
    assert!((-0.06..0.0).contains(&c), "{c}");
    let line = format!(
        "the static cars of the sequences with ego_poses_orbslam3_stereo poses share a depth scale of {:+.1} %",
        100.0 * c
    );
    assert!(said.contains(&line), "{said}");
    for q in ["0002", "0005", "0007"] {
        assert_eq!(spread(&whole, q), Some(s));
        assert_eq!(common(&whole, q), Some(c));
    }
    let mut shards = Vec::new();
    for i in 0..2 {
        let d = tmp.path().join(format!("shard{i}"));
        run(&d, &["--shard", &format!("{i}/2")]);
        shards.push(d);
    }
    let merged = tmp.path().join("merged");
    common::ttl_ok(&[
        "merge",
        shards[0].to_str().unwrap(),
        shards[1].to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert_eq!(
        files(&merged.join("label_02")),
        files(&whole.join("label_02"))
    );
    // A resumed run that redoes one sequence measures the same spread over all four.
    std::fs::remove_file(whole.join("report/0005.json")).unwrap();
    let before = files(&whole.join("label_02"));
    run(&whole, &[]);
    assert_eq!(spread(&whole, "0005"), Some(s));
    assert_eq!(common(&whole, "0005"), Some(c));
    assert_eq!(files(&whole.join("label_02")), before);
}
