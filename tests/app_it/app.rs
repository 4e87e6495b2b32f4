//! The review app, headless (egui_kittest + wgpu): snapshots of the whole app and of each
//! view on a demo sequence, and interaction tests.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::app_harness;
use crate::common;

use app_harness::*;
use egui::{Key, Modifiers, Pos2};
use egui_kittest::kittest::Queryable;
use time_to_label::app::camera::box_lines;
use time_to_label::kitti::TrackId;

/// The demo every app test opens: seed 3, 40 frames (no other test uses it).
fn demo() -> std::path::PathBuf {
    common::demo_sequence(3, 40)
}

/// A box of the current frame whose image centre lies inside no other box: (track, screen
/// position of its centre).
fn clickable_box(
    h: &egui_kittest::Harness<'static, time_to_label::app::TtlApp>,
) -> Option<(TrackId, Pos2)> {
    let l = h.state().loaded()?;
    let m = &l.model;
    let p2 = *m.source.calib.as_ref()?.p2();
    let (rect, scale) = l.rects.camera?;
    let boxes = m.by_frame.get(&m.frame)?;
    let extent = |b: &time_to_label::geometry::Box3d| {
        let mut r = egui::Rect::NOTHING;
        for (a, c) in box_lines(&p2, b) {
            r.extend_with(a);
            r.extend_with(c);
        }
        r
    };
    let mut best: Option<(f32, TrackId, Pos2)> = None;
    for fb in boxes {
        let e = extent(&fb.refined);
        if !e.is_positive() {
            continue;
        }
        let c = e.center();
        let covered = boxes
            .iter()
            .any(|o| o.track != fb.track && extent(&o.refined).contains(c));
        let screen = rect.min + c.to_vec2() * scale;
        if covered || !rect.contains(screen) {
            continue;
        }
        if best.is_none_or(|b| e.area() > b.0) {
            best = Some((e.area(), fb.track, screen));
        }
    }
    best.map(|b| (b.1, b.2))
}

#[test]
fn whole_app_and_each_view_snapshots() {
    let sessions = tempfile::tempdir().unwrap();
    let mut opts = options(&demo(), sessions.path());
    opts.frame = Some(20);
    opts.select = Some(3);
    let mut h = harness(opts);
    settle(&mut h);
    let img = render(&mut h);
    check_snapshot(&img, "app_demo");
    publish("app_demo");
    // Its static cars are fitted to lidar: no depth scale, no column for one.
    assert!(h.query_by_label("scale %").is_none());
    let rects = h.state().loaded().unwrap().rects;
    let ppp = h.ctx.pixels_per_point();
    check_snapshot(&crop(&img, rects.camera.unwrap().0, ppp), "view_camera");
    check_snapshot(&crop(&img, rects.bev.unwrap(), ppp), "view_bev");
    check_snapshot(&crop(&img, rects.velocity.unwrap(), ppp), "view_velocity");
    check_snapshot(&crop(&img, rects.table.unwrap(), ppp), "view_table");
    publish("view_bev");
    publish("view_velocity");
}

