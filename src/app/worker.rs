//! Background work: refinement in a named worker thread with progress and cancel, and
//! frame loading (decode image, scan and mask, prepare draw data) ahead of the cursor.
//! Both talk to the UI over bounded channels and wake it with `request_repaint`.

use crate::pipeline::batch::with_dataset_depth_scales;
use crate::pipeline::config::RefineConfig;
use crate::pipeline::refine::{
    Overrides, Progress, RefinedSequence, SequenceInput, refine_sequence_progress,
};
use crate::review::source::{FrameData, ReviewSource};
use std::collections::{BTreeSet, VecDeque};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::sync::{Arc, Mutex};

/// What the refinement worker is asked to do.
#[derive(Debug, Clone)]
pub enum Job {
    /// Refine every track.
    All {
        /// Configuration.
        config: RefineConfig,
        /// The reviewer's overrides.
        overrides: Overrides,
    },
    /// Re-refine some tracks (after an override).
    Tracks {
        /// Configuration.
        config: RefineConfig,
        /// The reviewer's overrides (`only` names the tracks).
        overrides: Overrides,
    },
}

/// What the refinement worker reports.
#[derive(Debug)]
pub enum WorkerEvent {
    /// A stage started: its name.
    Stage(&'static str),
    /// A result: the whole sequence, or only the re-refined tracks when `partial`.
    Refined {
        /// The refinement.
        result: Box<RefinedSequence>,
        /// Whether only some tracks were refined.
        partial: bool,
        /// Seconds it took.
        seconds: f64,
    },
    /// Refinement failed (the message names the file and the problem).
    Failed(String),
    /// The job was cancelled.
    Cancelled,
}

/// The refinement worker thread.
pub struct RefineWorker {
    jobs: SyncSender<Job>,
    events: Receiver<WorkerEvent>,
    progress: Arc<Progress>,
    busy: bool,
}

/// The fault-injection seam of the worker-fault tests (built with the `fault-injection`
/// feature only, which the tests turn on): 0 none, 1 the next jobs fail with an error, 2
/// they panic.
#[cfg(feature = "fault-injection")]
pub static FAULT: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// The injected fault now (always none without the `fault-injection` feature).
fn injected_fault() -> u8 {
    #[cfg(feature = "fault-injection")]
    {
        FAULT.load(Ordering::Relaxed)
    }
    #[cfg(not(feature = "fault-injection"))]
    {
        0
    }
}

/// What the worker keeps between jobs: the prepared input (and the settings it was
/// prepared for), and the settings a whole-sequence job asked for with what the dataset's
/// survey made of them.
#[derive(Default)]
struct Kept {
    input: Option<(RefineConfig, SequenceInput)>,
    surveyed: Option<(RefineConfig, RefineConfig)>,
}

/// `config` with the detector's depth-scale spread and the poses' common scale measured
/// over the dataset's sequences with detections ([`with_dataset_depth_scales`]) where it
/// leaves them open: once per configuration asked for.
fn surveyed(
    source: &ReviewSource,
    kept: &mut Kept,
    config: RefineConfig,
    events: &SyncSender<WorkerEvent>,
) -> RefineConfig {
    if !config.measures_depth_scales() {
        return config;
    }
    if let Some((asked, got)) = &kept.surveyed
        && *asked == config
    {
        return got.clone();
    }
    let _ = events.try_send(WorkerEvent::Stage(
        "measuring the detector's depth scales over the dataset",
    ));
    // A survey that fails leaves the sequence to measure its own (the refinement then
    // reports what is wrong with its own inputs).
    let got = with_dataset_depth_scales(
        &source.dataset,
        &source.sequence,
        &source.detections_path,
        &source.poses_choice,
        &config,
    )
    .unwrap_or_else(|_| config.clone());
    kept.surveyed = Some((config, got.clone()));
    got
}

fn run_job(
    source: &ReviewSource,
    kept: &mut Kept,
    job: Job,
    progress: &Progress,
    events: &SyncSender<WorkerEvent>,
) -> Option<WorkerEvent> {
    let cancel = &progress.cancel;
    let (config, overrides, partial) = match job {
        Job::All { config, overrides } => {
            (surveyed(source, kept, config, events), overrides, false)
        }
        Job::Tracks { config, overrides } => (config, overrides, true),
    };
    let input = &mut kept.input;
    let t0 = std::time::Instant::now();
    let stale = input
        .as_ref()
        .is_none_or(|(c, _)| c.mode != config.mode || c.use_lidar != config.use_lidar);
    if stale {
        let _ = events.try_send(WorkerEvent::Stage("selecting lidar points"));
        match source.refine_input(&config) {
            Ok(i) => *input = Some((config.clone(), i)),
            Err(e) => return Some(WorkerEvent::Failed(e.to_string())),
        }
    }
    if cancel.load(Ordering::Relaxed) {
        return Some(WorkerEvent::Cancelled);
    }
    let (_, inp) = input.as_ref()?;
    let fault = injected_fault();
    let _ = events.try_send(WorkerEvent::Stage("refining"));
    // A panic inside the refinement is caught and reported; the app keeps working.
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match fault {
        1 => Err(crate::Error::Injected(format!("sequence {}", inp.name))),
        #[allow(clippy::panic)]
        2 => panic!("injected panic"),
        _ => refine_sequence_progress(inp, &config, &overrides, progress),
    }));
    if cancel.load(Ordering::Relaxed) {
        return Some(WorkerEvent::Cancelled);
    }
    Some(match r {
        Ok(Ok(result)) => WorkerEvent::Refined {
            result: Box::new(result),
            partial,
            seconds: t0.elapsed().as_secs_f64(),
        },
        Ok(Err(crate::Error::Cancelled)) => WorkerEvent::Cancelled,
        Ok(Err(e)) => WorkerEvent::Failed(e.to_string()),
        Err(_) => WorkerEvent::Failed("the refinement panicked (a bug: please report it)".into()),
    })
}

