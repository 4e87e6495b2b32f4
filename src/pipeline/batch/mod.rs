//! `ttl refine` over sequences of a dataset: load, refine in parallel, write
//! `OUT/label_02/SSSS.txt` and `OUT/report/SSSS.json` (atomically).

use super::config::RefineConfig;
use super::fingerprint::{InputFingerprint, fingerprint};
use super::refine::{SequenceInput, refine_sequence};
use crate::ego::{PoseSource, read_poses_file};
use crate::error::{Error, Result};
use crate::fsutil::write_atomic;
use crate::geometry::ImageSize;
use crate::kitti::Dataset;
use crate::kitti::detections::{Detections, read_detections};
use crate::kitti::labels::{FrameIdx, LabelFormat, format_labels};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

mod shards;
pub use shards::*;

/// Where the ego poses come from.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum PosesChoice {
    /// The dataset's oxts where present, else its first poses folder, else lidar odometry
    /// from the sequence's scans.
    #[default]
    Auto,
    /// The dataset's oxts (an error for a sequence without).
    Oxts,
    /// A folder of per-sequence poses files `SSSS.txt`.
    Dir(PathBuf),
    /// Lidar odometry from the sequence's own scans (no oxts, no poses needed).
    Lidar,
}

/// What was done to one sequence.
#[derive(Debug, Clone, Serialize)]
pub struct SequenceSummary {
    /// Sequence.
    pub sequence: String,
    /// Detections read.
    pub detections: usize,
    /// Boxes written.
    pub boxes: usize,
    /// Tracks per state: static, moving, undecided.
    pub tracks_per_state: [usize; 3],
    /// Where the poses came from.
    pub poses: String,
    /// Detections left out (their frame has no ego pose).
    pub left_out: LeftOut,
}

/// The sequences `spec` names: `all`, or a comma-separated list. `all` is every sequence of
/// every split and layout (tracking training and testing, raw drives); where two splits share
/// a name the training one keeps it and the other is written `split/name` (its detections
/// `DET/split/name.txt`, its output `OUT/label_02/split/name.txt`). An empty selection is an
/// error.
pub fn select_sequences(ds: &Dataset, spec: &str) -> Result<Vec<String>> {
    let names: Vec<String> = ds
        .sequences
        .iter()
        .map(|s| {
            let preferred = ds.sequence(&s.name).is_some_and(|p| p.split == s.split);
            if preferred {
                s.name.clone()
            } else {
                s.qualified_name()
            }
        })
        .collect();
    let chosen: Vec<String> = if spec == "all" {
        names.clone()
    } else {
        spec.split(',')
            .map(|s| {
                let s = s.trim().to_string();
                if ds.sequence(&s).is_some() {
                    Ok(s)
                } else {
                    Err(Error::Usage(format!(
                        "no sequence {s} in {}; there are: {}",
                        ds.root.display(),
                        names.join(", ")
                    )))
                }
            })
            .collect::<Result<_>>()?
    };
    if chosen.is_empty() {
        return Err(Error::dataset(
            &ds.root,
            format!("--seq {spec}: no sequence selected (the dataset has none)"),
        ));
    }
    Ok(chosen)
}