#[test]
fn clicking_a_box_selects_its_track_everywhere() {
    let sessions = tempfile::tempdir().unwrap();
    let mut opts = options(&demo(), sessions.path());
    opts.frame = Some(12);
    let mut h = harness(opts);
    settle(&mut h);
    // The queue starts selected (the requested frame kept).
    let m = &h.state().loaded().unwrap().model;
    assert_eq!(m.selected, m.queue.first().map(|e| e.track));
    assert_eq!(m.frame, 12);
    let (track, pos) = clickable_box(&h).expect("a clickable box at frame 12");
    click(&mut h, pos);
    let l = h.state().loaded().unwrap();
    assert_eq!(
        l.model.selected,
        Some(track),
        "the clicked box's track is selected"
    );
    // The velocity view and the table read the same selection: the profile exists and
    // the table's row for it is marked selected.
    assert!(l.model.profiles.contains_key(&track));
    let before = render(&mut h);
    // A click on empty sky clears it.
    let (rect, _) = h.state().loaded().unwrap().rects.camera.unwrap();
    click(&mut h, rect.min + egui::vec2(5.0, 5.0));
    assert_eq!(h.state().loaded().unwrap().model.selected, None);
    let after = render(&mut h);
    // The pixels that matter: the selected box's edges are drawn in the selection colour,
    // and no longer once the selection is cleared.
    let on_edges = |img: &image::RgbaImage| {
        let samples = edge_pixels(&h, track);
        let white = samples
            .iter()
            .filter(|&&(x, y)| {
                // Within 2 px of the edge (antialiased lines, rounding).
                (-2i64..=2).any(|dy| {
                    (-2i64..=2).any(|dx| {
                        let (px, py) = (x as i64 + dx, y as i64 + dy);
                        px >= 0
                            && py >= 0
                            && (px as u32) < img.width()
                            && (py as u32) < img.height()
                            && {
                                let p = img.get_pixel(px as u32, py as u32).0;
                                p[0] > 235 && p[1] > 235 && p[2] > 235
                            }
                    })
                })
            })
            .count();
        (white, samples.len())
    };
    let (w_before, n) = on_edges(&before);
    let (w_after, _) = on_edges(&after);
    assert!(n >= 8, "{n} edge samples");
    println!("selection colour at {w_before} of {n} edge samples, {w_after} once cleared");
    assert!(
        w_before * 10 >= n * 8,
        "selected: {w_before} of {n} edge pixels white"
    );
    assert!(
        w_after * 5 <= n,
        "cleared: {w_after} of {n} edge pixels still white"
    );
}

/// Pixel positions along the projected edges of `track`'s refined box in the camera view
/// (a point a third and two thirds along each edge inside the view).
fn edge_pixels(
    h: &egui_kittest::Harness<'static, time_to_label::app::TtlApp>,
    track: TrackId,
) -> Vec<(u32, u32)> {
    let l = h.state().loaded().unwrap();
    let m = &l.model;
    let p2 = *m.source.calib.as_ref().unwrap().p2();
    let (rect, scale) = l.rects.camera.unwrap();
    let ppp = h.ctx.pixels_per_point();
    let fb = m.by_frame[&m.frame]
        .iter()
        .find(|b| b.track == track)
        .unwrap();
    let mut out = Vec::new();
    for (a, b) in box_lines(&p2, &fb.refined) {
        for t in [1.0 / 3.0, 2.0 / 3.0] {
            let q = rect.min + (a.to_vec2() + (b - a) * t) * scale;
            if rect.shrink(2.0).contains(q) {
                out.push(((q.x * ppp).round() as u32, (q.y * ppp).round() as u32));
            }
        }
    }
    out
}

#[test]
fn stepping_frames_and_toggling_layers() {
    let sessions = tempfile::tempdir().unwrap();
    let mut opts = options(&demo(), sessions.path());
    opts.frame = Some(0);
    let mut h = harness(opts);
    settle(&mut h);
    for _ in 0..3 {
        key(&mut h, Modifiers::NONE, Key::ArrowRight);
    }
    assert_eq!(h.state().loaded().unwrap().model.frame, 3);
    key(&mut h, Modifiers::NONE, Key::ArrowLeft);
    assert_eq!(h.state().loaded().unwrap().model.frame, 2);
    key(&mut h, Modifiers::NONE, Key::End);
    assert_eq!(h.state().loaded().unwrap().model.frame, 39);
    key(&mut h, Modifiers::NONE, Key::Home);
    settle(&mut h);
    let with_refined = render(&mut h);
    key(&mut h, Modifiers::NONE, Key::Num2);
    assert!(!h.state().loaded().unwrap().model.layers.refined);
    let without = render(&mut h);
    assert_ne!(
        with_refined.as_raw(),
        without.as_raw(),
        "the refined layer is drawn"
    );
    key(&mut h, Modifiers::NONE, Key::Num2);
    key(&mut h, Modifiers::NONE, Key::Num3);
    assert!(!h.state().loaded().unwrap().model.layers.ground_truth);
    // The shortcut sheet.
    h.event(egui::Event::Text("?".into()));
    h.run_steps(2);
    assert!(h.query_by_label("Shortcuts").is_some());
}

