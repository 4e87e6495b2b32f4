//! The `ttl` binary end to end.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::common::{self, ttl};

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn info_on_the_shared_data_exits_zero() {
    let k = common::kitti();
    for sub in ["tracking", "object"] {
        let out = ttl().arg("info").arg(k.join(sub)).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{sub}: {text}");
        assert!(text.contains("no problems found"), "{text}");
    }
}

#[test]
fn info_exits_one_on_problems() {
    let t = tempfile::tempdir().unwrap();
    let lbl = t.path().join("training/label_02");
    std::fs::create_dir_all(&lbl).unwrap();
    std::fs::write(lbl.join("0000.txt"), "0 0 Car 0 0 nope\n").unwrap();
    let out = ttl().arg("info").arg(t.path()).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("0000.txt:1: expected 17 or 18"), "{text}");
}

#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn poses_json_has_the_documented_shape() {
    let k = common::kitti();
    let t = tempfile::tempdir().unwrap();
    for (source, seq) in [("oxts", "0000"), ("poses", "0005")] {
        let out_path = t.path().join(format!("{source}.json"));
        let out = ttl()
            .args(["poses"])
            .arg(k.join("tracking"))
            .args(["--seq", seq, "--source", source, "--json"])
            .arg(&out_path)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
        assert_eq!(v["source"], source);
        let frames = v["frames"].as_array().unwrap();
        assert_eq!(frames[0]["frame"], 0);
        let m = frames[0]["T_cam0_cami"].as_array().unwrap();
        assert_eq!(m.len(), 16);
        // frame 0 is the identity
        for (i, x) in m.iter().enumerate() {
            let want = if i % 5 == 0 { 1.0 } else { 0.0 };
            assert!((x.as_f64().unwrap() - want).abs() < 1e-6, "{source}: {m:?}");
        }
        if seq == "0000" {
            assert_eq!(frames.len(), 154);
        }
    }
    // A missing sequence is a clear error, exit 2.
    let out = ttl()
        .args(["poses"])
        .arg(k.join("tracking"))
        .args(["--seq", "0099", "--json", "x.json"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no sequence 0099"));
}