/// Splits `sequences` into those with a detections file under `detections` and those
/// without (for `--seq all`, which reports the second and leaves them out); an error when
/// none has one.
pub fn with_detections(
    sequences: Vec<String>,
    detections: &Path,
) -> Result<(Vec<String>, Vec<String>)> {
    let (with, without): (Vec<String>, Vec<String>) = sequences
        .into_iter()
        .partition(|s| detections_file(detections, s).is_ok());
    if with.is_empty() {
        return Err(Error::dataset(
            detections,
            format!(
                "no detections for any selected sequence (looked for {})",
                without
                    .iter()
                    .map(|s| format!("{s}.txt"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    Ok((with, without))
}

/// The detections file of sequence `name`: `detections` itself when it is a file, else
/// `detections/NAME.txt`.
pub fn detections_file(detections: &Path, name: &str) -> Result<PathBuf> {
    let det_file = if detections.is_file() {
        detections.to_path_buf()
    } else {
        detections.join(format!("{name}.txt"))
    };
    if !det_file.is_file() {
        return Err(Error::dataset(
            &det_file,
            format!("no detections for sequence {name}"),
        ));
    }
    Ok(det_file)
}

/// Refuses one detections file for several sequences (one sequence's boxes would be
/// written as every other's).
pub fn check_detections_for(detections: &Path, sequences: &[String]) -> Result<()> {
    if detections.is_file() && sequences.len() > 1 {
        return Err(Error::dataset(
            detections,
            format!(
                "one detections file, but {} sequences are selected ({}): pass a folder of SSSS.txt, or --seq with the one sequence this file is for",
                sequences.len(),
                sequences.join(", ")
            ),
        ));
    }
    Ok(())
}

/// The fingerprint of each named sequence's inputs (see [`InputFingerprint`]).
pub fn fingerprints(
    ds: &Dataset,
    sequences: &[String],
    detections: &Path,
    poses: &PosesChoice,
    cfg: &RefineConfig,
) -> Result<BTreeMap<String, InputFingerprint>> {
    sequences
        .iter()
        .map(|name| {
            let seq = ds
                .sequence(name)
                .ok_or_else(|| Error::Usage(format!("no sequence {name}")))?;
            let det = detections_file(detections, name)?;
            Ok((name.clone(), fingerprint(&ds.root, seq, &det, poses, cfg)?))
        })
        .collect()
}

/// What `ttl refine` does with each assigned sequence, given what `out` already holds.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ResumePlan {
    /// Finished from the same inputs: skipped.
    pub skip: Vec<String>,
    /// To refine.
    pub refine: Vec<String>,
}

/// Plans a resume: a sequence finished in `out` from the same inputs is skipped; one
/// finished from other inputs is an error (naming what differs) unless `force`, which
/// redoes every sequence.
pub fn plan_resume(
    out: &Path,
    assigned: &[String],
    inputs: &BTreeMap<String, InputFingerprint>,
    force: bool,
) -> Result<ResumePlan> {
    let mut plan = ResumePlan::default();
    let mut conflicts = Vec::new();
    for s in assigned {
        if force {
            plan.refine.push(s.clone());
            continue;
        }
        match finished_inputs(out, s) {
            None => plan.refine.push(s.clone()),
            Some(old) => match (old, inputs.get(s)) {
                (Some(old), Some(new)) if old == *new => plan.skip.push(s.clone()),
                (Some(old), Some(new)) => {
                    conflicts.push(format!("{s} ({} differ)", old.differences(new).join(", ")))
                }
                _ => conflicts.push(format!("{s} (made by an older version, inputs unknown)")),
            },
        }
    }
    if !conflicts.is_empty() {
        return Err(Error::dataset(
            out,
            format!(
                "holds sequences refined from other inputs: {}; pass --force to redo them, or choose another --out",
                conflicts.join("; ")
            ),
        ));
    }
    Ok(plan)
}

/// The ego poses of `seq` as `choice` says, and where they came from in words. `Auto`: the
/// oxts, else the first poses file, else (where the sequence has scans) lidar odometry.
pub fn resolve_poses(
    ds: &Dataset,
    seq: &crate::kitti::Sequence,
    dets: &[crate::kitti::Label],
    choice: &PosesChoice,
) -> Result<(crate::ego::EgoPoses, String)> {
    let lidar = |why: &str| -> Result<(crate::ego::EgoPoses, String)> {
        // The detected cars' points are left out (they may move).
        Ok((
            crate::ego::icp::sequence_odometry(seq, &crate::ego::icp::IcpConfig::default(), dets)?
                .poses,
            format!("lidar odometry{why} (detected cars left out)"),
        ))
    };
    Ok(match choice {
        PosesChoice::Oxts => (
            crate::ego::sequence_poses(seq, PoseSource::Oxts, None)?,
            "oxts".to_string(),
        ),
        PosesChoice::Auto if seq.inputs().oxts => (
            crate::ego::sequence_poses(seq, PoseSource::Oxts, None)?,
            "oxts".to_string(),
        ),
        PosesChoice::Auto => match seq.poses_files.first() {
            Some(p) => (read_poses_file(&p.path)?, p.path.display().to_string()),
            None if seq.inputs().velodyne > 0 => lidar(", as it has no oxts and no poses file")?,
            None => {
                return Err(Error::dataset(
                    &ds.root,
                    format!(
                        "sequence {} has neither oxts nor a poses file, nor scans for lidar odometry: pass --poses DIR",
                        seq.name
                    ),
                ));
            }
        },
        PosesChoice::Lidar => lidar("")?,
        PosesChoice::Dir(d) => {
            let p = d.join(format!("{}.txt", seq.name));
            (read_poses_file(&p)?, p.display().to_string())
        }
    })
}

impl std::str::FromStr for PosesChoice {
    type Err = std::convert::Infallible;

    /// `auto`, `oxts`, `lidar`, or a folder of `SSSS.txt` poses files.
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Ok(match s {
            "auto" => Self::Auto,
            "oxts" => Self::Oxts,
            "lidar" => Self::Lidar,
            dir => Self::Dir(PathBuf::from(dir)),
        })
    }
}

/// Detections left out of a refinement because their frame has no ego pose (a detection
/// file that covers more frames than the data on disk).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct LeftOut {
    /// How many detections.
    pub detections: usize,
    /// Their frames, ascending.
    pub frames: Vec<u32>,
}

impl LeftOut {
    /// Whether nothing was left out.
    pub fn is_empty(&self) -> bool {
        self.detections == 0
    }

    /// "N detections on frames A–B (K frames) have no ego pose and are left out".
    pub fn describe(&self) -> Option<String> {
        let (first, last) = (self.frames.first()?, self.frames.last()?);
        Some(format!(
            "{} detections on frames {first}–{last} ({} frames) have no ego pose and are left out",
            self.detections,
            self.frames.len()
        ))
    }
}

/// Whether and how a refinement input gets each detection's lidar points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LidarPoints {
    /// No lidar points.
    Off,
    /// By the instance masks where the dataset has them, else by the frustum path.
    MasksWhereAvailable,
    /// Always by the frustum path (2D box, depth gate, ground removal, clustering).
    FrustumOnly,
}

impl LidarPoints {
    /// What a refinement config asks for.
    pub fn for_config(cfg: &RefineConfig) -> Self {
        if cfg.mode == super::config::Mode::None || !cfg.use_lidar {
            Self::Off
        } else if cfg.use_masks {
            Self::MasksWhereAvailable
        } else {
            Self::FrustumOnly
        }
    }
}

/// Builds one sequence's refinement input (with each detection's lidar points as `lidar`
/// says).
pub fn load_sequence(
    ds: &Dataset,
    name: &str,
    detections: &Path,
    poses: &PosesChoice,
    lidar: LidarPoints,
) -> Result<SequenceInput> {
    load_sequence_posed(ds, name, detections, Posed::Choose(poses), lidar)
}

/// The ego poses of a refinement input: resolved from a choice, or already at hand (the
/// app resolves them once when it opens a sequence).
#[derive(Debug, Clone, Copy)]
pub enum Posed<'a> {
    /// Resolve them as the choice says ([`resolve_poses`]).
    Choose(&'a PosesChoice),
    /// These poses, from this source (in words).
    Given(&'a crate::ego::EgoPoses, &'a str),
}

/// [`load_sequence`] with the poses resolved or given.
pub fn load_sequence_posed(
    ds: &Dataset,
    name: &str,
    detections: &Path,
    poses: Posed<'_>,
    lidar: LidarPoints,
) -> Result<SequenceInput> {
    let seq = ds
        .sequence(name)
        .ok_or_else(|| Error::Usage(format!("no sequence {name}")))?;
    let det_file = detections_file(detections, name)?;
    let dets = match read_detections(&det_file)?.1 {
        Detections::Boxes3d(v) => v,
        Detections::Boxes2d(_) => {
            return Err(Error::dataset(
                &det_file,
                "2D-only detections have no 3D boxes to refine",
            ));
        }
    };
    let (ego, source) = match poses {
        Posed::Choose(c) => resolve_poses(ds, seq, &dets, c)?,
        Posed::Given(p, s) => (p.clone(), s.to_string()),
    };
    // Partial data: detections past the last frame with a pose are reported and left out.
    let frames_with_poses = ego.cam0_from_cami.len() as u32;
    let mut left_out: Vec<u32> = dets
        .iter()
        .filter_map(|d| d.frame.map(|f| f.0))
        .filter(|&f| f >= frames_with_poses)
        .collect();
    left_out.dedup();
    let detections_left_out = dets
        .iter()
        .filter(|d| d.frame.is_some_and(|f| f.0 >= frames_with_poses))
        .count();
    let dets: Vec<_> = dets
        .into_iter()
        .filter(|d| d.frame.is_none_or(|f| f.0 < frames_with_poses))
        .collect();
    // A calibration that cannot be read is an error where lidar needs it, never a silent
    // refinement without points.
    let calib = match seq.calib(FrameIdx(0)) {
        Ok(c) => Some(c),
        Err(e) if lidar != LidarPoints::Off && seq.inputs().calib => return Err(e),
        Err(_) => None,
    };
    let image_size = seq
        .frames()?
        .iter()
        .find_map(|&f| seq.frame(f).image_size().ok().flatten())
        .unwrap_or(ImageSize::KITTI);
    let lidar = if lidar != LidarPoints::Off {
        select_points(
            seq,
            &dets,
            calib.as_deref(),
            lidar == LidarPoints::MasksWhereAvailable,
        )?
    } else {
        Vec::new()
    };
    Ok(SequenceInput {
        name: name.to_string(),
        left_out: LeftOut {
            detections: detections_left_out,
            frames: left_out,
        },
        detections: dets,
        poses: ego,
        poses_source: source,
        p2: calib.as_ref().map(|c| *c.p2()),
        calib: calib.as_deref().cloned(),
        lidar,
        shape_space: None,
        image_size,
    })
}

/// Each Car detection's lidar points (velodyne frame), frame by frame in parallel: one scan
/// (and, with `use_masks`, mask) read per frame, none kept. Empty without velodyne scans.
pub fn select_points(
    seq: &crate::kitti::Sequence,
    dets: &[crate::kitti::Label],
    calib: Option<&crate::kitti::Calib>,
    use_masks: bool,
) -> Result<Vec<Option<super::points::Selection>>> {
    use super::points::{Mask, ProjectedScan, ScanRegion, fit_ground, select_projected};
    let Some(calib) = calib else {
        return Ok(vec![None; dets.len()]);
    };
    let mut by_frame: std::collections::BTreeMap<u32, Vec<usize>> =
        std::collections::BTreeMap::new();
    for (i, d) in dets.iter().enumerate() {
        if let (Some(f), crate::kitti::ObjectClass::Car) = (d.frame, &d.class) {
            by_frame.entry(f.0).or_default().push(i);
        }
    }
    let per_frame: Vec<Result<Vec<(usize, super::points::Selection)>>> = by_frame
        .par_iter()
        .map(|(&f, idx)| {
            let frame = seq.frame(FrameIdx(f));
            let Some(points) = frame.points()? else {
                return Ok(Vec::new());
            };
            let mask = match seq.mask_file(FrameIdx(f)).filter(|_| use_masks) {
                Some(p) => {
                    let m = Mask::read(&p)?;
                    if let Some(size) = frame.image_size()?
                        && (m.width, m.height) != (size.width, size.height)
                    {
                        return Err(Error::dataset(
                            &p,
                            format!(
                                "the mask is {}×{} but the camera image is {}×{}",
                                m.width, m.height, size.width, size.height
                            ),
                        ));
                    }
                    Some(m)
                }
                None => None,
            };
            // The ground is fitted with a mask too: a detection no instance covers falls
            // back to the frustum path, which must not take the road.
            let ground = fit_ground(&points, u64::from(f));
            // Only the points some detection of the frame can take are projected and kept
            // (with a mask, at any depth: the mask path does not gate by depth).
            let mut region = ScanRegion::of(
                idx.iter()
                    .map(|&i| (dets[i].bbox, dets[i].box3d.location.z)),
            )
            .unwrap_or(ScanRegion::ALL);
            if mask.is_some() {
                region.depth = ScanRegion::ALL.depth;
            }
            let scan = ProjectedScan::within(&points, calib, &region);
            Ok(idx
                .iter()
                .map(|&i| {
                    let d = &dets[i];
                    (
                        i,
                        select_projected(
                            &scan,
                            &d.bbox,
                            d.box3d.location.z,
                            mask.as_ref(),
                            ground.as_ref(),
                        ),
                    )
                })
                .collect())
        })
        .collect();
    let mut out = vec![None; dets.len()];
    for r in per_frame {
        for (i, sel) in r? {
            out[i] = Some(sel);
        }
    }
    Ok(out)
}

/// The fault-injection seam of the crash tests, in builds with the `fault-injection`
/// feature only (the tests turn it on): `TTL_INJECT_FAULT=error` or `=panic` makes every
/// sequence's refinement fail that way. A release build has no such hook.
#[cfg(feature = "fault-injection")]
fn inject_fault(name: &str) -> Result<()> {
    match std::env::var("TTL_INJECT_FAULT").as_deref() {
        Ok("error") => Err(Error::Injected(format!(
            "sequence {name} (TTL_INJECT_FAULT=error)"
        ))),
        #[allow(clippy::panic)]
        Ok("panic") => panic!("injected panic (TTL_INJECT_FAULT=panic)"),
        _ => Ok(()),
    }
}

/// Without the `fault-injection` feature: nothing to inject.
#[cfg(not(feature = "fault-injection"))]
fn inject_fault(_name: &str) -> Result<()> {
    Ok(())
}

/// Refines the named sequences and writes the results under `out`; a sequence's report is
/// written after its labels, so a sequence with a report is complete.
///
/// With `inputs`, each report records its sequence's fingerprint; the old report is removed
/// before anything of a sequence is rewritten, so a run that fails half-way (even one that
/// redoes a finished sequence) leaves that sequence unfinished, never new labels beside an
/// old report.
#[allow(clippy::too_many_arguments)]
pub fn refine_dataset(
    ds: &Dataset,
    sequences: &[String],
    detections: &Path,
    poses: &PosesChoice,
    cfg: &RefineConfig,
    out: &Path,
    progress: bool,
    inputs: Option<&BTreeMap<String, InputFingerprint>>,
) -> Result<Vec<SequenceSummary>> {
    let bar = if progress {
        let b = indicatif::ProgressBar::new(sequences.len() as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} sequences {msg} ({elapsed})",
        ) {
            b.set_style(style);
        }
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let shape_space = Some(std::sync::Arc::new(cfg.load_shape_space()?));
    let surveyed = survey_depth_scales(ds, sequences, detections, poses, cfg, &shape_space);
    let cfg = surveyed.as_ref().unwrap_or(cfg);
    let results: Vec<Result<SequenceSummary>> = sequences
        .par_iter()
        .map(|name| {
            let mut input =
                load_sequence(ds, name, detections, poses, LidarPoints::for_config(cfg))?;
            input.shape_space = shape_space.clone();
            // A panic inside one sequence is reported as that sequence's error.
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                inject_fault(name)?;
                refine_sequence(&input, cfg)
            }))
            .map_err(|p| {
                let what = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                Error::Internal(format!("sequence {name}: the refinement panicked ({what})"))
            })??;
            let report_path = out.join("report").join(format!("{name}.json"));
            match std::fs::remove_file(&report_path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(Error::io(&report_path, e)),
            }
            let mut r = r;
            r.report.inputs = inputs.and_then(|m| m.get(name)).cloned();
            write_atomic(
                &out.join("label_02").join(format!("{name}.txt")),
                format_labels(&r.labels, LabelFormat::Tracking).as_bytes(),
            )?;
            let json = serde_json::to_string(&r.report)
                .map_err(|e| Error::Internal(format!("cannot serialise the report: {e}")))?;
            write_atomic(&report_path, json.as_bytes())?;
            bar.inc(1);
            bar.set_message(name.clone());
            Ok(SequenceSummary {
                sequence: name.clone(),
                detections: input.detections.len(),
                boxes: r.labels.len(),
                tracks_per_state: r.report.tracks_per_state,
                poses: r.report.poses.clone(),
                left_out: r.report.left_out.clone(),
            })
        })
        .collect();
    bar.finish_and_clear();
    results.into_iter().collect()
}