#[test]
fn running_the_refinement_changes_the_refined_layer() {
    use time_to_label::pipeline::batch::{PosesChoice, refine_dataset};
    use time_to_label::pipeline::config::{Mode, RefineConfig};
    let root = demo();
    let out = tempfile::tempdir().unwrap();
    let ds = time_to_label::kitti::Dataset::open(&root).unwrap();
    let cfg = RefineConfig {
        mode: Mode::None,
        ..Default::default()
    };
    refine_dataset(
        &ds,
        &["0000".to_string()],
        &root.join("training/detections"),
        &PosesChoice::Auto,
        &cfg,
        out.path(),
        false,
        None,
    )
    .unwrap();
    let sessions = tempfile::tempdir().unwrap();
    let mut opts = options(&root, sessions.path());
    opts.refined = Some(out.path().to_path_buf());
    let mut h = harness(opts);
    settle(&mut h);
    let boxes = |h: &egui_kittest::Harness<'static, time_to_label::app::TtlApp>| {
        h.state().loaded().unwrap().model.by_frame.clone()
    };
    let before = boxes(&h);
    // Unrefined: every refined box is its detection.
    assert!(
        before
            .values()
            .flatten()
            .all(|b| b.initial == Some(b.refined) || b.propagated)
    );
    h.get_by_label("File").click();
    h.run_steps(2);
    h.get_by_label("Re-run refinement").click();
    h.run_steps(2);
    assert!(h.state().loaded().unwrap().model.stage.is_some() || !h.state().settled());
    settle(&mut h);
    let after = boxes(&h);
    let moved = after
        .values()
        .flatten()
        .filter(|b| b.initial.is_some_and(|i| i != b.refined))
        .count();
    assert!(moved > 100, "only {moved} boxes changed");
}

/// `ttl render` of a dataset under a path in a script the built-in fonts lack (CJK): the
/// names are drawn with the fallback glyph, never a panic, and the PNG is written.
#[test]
fn render_under_a_cjk_path_draws_the_fallback_glyph() {
    let t = tempfile::tempdir().unwrap();
    let root = t.path().join("数据集 ドライブ");
    let demo = common::ttl()
        .arg("demo")
        .arg(&root)
        .args([
            "--frames", "12", "--parked", "3", "--moving", "1", "--seed", "61",
        ])
        .output()
        .unwrap();
    assert!(
        demo.status.success(),
        "{}",
        String::from_utf8_lossy(&demo.stderr)
    );
    let png = t.path().join("shot.png");
    let o = common::ttl()
        .arg("render")
        .arg(&root)
        .arg("--out")
        .arg(&png)
        .args(["--size", "800x600", "--timeout", "120"])
        .env("TTL_SESSIONS_DIR", t.path().join("sessions"))
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (800, 600));
}

/// `ttl render` on a sequence whose refinement fails (no oxts, no poses) exits at once with
/// that error and exit code 2, not after its whole `--timeout`.
#[test]
fn render_exits_at_once_when_the_refinement_fails() {
    let t = tempfile::tempdir().unwrap();
    let (root, det) = common::refinable_root(t.path(), 6);
    std::fs::remove_file(root.join("training/oxts/0000.txt")).unwrap();
    let t0 = std::time::Instant::now();
    let o = common::ttl()
        .arg("render")
        .arg(&root)
        .arg("--detections")
        .arg(&det)
        .arg("--out")
        .arg(t.path().join("shot.png"))
        .args(["--size", "800x600", "--timeout", "600"])
        .env("TTL_SESSIONS_DIR", t.path().join("sessions"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("the refinement failed"), "{err}");
    assert!(
        err.contains("has no ego poses (no oxts, no poses file, no scans)"),
        "{err}"
    );
    assert!(t0.elapsed().as_secs() < 120, "took {:?}", t0.elapsed());
    assert!(!t.path().join("shot.png").exists());
}

/// `ttl` without a display says how to work headless instead of winit's message.
#[test]
fn no_display_says_how_to_work_headless() {
    let o = common::ttl()
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("no display"), "{err}");
    assert!(err.contains("ttl render"), "{err}");
}

