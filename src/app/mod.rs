//! The review app (egui/eframe, wgpu): camera, bird's-eye view, velocity profile and track
//! table on one frame cursor, refinement in a worker thread, the review workflow on the
//! keyboard. Every decision goes through the library ([`crate::review`]); the UI only
//! draws the shared [`model::Model`] and turns input into [`model::ViewEvent`]s.

pub mod bev;
pub mod bev_gpu;
pub mod camera;
pub mod first_start;
pub mod model;
mod panels;
pub mod render;
pub mod style;
pub mod table;
pub mod velocity;
pub mod worker;

use crate::error::{Error, Result};
use crate::review::decision::Action;
use crate::review::export::export_session;
use crate::review::session::{Opened, SessionLock, open_session, sessions_dir};
use crate::review::source::ReviewSource;
use model::{Model, ViewEvent};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, sync_channel};
use worker::{FrameLoader, Job, RefineWorker, WorkerEvent};

/// What to open.
#[derive(Debug, Clone, Default)]
pub struct LaunchOptions {
    /// The dataset root (the built-in demo sequence when `None`).
    pub root: Option<PathBuf>,
    /// The sequence (the first when `None`).
    pub sequence: Option<String>,
    /// The detections (a file or a folder of `SSSS.txt`).
    pub detections: Option<PathBuf>,
    /// A `ttl refine --out` folder to show instead of refining on open (what its run
    /// measured, the depth-scale spread and common scales, is used where `config` leaves
    /// them open).
    pub refined: Option<PathBuf>,
    /// The frame to start on.
    pub frame: Option<u32>,
    /// Select this track on start.
    pub select: Option<u32>,
    /// The sessions folder (default: [`sessions_dir`]).
    pub sessions_dir: Option<PathBuf>,
    /// Where the ego poses come from (`auto`: oxts, else a poses file, else lidar odometry).
    pub poses: crate::pipeline::batch::PosesChoice,
    /// Where the built-in demo lives when `root` is `None` (default: [`demo_root`]).
    pub demo_dir: Option<PathBuf>,
    /// The demo made on a first start (default: seed 1, the default length).
    pub demo_config: Option<crate::scene::DemoConfig>,
    /// The refinement settings for a sequence without a session (default: the defaults;
    /// a session keeps its own).
    pub config: Option<crate::pipeline::RefineConfig>,
}

/// Where the built-in demo sequence lives: `$TTL_DEMO_DIR`, else the user's cache folder.
pub fn demo_root() -> PathBuf {
    if let Some(d) = std::env::var_os("TTL_DEMO_DIR") {
        return PathBuf::from(d);
    }
    dirs::cache_dir()
        .unwrap_or_else(std::env::temp_dir)
        .join("time-to-label")
        .join("demo")
}

/// Makes the demo sequence at `root` unless it is already there (written to a temporary
/// folder and renamed, so a half-written demo is never used).
pub fn ensure_demo(root: &Path) -> Result<()> {
    ensure_demo_with(root, &default_demo(), None)
}

/// The built-in demo: seed 1, the default length.
pub fn default_demo() -> crate::scene::DemoConfig {
    crate::scene::DemoConfig {
        seed: 1,
        ..Default::default()
    }
}

