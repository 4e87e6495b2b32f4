//! Headless app harness shared by the app and review tests: build the app on a sequence,
//! wait until it has settled, click, snapshot with the one set of thresholds.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(dead_code)]

use egui::{Event, Modifiers, PointerButton, Pos2};
use egui_kittest::{Harness, SnapshotOptions};
use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::ThreadId;
use std::time::{Duration, Instant};
use time_to_label::app::{LaunchOptions, TtlApp};

/// Window size of every app test.
pub const SIZE: [f32; 2] = [1400.0, 900.0];

/// The snapshot thresholds, for every snapshot test (as Rerun keeps them in one place):
/// a pixel fails beyond the default colour distance; at most 0.05 % of pixels may fail.
pub fn snapshot_options(width: u32, height: u32) -> SnapshotOptions {
    let max_failed = (f64::from(width * height) * 0.0005) as usize;
    SnapshotOptions::new().max_failed_pixels(max_failed)
}

/// Launch options on a dataset with a private sessions folder.
pub fn options(root: &Path, sessions: &Path) -> LaunchOptions {
    LaunchOptions {
        root: Some(root.to_path_buf()),
        sessions_dir: Some(sessions.to_path_buf()),
        ..Default::default()
    }
}

/// Builds the app headless (wgpu: lavapipe or llvmpipe). The software renderers warn
/// without `XDG_RUNTIME_DIR`; `.ci/run` exports one (a test process cannot set its own
/// environment safely while other tests run).
pub fn harness(opts: LaunchOptions) -> Harness<'static, TtlApp> {
    let h = Harness::builder()
        .with_size(egui::Vec2::new(SIZE[0], SIZE[1]))
        .wgpu()
        .build_eframe(move |cc| TtlApp::new(cc, opts));
    let wakes = Arc::new(Wakes::default());
    let (w, ui_thread) = (wakes.clone(), std::thread::current().id());
    h.ctx.set_repaint_observer(move |_| w.bump_from(ui_thread));
    WAKES.with(|c| *c.borrow_mut() = Some(wakes));
    h
}

/// The app's background threads (refinement, frame loader, opening, the first start's
/// generator) wake the UI with `request_repaint` after each result; the harness observes
/// those requests, so a test waits for the next result instead of sleeping.
#[derive(Default)]
struct Wakes {
    count: Mutex<u64>,
    changed: Condvar,
}

impl Wakes {
    fn bump_from(&self, ui_thread: ThreadId) {
        if std::thread::current().id() != ui_thread {
            *self.count.lock().unwrap() += 1;
            self.changed.notify_all();
        }
    }

    fn count(&self) -> u64 {
        *self.count.lock().unwrap()
    }

    /// Blocks until a wake after `seen`, at most `limit`.
    fn wait_after(&self, seen: u64, limit: Duration) {
        let g = self.count.lock().unwrap();
        let _ = self.changed.wait_timeout_while(g, limit, |c| *c == seen);
    }
}

thread_local! {
    /// The wakes of the harness built on this (the test's) thread.
    static WAKES: RefCell<Option<Arc<Wakes>>> = const { RefCell::new(None) };
}

/// Steps the app until `done` holds, waiting between steps for the next wake from a
/// background thread (or for `tick`, for what a timer drives: autosave's delay, the
/// frame prefetch's repaint); fails with `what` after `limit`.
pub fn step_until(
    h: &mut Harness<'static, TtlApp>,
    limit: Duration,
    tick: Duration,
    what: &str,
    done: impl Fn(&TtlApp) -> bool,
) {
    let wakes = WAKES
        .with(|c| c.borrow().clone())
        .expect("the harness was built on this thread");
    let deadline = Instant::now() + limit;
    loop {
        let seen = wakes.count();
        h.step();
        if done(h.state()) {
            return;
        }
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(
            !left.is_zero(),
            "{what} within {limit:?} (app failure: {:?})",
            h.state().failure()
        );
        wakes.wait_after(seen, left.min(tick));
    }
}

/// Steps until the app has settled (opened, refined, frame decoded), then a few more.
pub fn settle(h: &mut Harness<'static, TtlApp>) {
    step_until(
        h,
        Duration::from_secs(300),
        Duration::from_millis(100),
        "the app did not settle",
        TtlApp::settled,
    );
    assert!(h.state().failure().is_none(), "{:?}", h.state().failure());
    h.run_steps(3);
    // The harness checks accessible names on its first frame only, which may come before
    // or after the data opened (a race); check the opened app every time.
    h.check_accessibility();
}

/// Steps until autosave has written the session (a timer: the edit's delay).
pub fn wait_saved(h: &mut Harness<'static, TtlApp>) {
    step_until(
        h,
        Duration::from_secs(10),
        Duration::from_millis(20),
        "autosave did not happen",
        |a| a.loaded().unwrap().model.dirty_since.is_none(),
    );
}

/// A primary click at `pos`.
pub fn click(h: &mut Harness<'static, TtlApp>, pos: Pos2) {
    h.event(Event::PointerMoved(pos));
    h.step();
    h.event(Event::PointerButton {
        pos,
        button: PointerButton::Primary,
        pressed: true,
        modifiers: Modifiers::NONE,
    });
    h.step();
    h.event(Event::PointerButton {
        pos,
        button: PointerButton::Primary,
        pressed: false,
        modifiers: Modifiers::NONE,
    });
    h.run_steps(2);
}

/// Presses a key (with modifiers) and lets the app react.
pub fn key(h: &mut Harness<'static, TtlApp>, modifiers: Modifiers, k: egui::Key) {
    h.key_press_modifiers(modifiers, k);
    h.run_steps(2);
}

/// The whole app's image, and a crop of it.
pub fn render(h: &mut Harness<'static, TtlApp>) -> image::RgbaImage {
    h.render().unwrap()
}

/// Crops a screen rectangle (points) out of a render.
pub fn crop(img: &image::RgbaImage, r: egui::Rect, ppp: f32) -> image::RgbaImage {
    let x = (r.min.x * ppp).max(0.0) as u32;
    let y = (r.min.y * ppp).max(0.0) as u32;
    let w = ((r.width() * ppp) as u32).min(img.width() - x);
    let hh = ((r.height() * ppp) as u32).min(img.height() - y);
    image::imageops::crop_imm(img, x, y, w, hh).to_image()
}

/// Compares an image with `tests/snapshots/NAME.png` under the shared thresholds
/// (`UPDATE_SNAPSHOTS=1` rewrites it).
pub fn check_snapshot(img: &image::RgbaImage, name: &str) {
    let opts = snapshot_options(img.width(), img.height()).output_path(snapshots_dir());
    if let Err(e) = egui_kittest::try_image_snapshot_options(img, name, &opts) {
        panic!("snapshot {name}: {e}");
    }
}

/// `tests/snapshots/`.
pub fn snapshots_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/snapshots")
}

/// Copies a snapshot to `screenshots/` for the README (only when rewriting snapshots).
pub fn publish(name: &str) {
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let _ = std::fs::copy(
            snapshots_dir().join(format!("{name}.png")),
            root.join("screenshots").join(format!("{name}.png")),
        );
    }
}