/// Real lidar without oxts (KITTI tracking testing 0000 with the PointRCNN detections, which
/// cover more frames than the scans on disk): `ttl render` estimates the poses from the
/// scans, leaves the detections past them out, and draws the app (exit 0, a PNG).
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn render_of_real_lidar_without_oxts_uses_lidar_poses() {
    let k = common::kitti();
    let t = tempfile::tempdir().unwrap();
    let png = t.path().join("shot.png");
    let t0 = std::time::Instant::now();
    let o = common::ttl()
        .arg("render")
        .arg(k.join("tracking/testing"))
        .args(["--seq", "0000", "--detections"])
        .arg(k.join("detections/pointrcnn_ab3dmot/testing/Car"))
        .arg("--out")
        .arg(&png)
        .args(["--size", "1200x800", "--timeout", "120"])
        .env("TTL_SESSIONS_DIR", t.path().join("sessions"))
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(t0.elapsed().as_secs() < 60, "took {:?}", t0.elapsed());
    let img = image::open(&png).unwrap();
    assert!(img.width() >= 1200);
}

/// A first start (no demo yet) shows the frames as they are written, under a progress bar,
/// long before the demo is refined; then the demo opens with its first track selected.
#[test]
fn first_start_shows_frames_as_they_are_generated() {
    let t = tempfile::tempdir().unwrap();
    let opts = time_to_label::app::LaunchOptions {
        sessions_dir: Some(t.path().join("sessions")),
        demo_dir: Some(t.path().join("demo")),
        demo_config: Some(time_to_label::scene::DemoConfig {
            seed: 4,
            frames: 16,
            ..Default::default()
        }),
        ..Default::default()
    };
    let mut h = harness(opts);
    // Each frame written wakes the UI: step until one is shown (or the demo is open,
    // which would mean the progress was never seen).
    step_until(
        &mut h,
        std::time::Duration::from_secs(120),
        std::time::Duration::from_millis(100),
        "neither progress nor the opened demo",
        |a| a.demo_progress().is_some_and(|(d, _)| d > 0) || a.loaded().is_some(),
    );
    let (done, total) = h
        .state()
        .demo_progress()
        .filter(|(d, _)| *d > 0)
        .expect("the generation's progress was never shown");
    assert_eq!(total, 16);
    assert!(done >= 1);
    h.step();
    // The first-start view and the camera preview are on screen.
    assert!(
        h.query_by_label_contains("Preparing the demo sequence")
            .is_some(),
        "no first-start view"
    );
    assert!(
        h.query_by_label_contains("camera, frame").is_some(),
        "no frame shown"
    );
    settle(&mut h);
    let l = h.state().loaded().expect("the demo opened");
    assert!(
        l.model.selected.is_some(),
        "the first queued track is selected"
    );
    assert!(t.path().join("demo/demo.json").is_file());
}

/// The first-start view, drawn from one rendered demo frame at a fixed count.
#[test]
fn first_start_progress_view_snapshot() {
    use time_to_label::app::first_start::{DemoPreview, PreviewTexture, show};
    let space = time_to_label::shape::ShapeSpace::builtin().unwrap();
    let cfg = time_to_label::scene::DemoConfig {
        seed: 1,
        ..Default::default()
    };
    let scene = time_to_label::scene::Scene::new(&cfg, &space).unwrap();
    let out = scene.render(36).unwrap();
    let preview = DemoPreview::of(
        &time_to_label::scene::FrameWritten {
            frame: 36,
            done: 37,
            total: 150,
            output: &out,
        },
        1,
    );
    let mut tex: Option<PreviewTexture> = None;
    let mut h = egui_kittest::Harness::builder()
        .with_size(egui::Vec2::new(SIZE[0], 560.0))
        .wgpu()
        .build_ui(move |ui| {
            let tex = tex.get_or_insert_with(|| {
                let mut t = PreviewTexture::default();
                t.set(ui.ctx(), preview.clone());
                t
            });
            show(
                ui,
                "writing it to ~/.cache/time-to-label/demo",
                37,
                150,
                tex,
            );
        });
    h.run();
    let img = h.render().unwrap();
    check_snapshot(&img, "first_start");
    publish("first_start");
}

