//! Worker faults: an error or a panic inside the refinement is reported, the session is
//! untouched and the app keeps working; the same from the command line. Exports survive
//! SIGKILL (complete or absent).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::app_harness;
use crate::common;

use app_harness::*;
use std::sync::atomic::Ordering;
use time_to_label::app::worker::FAULT;

#[test]
fn a_panicking_refinement_is_reported_and_the_app_keeps_working() {
    let root = common::demo_sequence(5, 20);
    let sessions = tempfile::tempdir().unwrap();
    FAULT.store(2, Ordering::Relaxed);
    let mut h = harness(options(&root, sessions.path()));
    step_until(
        &mut h,
        std::time::Duration::from_secs(120),
        std::time::Duration::from_millis(100),
        "no failure reported",
        |a| a.loaded().is_some_and(|l| l.worker_error.is_some()),
    );
    h.run_steps(2);
    let l = h.state().loaded().unwrap();
    assert!(
        l.model.errors.iter().any(|e| e.contains("panicked")),
        "{:?}",
        l.model.errors
    );
    assert!(l.model.session.is_none());
    // The app's lock of the session (a hidden `.NAME.lock`) is there; no session is.
    assert_eq!(
        std::fs::read_dir(sessions.path())
            .map(|r| {
                r.filter(|e| {
                    let e = e.as_ref().unwrap();
                    !e.file_name().to_string_lossy().ends_with(".lock")
                })
                .count()
            })
            .unwrap_or(0),
        0,
        "no session written"
    );
    // Still working: frames step, and a second run without the fault succeeds.
    key(&mut h, egui::Modifiers::NONE, egui::Key::ArrowRight);
    assert_eq!(h.state().loaded().unwrap().model.frame, 1);
    FAULT.store(1, Ordering::Relaxed);
    h.state_mut().refine_all();
    step_until(
        &mut h,
        std::time::Duration::from_secs(120),
        std::time::Duration::from_millis(100),
        "the injected fault was not reported",
        |a| {
            a.loaded()
                .unwrap()
                .worker_error
                .as_deref()
                .is_some_and(|e| e.contains("injected fault"))
        },
    );
    FAULT.store(0, Ordering::Relaxed);
    h.state_mut().refine_all();
    settle(&mut h);
    assert!(h.state().loaded().unwrap().model.session.is_some());
}

#[test]
fn cli_reports_injected_faults_and_writes_nothing_partial() {
    let root = common::demo_sequence(5, 20);
    for (fault, says) in [("error", "injected fault"), ("panic", "panicked")] {
        let out = tempfile::tempdir().unwrap();
        let o = common::ttl()
            .env("TTL_INJECT_FAULT", fault)
            .args([
                "refine",
                root.to_str().unwrap(),
                "--detections",
                root.join("training/detections").to_str().unwrap(),
                "--mode",
                "none",
                "--out",
                out.path().to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(says) && err.contains("0000"), "{err}");
        assert!(!out.path().join("report/0000.json").exists());
    }
}

#[test]
fn a_killed_export_is_complete_or_absent() {
    use time_to_label::pipeline::config::{Mode, RefineConfig};
    use time_to_label::pipeline::refine::refine_sequence;
    use time_to_label::review::export::read_export;
    use time_to_label::review::source::ReviewSource;
    use time_to_label::review::{Action, Session};
    let root = common::demo_sequence(5, 20);
    let src = ReviewSource::open(&root, None, None, &Default::default()).unwrap();
    let cfg = RefineConfig {
        mode: Mode::None,
        ..Default::default()
    };
    let r = refine_sequence(&src.refine_input(&cfg).unwrap(), &cfg).unwrap();
    let mut s = Session::new(src.key(), cfg, src.frames, &r);
    let ids: Vec<_> = s.tracks.iter().map(|t| t.id()).collect();
    for t in ids {
        s.decisions.apply(Action::Accept { track: t }, 1);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.json");
    s.save(
        &path,
        &time_to_label::review::session::SessionLock::acquire(&path, "a test").unwrap(),
    )
    .unwrap();
    // One export uninterrupted, timed: the kills are drawn over 1.5 times its length, so
    // some land before it is done and some after, however loaded the machine is.
    let t0 = std::time::Instant::now();
    let timed = common::ttl()
        .args(["export", path.to_str().unwrap(), "--out"])
        .arg(dir.path().join("timed"))
        .output()
        .unwrap();
    assert!(timed.status.success());
    let span_us = (t0.elapsed().as_micros() as u64 * 3 / 2).max(1);
    let mut rng: u64 = 0x1234_5678_9abc_def1;
    let (mut complete, mut absent) = (0, 0);
    for i in 0..100 {
        let out = dir.path().join(format!("export{i}"));
        let mut child = common::ttl()
            .args([
                "export",
                path.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        common::xorshift(&mut rng);
        std::thread::sleep(std::time::Duration::from_micros(rng % span_us));
        let _ = child.kill();
        child.wait().unwrap();
        if out.exists() {
            let (man, labels) =
                read_export(&out).unwrap_or_else(|e| panic!("kill {i}: partial export: {e}"));
            assert_eq!(labels.len(), man.boxes, "kill {i}");
            assert_eq!(
                std::fs::read_dir(out.join("label_2")).unwrap().count() as u32,
                man.frames
            );
            complete += 1;
        } else {
            absent += 1;
        }
    }
    eprintln!("100 kills during export: {complete} complete, {absent} absent, 0 partial");
    // The kill times span the export: both outcomes happen (else the test shows nothing).
    assert!(
        complete > 0 && absent > 0,
        "{complete} complete, {absent} absent: the kills did not span the export"
    );
}
