//! The review workflow: overrides re-refined live, keyboard decisions, undo/redo, sessions
//! that survive quitting, damage and SIGKILL, and the export.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::app_harness;
use crate::common;

use app_harness::*;
use egui::{Key, Modifiers};
use std::path::{Path, PathBuf};
use time_to_label::kitti::TrackId;
use time_to_label::pipeline::config::RefineConfig;
use time_to_label::pipeline::motion::MotionState;
use time_to_label::pipeline::refine::refine_sequence;
use time_to_label::review::export::{accepted_labels, export_session, read_export};
use time_to_label::review::session::{Opened, open_session};
use time_to_label::review::source::ReviewSource;
use time_to_label::review::{Action, Session, Verdict};

/// The demo the review tests open: seed 4, 40 frames (no other test uses it).
fn demo() -> PathBuf {
    common::demo_sequence(4, 40)
}

type H = egui_kittest::Harness<'static, time_to_label::app::TtlApp>;

fn session_of(h: &H) -> Session {
    h.state().loaded().unwrap().model.session.clone().unwrap()
}

/// Waits until no track is being re-refined.
fn wait_refined(h: &mut H) {
    step_until(
        h,
        std::time::Duration::from_secs(60),
        std::time::Duration::from_millis(100),
        "re-refinement did not finish",
        |a| a.loaded().unwrap().model.refining_tracks.is_empty(),
    );
    h.run_steps(2);
}

/// Ground-plane world positions of a track's refined boxes.
fn world_positions(h: &H, t: TrackId) -> Vec<[f64; 2]> {
    h.state().loaded().unwrap().model.profiles[&t]
        .smoothed
        .clone()
}

fn spread(p: &[[f64; 2]]) -> f64 {
    let n = p.len() as f64;
    let (mx, mz) = (
        p.iter().map(|q| q[0]).sum::<f64>() / n,
        p.iter().map(|q| q[1]).sum::<f64>() / n,
    );
    p.iter()
        .map(|q| ((q[0] - mx).powi(2) + (q[1] - mz).powi(2)).sqrt())
        .fold(0.0, f64::max)
}

#[test]
fn overriding_a_moving_track_to_static_re_refines_it() {
    let sessions = tempfile::tempdir().unwrap();
    let mut h = harness(options(&demo(), sessions.path()));
    settle(&mut h);
    let s = session_of(&h);
    let t = s
        .tracks
        .iter()
        .filter(|t| t.report.state == MotionState::Moving && t.report.observations.len() >= 10)
        .max_by(|a, b| {
            a.report
                .evidence
                .distance
                .total_cmp(&b.report.evidence.distance)
        })
        .map(|t| t.id())
        .expect("a moving track");
    let before = spread(&world_positions(&h, t));
    assert!(before > 3.0, "it moves");
    h.state_mut()
        .apply(time_to_label::app::model::ViewEvent::Select(Some(t)));
    h.run_steps(2);
    key(&mut h, Modifiers::NONE, Key::S);
    assert!(
        h.state()
            .loaded()
            .unwrap()
            .model
            .refining_tracks
            .contains(&t)
    );
    wait_refined(&mut h);
    let l = h.state().loaded().unwrap();
    let tr = l.model.session.as_ref().unwrap().track(t).unwrap().clone();
    assert_eq!(tr.report.state, MotionState::Static, "re-refined as static");
    assert_eq!(
        tr.report.evidence.state,
        MotionState::Moving,
        "the classifier's word is kept"
    );
    // The temporal term now pulls every box towards one world position (a reviewer's static
    // is one place: no `static_drift`); where the lidar term is absent (too few points) the
    // box sits exactly there. Where there is lidar, the Chamfer term still pulls each box
    // towards its own scan.
    let old = s.track(t).unwrap();
    let changed = tr
        .report
        .observations
        .iter()
        .zip(&old.report.observations)
        .filter(|(a, b)| a.refined != b.refined)
        .count();
    let positions = world_positions(&h, t);
    let temporal_only: Vec<[f64; 2]> = tr
        .report
        .observations
        .iter()
        .zip(&positions)
        .filter(|(o, _)| o.loss_after.chamfer.is_none())
        .map(|(_, p)| *p)
        .collect();
    // Measured on this demo: 35 of 40 boxes re-refined, 5 without lidar, the spread
    // 22.4 m → 17.9 m (the lidar term keeps the others on their scans).
    let after = spread(&positions);
    eprintln!(
        "{changed} boxes re-refined; spread {before:.2} m → {after:.2} m ({} without lidar)",
        temporal_only.len()
    );
    assert!(
        changed * 10 >= tr.report.observations.len() * 8,
        "{changed} of {} boxes re-refined",
        tr.report.observations.len()
    );
    assert!(
        temporal_only.len() >= 3,
        "{} without lidar",
        temporal_only.len()
    );
    assert!(spread(&temporal_only) < 1e-6, "{temporal_only:?}");
    assert!(after < 0.9 * before, "spread {before:.2} m → {after:.2} m");
    let secs = l.refine_seconds.unwrap();
    eprintln!("re-refinement of one track: {secs:.3} s (debug build)");
}

