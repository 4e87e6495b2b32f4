//! The `ttl` command line: the arguments of every command (here) and one module per command
//! family; `dispatch` maps a parsed command onto the library.

mod bench_app;
mod decide;
mod dispatch;
mod eval;
mod refine;
mod shape;

pub(crate) use dispatch::run;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use time_to_label::ego::PoseSource;
use time_to_label::kitti::Dataset;
use time_to_label::scene::noise::NoisePreset;
use time_to_label::{Error, Result, fsutil, info};

/// time-to-label: 3D pseudo-labels for cars from noisy detections, lidar and time.
#[derive(Parser)]
#[command(name = "ttl", version, about, long_about = None)]
pub(crate) struct Cli {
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
        source: PoseSource,
        /// The output JSON file.
        #[arg(long)]
        json: PathBuf,
        /// Also compare with poses from this source: drift per 100 m (KITTI odometry style).
        #[arg(long, value_enum)]
        against: Option<PoseSource>,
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
        #[command(flatten)]
        noise: NoiseArgs,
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
        #[command(flatten)]
        noise: NoiseArgs,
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
        /// Optimiser.
        #[arg(long, value_enum, default_value = "gn")]
        method: time_to_label::bench::Method,
        /// Chamfer term.
        #[arg(long, value_enum, default_value = "symmetric")]
        variant: time_to_label::pipeline::chamfer::ChamferVariant,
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
    motion_gt: time_to_label::eval::motion::GtScope,
    /// The overlap setting of the several-sets table.
    #[arg(long, value_enum, default_value = "iou-0.5")]
    table_setting: time_to_label::eval::OverlapSetting,
}

/// The detector noise model of `ttl demo` and `ttl perturb`.
#[derive(clap::Args, Clone)]
struct NoiseArgs {
    /// A noise-model JSON (the fields it names replace those of `--noise-model`).
    #[arg(long)]
    noise: Option<PathBuf>,
    /// The built-in noise model: `default`, `runs` (per-track bias uniform in ±10 %, misses
    /// in runs, outliers, false positives) or `per-frame` (4 % per-frame depth noise).
    #[arg(long, value_enum, default_value_t = NoisePreset::Default)]
    noise_model: NoisePreset,
}

impl NoiseArgs {
    /// The model: the built-in one, with the JSON's fields over it.
    fn model(&self) -> Result<time_to_label::scene::NoiseModel> {
        use time_to_label::scene::NoiseModel;
        match &self.noise {
            Some(p) => NoiseModel::read_over(p, self.noise_model),
            None => Ok(NoiseModel::preset(self.noise_model)),
        }
    }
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
    mode: Option<time_to_label::pipeline::Mode>,
    /// The motion-state rule.
    #[arg(long, value_enum)]
    motion_rule: Option<time_to_label::pipeline::MotionRule>,
    /// The motion model of moving tracks.
    #[arg(long, value_enum)]
    motion_model: Option<time_to_label::pipeline::MotionModel>,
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
enum OnlyArg {
    Static,
    Moving,
}
