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
    #[command(subcommand)]
    command: Command,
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
        /// Where the poses come from: the oxts packets, or the sequence's poses file.
        #[arg(long, value_enum, default_value = "oxts")]
        source: SourceArg,
        /// The output JSON file.
        #[arg(long)]
        json: PathBuf,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SourceArg {
    Oxts,
    Poses,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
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
        } => {
            let ds = Dataset::open(&root)?;
            let s = ds.sequence(&seq).ok_or_else(|| {
                Error::Usage(format!(
                    "no sequence {seq} in {}; there are: {}",
                    root.display(),
                    ds.sequence_names().join(", ")
                ))
            })?;
            let source = match source {
                SourceArg::Oxts => PoseSource::Oxts,
                SourceArg::Poses => PoseSource::Poses,
            };
            let poses = s.ego_poses(source, None)?;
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
                "{} poses of {} ({:?}) written to {}, ego path {:.1} m",
                poses.t_cam0_cami.len(),
                s.qualified_name(),
                source,
                json.display(),
                poses.path_length()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}