impl RefineWorker {
    /// Starts the worker for one sequence; `wake` is called after each event.
    pub fn start(source: Arc<ReviewSource>, wake: impl Fn() + Send + 'static) -> Self {
        let (jobs, job_rx) = sync_channel::<Job>(4);
        let (ev_tx, events) = sync_channel::<WorkerEvent>(16);
        let progress = Arc::new(Progress::default());
        let c = progress.clone();
        let spawned = std::thread::Builder::new()
            .name("ttl-refine".into())
            .spawn(move || {
                let mut kept = Kept::default();
                while let Ok(job) = job_rx.recv() {
                    c.cancel.store(false, Ordering::Relaxed);
                    c.done.store(0, Ordering::Relaxed);
                    c.total.store(0, Ordering::Relaxed);
                    if let Some(ev) = run_job(&source, &mut kept, job, &c, &ev_tx) {
                        if ev_tx.send(ev).is_err() {
                            return;
                        }
                        wake();
                    }
                }
            });
        if let Err(e) = spawned {
            tracing_fallback(&format!("cannot start the refinement thread: {e}"));
        }
        Self {
            jobs,
            events,
            progress,
            busy: false,
        }
    }

    /// Queues a job (refused with a message when the queue is full).
    pub fn submit(&mut self, job: Job) -> Result<(), String> {
        self.jobs
            .try_send(job)
            .map_err(|_| "the refinement worker is busy; try again".to_string())?;
        self.busy = true;
        Ok(())
    }

    /// Asks the running job to stop.
    pub fn cancel(&self) {
        self.progress.cancel.store(true, Ordering::Relaxed);
    }

    /// Tracks refined of total in the running job.
    pub fn progress(&self) -> (usize, usize) {
        (
            self.progress.done.load(Ordering::Relaxed),
            self.progress.total.load(Ordering::Relaxed),
        )
    }

    /// Whether a job is running or queued.
    pub fn busy(&self) -> bool {
        self.busy
    }

    /// The next event, if one is waiting.
    pub fn poll(&mut self) -> Option<WorkerEvent> {
        match self.events.try_recv() {
            Ok(ev) => {
                if !matches!(ev, WorkerEvent::Stage(_)) {
                    self.busy = false;
                }
                Some(ev)
            }
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => {
                let was = self.busy;
                self.busy = false;
                was.then(|| WorkerEvent::Failed("the refinement thread stopped".into()))
            }
        }
    }
}

fn tracing_fallback(msg: &str) {
    eprintln!("time-to-label: {msg}");
}

