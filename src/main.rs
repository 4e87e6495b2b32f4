//! The `ttl` command line.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use time_to_label::ego::PoseSource;
use time_to_label::kitti::Dataset;
use time_to_label::{Error, Result, fsutil, info};

/// time-to-label: 3D pseudo-labels for cars from noisy detections, lidar and time.
#[derive(Parser)]
#[command(name = "ttl", version, about, long_about = None)]
struct Cli {
    /// Without a command, the review app opens on the built-in demo sequence.
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Describe a KITTI dataset: layout, sequences, frames, objects per class, which inputs
    /// each sequence has, and every problem found. Exits with 1 when there are problems.
    Info {
        /// The dataset root (a folder with training/ and/or testing/, one split, or raw data).
        root: PathBuf,
        /// Also write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Write the ego poses of a sequence (camera of frame i → camera of frame 0) as JSON:
    /// {"source": "oxts", "frames": [{"frame": 0, "T_cam0_cami": [16 numbers, row-major]}, …]}.
    Poses {
        /// The dataset root.
        root: PathBuf,
        /// The sequence (e.g. 0000, or training/0000).
        #[arg(long)]
        seq: String,
        /// Where the poses come from: the oxts packets, the sequence's poses file, or lidar
        /// odometry (scan-to-scan point-to-plane ICP).
        #[arg(long, value_enum, default_value = "oxts")]
        source: SourceArg,
        /// The output JSON file.
        #[arg(long)]
        json: PathBuf,
        /// Also compare with poses from this source: drift per 100 m (KITTI odometry style).
        #[arg(long, value_enum)]
        against: Option<SourceArg>,
        /// With `--source lidar`: leave out the points inside these detections (a file, or a
        /// folder of SSSS.txt), since cars may move.
        #[arg(long)]
        detections: Option<PathBuf>,
    },
    /// KITTI object evaluation (AP 2D, BEV, 3D, AOS; Easy/Moderate/Hard; R11 and R40) in the
    /// settings iou_0.7, iou_0.5 (official: 2D/AOS 0.7, BEV/3D 0.5) and iou_0.5_all, with
    /// the numbers the official devkit's Python port prints.
    Eval(EvalArgs),
    /// Write a synthetic KITTI tracking sequence with known truth: calib, oxts, velodyne,
    /// image_02, label_02, masks (16-bit PNG, track id + 1 per pixel) and detections from
    /// the noise model, under OUT/training/, plus OUT/demo.json (every car's truth).
    Demo {
        /// Output folder (a dataset root).
        out: PathBuf,
        /// Random seed: the output is a pure function of the options.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Frames at 10 Hz.
        #[arg(long, default_value_t = 200)]
        frames: usize,
        /// Parked cars.
        #[arg(long, default_value_t = 24)]
        parked: usize,
        /// Moving cars.
        #[arg(long, default_value_t = 8)]
        moving: usize,
        /// Sequence name.
        #[arg(long, default_value = "0000")]
        seq: String,
        /// A noise-model JSON for the detections (defaults for missing fields).
        #[arg(long)]
        noise: Option<PathBuf>,
        #[command(flatten)]
        output: OutputArgs,
    },
    /// Turn ground truth (a label_02 file or a folder of them, real KITTI too) into noisy
    /// monocular-like detections with the noise model.
    Perturb {
        /// A label_02 file or folder.
        #[arg(long)]
        gt: PathBuf,
        /// Output file (or folder, for a folder of ground truth).
        #[arg(long)]
        out: PathBuf,
        /// Random seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// A noise-model JSON (defaults for missing fields).
        #[arg(long)]
        noise: Option<PathBuf>,
        #[command(flatten)]
        output: OutputArgs,
    },
    /// Refine detections into pseudo-labels: track them in the world frame, classify each
    /// track's motion, apply the temporal term, propagate static cars. Writes
    /// OUT/label_02/SSSS.txt and OUT/report/SSSS.json.
    Refine(RefineArgs),
    /// Measure the Chamfer pose refinement on a fixed workload (a perf workload JSON, as the
    /// Python references read it): speed and final pose error.
    /// Benchmarks of the refinement kernels.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The PCA car shape space: build it from the built-in car models, or describe one.
    #[command(subcommand)]
    ShapeSpace(ShapeCommand),
    /// Open the review app on a sequence (the built-in demo sequence without ROOT).
    Review(ViewArgs),
    /// Draw the whole app offscreen into a PNG (scripted screenshots).
    Render {
        #[command(flatten)]
        view: ViewArgs,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
        /// Size in points, WxH.
        #[arg(long, default_value = "1600x1000")]
        size: String,
        /// Give up after this many seconds (the refinement runs first when there is no
        /// session yet).
        #[arg(long, default_value_t = 600)]
        timeout: u64,
    },
    /// List the saved review sessions: path, dataset, sequence, tracks decided of total,
    /// last change.
    Sessions {
        /// The sessions folder (default: $TTL_SESSIONS_DIR, else the user's data folder).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// Export a review session's accepted tracks: OUT/label_02/SSSS.txt,
    /// OUT/label_2/NNNNNN.txt and OUT/manifest.json (atomically).
    Export {
        /// The session file (see `ttl sessions`).
        session: PathBuf,
        /// The export folder (refused inside a dataset or over ground truth).
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing export.
        #[arg(long)]
        force: bool,
        /// The self-training iteration, written to the manifest.
        #[arg(long, default_value_t = 1)]
        iteration: u32,
    },
    /// Apply review actions to a session from the command line, saving after each as the
    /// app's autosave does: accept:ID, reject:ID, static:ID, moving:ID, undecided:ID,
    /// reject-box:ID:FRAME, restore-box:ID:FRAME, accept-confident:P (every pending track
    /// whose automatic state is at least P sure, as one step), undo, redo (a bulk step is
    /// undone whole). State changes are recorded; re-refine in the app or with `ttl review`.
    Decide {
        /// The session file.
        session: PathBuf,
        /// The actions, in order.
        #[arg(required = true)]
        actions: Vec<String>,
        /// Apply the list this many times (a stress loop for crash tests).
        #[arg(long, default_value_t = 1)]
        repeat: usize,
    },
    /// Merge the output folders of the shards of one `ttl refine --shard I/N` run into one
    /// folder, checking that every shard is there once, every sequence finished, none doubled.
    Merge {
        /// The shard output folders.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// The merged folder.
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing merge.
        #[arg(long)]
        force: bool,
    },
    /// Measure the app's data path on a sequence: start-up (open + session), per-frame
    /// load and draw-data preparation, peak memory.
    BenchApp {
        #[command(flatten)]
        view: ViewArgs,
        /// Frames to step through (all when not given).
        #[arg(long)]
        frames: Option<u32>,
        /// Also write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

#[derive(clap::Args, Clone)]
struct ViewArgs {
    /// The dataset root (the built-in demo sequence when left out).
    root: Option<PathBuf>,
    /// The sequence (the first when left out).
    #[arg(long)]
    seq: Option<String>,
    /// Detections: a file, or a folder of SSSS.txt (default: SPLIT/detections/).
    #[arg(long)]
    detections: Option<PathBuf>,
    /// Show a `ttl refine --out` folder instead of refining on open.
    #[arg(long)]
    refined: Option<PathBuf>,
    /// Start on this frame.
    #[arg(long)]
    frame: Option<u32>,
    /// Select this track.
    #[arg(long)]
    select: Option<u32>,
    /// Ego poses: auto (oxts, else the dataset's poses file, else lidar odometry from the
    /// scans), oxts, lidar, or a folder of SSSS.txt poses files.
    #[arg(long, default_value = "auto")]
    poses: time_to_label::pipeline::batch::PosesChoice,
    /// The settings to refine with when the sequence has no session yet: default or paper.
    #[arg(long, value_enum)]
    preset: Option<time_to_label::pipeline::Preset>,
    /// A RefineConfig JSON over the preset (for a sequence with no session yet).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The PCA shape space the detections' codes are in (default: the built-in one).
    #[arg(long)]
    shape_space: Option<PathBuf>,
    /// Take no shape codes from the detections' extra columns.
    #[arg(long)]
    ignore_codes: bool,
}

/// The refinement settings of `--preset`, `--config`, `--shape-space` and `--ignore-codes`.
fn refine_settings(
    preset: Option<time_to_label::pipeline::Preset>,
    config: Option<&std::path::Path>,
    shape_space: Option<&std::path::Path>,
    ignore_codes: bool,
) -> Result<time_to_label::pipeline::RefineConfig> {
    use time_to_label::pipeline::RefineConfig;
    let base = preset.unwrap_or_default();
    let mut cfg = match config {
        Some(p) => RefineConfig::read_over(p, base)?,
        None => RefineConfig::preset(base),
    };
    if let Some(p) = shape_space {
        // Read now, so a bad file is reported before any work.
        time_to_label::shape::ShapeSpace::read(p)?;
        cfg.shape_space = Some(std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf()));
    }
    cfg.ignore_codes |= ignore_codes;
    Ok(cfg)
}

#[cfg(feature = "app")]
impl ViewArgs {
    fn launch(&self) -> Result<time_to_label::app::LaunchOptions> {
        let custom = self.preset.is_some()
            || self.config.is_some()
            || self.shape_space.is_some()
            || self.ignore_codes;
        let config = if custom {
            Some(refine_settings(
                self.preset,
                self.config.as_deref(),
                self.shape_space.as_deref(),
                self.ignore_codes,
            )?)
        } else {
            None
        };
        Ok(time_to_label::app::LaunchOptions {
            root: self.root.clone(),
            sequence: self.seq.clone(),
            detections: self.detections.clone(),
            refined: self.refined.clone(),
            frame: self.frame,
            select: self.select,
            sessions_dir: None,
            poses: self.poses.clone(),
            demo_dir: None,
            demo_config: None,
            config,
        })
    }
}

#[derive(Subcommand)]
enum BenchCommand {
    /// The Chamfer pose refinement on a fixed workload (a perf workload JSON, as the Python
    /// references read it): speed and final pose error.
    Chamfer {
        /// The workload JSON: observations with lidar points, model points, initial and
        /// true poses.
        #[arg(long)]
        workload: PathBuf,
        /// Optimiser: gn (damped Gauss–Newton) or adam.
        #[arg(long, default_value = "gn")]
        method: String,
        /// Chamfer term: symmetric, visible or lidar-to-model.
        #[arg(long, default_value = "symmetric")]
        variant: String,
        /// Threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Refine the workload this many times and report the median run (on a shared
        /// machine one run can be slowed by its neighbours).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1000))]
        runs: u64,
        /// Also write the figures as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum ShapeCommand {
    /// Build the space from the built-in models (sedan, hatchback, wagon, SUV, van, pickup,
    /// compact, coupe, …) and write it as JSON.
    Build {
        /// Output file.
        #[arg(long, default_value = "assets/shape_space.json")]
        out: PathBuf,
        /// Number of principal components to keep.
        #[arg(long, default_value_t = time_to_label::shape::DEFAULT_COMPONENTS)]
        components: usize,
    },
    /// Describe a space (the built-in one when no file is given).
    Info {
        /// A shape-space JSON file.
        file: Option<PathBuf>,
    },
}

/// Options of `ttl eval`.
#[derive(clap::Args)]
struct EvalArgs {
    /// Ground truth: a label_2 folder (per frame), a label_02 folder (per sequence), or a
    /// dataset root holding one of them.
    #[arg(long)]
    gt: PathBuf,
    /// Detections, laid out like the ground truth (KITTI format with score, or AB3DMOT
    /// CSV per sequence). Repeat for several sets: one table row each.
    #[arg(long, required = true)]
    det: Vec<PathBuf>,
    /// The class to evaluate (compared case-insensitively; Van is ignored for Car).
    #[arg(long, default_value = "Car")]
    class: String,
    /// Sequences to evaluate (tracking layout); repeat or comma-separate. Default: all.
    #[arg(long, value_delimiter = ',')]
    seq: Vec<String>,
    /// Count a ground-truth frame (or sequence) without a detection file as no detections.
    #[arg(long)]
    missing_as_empty: bool,
    /// Write the results as JSON: {"Car": {"iou_0.7": {"2d": {"r11": [e, m, h], "r40":
    /// [e, m, h]}, "bev": …, "3d": …, "aos": …}, "iou_0.5": …, "iou_0.5_all": …}}; with
    /// several --det, an object keyed by each set's name.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Restrict AP to ground-truth tracks of one motion state (tracking layout; see
    /// ARCHITECTURE.md for the rule): others are ignored and detections matched to them
    /// dropped.
    #[arg(long, value_enum)]
    only: Option<OnlyArg>,
    /// A refinement report (report/SSSS.json) or a folder of them: print the motion table
    /// (precision and boxes per state, undecided boxes); also in the JSON under "motion".
    #[arg(long)]
    motion: Option<PathBuf>,
    /// Also report tracking quality of the detections' track ids (a refine output's
    /// label_02): ground-truth tracks covered by one track, identity switches.
    #[arg(long)]
    tracks: bool,
    /// Over which frames a ground-truth track's motion state is judged in the motion
    /// table: the predicted track's interval, or the whole ground-truth track.
    #[arg(long, value_enum, default_value = "interval")]
    motion_gt: MotionGtArg,
    /// The overlap setting of the several-sets table.
    #[arg(long, value_enum, default_value = "iou-0.5")]
    table_setting: SettingArg,
}

/// What a writer may write into beyond the output guard's rules (see `ttl --help`).
#[derive(clap::Args, Clone, Copy)]
struct OutputArgs {
    /// Write into an existing folder that time-to-label did not make (files of the same
    /// names in it are replaced).
    #[arg(long)]
    allow_existing: bool,
    /// Write into a dataset's folders (label_02, calib, …) or over this run's inputs. Their
    /// ground truth is replaced: only for a copy you mean to change.
    #[arg(long)]
    overwrite_inputs: bool,
}

impl OutputArgs {
    fn allow(self) -> time_to_label::guard::Allow {
        time_to_label::guard::Allow {
            existing: self.allow_existing,
            ground_truth: self.overwrite_inputs,
        }
    }
}

/// Options of `ttl refine`.
#[derive(clap::Args)]
struct RefineArgs {
    /// The dataset root: tracking layout (sequences), or object layout (single frames,
    /// Chamfer only; detections are label_2 files NNNNNN.txt, output OUT/label_2/).
    root: PathBuf,
    /// Sequences: SSSS, a comma-separated list, or all.
    #[arg(long, default_value = "all")]
    seq: String,
    /// Detections: a folder of SSSS.txt (KITTI tracking format with score, or AB3DMOT
    /// CSV), or one file for one sequence.
    #[arg(long)]
    detections: PathBuf,
    /// Ego poses: auto (oxts where present, else the dataset's poses folder, else lidar
    /// odometry where there are scans), oxts, lidar (odometry from the scans: scan-to-scan
    /// point-to-plane ICP), or a folder of SSSS.txt poses files.
    #[arg(long, default_value = "auto")]
    poses: String,
    /// none: pass the estimates through (tracked); temporal: the temporal term plus the
    /// Chamfer term where lidar exists; chamfer: the Chamfer term alone (the baseline).
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
    /// The motion-state rule.
    #[arg(long, value_enum)]
    motion_rule: Option<RuleArg>,
    /// The motion model of moving tracks.
    #[arg(long, value_enum)]
    motion_model: Option<ModelArg>,
    /// A RefineConfig JSON (missing fields take the preset's values); the flags above
    /// override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The settings to start from: default (the measured best) or paper (every setting as
    /// the paper and AB3DMOT have it); --config and the flags above apply on top.
    #[arg(long, value_enum)]
    preset: Option<time_to_label::pipeline::Preset>,
    /// The PCA shape space the detections' codes are in (a `ttl shape-space build` JSON;
    /// default: the built-in one). Codes of another length are an error.
    #[arg(long)]
    shape_space: Option<PathBuf>,
    /// Take no shape codes from the detections' extra columns (no code in association; the
    /// mean shape scaled to each box as the model).
    #[arg(long)]
    ignore_codes: bool,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Take a deterministic 1/N of the sequences: I/N, I from 0 (a job array's index).
    #[arg(long)]
    shard: Option<String>,
    /// Refine sequences that are already finished in OUT too (default: skip those finished
    /// from the same inputs; one finished from other inputs is an error).
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ModeArg {
    None,
    Temporal,
    Chamfer,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum RuleArg {
    Robust,
    Paper,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ModelArg {
    Pwlinear,
    Linear,
    Spline,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum MotionGtArg {
    Interval,
    Track,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum OnlyArg {
    Static,
    Moving,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SettingArg {
    #[value(name = "iou-0.7")]
    Iou07,
    #[value(name = "iou-0.5")]
    Iou05,
    #[value(name = "iou-0.5-all")]
    Iou05All,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SourceArg {
    Oxts,
    Poses,
    Lidar,
}

impl SourceArg {
    fn source(self) -> PoseSource {
        match self {
            SourceArg::Oxts => PoseSource::Oxts,
            SourceArg::Poses => PoseSource::Poses,
            SourceArg::Lidar => PoseSource::Lidar,
        }
    }
}

fn main() -> ExitCode {
    quiet_on_closed_pipe();
    let missing = time_to_label::cpu::missing_features();
    if !missing.is_empty() {
        eprintln!(
            "error: this build of ttl uses CPU instructions this CPU lacks ({}); build it for this CPU with RUSTFLAGS=\"\" cargo build --release (see .cargo/config.toml)",
            missing.join(", ")
        );
        return ExitCode::from(2);
    }
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// `ttl … | head` closes standard output early: end quietly with 141 (as a process killed
/// by SIGPIPE), not with `println!`'s panic message.
fn quiet_on_closed_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let p = info.payload();
        let msg = p
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| p.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info);
    }));
}

fn run(cli: Cli) -> Result<ExitCode> {
    let Some(command) = cli.command else {
        #[cfg(feature = "app")]
        {
            time_to_label::app::run(Default::default())?;
            return Ok(ExitCode::SUCCESS);
        }
        #[cfg(not(feature = "app"))]
        return Err(no_app());
    };
    match command {
        #[cfg(feature = "app")]
        Command::Review(v) => {
            time_to_label::app::run(v.launch()?)?;
            Ok(ExitCode::SUCCESS)
        }
        #[cfg(not(feature = "app"))]
        Command::Review(_) | Command::Render { .. } | Command::BenchApp { .. } => Err(no_app()),
        #[cfg(feature = "app")]
        Command::Render {
            view,
            out,
            size,
            timeout,
        } => {
            let (w, h) = size
                .split_once('x')
                .and_then(|(w, h)| Some((w.parse::<f32>().ok()?, h.parse::<f32>().ok()?)))
                .filter(|(w, h)| *w >= 200.0 && *h >= 200.0 && *w <= 8192.0 && *h <= 8192.0)
                .ok_or_else(|| {
                    Error::Usage(format!(
                        "--size {size}: expected WxH, e.g. 1600x1000 (200–8192)"
                    ))
                })?;
            time_to_label::app::render::render_png(
                view.launch()?,
                [w, h],
                &out,
                std::time::Duration::from_secs(timeout),
            )?;
            println!("{}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Sessions { dir } => {
            use time_to_label::review::session::{format_time, list_sessions, sessions_dir};
            let dir = dir.unwrap_or_else(sessions_dir);
            let list = list_sessions(&dir)?;
            if list.is_empty() {
                println!("no sessions in {}", dir.display());
            }
            for s in list {
                match s.error {
                    None => println!(
                        "{}\t{}\t{}\t{}/{} tracks decided\t{}",
                        s.path.display(),
                        s.dataset.display(),
                        s.sequence,
                        s.decided,
                        s.tracks,
                        format_time(s.modified_ms)
                    ),
                    Some(e) => println!("{}\tunreadable: {e}", s.path.display()),
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Export {
            session,
            out,
            force,
            iteration,
        } => {
            use time_to_label::review::Session;
            use time_to_label::review::export::export_session;
            let s = Session::load(&session)?;
            let r = export_session(&s, &session, &out, force, iteration)?;
            println!(
                "{} accepted tracks, {} boxes, {} label_2 files → {}",
                r.tracks,
                r.boxes,
                r.frames,
                r.out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Decide {
            session,
            actions,
            repeat,
        } => run_decide(&session, &actions, repeat),
        Command::Merge { shards, out, force } => {
            let m = time_to_label::pipeline::batch::merge_shards(&shards, &out, force)?;
            println!(
                "{} shards, {} sequences merged → {}",
                m.shards,
                m.sequences.len(),
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        #[cfg(feature = "app")]
        Command::BenchApp { view, frames, json } => run_bench_app(&view, frames, json.as_deref()),
        Command::Info { root, json } => {
            let ds = Dataset::open(&root)?;
            let report = info::inspect(&ds);
            print!("{}", info::format_report(&report));
            if let Some(out) = json {
                let text = serde_json::to_string_pretty(&report)
                    .map_err(|e| Error::Usage(format!("cannot serialise the report: {e}")))?;
                fsutil::write_atomic(&out, text.as_bytes())?;
            }
            Ok(if report.problems().next().is_some() {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Poses {
            root,
            seq,
            source,
            json,
            against,
            detections,
        } => {
            let ds = Dataset::open(&root)?;
            let s = ds.sequence(&seq).ok_or_else(|| {
                Error::Usage(format!(
                    "no sequence {seq} in {}; there are: {}",
                    root.display(),
                    ds.sequence_names().join(", ")
                ))
            })?;
            let source = source.source();
            let t0 = std::time::Instant::now();
            let poses = match (&detections, source) {
                (Some(d), PoseSource::Lidar) => {
                    let file = if d.is_dir() {
                        d.join(format!("{}.txt", s.name))
                    } else {
                        d.clone()
                    };
                    let boxes = match time_to_label::kitti::detections::read_detections(&file)?.1 {
                        time_to_label::kitti::detections::Detections::Boxes3d(v) => v,
                        time_to_label::kitti::detections::Detections::Boxes2d(_) => {
                            return Err(Error::dataset(
                                &file,
                                "2D detections have no boxes to leave out",
                            ));
                        }
                    };
                    s.lidar_odometry(&Default::default(), &boxes)?.poses
                }
                (Some(_), _) => {
                    return Err(Error::Usage("--detections goes with --source lidar".into()));
                }
                (None, _) => s.ego_poses(source, None)?,
            };
            let took = t0.elapsed().as_secs_f64();
            let frames: Vec<serde_json::Value> = poses
                .t_cam0_cami
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    let flat: Vec<f64> = (0..4)
                        .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
                        .collect();
                    serde_json::json!({"frame": i, "T_cam0_cami": flat})
                })
                .collect();
            let doc = serde_json::json!({"source": source, "frames": frames});
            let text = serde_json::to_string_pretty(&doc)
                .map_err(|e| Error::Usage(format!("cannot serialise the poses: {e}")))?;
            fsutil::write_atomic(&json, text.as_bytes())?;
            println!(
                "{} poses of {} ({:?}, {took:.2} s) written to {}, ego path {:.1} m",
                poses.t_cam0_cami.len(),
                s.qualified_name(),
                source,
                json.display(),
                poses.path_length()
            );
            if let Some(other) = against {
                let reference = s.ego_poses(other.source(), None)?;
                let d =
                    time_to_label::ego::icp::drift(&poses, &reference, 100.0).ok_or_else(|| {
                        Error::Usage("fewer than two frames: no drift to measure".into())
                    })?;
                println!(
                    "against {:?} ({:.1} m path, {} segments of {:.0} m): drift {:.2} m per 100 m ({:.2} %), {:.3}° per 100 m; last frame {:.2} m off",
                    other.source(),
                    d.path_m,
                    d.segments,
                    d.segment_m,
                    d.translation_pct,
                    d.translation_pct,
                    d.rotation_deg_per_100m,
                    d.final_error_m
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Eval(args) => run_eval(args),
        Command::ShapeSpace(cmd) => run_shape(cmd),
        Command::Refine(args) => run_refine(args),
        Command::Bench(BenchCommand::Chamfer {
            workload,
            method,
            variant,
            threads,
            runs,
            json,
        }) => {
            use time_to_label::bench::{Method, chamfer_workload};
            use time_to_label::pipeline::chamfer::ChamferVariant;
            let method = match method.as_str() {
                "gn" => Method::Gn,
                "adam" => Method::Adam,
                m => return Err(Error::Usage(format!("unknown --method {m}: gn or adam"))),
            };
            let variant = match variant.as_str() {
                "symmetric" => ChamferVariant::Symmetric,
                "visible" => ChamferVariant::Visible,
                "lidar-to-model" => ChamferVariant::LidarToModel,
                v => {
                    return Err(Error::Usage(format!(
                        "unknown --variant {v}: symmetric, visible or lidar-to-model"
                    )));
                }
            };
            let r = chamfer_workload(&workload, method, variant, threads, runs as usize)?;
            println!(
                "{} observations, {:?} {:?}, {} thread(s), {} build: {:.1} obs/s ({:.2} ms/obs); median error {:.3} m / {:.2}° → {:.3} m / {:.2}°; median final loss {:.2}",
                r.observations,
                method,
                variant,
                r.threads,
                r.simd,
                r.obs_per_s,
                1000.0 / r.obs_per_s,
                r.initial_t_error,
                r.initial_yaw_error_deg,
                r.t_error,
                r.yaw_error_deg,
                r.final_loss
            );
            if r.run_seconds.len() > 1 {
                let obs = r.observations as f64;
                let rates: Vec<String> = r
                    .run_seconds
                    .iter()
                    .map(|s| format!("{:.1}", obs / s.max(1e-9)))
                    .collect();
                println!(
                    "the median of {} runs; each run, obs/s: {}",
                    rates.len(),
                    rates.join(" ")
                );
            }
            println!(
                "per observation: {:.1} loss evaluations ({:.1} coarse steps), {:.0} KD-tree queries, {:.0} nearest neighbours reused ({:.0} of them held), {:.0} correspondences carried over unlooked",
                r.linearisations_per_obs,
                r.coarse_steps_per_obs,
                r.queries_per_obs,
                r.reused_per_obs,
                r.held_per_obs,
                r.carried_per_obs
            );
            if let Some(out) = json {
                let text = serde_json::to_string_pretty(&r).map_err(|e| Error::Json {
                    path: out.clone(),
                    source: e,
                })?;
                time_to_label::fsutil::write_atomic(&out, text.as_bytes())?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Demo {
            out,
            seed,
            frames,
            parked,
            moving,
            seq,
            noise,
            output,
        } => {
            use time_to_label::scene::{DemoConfig, NoiseModel, write_demo};
            time_to_label::guard::claim(
                &out,
                time_to_label::guard::OutputKind::Demo,
                &[],
                output.allow(),
            )?;
            let noise = match noise {
                Some(p) => NoiseModel::read(&p)?,
                None => NoiseModel::default(),
            };
            let config = DemoConfig {
                seed,
                frames,
                parked,
                moving,
                sequence: seq,
                noise,
            };
            let space = time_to_label::shape::ShapeSpace::builtin()?;
            let t0 = std::time::Instant::now();
            let s = write_demo(&out, &config, &space)?;
            println!(
                "demo sequence written to {} in {:.1} s: {} frames, {} cars, {} ground-truth boxes, {} detections, {} lidar points per scan",
                out.display(),
                t0.elapsed().as_secs_f64(),
                s.frames,
                s.cars,
                s.boxes,
                s.detections,
                s.mean_points
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Perturb {
            gt,
            out,
            seed,
            noise,
            output,
        } => {
            use time_to_label::scene::NoiseModel;
            let noise = match noise {
                Some(p) => NoiseModel::read(&p)?,
                None => NoiseModel::default(),
            };
            for (p, n) in
                time_to_label::scene::noise::perturb_path(&gt, &out, seed, &noise, output.allow())?
            {
                println!("{}: {n} detections", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn run_refine(a: RefineArgs) -> Result<ExitCode> {
    use time_to_label::pipeline::batch::{PosesChoice, refine_dataset, select_sequences};
    use time_to_label::pipeline::{Mode, MotionModel, MotionRule};
    let mut cfg = refine_settings(
        a.preset,
        a.config.as_deref(),
        a.shape_space.as_deref(),
        a.ignore_codes,
    )?;
    if let Some(m) = a.mode {
        cfg.mode = match m {
            ModeArg::None => Mode::None,
            ModeArg::Temporal => Mode::Temporal,
            ModeArg::Chamfer => Mode::Chamfer,
        };
    }
    if let Some(r) = a.motion_rule {
        cfg.motion_rule = match r {
            RuleArg::Robust => MotionRule::Robust,
            RuleArg::Paper => MotionRule::Paper,
        };
    }
    if let Some(m) = a.motion_model {
        cfg.motion_model = match m {
            ModelArg::Pwlinear => MotionModel::Pwlinear,
            ModelArg::Linear => MotionModel::Linear,
            ModelArg::Spline => MotionModel::Spline,
        };
    }
    let poses: PosesChoice = match a.poses.parse() {
        Ok(p) => p,
        Err(never) => match never {},
    };
    use time_to_label::guard as fsguard;
    for (what, p) in [
        ("dataset", &a.root),
        ("--detections", &a.detections),
        ("--out", &a.out),
    ] {
        if p.to_str().is_none() {
            return Err(Error::dataset(
                p,
                format!(
                    "the {what} path is not UTF-8 text, so the run record (JSON) cannot name it; rename the folder"
                ),
            ));
        }
    }
    let ds = Dataset::open(&a.root)?;
    let mut inputs = vec![
        fsguard::Input::Dataset(&a.root),
        fsguard::Input::Read(&a.detections),
    ];
    if let PosesChoice::Dir(d) = &poses {
        inputs.push(fsguard::Input::Read(d));
    }
    fsguard::claim(
        &a.out,
        fsguard::OutputKind::Refine,
        &inputs,
        a.output.allow(),
    )?;
    if ds.layout == time_to_label::kitti::Layout::Object {
        let t0 = std::time::Instant::now();
        let s =
            time_to_label::pipeline::batch::refine_object_layout(&ds, &a.detections, &cfg, &a.out)?;
        println!(
            "{} samples, {} detections: {} refined by the Chamfer term, {} with too few points; {:.2} s → {}",
            s.frames,
            s.detections,
            s.refined,
            s.too_few_points,
            t0.elapsed().as_secs_f64(),
            a.out.join("label_2").display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    use time_to_label::pipeline::batch::{
        RUN_SCHEMA, RunRecord, check_detections_for, fingerprints, parse_shard, plan_resume, shard,
        write_run_record,
    };
    let (si, sn) = match &a.shard {
        Some(s) => parse_shard(s)?,
        None => (0, 1),
    };
    let mut all = select_sequences(&ds, &a.seq)?;
    if a.seq == "all" && !a.detections.is_file() {
        let (with, without) = time_to_label::pipeline::batch::with_detections(all, &a.detections)?;
        if !without.is_empty() {
            println!(
                "{} sequences have no detections file in {} and are left out: {}",
                without.len(),
                a.detections.display(),
                without.join(", ")
            );
        }
        all = with;
    }
    let assigned = shard(&all, si, sn);
    check_detections_for(&a.detections, &assigned)?;
    let inputs = fingerprints(&ds, &assigned, &a.detections, &poses, &cfg)?;
    let plan = plan_resume(&a.out, &assigned, &inputs, a.force)?;
    if !plan.skip.is_empty() {
        println!(
            "{} sequences already finished in {} from the same inputs (skipped; --force redoes them): {}",
            plan.skip.len(),
            a.out.display(),
            plan.skip.join(", ")
        );
    }
    // The record first, so that a run cut short still says what it was.
    write_run_record(
        &a.out,
        &RunRecord {
            schema: RUN_SCHEMA.into(),
            shard: (si, sn),
            sequences: assigned,
            dataset: std::fs::canonicalize(&a.root).unwrap_or_else(|_| a.root.clone()),
            config: cfg.clone(),
            detections: a.detections.clone(),
            poses: a.poses.clone(),
            version: env!("CARGO_PKG_VERSION").into(),
            inputs: inputs.clone(),
        },
    )?;
    let t0 = std::time::Instant::now();
    let done = refine_dataset(
        &ds,
        &plan.refine,
        &a.detections,
        &poses,
        &cfg,
        &a.out,
        true,
        Some(&inputs),
    )?;
    for s in &done {
        println!(
            "{}: {} detections → {} boxes; tracks {} static, {} moving, {} undecided (poses: {})",
            s.sequence,
            s.detections,
            s.boxes,
            s.tracks_per_state[0],
            s.tracks_per_state[1],
            s.tracks_per_state[2],
            s.poses
        );
        if let Some(w) = s.left_out.describe() {
            println!("{}: {w}", s.sequence);
        }
    }
    println!(
        "{} sequences refined in {:.2} s → {}",
        done.len(),
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn run_shape(cmd: ShapeCommand) -> Result<ExitCode> {
    use time_to_label::shape::ShapeSpace;
    let (space, what) = match cmd {
        ShapeCommand::Build { out, components } => {
            let space = ShapeSpace::build(components)?;
            fsutil::write_atomic(&out, space.to_json().as_bytes())?;
            (space, format!("written to {}", out.display()))
        }
        ShapeCommand::Info { file: Some(f) } => (ShapeSpace::read(&f)?, f.display().to_string()),
        ShapeCommand::Info { file: None } => (ShapeSpace::builtin()?, "built in".to_string()),
    };
    println!(
        "shape space ({what}): {} vertices, {} triangles, {} components",
        space.vertices,
        space.triangles.len(),
        space.k()
    );
    let mut cum = 0.0;
    for (i, (ev, sd)) in space
        .explained_variance
        .iter()
        .zip(&space.stddev)
        .enumerate()
    {
        cum += ev;
        let rms = sd / (space.vertices as f64).sqrt();
        println!(
            "  component {}: explains {:5.1} % (cumulative {:5.1} %), σ {rms:.3} m RMS per vertex",
            i + 1,
            ev * 100.0,
            cum * 100.0
        );
    }
    println!(
        "models: {}",
        space
            .models
            .iter()
            .map(|m| m.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(ExitCode::SUCCESS)
}

fn set_name(p: &std::path::Path) -> String {
    let comps: Vec<String> = p
        .components()
        .rev()
        .take(2)
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    comps.into_iter().rev().collect::<Vec<_>>().join("/")
}

fn run_eval(args: EvalArgs) -> Result<ExitCode> {
    use time_to_label::eval::{self, OverlapSetting, input::LoadOptions};
    let opts = LoadOptions {
        sequences: args.seq.clone(),
        missing_as_empty: args.missing_as_empty,
    };
    let truth = if args.only.is_some() || args.motion.is_some() {
        Some(eval::tracking_truth(&args.gt, &args.seq)?)
    } else {
        None
    };
    let keep = args.only.map(|o| match o {
        OnlyArg::Static => eval::motion::MotionState::Static,
        OnlyArg::Moving => eval::motion::MotionState::Moving,
    });
    let mut rows = Vec::new();
    for det in &args.det {
        let r = match (keep, &truth) {
            (Some(k), Some(t)) => {
                eval::evaluate_dirs_stratified(&args.gt, det, &args.class, &opts, k, t)?
            }
            _ => eval::evaluate_dirs(&args.gt, det, &args.class, &opts)?,
        };
        rows.push((set_name(det), r));
    }
    if let Some(k) = keep {
        println!("AP over ground-truth {k:?} tracks only");
    }
    if rows.len() == 1 {
        print!("{}", rows[0].1.format_table());
    } else {
        let setting = match args.table_setting {
            SettingArg::Iou07 => OverlapSetting::Iou07,
            SettingArg::Iou05 => OverlapSetting::Iou05,
            SettingArg::Iou05All => OverlapSetting::Iou05All,
        };
        print!("{}", eval::format_sets_table(&rows, setting, true));
        println!();
        print!("{}", eval::format_sets_table(&rows, setting, false));
    }
    if args.tracks {
        let stats = eval::tracking_stats(&args.gt, &args.det[0], &args.class, &opts)?;
        println!();
        print!("{}", stats.format());
    }
    let motion = match (&args.motion, &truth) {
        (Some(p), Some(t)) => {
            let reports = eval::motion::read_reports(p)?;
            let scope = match args.motion_gt {
                MotionGtArg::Interval => eval::motion::GtScope::Interval,
                MotionGtArg::Track => eval::motion::GtScope::Track,
            };
            let table = eval::motion_table_scoped(&reports, t, &args.class, scope)?;
            println!();
            print!("{}", table.format());
            Some(table)
        }
        _ => None,
    };
    if let Some(out) = args.json {
        let one = |r: &eval::ClassResult| serde_json::json!({ r.class.clone(): r.to_json() });
        let mut doc = if rows.len() == 1 {
            one(&rows[0].1)
        } else {
            serde_json::Value::Object(rows.iter().map(|(n, r)| (n.clone(), one(r))).collect())
        };
        if let (Some(m), Some(obj)) = (&motion, doc.as_object_mut()) {
            obj.insert("motion".into(), serde_json::to_value(m).unwrap_or_default());
        }
        if let (Some(k), Some(obj)) = (keep, doc.as_object_mut()) {
            obj.insert("only".into(), serde_json::to_value(k).unwrap_or_default());
        }
        let text = serde_json::to_string_pretty(&doc)
            .map_err(|e| Error::Usage(format!("cannot serialise the results: {e}")))?;
        fsutil::write_atomic(&out, text.as_bytes())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// One `ttl decide` action, parsed strictly: `undo`, `redo`, `accept:ID`, `reject:ID`,
/// `static:ID`, `moving:ID`, `undecided:ID`, `reject-box:ID:FRAME`, `restore-box:ID:FRAME`.
#[derive(Debug, Clone)]
enum DecideStep {
    Undo,
    Redo,
    Act(time_to_label::review::Action),
    /// Accept every pending track whose automatic state is at least this sure, as one step.
    AcceptConfident(f64),
}

fn parse_action(a: &str) -> Result<DecideStep> {
    use time_to_label::kitti::{FrameIdx, TrackId};
    use time_to_label::pipeline::motion::MotionState;
    use time_to_label::review::Action;
    let parts: Vec<&str> = a.split(':').collect();
    let arity = |n: usize, form: &str| -> Result<()> {
        if parts.len() == n {
            Ok(())
        } else {
            Err(Error::Usage(format!(
                "action {a:?}: expected {form} ({} part{}, found {})",
                n,
                if n == 1 { "" } else { "s" },
                parts.len()
            )))
        }
    };
    let num = |i: usize| -> Result<u32> {
        let p = parts.get(i).copied().unwrap_or("");
        p.parse().map_err(|_| {
            Error::Usage(format!(
                "action {a:?}: part {} ({p:?}) is not a track id or frame (a whole number ≥ 0)",
                i + 1
            ))
        })
    };
    let track = |form: &str| -> Result<TrackId> {
        arity(2, form)?;
        Ok(TrackId(num(1)?))
    };
    let boxed = |form: &str| -> Result<(TrackId, FrameIdx)> {
        arity(3, form)?;
        Ok((TrackId(num(1)?), FrameIdx(num(2)?)))
    };
    Ok(match parts[0] {
        "undo" => {
            arity(1, "undo")?;
            DecideStep::Undo
        }
        "redo" => {
            arity(1, "redo")?;
            DecideStep::Redo
        }
        "accept" => DecideStep::Act(Action::Accept {
            track: track("accept:ID")?,
        }),
        "reject" => DecideStep::Act(Action::Reject {
            track: track("reject:ID")?,
        }),
        "static" | "moving" | "undecided" => DecideStep::Act(Action::SetState {
            track: track("STATE:ID")?,
            state: match parts[0] {
                "static" => MotionState::Static,
                "moving" => MotionState::Moving,
                _ => MotionState::Undecided,
            },
        }),
        "accept-confident" => {
            arity(2, "accept-confident:P")?;
            let p = parts[1];
            match p.parse::<f64>() {
                Ok(v) if (0.0..=1.0).contains(&v) => DecideStep::AcceptConfident(v),
                _ => {
                    return Err(Error::Usage(format!(
                        "action {a:?}: {p:?} is not a confidence between 0 and 1 (e.g. accept-confident:0.95)"
                    )));
                }
            }
        }
        "reject-box" => {
            let (track, frame) = boxed("reject-box:ID:FRAME")?;
            DecideStep::Act(Action::RejectBox { track, frame })
        }
        "restore-box" => {
            let (track, frame) = boxed("restore-box:ID:FRAME")?;
            DecideStep::Act(Action::RestoreBox { track, frame })
        }
        other => {
            return Err(Error::Usage(format!(
                "unknown action {other:?}: accept, reject, static, moving, undecided, reject-box, restore-box, accept-confident, undo, redo"
            )));
        }
    })
}

fn run_decide(path: &std::path::Path, actions: &[String], repeat: usize) -> Result<ExitCode> {
    use time_to_label::review::decision::now_ms;
    use time_to_label::review::session::SessionLock;
    use time_to_label::review::{Action, Session};
    let parsed: Vec<(String, DecideStep)> = actions
        .iter()
        .map(|a| Ok((a.clone(), parse_action(a)?)))
        .collect::<Result<_>>()?;
    // One writer at a time: the lock is held until every action is saved.
    let lock = SessionLock::acquire(path, "ttl decide")?;
    let mut s = Session::load(path)?;
    for (name, step) in &parsed {
        let DecideStep::Act(a) = step else { continue };
        let Some(t) = s.track(a.track()) else {
            return Err(Error::Usage(format!(
                "{}: {name}: no track {} in this session",
                path.display(),
                a.track().0
            )));
        };
        if let Action::RejectBox { frame, .. } | Action::RestoreBox { frame, .. } = a {
            let boxes = t.parsed_labels(path)?;
            if !boxes.iter().any(|l| l.frame == Some(*frame)) {
                return Err(Error::Usage(format!(
                    "{}: {name}: track {} has no box on frame {} (its boxes are on frames {}–{})",
                    path.display(),
                    a.track().0,
                    frame.0,
                    boxes
                        .iter()
                        .filter_map(|l| l.frame)
                        .min()
                        .map_or(0, |f| f.0),
                    boxes
                        .iter()
                        .filter_map(|l| l.frame)
                        .max()
                        .map_or(0, |f| f.0),
                )));
            }
        }
    }
    let mut applied = 0usize;
    for _ in 0..repeat {
        for (name, step) in &parsed {
            let t = now_ms();
            let changed = match step {
                DecideStep::Act(a) => s.decisions.apply(a.clone(), t),
                DecideStep::Undo => s.decisions.undo(t).is_some(),
                DecideStep::Redo => s.decisions.redo(t).is_some(),
                DecideStep::AcceptConfident(p) => {
                    let n = s.accept_confident(*p, t);
                    if n > 0 {
                        println!("accepted {n} tracks whose state is at least {p} sure");
                    }
                    n > 0
                }
            };
            if changed {
                s.modified_ms = t;
                s.save(path, &lock)?;
                applied += 1;
                // Printed only once the save is complete (renamed into place and read back).
                println!("saved {applied}: {name}");
            }
        }
    }
    println!(
        "{applied} changes saved; {}/{} tracks decided",
        s.decided(),
        s.tracks.len()
    );
    Ok(ExitCode::SUCCESS)
}

/// The refusal of the app commands in a build without the `app` feature.
#[cfg(not(feature = "app"))]
fn no_app() -> Error {
    Error::Usage(
        "this ttl was built without the `app` feature (the review app); rebuild with \
         `cargo build --release` (default features)"
            .into(),
    )
}

#[cfg(feature = "app")]
fn run_bench_app(
    view: &ViewArgs,
    frames: Option<u32>,
    json: Option<&std::path::Path>,
) -> Result<ExitCode> {
    use time_to_label::app::{demo_root, ensure_demo, worker::prepare_frame};
    use time_to_label::review::session::{open_session, sessions_dir};
    use time_to_label::review::source::ReviewSource;
    let root = match &view.root {
        Some(r) => r.clone(),
        None => {
            let r = demo_root();
            ensure_demo(&r)?;
            r
        }
    };
    let t0 = std::time::Instant::now();
    let source = ReviewSource::open(
        &root,
        view.seq.as_deref(),
        view.detections.as_deref(),
        &view.poses,
    )?;
    let opened = open_session(&sessions_dir().join(source.key().file_name()))?;
    let first = prepare_frame(&source, 0);
    let startup = t0.elapsed().as_secs_f64();
    let n = frames.unwrap_or(source.frames).min(source.frames);
    let mut ms = Vec::new();
    let mut points = 0usize;
    for f in 0..n {
        let p = prepare_frame(&source, f);
        points = points.max(p.points.len());
        ms.push(p.prepare_ms);
    }
    // Live re-refinement: one track with a forced state, as after an override in the app.
    let cfg = time_to_label::pipeline::RefineConfig::default();
    let input = source.refine_input(&cfg)?;
    let t_full = std::time::Instant::now();
    let full = time_to_label::pipeline::refine::refine_sequence(&input, &cfg)?;
    let full_s = t_full.elapsed().as_secs_f64();
    let mut one = Vec::new();
    for t in full.report.tracks.iter().take(8) {
        use time_to_label::pipeline::motion::MotionState;
        let flipped = match t.state {
            MotionState::Static => MotionState::Moving,
            _ => MotionState::Static,
        };
        let o = time_to_label::pipeline::refine::Overrides {
            states: [(t.id, flipped)].into_iter().collect(),
            only: Some([t.id].into_iter().collect()),
        };
        let t0 = std::time::Instant::now();
        time_to_label::pipeline::refine::refine_sequence_with(&input, &cfg, &o)?;
        one.push(t0.elapsed().as_secs_f64() * 1000.0);
    }
    one.sort_by(f64::total_cmp);
    let rerefine_ms = one.get(one.len() / 2).copied().unwrap_or(0.0);
    ms.sort_by(f64::total_cmp);
    let q = |x: f64| {
        ms.get(((ms.len() as f64 - 1.0) * x).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let peak = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0);
    let report = serde_json::json!({
        "root": root,
        "sequence": source.sequence,
        "frames": n,
        "max_points": points,
        "startup_s": startup,
        "session": matches!(opened, time_to_label::review::Opened::Restored(_)),
        "frame_ms_median": q(0.5),
        "frame_ms_p95": q(0.95),
        "frame_ms_max": q(1.0),
        "peak_rss_mb": peak,
        "first_frame_ms": first.prepare_ms,
        "refine_all_s": full_s,
        "rerefine_one_track_ms_median": rerefine_ms,
    });
    println!(
        "{}: {} frames, up to {} points; start-up {:.3} s; step (load + prepare) median {:.1} ms, p95 {:.1} ms, max {:.1} ms; refinement {:.2} s, one track re-refined in {:.0} ms (median of {}); peak RSS {:.0} MB",
        source.sequence,
        n,
        points,
        startup,
        q(0.5),
        q(0.95),
        q(1.0),
        full_s,
        rerefine_ms,
        one.len(),
        peak
    );
    if let Some(p) = json {
        fsutil::write_atomic(p, report.to_string().as_bytes())?;
    }
    Ok(ExitCode::SUCCESS)
}