/// A real raw drive (2011_09_26_drive_0001: lidar, oxts, tracklets, no camera images here)
/// opens in the app with monocular-like detections made from its tracklets: the bird's-eye
/// lidar, the tracks and the ground-truth layer from `tracklet_labels.xml`.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn a_raw_drive_opens_with_lidar_tracks_and_tracklet_ground_truth() {
    let drive = common::kitti().join("raw/2011_09_26/2011_09_26_drive_0001_sync");
    let t = tempfile::tempdir().unwrap();
    let det = t.path().join("det");
    time_to_label::scene::noise::perturb_path(
        &drive,
        &det,
        1,
        &time_to_label::scene::NoiseModel::default(),
        Default::default(),
    )
    .unwrap();
    let mut opts = options(&drive, &t.path().join("sessions"));
    opts.detections = Some(det);
    opts.frame = Some(40);
    let mut h = harness(opts);
    settle(&mut h);
    let l = h.state().loaded().expect("the drive opened");
    let m = &l.model;
    assert_eq!(m.source.sequence, "2011_09_26_drive_0001_sync");
    assert!(m.layers.ground_truth, "the ground-truth layer is on");
    assert!(m.source.ground_truth_at(40).count() >= 3);
    let s = m.session.as_ref().expect("refined");
    assert!(s.tracks.len() >= 6, "{} tracks", s.tracks.len());
    assert!(m.selected.is_some());
    let img = render(&mut h);
    check_snapshot(&img, "app_raw_drive");
}

/// Monocular-like detections of real tracking sequences (`seqs` of `tracking`'s training
/// split) under the `runs` noise model, seed 1, written as `dir/SSSS.txt`.
fn runs_detections(tracking: &std::path::Path, seqs: &[&str], dir: &std::path::Path) {
    for s in seqs {
        time_to_label::scene::noise::perturb_path(
            &tracking.join(format!("training/label_02/{s}.txt")),
            &dir.join(format!("{s}.txt")),
            1,
            &time_to_label::scene::NoiseModel::preset(
                time_to_label::scene::noise::NoisePreset::Runs,
            ),
            Default::default(),
        )
        .unwrap();
    }
}

/// A monocular sequence (tracking 0001, ORB-SLAM3 poses, no lidar; detections under the
/// `runs` noise model, a per-car depth bias of up to ±10 %): the table's "scale %" column
/// shows, for each static car, the depth scale its refinement undid, and sorting by it puts
/// the largest first and the cars without one last.
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn the_table_shows_each_static_cars_depth_scale() {
    use time_to_label::app::table::{SortBy, TableView, rows};
    let tracking = common::kitti().join("tracking");
    let t = tempfile::tempdir().unwrap();
    let det = t.path().join("det");
    runs_detections(&tracking, &["0001"], &det);
    let mut opts = options(&tracking, &t.path().join("sessions"));
    opts.sequence = Some("0001".into());
    opts.detections = Some(det);
    opts.frame = Some(60);
    let mut h = harness(opts);
    settle(&mut h);
    assert!(h.query_by_label("scale %").is_some(), "the column's header");
    let m = &h.state().loaded().expect("0001 opened").model;
    let s = m.session.as_ref().expect("refined");
    let fitted = s
        .tracks
        .iter()
        .filter(|t| t.report.depth_scale.is_some())
        .count();
    assert!(fitted >= 10, "{fitted} static cars with a depth scale");
    let from_2d = s
        .tracks
        .iter()
        .filter(|t| t.report.box2d_scale.is_some())
        .count();
    assert!(
        from_2d >= 1,
        "{from_2d} moving or undecided cars scaled by their 2D boxes"
    );
    let mut view = TableView::default();
    view.sort = SortBy::DepthScale;
    view.ascending = false;
    let r = rows(m, &view);
    assert_eq!(r.len(), s.tracks.len());
    let sizes: Vec<f64> = r
        .iter()
        .map(|r| r.depth_scale.map_or(-1.0, f64::abs))
        .collect();
    assert!(sizes.windows(2).all(|w| w[0] >= w[1]), "{sizes:?}");
    assert!(
        sizes[0] > 0.02,
        "a car's own scale of some per cent: {sizes:?}"
    );
    assert_eq!(
        r.iter().filter(|r| r.depth_scale.is_some()).count(),
        fitted + from_2d
    );
    for row in &r {
        let rep = s.tracks.iter().find(|t| t.id() == row.track).unwrap();
        let want = rep
            .report
            .depth_scale
            .map(|d| d.own)
            .or(rep.report.box2d_scale.map(|f| 1.0 / f - 1.0));
        assert_eq!(row.depth_scale, want);
    }
    // Sorted by the column, largest first (a click sorts ascending, a second descending).
    h.get_by_label("scale %").click();
    h.run();
    h.get_by_label("scale % ▲").click();
    h.run();
    assert!(h.query_by_label("scale % ▼").is_some());
    let img = render(&mut h);
    let table = h.state().loaded().unwrap().rects.table.unwrap();
    check_snapshot(
        &crop(&img, table, h.ctx.pixels_per_point()),
        "view_table_monocular",
    );
}