/// [`survey_depth_scales`] for a command line run: `ttl refine` surveys every sequence it
/// was asked for (before its shard is taken and finished sequences are skipped), so that
/// the shards of a run and a resumed run refine with the values one whole run measures.
pub fn with_run_depth_scales(
    ds: &Dataset,
    sequences: &[String],
    detections: &Path,
    poses: &PosesChoice,
    cfg: &RefineConfig,
) -> Result<RefineConfig> {
    if !cfg.measures_depth_scales() || sequences.len() < super::refine::MIN_SURVEYED_SEQUENCES {
        return Ok(cfg.clone());
    }
    let shape_space = Some(std::sync::Arc::new(cfg.load_shape_space()?));
    Ok(
        survey_depth_scales(ds, sequences, detections, poses, cfg, &shape_space)
            .unwrap_or_else(|| cfg.clone()),
    )
}

/// [`with_run_depth_scales`] for one sequence reviewed alone (its detections file
/// `detections`, named `SEQUENCE.txt`): measured over every sequence of its split with a
/// file beside it, as `ttl refine` of the whole dataset measures them, so the app refines a
/// sequence as that run does. `cfg` itself where fewer than
/// [`super::refine::MIN_SURVEYED_SEQUENCES`] sequences have detections there.
pub fn with_dataset_depth_scales(
    ds: &Dataset,
    sequence: &str,
    detections: &Path,
    poses: &PosesChoice,
    cfg: &RefineConfig,
) -> Result<RefineConfig> {
    // The folder `detections` lies in as `ttl refine` names it (`DIR/SEQ.txt`, or
    // `DIR/SPLIT/SEQ.txt` for a sequence named with its split).
    let dir = (0..sequence.matches('/').count()).fold(detections.parent(), |d, _| d?.parent());
    let (Some(dir), Some(me)) = (dir, ds.sequence(sequence)) else {
        return Ok(cfg.clone());
    };
    if dir.join(format!("{sequence}.txt")) != detections {
        return Ok(cfg.clone());
    }
    // The sequences of its split, named as it is.
    let qualified = sequence.contains('/');
    let names: Vec<String> = ds
        .sequences
        .iter()
        .filter(|s| s.split == me.split)
        .map(|s| {
            if qualified {
                s.qualified_name()
            } else {
                s.name.clone()
            }
        })
        .filter(|n| ds.sequence(n).is_some_and(|s| s.split == me.split))
        .collect();
    let (with, _) = with_detections(names, dir)?;
    if with.len() < super::refine::MIN_SURVEYED_SEQUENCES {
        return Ok(cfg.clone());
    }
    with_run_depth_scales(ds, &with, dir, poses, cfg)
}