#[test]
fn keyboard_accept_reject_auto_advance_undo_redo() {
    let sessions = tempfile::tempdir().unwrap();
    let mut h = harness(options(&demo(), sessions.path()));
    settle(&mut h);
    // The queue starts selected, the cursor on the track: the first key acts on it.
    let m = &h.state().loaded().unwrap().model;
    let first = m
        .selected
        .expect("the first queued track is selected on open");
    assert_eq!(first, m.queue[0].track);
    let t = m.session.as_ref().unwrap().track(first).unwrap();
    assert!(t.report.observations.iter().any(|o| o.frame.0 == m.frame));
    key(&mut h, Modifiers::NONE, Key::A);
    let m = &h.state().loaded().unwrap().model;
    assert_eq!(m.verdict(first), Verdict::Accepted);
    let second = m.selected.unwrap();
    assert_ne!(
        second, first,
        "auto-advance to the next track that needs a look"
    );
    key(&mut h, Modifiers::NONE, Key::R);
    let third = h.state().loaded().unwrap().model.selected.unwrap();
    assert_eq!(
        h.state().loaded().unwrap().model.verdict(second),
        Verdict::Rejected
    );
    key(&mut h, Modifiers::NONE, Key::M);
    wait_refined(&mut h);
    key(&mut h, Modifiers::NONE, Key::X);
    let frame = h.state().loaded().unwrap().model.frame;
    let m = &h.state().loaded().unwrap().model;
    assert_eq!(m.decision(third).state, Some(MotionState::Moving));
    assert!(m.box_rejected(third, frame));
    assert_eq!(m.progress().0, 2);
    // Undo everything, one by one.
    for _ in 0..4 {
        key(&mut h, Modifiers::COMMAND, Key::Z);
    }
    wait_refined(&mut h);
    let s = session_of(&h);
    assert_eq!(s.decisions.touched().count(), 0, "all undone");
    // Redo two.
    key(&mut h, Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
    key(&mut h, Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
    let m = &h.state().loaded().unwrap().model;
    assert_eq!(m.verdict(first), Verdict::Accepted);
    assert_eq!(m.verdict(second), Verdict::Rejected);
    assert_eq!(m.decision(third).state, None);
}

#[test]
fn quitting_and_reopening_restores_every_decision() {
    let sessions = tempfile::tempdir().unwrap();
    let decisions;
    {
        let mut h = harness(options(&demo(), sessions.path()));
        settle(&mut h);
        key(&mut h, Modifiers::NONE, Key::K);
        key(&mut h, Modifiers::NONE, Key::A);
        key(&mut h, Modifiers::NONE, Key::U);
        wait_refined(&mut h);
        key(&mut h, Modifiers::NONE, Key::R);
        wait_saved(&mut h);
        decisions = session_of(&h).decisions;
        assert!(decisions.touched().count() >= 2);
    }
    let mut h = harness(options(&demo(), sessions.path()));
    settle(&mut h);
    assert!(
        h.state().loaded().unwrap().refine_seconds.is_none(),
        "reopening a session runs no refinement"
    );
    let s = session_of(&h);
    assert_eq!(
        s.decisions, decisions,
        "every decision, with undo history, is back"
    );
    assert!(h.state().loaded().unwrap().model.errors.is_empty());
}

/// A saved session of the review demo, made with the library (no app); the refinement is
/// computed once per test process.
fn saved_session(dir: &Path) -> (Session, PathBuf) {
    static REFINED: std::sync::OnceLock<Session> = std::sync::OnceLock::new();
    let base = REFINED.get_or_init(|| {
        let src = ReviewSource::open(&demo(), None, None, &Default::default()).unwrap();
        let cfg = RefineConfig::default();
        let input = src.refine_input(&cfg).unwrap();
        let r = refine_sequence(&input, &cfg).unwrap();
        Session::new(src.key(), cfg, src.frames, &r)
    });
    let mut s = base.clone();
    let ids: Vec<TrackId> = s.tracks.iter().map(|t| t.id()).collect();
    for (k, t) in ids.iter().enumerate() {
        let a = if k % 3 == 2 {
            Action::Reject { track: *t }
        } else {
            Action::Accept { track: *t }
        };
        s.decisions.apply(a, 1_000 + k as u64);
    }
    s.decisions.apply(
        Action::RejectBox {
            track: ids[0],
            frame: s.tracks[0].report.observations[0].frame,
        },
        5_000,
    );
    let path = dir.join(s.key.file_name());
    s.save(
        &path,
        &time_to_label::review::session::SessionLock::acquire(&path, "a test").unwrap(),
    )
    .unwrap();
    (s, path)
}

#[test]
fn a_damaged_or_newer_session_is_reported_and_kept() {
    let sessions = tempfile::tempdir().unwrap();
    let (_, path) = saved_session(sessions.path());
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let mut h = harness(options(&demo(), sessions.path()));
    settle(&mut h);
    let errors = h.state().loaded().unwrap().model.errors.clone();
    assert!(
        errors
            .iter()
            .any(|e| e.contains("could not be read") && e.contains("kept at")),
        "{errors:?}"
    );
    drop(h);
    let kept: Vec<PathBuf> = std::fs::read_dir(sessions.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().contains(".damaged-"))
        .collect();
    assert_eq!(kept.len(), 1);
    assert_eq!(
        std::fs::read(&kept[0]).unwrap(),
        &bytes[..bytes.len() / 2],
        "kept as it was"
    );
    // A session from a newer version.
    let dir2 = tempfile::tempdir().unwrap();
    let (s, p2) = saved_session(dir2.path());
    let mut v: serde_json::Value = serde_json::to_value(&s).unwrap();
    v["version"] = 99.into();
    std::fs::write(&p2, v.to_string()).unwrap();
    match open_session(&p2).unwrap() {
        Opened::SetAside { kept, error } => {
            assert!(error.contains("newer"), "{error}");
            assert!(kept.is_file());
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn export_writes_exactly_the_accepted_boxes() {
    let sessions = tempfile::tempdir().unwrap();
    let (s, path) = saved_session(sessions.path());
    let out = tempfile::tempdir().unwrap();
    let dest = out.path().join("export");
    let o = common::ttl()
        .args([
            "export",
            path.to_str().unwrap(),
            "--out",
            dest.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (man, labels) = read_export(&dest).unwrap();
    let expected = accepted_labels(&s, &path).unwrap();
    assert!(!expected.is_empty());
    let lines = |v: &[time_to_label::kitti::Label]| {
        v.iter()
            .map(|l| l.to_line(time_to_label::kitti::LabelFormat::Tracking))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        lines(&labels),
        lines(&expected),
        "exactly the accepted boxes"
    );
    assert_eq!(man.boxes, expected.len());
    let accepted = s.tracks.len() - s.tracks.len() / 3;
    assert_eq!(man.tracks_per_verdict[0], accepted);
    // One rejected box is left out.
    let all: usize = s
        .tracks
        .iter()
        .filter(|t| s.decisions.get(t.id()).verdict == Verdict::Accepted)
        .map(|t| t.labels.len())
        .sum();
    assert_eq!(expected.len(), all - 1);
    let n2 = std::fs::read_dir(dest.join("label_2")).unwrap().count();
    assert_eq!(n2 as u32, s.frames);
    // label_2 holds the same boxes, frame by frame.
    let mut from2 = 0;
    for f in 0..s.frames {
        let p = dest.join("label_2").join(format!("{f:06}.txt"));
        from2 += time_to_label::kitti::labels::read_label_2(&p)
            .unwrap()
            .len();
    }
    assert_eq!(from2, expected.len());
    // Again: refused without --force, done with it.
    assert!(export_session(&s, &path, &dest, false, 1).is_err());
    export_session(&s, &path, &dest, true, 2).unwrap();
    assert_eq!(read_export(&dest).unwrap().0.iteration, 2);
    let leftovers: Vec<_> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        leftovers.len(),
        1,
        "no temporary folders left: {leftovers:?}"
    );
}

#[test]
fn export_into_ground_truth_is_refused() {
    // A private dataset: should the guard fail, no other test's data is overwritten.
    let sessions = tempfile::tempdir().unwrap();
    let own = sessions.path().join("ds");
    let space = time_to_label::shape::ShapeSpace::builtin().unwrap();
    let demo_cfg = time_to_label::scene::DemoConfig {
        seed: 4,
        frames: 12,
        ..Default::default()
    };
    time_to_label::scene::write_demo(&own, &demo_cfg, &space).unwrap();
    let src = ReviewSource::open(&own, None, None, &Default::default()).unwrap();
    let cfg = RefineConfig::default();
    let r = refine_sequence(&src.refine_input(&cfg).unwrap(), &cfg).unwrap();
    let mut s = Session::new(src.key(), cfg, src.frames, &r);
    for t in s.tracks.iter().map(|t| t.id()).collect::<Vec<_>>() {
        s.decisions.apply(Action::Accept { track: t }, 1);
    }
    let path = sessions.path().join(s.key.file_name());
    s.save(
        &path,
        &time_to_label::review::session::SessionLock::acquire(&path, "a test").unwrap(),
    )
    .unwrap();
    let before = std::fs::read(own.join("training/label_02/0000.txt")).unwrap();
    for bad in [
        own.clone(),
        own.join("training"),
        own.join("training/label_02"),
        own.join("elsewhere"),
    ] {
        let e = export_session(&s, &path, &bad, true, 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("refusing"), "{e}");
    }
    // A folder of someone's labels outside the dataset.
    let other = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(other.path().join("gt/label_02")).unwrap();
    std::fs::write(
        other.path().join("gt/label_02/0000.txt"),
        "0 0 Car 0 0 0 0 0 1 1 1 1 1 1 1 1 0\n",
    )
    .unwrap();
    let e = export_session(&s, &path, &other.path().join("gt"), true, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("ground truth"), "{e}");
    assert!(
        other.path().join("gt/label_02/0000.txt").is_file(),
        "untouched"
    );
    assert_eq!(
        std::fs::read(own.join("training/label_02/0000.txt")).unwrap(),
        before,
        "the dataset's ground truth is untouched"
    );
}

#[test]
fn killing_ttl_during_autosave_keeps_the_last_good_session() {
    use std::time::Duration;
    let sessions = tempfile::tempdir().unwrap();
    let (s, path) = saved_session(sessions.path());
    let t = s.tracks[1].id().0;
    let u = s.tracks[2].id().0;
    let base = s.decisions.history().len();
    let script = [
        format!("reject:{t}"),
        format!("static:{u}"),
        format!("accept:{t}"),
        format!("moving:{u}"),
    ];
    let actions = {
        let (tt, uu) = (TrackId(t), TrackId(u));
        [
            Action::Reject { track: tt },
            Action::SetState {
                track: uu,
                state: MotionState::Static,
            },
            Action::Accept { track: tt },
            Action::SetState {
                track: uu,
                state: MotionState::Moving,
            },
        ]
    };
    let mut sim = s.decisions.clone();
    let mut last_len = base;
    let mut rng: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut killed_mid_run = 0;
    for i in 0..100 {
        let mut child = common::ttl()
            .arg("decide")
            .arg(&path)
            .args(&script)
            .args(["--repeat", "1000000"])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // `ttl decide` prints `saved N: ACTION` after each save is complete.
        let out = child.stdout.take().unwrap();
        let reader = std::thread::spawn(move || {
            use std::io::BufRead;
            std::io::BufReader::new(out)
                .lines()
                .map_while(|l| l.ok())
                .filter_map(|l| l.strip_prefix("saved ")?.split(':').next()?.parse().ok())
                .last()
                .unwrap_or(0usize)
        });
        common::xorshift(&mut rng);
        std::thread::sleep(Duration::from_millis(10 + rng % 120));
        child.kill().unwrap();
        child.wait().unwrap();
        let completed = reader.join().unwrap();
        let back = Session::load(&path).unwrap_or_else(|e| panic!("kill {i}: {e}"));
        let history = back.decisions.history();
        let n = history.len();
        // Every decision up to the last completed save is there, and at most the one save
        // in flight when the kill came beyond it.
        assert!(
            n >= last_len + completed && n <= last_len + completed + 1,
            "kill {i}: {n} changes on disk, {last_len} before this run + {completed} saves completed"
        );
        killed_mid_run += usize::from(n == last_len + completed + 1);
        // The changes on disk are exactly the scripted ones, in order, and each track's
        // decision is its last change's outcome.
        // Replaying the script (afresh each run, as `ttl decide` does) on the decisions
        // before this run gives exactly the changes on disk.
        let mut k = 0;
        while sim.history().len() < n && k < 4 * n + 8 {
            sim.apply(actions[k % actions.len()].clone(), 0);
            k += 1;
        }
        let on_disk: Vec<&Action> = history.iter().map(|c| &c.action).collect();
        let replayed: Vec<&Action> = sim.history().iter().map(|c| &c.action).collect();
        assert_eq!(
            on_disk, replayed,
            "kill {i}: the changes on disk are not the scripted ones"
        );
        for track in [t, u] {
            let id = TrackId(track);
            let last = history
                .iter()
                .rev()
                .find(|c| c.action.track() == id)
                .unwrap();
            assert_eq!(
                back.decisions.get(id),
                last.after,
                "kill {i}: track {track}"
            );
        }
        sim = back.decisions.clone();
        last_len = n;
    }
    eprintln!(
        "100 kills: {} changes saved in all; {killed_mid_run} kills landed between a save's \
         rename and its report",
        last_len - base
    );
    let leftovers = std::fs::read_dir(sessions.path())
        .unwrap()
        .filter(|e| {
            let n = e.as_ref().unwrap().file_name();
            n.to_string_lossy().ends_with(".json")
        })
        .count();
    assert_eq!(leftovers, 1);
    assert!(last_len > s.decisions.history().len(), "the loops did save");
    // `ttl sessions` lists it.
    let o = common::ttl()
        .args(["sessions", "--dir", sessions.path().to_str().unwrap()])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("tracks decided") && text.contains("0000"),
        "{text}"
    );
}

/// Two `ttl decide` on one session at once: each either saves all its changes or is
/// refused at once, naming the other, and saves nothing; no change is lost silently.
#[test]
fn two_writers_on_one_session_never_lose_decisions() {
    let dir = tempfile::tempdir().unwrap();
    let (s, path) = saved_session(dir.path());
    let before = s.decisions.history().len();
    let (a, b) = (s.tracks[1].id().0, s.tracks[2].id().0);
    let spawn = |t: u32| {
        common::ttl()
            .arg("decide")
            .arg(&path)
            .args([format!("static:{t}"), format!("moving:{t}")])
            .args(["--repeat", "50"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (p1, p2) = (spawn(a), spawn(b));
    let mut saved = 0;
    // The holder a refusal names: the other `ttl decide`, or this test process itself. The
    // lock `saved_session` took is an OS file lock, and a child another test thread forks
    // in that moment holds it until it execs, which on a loaded 2-core CI machine can last
    // into the spawned writers' start (seen once in CI).
    let mut by_this_test = 0;
    for p in [p1, p2] {
        let o = p.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        if o.status.success() {
            assert!(String::from_utf8_lossy(&o.stdout).contains("100 changes saved"));
            saved += 100;
        } else {
            assert_eq!(o.status.code(), Some(2), "{err}");
            assert!(err.contains("open in another process (pid"), "{err}");
            if err.contains("a test)") {
                by_this_test += 1;
            } else {
                assert!(err.contains("ttl decide"), "{err}");
            }
        }
    }
    assert!(
        saved > 0 || by_this_test > 0,
        "at least one writer gets the session"
    );
    let back = Session::load(&path).unwrap();
    assert_eq!(
        back.decisions.history().len(),
        before + saved,
        "every saved change is in the file"
    );
}

/// A session file that is a symlink stays one: the decision goes to the link's target.
#[test]
fn a_symlinked_session_is_saved_through_the_link() {
    let dir = tempfile::tempdir().unwrap();
    let (s, real) = saved_session(dir.path());
    let link = dir.path().join("link.json");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let t = s.tracks[0].id();
    let o = common::ttl()
        .arg("decide")
        .arg(&link)
        .arg(format!("moving:{}", t.0))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    let back = Session::load(&real).unwrap();
    assert_eq!(back.decisions.get(t).state, Some(MotionState::Moving));
}

/// The reviewer's first key acts at once: one A on open, with no other key, records one
/// decided track (as `ttl sessions` lists it).
#[test]
fn the_first_key_on_open_decides_the_first_queued_track() {
    let sessions = tempfile::tempdir().unwrap();
    let mut h = harness(options(&demo(), sessions.path()));
    settle(&mut h);
    let first = h.state().loaded().unwrap().model.queue[0].track;
    key(&mut h, Modifiers::NONE, Key::A);
    assert_eq!(
        h.state().loaded().unwrap().model.verdict(first),
        Verdict::Accepted
    );
    h.state_mut().save_now().unwrap();
    let o = common::ttl()
        .arg("sessions")
        .arg("--dir")
        .arg(sessions.path())
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("\t1/"), "{out}");
}

/// Shift+A accepts every pending track whose automatic state is at least 95 % sure, in one
/// step: the queue then starts with a track that needs a look, and one undo takes it all
/// back.
#[test]
fn shift_a_accepts_the_confident_tracks_in_one_undo_step() {
    use time_to_label::review::queue::BULK_ACCEPT_CONFIDENCE;
    let sessions = tempfile::tempdir().unwrap();
    let mut h = harness(options(&demo(), sessions.path()));
    settle(&mut h);
    let s = session_of(&h);
    let sure = s.confident_tracks(BULK_ACCEPT_CONFIDENCE);
    let unsure: Vec<TrackId> = s
        .tracks
        .iter()
        .map(|t| t.id())
        .filter(|t| !sure.contains(t))
        .collect();
    println!(
        "{} tracks: {} sure, {} not",
        s.tracks.len(),
        sure.len(),
        unsure.len()
    );
    // docs/benchmarks.md: 8 of the 24 tracks are sure.
    assert!(sure.len() >= 7 && !unsure.is_empty(), "{} sure", sure.len());
    for t in &sure {
        let ev = &s.track(*t).unwrap().report.evidence;
        assert!(ev.state != MotionState::Undecided && ev.confidence() >= BULK_ACCEPT_CONFIDENCE);
    }
    key(&mut h, Modifiers::SHIFT, Key::A);
    let m = &h.state().loaded().unwrap().model;
    for t in &sure {
        assert_eq!(m.verdict(*t), Verdict::Accepted, "track {}", t.0);
    }
    for t in &unsure {
        assert_eq!(m.verdict(*t), Verdict::Pending, "track {}", t.0);
    }
    let sel = m.selected.expect("a track stays selected");
    assert!(
        unsure.contains(&sel),
        "the selection moved to a track that needs a look"
    );
    assert_eq!(m.queue[0].track, sel);
    assert!(m.queue.iter().take(unsure.len()).all(|e| !e.decided));
    key(&mut h, Modifiers::COMMAND, Key::Z);
    let s = session_of(&h);
    assert_eq!(
        s.decisions.touched().count(),
        0,
        "one undo takes the bulk step back"
    );
    key(&mut h, Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
    assert_eq!(
        session_of(&h).decided(),
        sure.len(),
        "one redo brings it back"
    );
}

/// `ttl decide accept-confident:P` does the same from the command line; `undo` takes the
/// whole step back; a bad P is refused.
#[test]
fn decide_accept_confident_is_one_step() {
    let dir = tempfile::tempdir().unwrap();
    let src = ReviewSource::open(&demo(), None, None, &Default::default()).unwrap();
    let cfg = RefineConfig::default();
    let r = refine_sequence(&src.refine_input(&cfg).unwrap(), &cfg).unwrap();
    let s = Session::new(src.key(), cfg, src.frames, &r);
    let path = dir.path().join(s.key.file_name());
    s.save(
        &path,
        &time_to_label::review::session::SessionLock::acquire(&path, "a test").unwrap(),
    )
    .unwrap();
    let want = s.confident_tracks(0.99).len();
    assert!(want > 0);
    let ttl = |args: &[&str]| {
        common::ttl()
            .arg("decide")
            .arg(&path)
            .args(args)
            .output()
            .unwrap()
    };
    let o = ttl(&["accept-confident:0.99"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains(&format!("accepted {want} tracks")), "{out}");
    assert!(out.contains("1 changes saved"), "{out}");
    assert_eq!(Session::load(&path).unwrap().decided(), want);
    let o = ttl(&["undo"]);
    assert!(o.status.success());
    assert_eq!(Session::load(&path).unwrap().decided(), 0);
    for bad in [
        "accept-confident:1.5",
        "accept-confident:x",
        "accept-confident",
    ] {
        let o = ttl(&[bad]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains("accept-confident"),
            "{bad}: {err}"
        );
    }
}

/// The review queue's order, one reason at a time: every track made unremarkable (static and
/// sure, far from the paper's thresholds, many observations, not moved by the refinement,
/// a low Chamfer residual), then one track given one reason must come first, with that
/// reason; a decided track goes last.
#[test]
fn the_queue_puts_each_reason_first() {
    use time_to_label::review::queue::review_queue;
    static BASE: std::sync::OnceLock<Session> = std::sync::OnceLock::new();
    let base = BASE.get_or_init(|| {
        let src = ReviewSource::open(&demo(), None, None, &Default::default()).unwrap();
        let cfg = RefineConfig::default();
        let r = refine_sequence(&src.refine_input(&cfg).unwrap(), &cfg).unwrap();
        let mut s = Session::new(src.key(), cfg, src.frames, &r);
        s.tracks.retain(|t| t.report.observations.len() >= 10);
        for t in &mut s.tracks {
            let ev = &mut t.report.evidence;
            t.report.state = MotionState::Static;
            ev.state = MotionState::Static;
            (ev.distance, ev.zero_crossing_rate, ev.p_static) = (30.0, 0.0, 1.0);
            for o in &mut t.report.observations {
                if let Some(i) = o.initial {
                    o.refined.location = i.location;
                }
                o.loss_after.chamfer = None;
            }
        }
        s
    });
    assert!(base.tracks.len() >= 4, "{} tracks", base.tracks.len());
    let pick = base.tracks[2].id();
    type Edit = fn(&mut time_to_label::pipeline::refine::TrackReport);
    let cases: [(&str, Edit); 7] = [
        ("distance 3.0 m near 3 m", |r| r.evidence.distance = 3.0),
        ("zero crossings 40 % near 40 %", |r| {
            r.evidence.zero_crossing_rate = 0.4
        }),
        ("state 60 % sure", |r| r.evidence.p_static = 0.6),
        ("state undecided", |r| {
            r.state = MotionState::Undecided;
            r.evidence.state = MotionState::Undecided;
        }),
        ("4 observations", |r| r.observations.truncate(4)),
        ("moved 2.0 m by refinement", |r| {
            for o in &mut r.observations {
                o.refined.location.x += 2.0;
            }
        }),
        ("Chamfer residual 0.30", |r| {
            for o in &mut r.observations {
                o.loss_after.chamfer = Some(0.3);
            }
        }),
    ];
    let q = review_queue(base, None);
    assert!(q.iter().all(|e| e.reasons.is_empty()), "{q:?}");
    for (reason, edit) in cases {
        let mut s = base.clone();
        edit(&mut s.tracks.iter_mut().find(|t| t.id() == pick).unwrap().report);
        let q = review_queue(&s, None);
        assert_eq!(q[0].track, pick, "{reason}: {q:?}");
        assert!(
            q[0].reasons.iter().any(|r| r == reason),
            "{reason}: {:?}",
            q[0].reasons
        );
        assert!(q[1..].iter().all(|e| e.reasons.is_empty()));
    }
    // Ground truth that disagrees with the state.
    let gt: std::collections::BTreeMap<_, _> = [(pick, MotionState::Moving)].into_iter().collect();
    let q = review_queue(base, Some(&gt));
    assert_eq!(q[0].track, pick);
    assert!(q[0].reasons.iter().any(|r| r == "ground truth says moving"));
    // A decided track goes after every pending one, whatever its reasons.
    let mut s = base.clone();
    s.tracks
        .iter_mut()
        .find(|t| t.id() == pick)
        .unwrap()
        .report
        .evidence
        .distance = 3.0;
    s.decisions.apply(Action::Accept { track: pick }, 1);
    let q = review_queue(&s, None);
    assert_eq!(q.last().unwrap().track, pick);
    assert!(q.last().unwrap().decided);
}
