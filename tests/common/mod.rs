//! Helpers shared by the integration tests.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(dead_code)]

use std::path::PathBuf;

/// The shared KITTI data. Tests that call it carry
/// `#[cfg_attr(not(shared_kitti), ignore = "…")]`: `build.rs` sets `shared_kitti` when the
/// data is beside the clone, so without it they show as ignored, never as passed; with it a
/// missing file fails the test.
pub fn kitti() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti")
}

/// The q-quantile (0..1) of `v` (sorted copy, nearest rank).
pub fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// This test process's folder for datasets shared by its tests:
/// `target/tmp/shared-PID`. The folders of test processes that are gone are removed on
/// first use, so nothing is left behind beyond the processes still running.
pub fn process_dir() -> PathBuf {
    use std::sync::OnceLock;
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        // Only where /proc tells which processes live (elsewhere stale folders stay).
        let proc_known = std::path::Path::new("/proc/self").exists();
        if let Some(rd) = std::fs::read_dir(&base).ok().filter(|_| proc_known) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if let Some(pid) = name.strip_prefix("shared-")
                    && !std::path::Path::new("/proc").join(pid).exists()
                {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let d = base.join(format!("shared-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    })
    .clone()
}

/// Writes a private demo sequence (seed, frames, default noise) into `dir`.
pub fn write_demo_at(dir: &std::path::Path, seed: u64, frames: usize) {
    let space = time_to_label::shape::ShapeSpace::builtin().unwrap();
    let cfg = time_to_label::scene::DemoConfig {
        seed,
        frames,
        ..Default::default()
    };
    time_to_label::scene::write_demo(dir, &cfg, &space).unwrap();
}

/// A small demo sequence (seed, frames) written once per test process under
/// [`process_dir`]; returns its root. Tests only read it.
pub fn demo_sequence(seed: u64, frames: usize) -> PathBuf {
    use std::sync::Mutex;
    static MADE: Mutex<Vec<(u64, usize, PathBuf)>> = Mutex::new(Vec::new());
    let mut made = MADE.lock().unwrap();
    if let Some((_, _, p)) = made.iter().find(|(s, f, _)| *s == seed && *f == frames) {
        return p.clone();
    }
    let dir = process_dir().join(format!("demo-{seed}-{frames}"));
    write_demo_at(&dir, seed, frames);
    made.push((seed, frames, dir.clone()));
    dir
}

/// A dataset of `n` short demo sequences `0000`, `0001`, … (seed k + 100, `frames` each),
/// written once per test process under [`process_dir`].
pub fn multi_sequence_dataset(n: usize, frames: usize) -> PathBuf {
    use std::sync::Mutex;
    static MADE: Mutex<Vec<(usize, usize, PathBuf)>> = Mutex::new(Vec::new());
    let mut made = MADE.lock().unwrap();
    if let Some((_, _, p)) = made.iter().find(|(a, b, _)| *a == n && *b == frames) {
        return p.clone();
    }
    let dir = process_dir().join(format!("multi-{n}-{frames}"));
    let space = time_to_label::shape::ShapeSpace::builtin().unwrap();
    for k in 0..n {
        let cfg = time_to_label::scene::DemoConfig {
            seed: 100 + k as u64,
            frames,
            parked: 8,
            moving: 3,
            sequence: format!("{k:04}"),
            ..Default::default()
        };
        time_to_label::scene::write_demo(&dir, &cfg, &space).unwrap();
    }
    made.push((n, frames, dir.clone()));
    dir
}

/// A xorshift64 step: cheap, seeded randomness for the kill tests' timings.
pub fn xorshift(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

/// A tracking-style calibration file.
pub const CALIB: &str = "P0: 721.5 0 609.5 0 0 721.5 172.8 0 0 0 1 0\n\
P1: 721.5 0 609.5 -387.5 0 721.5 172.8 0 0 0 1 0\n\
P2: 721.5 0 609.5 44.8 0 721.5 172.8 0.21 0 0 1 0.0027\n\
P3: 721.5 0 609.5 -339.5 0 721.5 172.8 2.19 0 0 1 0.0027\n\
R_rect 0.9999 0.0098 -0.0074 -0.0098 0.9999 -0.0042 0.0074 0.0043 0.9999\n\
Tr_velo_cam 0.0075 -0.9999 -0.0006 -0.0040 0.0148 0.0007 -0.9998 -0.0763 0.9998 0.0075 0.0148 -0.2717\n\
Tr_imu_velo 0.9999 0.0007 -0.0020 -0.8086 -0.0007 0.9998 -0.0148 0.3195 0.0020 0.0148 0.9998 -0.7997\n";

/// One valid label_02 line.
pub const LINE: &str =
    "0 0 Car 0 0 -1.79 296.74 161.75 455.22 292.37 2.00 1.82 4.43 -4.55 1.85 13.41 -2.11";

/// One oxts packet line.
pub const OXTS: &str = "49.011 8.4228 112.8 0.02 0.00001 -1.22 -3.3 1.1 3.5 0.03 -0.03 -0.29 0.03 9.99 -0.30 -0.19 9.99 -0.01 0.02 0.14 -0.01 0.02 0.14 0.49 0.06 4 10 4 4 0";

/// A tracking root `DIR/ds` with `frames` frames (calibration, oxts, one ground-truth line)
/// and a detections folder `DIR/det` holding one car seen on every frame.
pub fn refinable_root(d: &std::path::Path, frames: usize) -> (PathBuf, PathBuf) {
    let write = |rel: &str, text: String| {
        let p = d.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    };
    write("ds/training/calib/0000.txt", CALIB.to_string());
    write("ds/training/label_02/0000.txt", format!("{LINE}\n"));
    write(
        "ds/training/oxts/0000.txt",
        (0..frames).map(|_| format!("{OXTS}\n")).collect(),
    );
    write(
        "det/0000.txt",
        (0..frames)
            .map(|f| {
                format!(
                    "{} 0.9\n",
                    LINE.replacen("0 0 Car", &format!("{f} -1 Car"), 1)
                )
            })
            .collect(),
    );
    (d.join("ds"), d.join("det"))
}

/// The `ttl` binary this test build made, ready for arguments: the one way the tests run it.
pub fn ttl() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_ttl"))
}

/// Runs `ttl ARGS…` to the end and returns what it did (status, standard output and error).
pub fn ttl_out<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> std::process::Output {
    ttl().args(args).output().unwrap()
}

/// Runs `ttl ARGS…`, requires success (the message names the arguments and the error), and
/// returns its standard output.
pub fn ttl_ok<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> String {
    let o = ttl_out(args);
    let shown: Vec<_> = args.iter().map(|a| a.as_ref().to_string_lossy()).collect();
    assert!(
        o.status.success(),
        "{shown:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}