/// `cfg` with what the run's static cars say of the detector's depth and the poses'
/// scale, measured over all `sequences` ([`super::refine::depth_scale_survey`]) where the
/// configuration leaves it open (it gives the common scale when it names any kind):
/// `static_depth_scale_spread`, the spread of per-car depth scales
/// ([`super::refine::pooled_scale_spread`]: the detector's, and one sequence of slow
/// traffic must not set it for itself), and `static_depth_scale_common`, the scale each
/// kind of poses' sequences share ([`super::refine::pooled_common_scales`]). `None` (each
/// sequence measures its own) with fewer sequences than
/// [`super::refine::MIN_SURVEYED_SEQUENCES`], both given in the configuration, the fit
/// off, or too few static cars. A sequence whose cars get lidar has no vote (its static
/// cars are fitted to lidar, not scaled; surveying it would cost a second lidar pass). A
/// sequence that cannot be read is left to the refinement, which reports it.
fn survey_depth_scales(
    ds: &Dataset,
    sequences: &[String],
    detections: &Path,
    poses: &PosesChoice,
    cfg: &RefineConfig,
    shape_space: &Option<std::sync::Arc<crate::shape::ShapeSpace>>,
) -> Option<RefineConfig> {
    if sequences.len() < super::refine::MIN_SURVEYED_SEQUENCES || !cfg.measures_depth_scales() {
        return None;
    }
    // A configuration that names the common scale of any kind of poses gives it.
    let common_given = !cfg.static_depth_scale_common.is_empty();
    let lidar = LidarPoints::for_config(cfg) != LidarPoints::Off;
    let surveys: Vec<super::refine::ScaleSurvey> = sequences
        .par_iter()
        .filter(|name| !(lidar && ds.sequence(name).is_some_and(|s| s.has_scans())))
        .filter_map(|name| {
            let mut input = load_sequence(ds, name, detections, poses, LidarPoints::Off).ok()?;
            input.shape_space = shape_space.clone();
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                super::refine::depth_scale_survey(&input, cfg)
            }))
            .ok()?
            .ok()
        })
        .collect();
    let mut c = cfg.clone();
    if c.static_depth_scale_spread.is_none() {
        c.static_depth_scale_spread = super::refine::pooled_scale_spread(&surveys);
    }
    if !common_given {
        c.static_depth_scale_common =
            super::refine::pooled_common_scales(&surveys, cfg.static_depth_scale_sigma);
    }
    (c != *cfg).then_some(c)
}