/// A `ttl refine` output opened in the app keeps what its run measured: a track re-refined
/// after an override uses the depth-scale spread and common scale of the run (here given in
/// its configuration), not the ones measured on this sequence alone; settings passed that
/// fix them win, and the app's other settings stay its own.
#[test]
fn a_refined_folder_keeps_what_its_run_measured() {
    let t = tempfile::tempdir().unwrap();
    let root = demo();
    let cfg = t.path().join("c.json");
    std::fs::write(
        &cfg,
        r#"{"static_depth_scale_spread": 0.02, "static_depth_scale_common": {"*": -0.01}}"#,
    )
    .unwrap();
    let out = t.path().join("run");
    let det = root.join("training/detections");
    common::ttl_ok(&[
        "refine".as_ref(),
        root.as_os_str(),
        "--detections".as_ref(),
        det.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--config".as_ref(),
        cfg.as_os_str(),
    ]);
    let mut opts = options(&root, &t.path().join("sessions"));
    opts.refined = Some(out.clone());
    let mut h = harness(opts.clone());
    settle(&mut h);
    let m = &h.state().loaded().unwrap().model;
    let measured = time_to_label::pipeline::RefineConfig {
        static_depth_scale_spread: Some(0.02),
        static_depth_scale_common: [("*".to_string(), -0.01)].into(),
        ..Default::default()
    };
    assert_eq!(m.config, measured);
    let s = m.session.as_ref().expect("a session");
    assert_eq!(s.config, m.config, "the session records them");
    // Settings of the user's own that fix them win.
    opts.sessions_dir = Some(t.path().join("sessions2"));
    let own = time_to_label::pipeline::RefineConfig {
        static_depth_scale_spread: Some(0.05),
        ..Default::default()
    };
    opts.config = Some(own.clone());
    let mut h = harness(opts);
    settle(&mut h);
    let m = &h.state().loaded().unwrap().model;
    assert_eq!(m.config.static_depth_scale_spread, Some(0.05));
    assert_eq!(
        m.config.static_depth_scale_common,
        measured.static_depth_scale_common
    );
}

/// A sequence opened with a folder of many sequences' detections is refined as `ttl
/// refine` of them all refines it: the detector's depth-scale spread and the poses' common
/// scale are measured over the dataset's sequences with detections, and the session
/// records them (four real tracking sequences, `runs` noise).
#[test]
#[cfg_attr(
    not(shared_kitti),
    ignore = "needs ../shared/data/kitti, absent beside this clone"
)]
fn a_sequence_is_refined_with_the_depth_scales_of_its_dataset() {
    let tracking = common::kitti().join("tracking");
    let t = tempfile::tempdir().unwrap();
    let det = t.path().join("det");
    let seqs = ["0001", "0002", "0005", "0007"];
    runs_detections(&tracking, &seqs, &det);
    let out = t.path().join("run");
    common::ttl_ok(&[
        "refine".as_ref(),
        tracking.as_os_str(),
        "--detections".as_ref(),
        det.as_os_str(),
        "--seq".as_ref(),
        seqs.join(",").as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report/0001.json")).unwrap()).unwrap();
    let run: time_to_label::pipeline::RefineConfig =
        serde_json::from_value(report["config"].clone()).unwrap();
    assert!(run.static_depth_scale_spread.is_some());
    assert!(!run.static_depth_scale_common.is_empty());
    let mut opts = options(&tracking, &t.path().join("sessions"));
    opts.sequence = Some("0001".into());
    opts.detections = Some(det);
    let mut h = harness(opts);
    settle(&mut h);
    let m = &h.state().loaded().expect("0001 opened").model;
    assert_eq!(m.config, run, "the run's settings");
    let s = m.session.as_ref().expect("refined");
    assert_eq!(s.config, run);
    let tracks = report["tracks"].as_array().unwrap();
    let common = tracks
        .iter()
        .find_map(|t| t["depth_scale"]["common"].as_f64())
        .expect("a static car's common scale");
    for t in &s.tracks {
        if let Some(d) = t.report.depth_scale {
            assert_eq!(d.common, common);
        }
    }
}