/// A frame ready to draw: decoded and converted off the UI thread.
#[derive(Debug)]
pub struct PreparedFrame {
    /// The frame.
    pub frame: u32,
    /// The raw data.
    pub data: FrameData,
    /// The image as egui wants it.
    pub image: Option<egui::ColorImage>,
    /// The instance mask as a translucent overlay.
    pub mask: Option<egui::ColorImage>,
    /// The scan as GPU vertices: velodyne x, y, z and reflectance.
    pub points: Arc<Vec<[f32; 4]>>,
    /// Milliseconds loading and preparing took.
    pub prepare_ms: f64,
}

/// A colour per mask instance id (0 stays clear).
fn mask_colour(id: u16) -> [u8; 4] {
    if id == 0 {
        return [0, 0, 0, 0];
    }
    let h = u32::from(id).wrapping_mul(2_654_435_761);
    [
        (h >> 24) as u8 | 0x40,
        (h >> 16) as u8 | 0x40,
        (h >> 8) as u8 | 0x40,
        110,
    ]
}

/// Loads and prepares one frame (what the frame loader does, and what `ttl bench frames`
/// times).
pub fn prepare_frame(source: &ReviewSource, frame: u32) -> PreparedFrame {
    let t0 = std::time::Instant::now();
    let data = source.frame_data(frame);
    let image = data.image.as_ref().map(|im| {
        egui::ColorImage::from_rgb([im.width() as usize, im.height() as usize], im.as_raw())
    });
    let mask = data.mask.as_ref().map(|m| {
        let rgba: Vec<u8> = m.ids.iter().flat_map(|&i| mask_colour(i)).collect();
        egui::ColorImage::from_rgba_unmultiplied([m.width as usize, m.height as usize], &rgba)
    });
    let points = Arc::new(
        data.points
            .as_ref()
            .map(|p| p.iter().map(|q| [q.x, q.y, q.z, q.reflectance]).collect())
            .unwrap_or_default(),
    );
    PreparedFrame {
        frame,
        data,
        image,
        mask,
        points,
        prepare_ms: t0.elapsed().as_secs_f64() * 1000.0,
    }
}

/// The frame loader thread: loads what is asked and the frames just ahead.
pub struct FrameLoader {
    requests: SyncSender<u32>,
    frames: Receiver<Arc<PreparedFrame>>,
    pending: Arc<Mutex<BTreeSet<u32>>>,
}

/// Frames loaded ahead of the requested one.
pub const LOOKAHEAD: u32 = 3;

impl FrameLoader {
    /// Starts the loader for one sequence.
    pub fn start(source: Arc<ReviewSource>, wake: impl Fn() + Send + 'static) -> Self {
        let (requests, req_rx) = sync_channel::<u32>(64);
        let (tx, frames) = sync_channel::<Arc<PreparedFrame>>(8);
        let pending = Arc::new(Mutex::new(BTreeSet::new()));
        let spawned = std::thread::Builder::new()
            .name("ttl-frames".into())
            .spawn(move || {
                let mut recent: VecDeque<u32> = VecDeque::new();
                while let Ok(mut f) = req_rx.recv() {
                    // Only the newest request matters when the cursor moves fast.
                    while let Ok(g) = req_rx.try_recv() {
                        f = g;
                    }
                    for k in f..(f + 1 + LOOKAHEAD).min(source.frames.max(f + 1)) {
                        if recent.contains(&k) && k != f {
                            continue;
                        }
                        let p = Arc::new(prepare_frame(&source, k));
                        if tx.send(p).is_err() {
                            return;
                        }
                        wake();
                        recent.push_back(k);
                        if recent.len() > 8 {
                            recent.pop_front();
                        }
                    }
                }
            });
        if let Err(e) = spawned {
            tracing_fallback(&format!("cannot start the frame loader: {e}"));
        }
        Self {
            requests,
            frames,
            pending,
        }
    }

    /// Asks for a frame (and those ahead of it).
    pub fn request(&self, frame: u32) {
        if let Ok(mut p) = self.pending.lock()
            && p.insert(frame)
        {
            let _ = self.requests.try_send(frame);
        }
    }

    /// Forgets that a frame was asked for (so it can be asked again).
    pub fn forget(&self, frame: u32) {
        if let Ok(mut p) = self.pending.lock() {
            p.remove(&frame);
        }
    }

    /// The frames loaded since the last call.
    pub fn poll(&self) -> Vec<Arc<PreparedFrame>> {
        let mut out = Vec::new();
        while let Ok(f) = self.frames.try_recv() {
            if let Ok(mut p) = self.pending.lock() {
                p.remove(&f.frame);
            }
            out.push(f);
        }
        out
    }
}