/// What one object-layout run did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ObjectSummary {
    /// Samples written.
    pub frames: usize,
    /// Detections read.
    pub detections: usize,
    /// Detections refined by the Chamfer term.
    pub refined: usize,
    /// Detections with too few points (written unchanged).
    pub too_few_points: usize,
}

/// Single frames on the object layout: every `label_2`-format detection file
/// `detections/NNNNNN.txt` of a sample is refined by the Chamfer term alone (there are no
/// tracks) and written to `out/label_2/NNNNNN.txt`; other fields stay as read.
pub fn refine_object_layout(
    ds: &Dataset,
    detections: &Path,
    cfg: &RefineConfig,
    out: &Path,
) -> Result<ObjectSummary> {
    use super::points::{Mask, fit_ground, select};
    let space = std::sync::Arc::new(cfg.load_shape_space()?);
    let seq = ds
        .sequences
        .first()
        .ok_or_else(|| Error::dataset(&ds.root, "no samples"))?;
    let frames = seq.frames()?;
    let results: Vec<Result<Option<ObjectSummary>>> = frames
        .par_iter()
        .map(|&f| {
            let dp = detections.join(format!("{:06}.txt", f.0));
            if !dp.is_file() {
                return Ok(None);
            }
            let mut dets = crate::kitti::labels::read_label_2(&dp)?;
            if !cfg.ignore_codes {
                super::refine::check_codes(&format!("sample {:06}", f.0), &dets, space.k())
                    .map_err(|e| Error::dataset(&dp, e.to_string()))?;
            }
            let mut s = ObjectSummary {
                frames: 1,
                detections: dets.len(),
                ..ObjectSummary::default()
            };
            let frame = seq.frame(f);
            if cfg.mode != super::config::Mode::None
                && let (Ok(calib), Some(points)) = (frame.calib(), frame.points()?)
            {
                let mask = match seq.mask_file(f).filter(|_| cfg.use_masks) {
                    Some(p) => Some(Mask::read(&p)?),
                    None => None,
                };
                let image = frame.image_size()?.unwrap_or(ImageSize::KITTI);
                let ground = fit_ground(&points, u64::from(f.0));
                for (i, d) in dets.iter_mut().enumerate() {
                    if d.class != crate::kitti::ObjectClass::Car {
                        continue;
                    }
                    let (pts, _) = select(
                        &points,
                        &calib,
                        &d.bbox,
                        d.box3d.location.z,
                        mask.as_ref(),
                        ground.as_ref(),
                    );
                    if pts.len() < cfg.chamfer_min_points {
                        s.too_few_points += 1;
                        continue;
                    }
                    if let Some(b) =
                        super::refine::chamfer_single(&space, d, &pts, &calib, image, cfg, i as u32)
                    {
                        d.box3d = b;
                        d.alpha = crate::geometry::wrap_angle(
                            b.rotation_y - b.location.x.atan2(b.location.z),
                        );
                        s.refined += 1;
                    }
                }
            }
            write_atomic(
                &out.join("label_2").join(format!("{:06}.txt", f.0)),
                format_labels(&dets, LabelFormat::Object).as_bytes(),
            )?;
            Ok(Some(s))
        })
        .collect();
    let mut total = ObjectSummary::default();
    for r in results {
        if let Some(s) = r? {
            total.frames += s.frames;
            total.detections += s.detections;
            total.refined += s.refined;
            total.too_few_points += s.too_few_points;
        }
    }
    Ok(total)
}