/// [`ensure_demo`] of `cfg`, reporting each frame written to `progress`.
pub fn ensure_demo_with(
    root: &Path,
    cfg: &crate::scene::DemoConfig,
    progress: Option<&first_start::DemoProgress>,
) -> Result<()> {
    if root.join("demo.json").is_file() {
        return Ok(());
    }
    let parent = root.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let tmp = parent.join(format!(".demo-tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let space = crate::shape::ShapeSpace::builtin()?;
    let written = crate::scene::write_demo_with(&tmp, cfg, &space, &|w| {
        if let Some(p) = progress {
            p.frame_written(&w);
        }
    });
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if root.exists() {
        std::fs::remove_dir_all(root).map_err(|e| Error::io(root, e))?;
    }
    std::fs::rename(&tmp, root).map_err(|e| Error::io(root, e))
}

/// Everything of one open sequence.
pub struct Loaded {
    /// The shared model.
    pub model: Model,
    worker: RefineWorker,
    loader: FrameLoader,
    camera: camera::CameraView,
    /// The bird's-eye view's state.
    pub bev: bev::BevView,
    velocity: velocity::VelocityView,
    table: table::TableView,
    playing: bool,
    last_step: f64,
    /// Seconds the last refinement took.
    pub refine_seconds: Option<f64>,
    /// The last worker failure.
    pub worker_error: Option<String>,
    /// Where each view was drawn last (for tests and scripted clicks).
    pub rects: ViewRects,
}

/// Screen rectangles of the views, as last drawn.
#[derive(Debug, Clone, Copy, Default)]
pub struct ViewRects {
    /// The camera image (and its scale: screen points per image pixel).
    pub camera: Option<(egui::Rect, f32)>,
    /// The bird's-eye view.
    pub bev: Option<egui::Rect>,
    /// The velocity profile.
    pub velocity: Option<egui::Rect>,
    /// The right-hand panel (review and track table).
    pub table: Option<egui::Rect>,
}

enum Phase {
    Preparing {
        what: String,
        rx: Receiver<Result<Box<Loaded>>>,
        /// The demo's generation, on a first start.
        demo: Option<Arc<first_start::DemoProgress>>,
        preview: Box<first_start::PreviewTexture>,
    },
    Ready(Box<Loaded>),
    Failed(String),
}

/// The app.
pub struct TtlApp {
    phase: Phase,
    opts: LaunchOptions,
    gpu: bool,
    recent: Vec<PathBuf>,
    show_help: bool,
    ctx: egui::Context,
    /// Messages for the status line (export results and the like).
    pub notice: Option<String>,
}

/// Storage key of the recent datasets.
const RECENT_KEY: &str = "ttl-recent";

fn open_loaded(
    opts: &LaunchOptions,
    gpu: bool,
    ctx: &egui::Context,
    demo: Option<&first_start::DemoProgress>,
) -> Result<Box<Loaded>> {
    let root = match &opts.root {
        Some(r) => r.clone(),
        None => {
            let r = opts.demo_dir.clone().unwrap_or_else(demo_root);
            let cfg = opts.demo_config.clone().unwrap_or_else(default_demo);
            ensure_demo_with(&r, &cfg, demo)?;
            r
        }
    };
    let source = Arc::new(ReviewSource::open(
        &root,
        opts.sequence.as_deref(),
        opts.detections.as_deref(),
        &opts.poses,
    )?);
    let session_path = opts
        .sessions_dir
        .clone()
        .unwrap_or_else(sessions_dir)
        .join(source.key().file_name());
    let mut errors = Vec::new();
    // One writer at a time: a second window (or `ttl decide`) on this session is refused.
    let lock = SessionLock::acquire(&session_path, "the review app")?;
    let session = match open_session(&session_path)? {
        Opened::Fresh => None,
        Opened::Restored(s) => Some(*s),
        Opened::SetAside { kept, error } => {
            errors.push(format!(
                "the saved session could not be read ({error}); it was kept at {} and a new session started",
                kept.display()
            ));
            None
        }
    };
    let mut model = Model::new(
        source.clone(),
        session,
        session_path,
        lock,
        opts.config.clone().unwrap_or_default(),
    );
    model.errors = errors;
    if let Some(f) = opts.frame {
        // The requested frame stays; the first queued track is still selected.
        model.set_frame(f);
        model.select_first = model.select_first.map(|_| false);
    }
    let c1 = ctx.clone();
    let mut worker = RefineWorker::start(source.clone(), move || c1.request_repaint());
    let c2 = ctx.clone();
    let loader = FrameLoader::start(source, move || c2.request_repaint());
    if model.session.is_none() {
        match &opts.refined {
            Some(dir) => {
                let r = model.source.read_refined(dir)?;
                // A track re-refined after an override is measured against what the run
                // measured over all its sequences (unless the settings fix it).
                model.config = model.config.with_measured_of(&r.report.config);
                model.on_refined(&r, false);
            }
            None => {
                let job = Job::All {
                    config: model.config.clone(),
                    overrides: Default::default(),
                };
                worker.submit(job).map_err(Error::Usage)?;
            }
        }
    }
    if let Some(t) = opts.select {
        model.select_first = None;
        model.select(Some(crate::kitti::TrackId(t)), opts.frame.is_none());
    }
    loader.request(model.frame);
    Ok(Box::new(Loaded {
        model,
        worker,
        loader,
        camera: Default::default(),
        bev: bev::BevView {
            gpu,
            ..Default::default()
        },
        velocity: Default::default(),
        table: Default::default(),
        playing: false,
        last_step: 0.0,
        refine_seconds: None,
        worker_error: None,
        rects: ViewRects::default(),
    }))
}

impl TtlApp {
    /// Creates the app (registers the lidar pipeline when wgpu is there).
    pub fn new(cc: &eframe::CreationContext<'_>, opts: LaunchOptions) -> Self {
        let gpu = match &cc.wgpu_render_state {
            Some(rs) => {
                bev_gpu::register(rs);
                true
            }
            None => false,
        };
        let recent = cc
            .storage
            .and_then(|s| eframe::get_value::<Vec<PathBuf>>(s, RECENT_KEY))
            .unwrap_or_default();
        cc.egui_ctx.set_visuals(egui::Visuals::dark());
        // Hack (the monospace font) as a fallback gives the proportional text its arrows.
        let mut fonts = egui::FontDefinitions::default();
        if let Some(mono) = fonts
            .families
            .get(&egui::FontFamily::Monospace)
            .and_then(|f| f.first().cloned())
            && let Some(p) = fonts.families.get_mut(&egui::FontFamily::Proportional)
        {
            p.push(mono);
        }
        cc.egui_ctx.set_fonts(fonts);
        let mut app = Self {
            phase: Phase::Failed(String::new()),
            opts: opts.clone(),
            gpu,
            recent,
            show_help: false,
            ctx: cc.egui_ctx.clone(),
            notice: None,
        };
        app.open(opts);
        app
    }

    /// Opens a dataset in the background.
    pub fn open(&mut self, opts: LaunchOptions) {
        if let Phase::Ready(l) = &mut self.phase {
            let _ = l.model.save();
        }
        let demo_dir = opts.demo_dir.clone().unwrap_or_else(demo_root);
        let first_start = opts.root.is_none() && !demo_dir.join("demo.json").is_file();
        let what = match &opts.root {
            Some(r) => format!("opening {}", r.display()),
            None if first_start => format!("writing it to {}", demo_dir.display()),
            None => format!("opening the demo sequence in {}", demo_dir.display()),
        };
        let demo = first_start.then(|| Arc::new(first_start::DemoProgress::default()));
        let demo_writer = demo.clone();
        if let Some(r) = &opts.root {
            self.recent.retain(|x| x != r);
            self.recent.insert(0, r.clone());
            self.recent.truncate(8);
        }
        let (tx, rx) = sync_channel(1);
        let ctx = self.ctx.clone();
        let gpu = self.gpu;
        self.opts = opts.clone();
        let spawned = std::thread::Builder::new()
            .name("ttl-open".into())
            .spawn(move || {
                let _ = tx.send(open_loaded(&opts, gpu, &ctx, demo_writer.as_deref()));
                ctx.request_repaint();
            });
        self.phase = match spawned {
            Ok(_) => Phase::Preparing {
                what,
                rx,
                demo,
                preview: Box::default(),
            },
            Err(e) => Phase::Failed(format!("cannot start loading: {e}")),
        };
    }

    /// The loaded sequence, when ready.
    pub fn loaded(&self) -> Option<&Loaded> {
        match &self.phase {
            Phase::Ready(l) => Some(l),
            _ => None,
        }
    }

    /// The loaded sequence, mutable.
    pub fn loaded_mut(&mut self) -> Option<&mut Loaded> {
        match &mut self.phase {
            Phase::Ready(l) => Some(l),
            _ => None,
        }
    }

    /// The first start's demo generation, while it runs: (frames written, frames in all).
    pub fn demo_progress(&self) -> Option<(usize, usize)> {
        match &self.phase {
            Phase::Preparing { demo: Some(p), .. } => {
                let (done, total, _) = p.counts();
                Some((done, total))
            }
            _ => None,
        }
    }

    /// The error that stopped opening, if any.
    pub fn failure(&self) -> Option<&str> {
        match &self.phase {
            Phase::Failed(e) => Some(e),
            _ => None,
        }
    }

    /// The error of the first refinement, when it failed and there is nothing to review.
    pub fn refine_failure(&self) -> Option<&str> {
        match &self.phase {
            // Only while no new refinement runs (a retry may still succeed).
            Phase::Ready(l) if l.model.session.is_none() && !l.worker.busy() => {
                l.worker_error.as_deref()
            }
            _ => None,
        }
    }

    /// Whether nothing is pending: opened, refined, the current frame decoded, no re-refinement
    /// running. Headless renders wait for this.
    pub fn settled(&self) -> bool {
        match &self.phase {
            // A first refinement that failed: nothing more will come.
            Phase::Ready(_) if self.refine_failure().is_some() => true,
            Phase::Ready(l) => {
                !l.worker.busy()
                    && l.model.session.is_some()
                    && l.model.current().is_some()
                    && l.model.refining_tracks.is_empty()
            }
            Phase::Failed(_) => true,
            Phase::Preparing { .. } => false,
        }
    }

    fn poll(&mut self) {
        if let Phase::Preparing { rx, .. } = &self.phase
            && let Ok(r) = rx.try_recv()
        {
            self.phase = match r {
                Ok(l) => Phase::Ready(l),
                Err(e) => Phase::Failed(e.to_string()),
            };
        }
        let Phase::Ready(l) = &mut self.phase else {
            return;
        };
        while let Some(ev) = l.worker.poll() {
            match ev {
                WorkerEvent::Stage(s) => l.model.stage = Some(s),
                WorkerEvent::Refined {
                    result,
                    partial,
                    seconds,
                } => {
                    if !partial {
                        // What made these boxes, with what the worker measured over the
                        // dataset: the session records it, and a track re-refined after
                        // an override uses it.
                        l.model.config = result.report.config.clone();
                    }
                    l.model.on_refined(&result, partial);
                    l.model.stage = None;
                    l.refine_seconds = Some(seconds);
                }
                WorkerEvent::Failed(e) => {
                    l.model.stage = None;
                    l.model.refining_tracks.clear();
                    l.model.errors.push(format!("refinement failed: {e}"));
                    l.worker_error = Some(e);
                }
                WorkerEvent::Cancelled => {
                    l.model.stage = None;
                    l.model.refining_tracks.clear();
                    l.model.status = "refinement cancelled".into();
                }
            }
        }
        for f in l.loader.poll() {
            l.model.insert_frame(f);
        }
        if l.model.current().is_none() {
            l.loader.forget(l.model.frame);
            l.loader.request(l.model.frame);
        }
        // Autosave shortly after a change.
        if let Some(t) = l.model.dirty_since {
            let wait = std::time::Duration::from_millis(300);
            if t.elapsed() >= wait {
                if let Err(e) = l.model.save() {
                    l.model.errors.push(format!("autosave failed: {e}"));
                    l.model.dirty_since = None;
                }
            } else {
                self.ctx.request_repaint_after(wait);
            }
        }
    }

    /// Applies a view's event.
    pub fn apply(&mut self, ev: ViewEvent) {
        let Phase::Ready(l) = &mut self.phase else {
            return;
        };
        let job = match ev {
            ViewEvent::Select(t) => {
                l.model.select(t, false);
                None
            }
            ViewEvent::SelectAndJump(t) => {
                l.model.select(Some(t), true);
                None
            }
            ViewEvent::Frame(f) => {
                l.model.set_frame(f);
                None
            }
            ViewEvent::Act(a) => l.model.act(a),
            ViewEvent::AcceptConfident(p) => {
                let n = l.model.accept_confident(p);
                self.notice = Some(if n == 0 {
                    format!("no pending track is at least {:.0} % sure", 100.0 * p)
                } else {
                    format!(
                        "accepted {n} tracks whose state is at least {:.0} % sure (Ctrl+Z undoes all)",
                        100.0 * p
                    )
                });
                None
            }
        };
        if let Some(j) = job
            && let Err(e) = l.worker.submit(j)
        {
            l.model.errors.push(e);
        }
    }

    /// Undo (or redo).
    pub fn undo(&mut self, redo: bool) {
        let Phase::Ready(l) = &mut self.phase else {
            return;
        };
        if let Some(j) = l.model.undo(redo)
            && let Err(e) = l.worker.submit(j)
        {
            l.model.errors.push(e);
        }
    }

    /// Re-runs the refinement of the whole sequence with the reviewer's overrides.
    pub fn refine_all(&mut self) {
        let Phase::Ready(l) = &mut self.phase else {
            return;
        };
        let overrides = crate::pipeline::refine::Overrides {
            states: l
                .model
                .session
                .as_ref()
                .map(|s| s.decisions.state_overrides())
                .unwrap_or_default(),
            only: None,
        };
        let job = Job::All {
            config: l.model.config.clone(),
            overrides,
        };
        if let Err(e) = l.worker.submit(job) {
            l.model.errors.push(e);
        }
    }

    /// Saves the session now (what quitting does).
    pub fn save_now(&mut self) -> Result<()> {
        match self.loaded_mut() {
            Some(l) => l.model.save(),
            None => Ok(()),
        }
    }

    /// Exports the session to `out`.
    pub fn export_to(&mut self, out: &Path, force: bool) -> Result<()> {
        let Phase::Ready(l) = &mut self.phase else {
            return Err(Error::Usage("nothing is open".into()));
        };
        l.model.save()?;
        let s = l
            .model
            .session
            .as_ref()
            .ok_or_else(|| Error::Usage("the refinement has not finished yet".into()))?;
        let r = export_session(s, &l.model.session_path, out, force, 1)?;
        self.notice = Some(format!(
            "exported {} tracks, {} boxes to {}",
            r.tracks,
            r.boxes,
            r.out.display()
        ));
        Ok(())
    }

    /// Draws the whole app into `ui` (what `eframe` and the headless renders call).
    pub fn draw(&mut self, ui: &mut egui::Ui) {
        self.poll();
        let ctx = ui.ctx().clone();
        // Drag and drop of a dataset folder.
        let dropped: Option<PathBuf> = ctx.input(|i| {
            i.raw
                .dropped_files
                .iter()
                .find_map(|f| Some(f.path().to_path_buf()).filter(|p| !p.as_os_str().is_empty()))
        });
        if let Some(p) = dropped {
            self.open(LaunchOptions {
                root: Some(p),
                ..Default::default()
            });
        }
        self.keyboard(&ctx);
        egui::Panel::top("menu").show(ui, |ui| self.menu(ui));
        let notice = self.notice.clone();
        let mut events: Vec<ViewEvent> = Vec::new();
        match &mut self.phase {
            Phase::Preparing {
                what,
                demo: Some(progress),
                preview,
                ..
            } => {
                preview.update(&ctx, progress);
                let (done, total, _) = progress.counts();
                let what = what.clone();
                egui::CentralPanel::default().show(ui, |ui| {
                    first_start::show(ui, &what, done, total, preview);
                });
                // The writer's threads do not wake the UI: look again soon.
                ctx.request_repaint_after(std::time::Duration::from_millis(100));
            }
            Phase::Preparing { what, .. } => {
                let what = what.clone();
                egui::CentralPanel::default().show(ui, |ui| {
                    ui.centered_and_justified(|ui| {
                        ui.horizontal(|ui| {
                            ui.spinner();
                            ui.label(what);
                        });
                    });
                });
            }
            Phase::Failed(e) => {
                let e = e.clone();
                egui::CentralPanel::default().show(ui, |ui| {
                    ui.heading("Could not open the dataset");
                    ui.colored_label(egui::Color32::LIGHT_RED, e);
                    ui.label("File → Open dataset… or drop a KITTI folder on this window.");
                });
            }
            Phase::Ready(l) => {
                // Playback at 10 Hz.
                let now = ctx.input(|i| i.time);
                if l.playing {
                    if now - l.last_step >= 0.1 {
                        l.last_step = now;
                        if l.model.frame + 1 >= l.model.frame_count() {
                            l.playing = false;
                        } else {
                            events.push(ViewEvent::Frame(l.model.frame + 1));
                        }
                    }
                    ctx.request_repaint_after(std::time::Duration::from_millis(30));
                }
                egui::Panel::bottom("timeline").show(ui, |ui| {
                    Self::status(ui, l, &notice);
                    if let Some(e) = Self::timeline(ui, l) {
                        events.push(e);
                    }
                });
                egui::Panel::right("tracks")
                    .default_size(380.0)
                    .resizable(true)
                    .show(ui, |ui| {
                        l.rects.table = Some(ui.max_rect());
                        if let Some(e) = Self::review_panel(ui, l) {
                            events.push(e);
                        }
                        ui.separator();
                        if let Some(e) = l.table.ui(ui, &l.model) {
                            events.push(e);
                        }
                    });
                egui::CentralPanel::default().show(ui, |ui| {
                    let w = ui.available_width();
                    let cam_h = (w * 375.0 / 1242.0).min(ui.available_height() * 0.5);
                    ui.allocate_ui(egui::Vec2::new(w, cam_h), |ui| {
                        if let Some(e) = l.camera.ui(ui, &l.model) {
                            events.push(e);
                        }
                    });
                    l.rects.camera = l.camera.placed;
                    ui.separator();
                    let rest = ui.available_size();
                    ui.horizontal(|ui| {
                        ui.allocate_ui(egui::Vec2::new(rest.x * 0.5, rest.y), |ui| {
                            l.rects.bev = Some(ui.max_rect());
                            ui.vertical(|ui| {
                                if let Some(e) = l.bev.ui(ui, &l.model) {
                                    events.push(e);
                                }
                            });
                        });
                        ui.separator();
                        ui.allocate_ui(egui::Vec2::new(ui.available_width(), rest.y), |ui| {
                            l.rects.velocity = Some(ui.max_rect());
                            ui.vertical(|ui| {
                                if let Some(e) = l.velocity.ui(ui, &l.model) {
                                    events.push(e);
                                }
                            });
                        });
                    });
                });
            }
        }
        for e in events {
            self.apply(e);
        }
        self.help(&ctx);
    }
}

/// The shortcut sheet.
pub const SHORTCUTS: &[(&str, &str)] = &[
    ("← / →", "previous / next frame"),
    ("Home / End", "first / last frame"),
    ("Space", "play / pause"),
    ("J / K", "previous / next track in the review queue"),
    (
        "A / R",
        "accept / reject the track (then the next that needs a look)",
    ),
    (
        "Shift+A",
        "accept every pending track whose state is at least 95 % sure (one undo step)",
    ),
    (
        "S / M / U",
        "set the track static / moving / undecided (re-refines it)",
    ),
    ("X", "reject / restore the track's box in this frame"),
    ("Ctrl+Z / Ctrl+Shift+Z", "undo / redo"),
    (
        "1 … 5",
        "layers: initial, refined, ground truth, lidar in camera, masks",
    ),
    ("F", "bird's-eye view follows the ego car"),
    ("Esc", "clear the selection"),
    ("?", "this sheet"),
];

impl eframe::App for TtlApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.draw(ui);
    }

    fn save(&mut self, storage: &mut dyn eframe::Storage) {
        eframe::set_value(storage, RECENT_KEY, &self.recent);
        if let Some(l) = self.loaded_mut()
            && l.model.dirty_since.is_some()
        {
            let _ = l.model.save();
        }
    }

    fn on_exit(&mut self) {
        if let Some(l) = self.loaded_mut()
            && let Err(e) = l.model.save()
        {
            eprintln!("time-to-label: could not save the session: {e}");
        }
    }
}

/// Opens the app window.
pub fn run(opts: LaunchOptions) -> Result<()> {
    #[cfg(target_os = "linux")]
    if std::env::var_os("DISPLAY").is_none() && std::env::var_os("WAYLAND_DISPLAY").is_none() {
        return Err(Error::App(format!(
            "no display (neither DISPLAY nor WAYLAND_DISPLAY is set): {HEADLESS}"
        )));
    }
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1600.0, 1000.0])
            .with_title("time-to-label")
            .with_drag_and_drop(true),
        renderer: eframe::Renderer::Wgpu,
        ..Default::default()
    };
    eframe::run_native(
        "time-to-label",
        native,
        Box::new(move |cc| Ok(Box::new(TtlApp::new(cc, opts)))),
    )
    .map_err(|e| Error::App(format!("cannot open the window: {e}; {HEADLESS}")))
}

/// What to do without a window.
const HEADLESS: &str = "the review app needs a window. Without one: `ttl render [ROOT] --out shot.png` draws the app into a PNG, `ttl refine ROOT --detections DIR --out OUT` refines, `ttl decide SESSION accept:ID …` and `ttl export SESSION --out DIR` review and export";
