//! A sequence in, refined tracks and a report out: track the detections in the world
//! frame, classify each track's motion, pull each observation towards its temporal target,
//! propagate static cars into frames where they were missed.
//!
//! Without lidar the loss is the temporal term alone, `L = λ_t‖t − t*‖² + λ_r(ψ − ψ*)²`,
//! whose minimum is the target itself, so the refined pose is the target (closed form); the
//! lidar term (the Chamfer issue) makes the optimisation non-trivial.

use super::config::{Mode, RefineConfig};
use super::motion::{GroundObs, MotionEvidence, MotionState, classify};
use super::temporal::{Target, median, moving_targets, static_target, temporal_loss};
use super::track::{TrackOut, WorldDet, track_and_code_sigma};
use crate::ego::EgoPoses;
use crate::error::{Error, Result};
use crate::geometry::{Box3d, Dimensions, ImageSize, project_box_unclipped, wrap_angle};
use crate::kitti::labels::{FrameIdx, Label, ObjectClass, TrackId};
use nalgebra::{Matrix3x4, Matrix4, Point2, Point3, Vector2, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// The report schema name.
pub const REPORT_SCHEMA: &str = "time-to-label/refine-report";
/// The report schema version.
pub const REPORT_VERSION: u32 = 1;

/// What one sequence's refinement needs.
#[derive(Debug, Clone)]
pub struct SequenceInput {
    /// Detections left out before refining (past the last frame with an ego pose).
    pub left_out: super::batch::LeftOut,
    /// The sequence name.
    pub name: String,
    /// Its detections (all frames; only Cars are refined, others pass through).
    pub detections: Vec<Label>,
    /// Ego poses, one per frame.
    pub poses: EgoPoses,
    /// Where the poses came from (for the report).
    pub poses_source: String,
    /// Camera 2's projection, for propagated boxes (no propagation without it).
    pub p2: Option<Matrix3x4<f64>>,
    /// The calibration (needed for the lidar term).
    pub calib: Option<crate::kitti::Calib>,
    /// Per detection (same order as `detections`): its lidar points in the velodyne frame
    /// and how they were chosen; empty when the sequence has no lidar or the mode is none.
    pub lidar: Vec<Option<super::points::Selection>>,
    /// The shape space for the model point clouds.
    pub shape_space: Option<std::sync::Arc<crate::shape::ShapeSpace>>,
    /// The image size.
    pub image_size: ImageSize,
}

/// The loss terms of one observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Losses {
    /// The temporal term (0 for undecided tracks, which have none).
    pub temporal: f64,
    /// The Chamfer term (mean convention), when lidar was used.
    pub chamfer: Option<f64>,
}

/// One observation in the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationReport {
    /// Frame.
    pub frame: FrameIdx,
    /// Index of the detection in the sequence's detection file (`None` when propagated).
    pub detection: Option<usize>,
    /// The detector's box (`None` when propagated).
    pub initial: Option<Box3d>,
    /// The refined box.
    pub refined: Box3d,
    /// Score.
    pub score: f64,
    /// Whether the box was propagated into a frame where the car was missed.
    pub propagated: bool,
    /// Losses before refinement.
    pub loss_before: Losses,
    /// Losses after refinement.
    pub loss_after: Losses,
    /// Lidar points of the observation (0 without lidar).
    pub points: usize,
    /// How they were chosen.
    pub point_path: Option<super::points::PointPath>,
    /// Whether the lidar term was wanted but there were too few points (the temporal
    /// term alone, or the initial box in chamfer mode, was used).
    pub lidar_fallback: bool,
}

/// One track in the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackReport {
    /// Track id (the `label_02` track id of its refined boxes).
    pub id: u32,
    /// Decided state.
    pub state: MotionState,
    /// The classifier's evidence.
    pub evidence: MotionEvidence,
    /// Its observations, in frame order.
    pub observations: Vec<ObservationReport>,
    /// A static monocular track's depth scale (`static_depth_scale_sigma`): absent where
    /// none was fitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_scale: Option<DepthScale>,
    /// The factor a moving or undecided track's boxes moved by along their rays, from its
    /// 2D boxes (`box2d_depth_scale`); absent where none was applied.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub box2d_scale: Option<f64>,
}

/// A static car's fitted depth scale: its detections were rescaled about their cameras by
/// 1 / (1 + `own`); `common`, the slide all the sequence's static cars share (the ego poses'
/// scale error), was kept in its boxes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthScale {
    /// The car's own depth scale b (0.05: the detector put it 5 % too far).
    pub own: f64,
    /// The scale the sequence's other static cars share.
    pub common: f64,
}

/// `report/SSSS.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefineReport {
    /// [`REPORT_SCHEMA`].
    pub schema: String,
    /// [`REPORT_VERSION`].
    pub version: u32,
    /// Sequence.
    pub sequence: String,
    /// The configuration used.
    pub config: RefineConfig,
    /// Where the ego poses came from.
    pub poses: String,
    /// Detections read.
    pub detections: usize,
    /// Detections in no confirmed track (track id −1 in the label files; Car detections
    /// there only with `keep_untracked` or outside `--mode temporal`).
    pub untracked_detections: usize,
    /// Tracks per state: static, moving, undecided.
    pub tracks_per_state: [usize; 3],
    /// The σ of the detections' shape codes the tracker used (estimated where the
    /// configuration says `"auto"`); `null`: codes took no part in association.
    #[serde(default)]
    pub code_sigma: Option<f64>,
    /// The detections' per-frame position noise estimated from them (`tracker.estimate_noise`),
    /// which every step used in place of the configured σ; absent: the configured σ.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector_noise: Option<super::noise::NoiseEstimate>,
    /// The tracks.
    pub tracks: Vec<TrackReport>,
    /// Detections left out because their frame has no ego pose (absent when none).
    #[serde(default, skip_serializing_if = "super::batch::LeftOut::is_empty")]
    pub left_out: super::batch::LeftOut,
    /// What the refinement was made from (set by `ttl refine`, which compares it when it
    /// resumes; absent in the app's refinements).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inputs: Option<super::fingerprint::InputFingerprint>,
}

/// The result of one sequence.
#[derive(Debug, Clone)]
pub struct RefinedSequence {
    /// The report.
    pub report: RefineReport,
    /// Refined boxes (and untouched untracked detections), `label_02` lines.
    pub labels: Vec<Label>,
}

/// Rectified camera heading of `ry` in the x–z plane: (cos ry, −sin ry).
fn heading(ry: f64) -> Vector3<f64> {
    Vector3::new(ry.cos(), 0.0, -ry.sin())
}

/// World yaw of a camera-frame yaw at a pose (rotate the heading vector, take its angle).
pub fn world_yaw(t: &Matrix4<f64>, ry: f64) -> f64 {
    let h = t.fixed_view::<3, 3>(0, 0) * heading(ry);
    (-h.z).atan2(h.x)
}

/// Camera-frame yaw of a world yaw at a pose (`t` camera → world).
pub fn camera_yaw(t: &Matrix4<f64>, yaw: f64) -> f64 {
    let h = t.fixed_view::<3, 3>(0, 0).transpose() * heading(yaw);
    (-h.z).atan2(h.x)
}

fn rigid_inverse(t: &Matrix4<f64>) -> Matrix4<f64> {
    crate::ego::rigid_inverse(t)
}

/// What a reviewer changed before a (re-)refinement.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// Motion state forced per track id (the classifier's evidence is still reported).
    pub states: BTreeMap<u32, MotionState>,
    /// Refine only these tracks (all when `None`); untracked detections are then left out of
    /// the labels.
    pub only: Option<BTreeSet<u32>>,
}

/// Refines one sequence.
pub fn refine_sequence(original: &SequenceInput, cfg: &RefineConfig) -> Result<RefinedSequence> {
    refine_sequence_with(original, cfg, &Overrides::default())
}

/// Progress of a refinement, shared with another thread: tracks done of total, and a
/// cancel switch checked between tracks.
#[derive(Debug, Default)]
pub struct Progress {
    /// Tracks refined so far.
    pub done: AtomicUsize,
    /// Tracks to refine (set once tracking is done).
    pub total: AtomicUsize,
    /// Set to stop early (the refinement then returns [`Error::Cancelled`]).
    pub cancel: AtomicBool,
}

/// Every Car detection's extra columns are either none or a code of the shape space's
/// length: a detector from another space must not be decoded silently as this one.
pub fn check_codes(sequence: &str, detections: &[Label], k: usize) -> Result<()> {
    let bad = detections
        .iter()
        .enumerate()
        .find(|(_, d)| d.class == ObjectClass::Car && !d.extra.is_empty() && d.extra.len() != k);
    match bad {
        None => Ok(()),
        Some((i, d)) => Err(Error::Usage(format!(
            "sequence {sequence}: detection {} (frame {}) has {} columns after its score, but the shape space has {k} components: pass the detector's space (--shape-space FILE) or --ignore-codes",
            i + 1,
            d.frame.map_or(0, |f| f.0),
            d.extra.len()
        ))),
    }
}

/// Refines one sequence with a reviewer's overrides. The tracker is deterministic, so track
/// ids are the same as in [`refine_sequence`] for the same input and configuration.
pub fn refine_sequence_with(
    original: &SequenceInput,
    cfg: &RefineConfig,
    overrides: &Overrides,
) -> Result<RefinedSequence> {
    refine_sequence_progress(original, cfg, overrides, &Progress::default())
}

/// [`refine_sequence_with`], reporting progress and honouring a cancel request.
pub fn refine_sequence_progress(
    original: &SequenceInput,
    cfg: &RefineConfig,
    overrides: &Overrides,
    progress: &Progress,
) -> Result<RefinedSequence> {
    match run(original, cfg, overrides, progress, false)? {
        Outcome::Refined(r) => Ok(*r),
        Outcome::Survey(_) => Err(Error::Internal(
            "the refinement stopped at its survey".into(),
        )),
    }
}

/// One sequence's static cars' depth-scale fits as its refinement measures them, for
/// [`pooled_scale_spread`] and [`pooled_common_scales`] over many sequences.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScaleSurvey {
    /// The kind of its ego poses ([`poses_kind`]): sequences of one kind share the poses'
    /// scale error.
    pub poses: String,
    /// Each static car's fit `(b, σ)`: the factor by which it slides with the ego's travel.
    pub fits: Vec<(f64, f64)>,
    /// Each fit's b less the common scale of the sequence's other static cars, and its σ:
    /// the car's own depth scale.
    pub own: Vec<(f64, f64)>,
}

/// The kind of ego poses a sequence's `poses_source` names: `oxts`, `lidar odometry`, or
/// the name of the folder of a poses file (e.g. `ego_poses_orbslam3_stereo`) — the key of
/// [`RefineConfig::static_depth_scale_common`].
pub fn poses_kind(source: &str) -> String {
    for kind in ["oxts", "lidar odometry"] {
        if source.starts_with(kind) {
            return kind.to_string();
        }
    }
    std::path::Path::new(source)
        .parent()
        .and_then(|d| d.file_name())
        .map_or_else(|| source.to_string(), |n| n.to_string_lossy().into_owned())
}

/// The survey of one sequence's static depth scales ([`ScaleSurvey`]); its fits are empty
/// when `static_depth_scale_sigma` is 0 or the mode is not temporal.
pub fn depth_scale_survey(original: &SequenceInput, cfg: &RefineConfig) -> Result<ScaleSurvey> {
    if cfg.mode != Mode::Temporal || cfg.static_depth_scale_sigma <= 0.0 {
        return Ok(ScaleSurvey {
            poses: poses_kind(&original.poses_source),
            ..ScaleSurvey::default()
        });
    }
    match run(
        original,
        cfg,
        &Overrides::default(),
        &Progress::default(),
        true,
    )? {
        Outcome::Survey(v) => Ok(v),
        Outcome::Refined(_) => Err(Error::Internal("the survey refined the sequence".into())),
    }
}

/// Whether a sequence has a vote in a pooled figure: at least
/// [`super::temporal::MIN_SCALE_FITS`] static cars measured.
fn votes(fits: &[(f64, f64)]) -> bool {
    fits.iter()
        .filter(|f| super::temporal::is_measured(f))
        .count()
        >= super::temporal::MIN_SCALE_FITS
}

/// The σ of a detector's per-car depth scales from many sequences' surveys
/// ([`depth_scale_survey`]): the median of the sequences' own spreads
/// ([`super::temporal::own_scale_spread`], each of a sequence with at least
/// [`super::temporal::MIN_SCALE_FITS`] measured static cars), one vote per sequence, so a
/// sequence whose "static" cars are a long queue of slow traffic (their slides are their
/// motion, and they may be most of the run's static cars) cannot set it. `None` with
/// fewer than [`MIN_SURVEYED_SEQUENCES`] such sequences.
pub fn pooled_scale_spread(surveys: &[ScaleSurvey]) -> Option<f64> {
    let spreads: Vec<f64> = surveys
        .iter()
        .filter(|s| votes(&s.own))
        .map(|s| super::temporal::own_scale_spread(&s.own, &vec![0.0; s.own.len()]))
        .collect();
    (spreads.len() >= MIN_SURVEYED_SEQUENCES).then(|| super::temporal::median(&spreads))
}

/// The depth scale that the static cars of every sequence with one kind of ego poses
/// share (the poses' scale error and the detector's overall depth bias, both properties
/// of the run's sources, not of a sequence's cars): per kind, the median over its
/// sequences of each one's common scale ([`super::temporal::common_depth_scale`], `max`
/// its prior σ), one vote per sequence with at least [`super::temporal::MIN_SCALE_FITS`]
/// measured static cars, so that one sequence whose "static" cars are mostly a queue of
/// slow traffic cannot drag its parked cars by the queue's slide. Kinds with fewer than
/// [`MIN_SURVEYED_SEQUENCES`] voting sequences are left out (each of their sequences
/// measures its own).
pub fn pooled_common_scales(surveys: &[ScaleSurvey], max: f64) -> BTreeMap<String, f64> {
    let mut by_kind: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for s in surveys.iter().filter(|s| votes(&s.fits)) {
        by_kind
            .entry(&s.poses)
            .or_default()
            .push(super::temporal::common_depth_scale(&s.fits, max));
    }
    by_kind
        .into_iter()
        .filter(|(_, c)| c.len() >= MIN_SURVEYED_SEQUENCES)
        .map(|(k, c)| (k.to_string(), super::temporal::median(&c)))
        .collect()
}

/// Fewer sequences with a measured spread (or common scale) than this leave each sequence
/// its own.
pub const MIN_SURVEYED_SEQUENCES: usize = 3;

/// The key of [`RefineConfig::static_depth_scale_common`] that stands for every kind of
/// ego poses without a key of its own.
pub const ANY_POSES: &str = "*";

/// What [`run`] ends with: the refined sequence, or the survey of its depth scales.
enum Outcome {
    Refined(Box<RefinedSequence>),
    Survey(ScaleSurvey),
}

fn run(
    original: &SequenceInput,
    cfg: &RefineConfig,
    overrides: &Overrides,
    progress: &Progress,
    survey: bool,
) -> Result<Outcome> {
    cfg.validate().map_err(Error::Usage)?;
    if let Some(space) = original.shape_space.as_deref()
        && !cfg.ignore_codes
    {
        check_codes(&original.name, &original.detections, space.k())?;
    }
    let prepared;
    let (input, fitted) = if cfg.mode == Mode::Temporal && cfg.lidar_prepass {
        prepared = lidar_prepass(original, cfg);
        (&prepared.0, prepared.1.as_slice())
    } else {
        (original, &[][..])
    };
    let poses = &input.poses.cam0_from_cami;
    let mut world = Vec::new();
    let mut world_idx = Vec::new();
    for (i, d) in input.detections.iter().enumerate() {
        let Some(f) = d.frame else { continue };
        if d.class != ObjectClass::Car || d.score.unwrap_or(0.0) < cfg.tracker.min_score {
            continue;
        }
        let t = poses.get(f.0 as usize).ok_or_else(|| {
            Error::Inputs(format!(
                "sequence {}: a detection is on frame {} but there are ego poses for {} frames",
                input.name,
                f.0,
                poses.len()
            ))
        })?;
        let p = t.transform_point(&d.box3d.location);
        let cam = t.transform_point(&Point3::origin());
        world.push(WorldDet {
            frame: f.0,
            p,
            yaw: world_yaw(t, d.box3d.rotation_y),
            lwh: [d.box3d.dims.l, d.box3d.dims.w, d.box3d.dims.h],
            cam: Point2::new(cam.x, cam.z),
            lidar_sigma: fitted
                .get(i)
                .copied()
                .unwrap_or(false)
                .then_some(cfg.tracker.lidar_sigma),
            code: if cfg.ignore_codes { &[] } else { &d.extra },
            range_2d: if fitted.get(i).copied().unwrap_or(false) {
                None
            } else {
                input.p2.as_ref().and_then(|p2| {
                    range_from_box2d(p2, d, input.image_size, cfg.tracker.box2d_sigma_px)
                })
            },
        });
        world_idx.push(i);
    }
    // The detector's own noise, where the configuration asks for it: every later step
    // (association, linking, the motion rule's fits, the temporal terms) uses it.
    let noise = cfg
        .tracker
        .estimate_noise
        .then(|| {
            let first = super::track::track_with(&world, &cfg.tracker, cfg.frame_dt, None);
            let box2d = super::noise::estimate_box2d(&world, &first, cfg.tracker.box2d_sigma_px);
            super::noise::estimate(&world, &first)
                .map(|n| super::noise::NoiseEstimate { box2d, ..n })
        })
        .flatten();
    // The 2D boxes' range σ as estimated (each box's height from its σ at the configured
    // edge σ).
    if let Some(b) = noise.and_then(|n| n.box2d) {
        let px = cfg.tracker.box2d_sigma_px;
        for d in &mut world {
            if let Some((s, ss)) = d.range_2d {
                let h = super::noise::box_height((s, ss), px);
                d.range_2d = Some((s, s * b.sigma(h)));
            }
        }
    }
    let estimated = noise.map(|n| {
        let mut c = cfg.clone();
        c.tracker.sigma_ray_min = n.sigma_ray_min;
        c.tracker.sigma_ray_frac = n.sigma_ray_frac;
        c.tracker.sigma_lateral = n.sigma_lateral;
        c
    });
    // The report keeps the configuration asked for; the steps below use the estimate.
    let asked = cfg;
    let cfg = estimated.as_ref().unwrap_or(cfg);
    let (tracks, code_sigma) = track_and_code_sigma(&world, &cfg.tracker, cfg.frame_dt);
    let mut in_track = vec![false; input.detections.len()];
    for t in &tracks {
        for &k in &t.dets {
            in_track[world_idx[k]] = true;
        }
    }
    let chosen: Vec<&TrackOut> = tracks
        .iter()
        .filter(|t| overrides.only.as_ref().is_none_or(|o| o.contains(&t.id)))
        .collect();
    progress.total.store(chosen.len(), Ordering::Relaxed);
    // Every track's motion evidence: the depth-scale fits need the static ones.
    let classify_all = |factors: &BTreeMap<u32, f64>| -> BTreeMap<u32, MotionEvidence> {
        tracks
            .par_iter()
            .map(|t| {
                let ds: Vec<&WorldDet> = t.dets.iter().map(|&k| &world[k]).collect();
                let mut obs = ground_observations(&ds, cfg);
                if let Some(&f) = factors.get(&t.id) {
                    for o in &mut obs {
                        o.p = o.cam + (o.p - o.cam) * f;
                    }
                }
                (t.id, classify(&obs, cfg))
            })
            .collect()
    };
    let mut evidence = classify_all(&BTreeMap::new());
    let mut scales = static_scale_fits(&tracks, &evidence, &world, cfg);
    let logs = box2d_log_scales(&tracks, &world, cfg);
    // The motion rule judges each car at the depth its 2D boxes tell (a parked car whose
    // bias is beyond the allowance slides like a slow car otherwise); the survey measures
    // the cars' own scales as the first classification leaves them.
    if !survey {
        let all = box2d_factors(&logs, detector_spread(&scales, cfg), |_| true);
        if !all.is_empty() {
            evidence = classify_all(&all);
            scales = static_scale_fits(&tracks, &evidence, &world, cfg);
        }
    }
    if survey {
        let max = cfg.static_depth_scale_sigma;
        return Ok(Outcome::Survey(ScaleSurvey {
            poses: poses_kind(&input.poses_source),
            fits: scales.iter().map(|f| f.1).collect(),
            own: scales
                .iter()
                .map(|&(id, (b, s))| (b - common_without(&scales, id, max), s))
                .collect(),
        }));
    }
    let spread = detector_spread(&scales, cfg);
    // The scale the run's sequences with these poses share, where it was measured.
    let run_common = cfg
        .static_depth_scale_common
        .get(&poses_kind(&input.poses_source))
        .or_else(|| cfg.static_depth_scale_common.get(ANY_POSES))
        .copied();
    let states: BTreeMap<u32, MotionState> = evidence
        .iter()
        .map(|(id, e)| (*id, overrides.states.get(id).copied().unwrap_or(e.state)))
        .collect();
    let handovers = handover_bounds(&tracks, &world, &states, cfg.propagate_frames);
    let box2d_scales = box2d_factors(&logs, spread, |id| {
        states.get(&id).is_some_and(|s| *s != MotionState::Static)
    });
    // A task per track (and per detection below): their costs differ tenfold, and rayon's
    // default splitting leaves runs of them that cannot be stolen.
    let results: Vec<Option<(TrackReport, Vec<Label>)>> = chosen
        .par_iter()
        .with_max_len(1)
        .map(|t| {
            if progress.cancel.load(Ordering::Relaxed) {
                return None;
            }
            let given = Given {
                forced: overrides.states.get(&t.id).copied(),
                scale: sequence_scale_of(&scales, spread, run_common, t, cfg),
                evidence: evidence[&t.id].clone(),
                fill: handovers.get(&t.id).copied().unwrap_or((0, u32::MAX)),
            };
            let r = refine_track(
                t,
                &world,
                &world_idx,
                input,
                &original.detections,
                cfg,
                given,
            );
            progress.done.fetch_add(1, Ordering::Relaxed);
            Some(r)
        })
        .collect();
    let Some(results) = results.into_iter().collect::<Option<Vec<_>>>() else {
        return Err(Error::Cancelled);
    };
    let mut labels: Vec<Label> = Vec::new();
    let mut reports = Vec::new();
    let mut per_state = [0usize; 3];
    let unplaced = unplaced_score_factor(cfg);
    for (mut r, mut l) in results {
        if r.state == MotionState::Undecided {
            rescore(&mut l, unplaced);
        }
        if let Some(&f) = box2d_scales.get(&r.id) {
            rescale_track(&mut r, &mut l, f);
        }
        per_state[match r.state {
            MotionState::Static => 0,
            MotionState::Moving => 1,
            MotionState::Undecided => 2,
        }] += 1;
        reports.push(r);
        labels.extend(l);
    }
    // Detections in no track: a Car with enough lidar points still gets the lidar term
    // alone (Chamfer only, as in `--mode chamfer`; the pre-pass has fitted it already);
    // the rest pass through unchanged.
    let untracked: Vec<Label> = input
        .detections
        .par_iter()
        .enumerate()
        .filter(|(i, d)| {
            !in_track[*i]
                && overrides.only.is_none()
                && (keeps_untracked(cfg) || d.class != ObjectClass::Car)
        })
        .map(|(i, d)| {
            let mut d = d.clone();
            d.track_id = None;
            if d.class == ObjectClass::Car {
                rescore(std::slice::from_mut(&mut d), unplaced);
            }
            let prefitted = fitted.get(i).copied().unwrap_or(false);
            if let Some(b) = (!prefitted)
                .then(|| chamfer_untracked(input, &d, i, cfg))
                .flatten()
            {
                d.box3d = b;
                d.alpha = wrap_angle(b.rotation_y - b.location.x.atan2(b.location.z));
            }
            d
        })
        .collect();
    let n_untracked = if overrides.only.is_none() {
        in_track.iter().filter(|t| !**t).count()
    } else {
        0
    };
    labels.extend(untracked);
    labels.sort_by_key(|l| (l.frame, l.track_id.map_or(u32::MAX, |t| t.0)));
    Ok(Outcome::Refined(Box::new(RefinedSequence {
        report: RefineReport {
            schema: REPORT_SCHEMA.into(),
            version: REPORT_VERSION,
            sequence: input.name.clone(),
            config: asked.clone(),
            poses: input.poses_source.clone(),
            detections: input.detections.len(),
            untracked_detections: n_untracked,
            tracks_per_state: per_state,
            code_sigma,
            detector_noise: noise,
            tracks: reports,
            left_out: input.left_out.clone(),
            inputs: None,
        },
        labels,
    })))
}

/// Every track's 2D-box log scale ([`super::temporal::box2d_log_scale`]) where
/// `box2d_depth_scale` asks for it in `--mode temporal`.
fn box2d_log_scales(
    tracks: &[TrackOut],
    world: &[WorldDet],
    cfg: &RefineConfig,
) -> BTreeMap<u32, f64> {
    if !cfg.box2d_depth_scale || cfg.mode != Mode::Temporal {
        return BTreeMap::new();
    }
    tracks
        .iter()
        .filter_map(|t| {
            let s: Vec<f64> = t
                .dets
                .iter()
                .filter_map(|&k| world[k].range_2d.map(|r| r.0))
                .collect();
            super::temporal::box2d_log_scale(&s).map(|m| (t.id, m))
        })
        .collect()
}

/// The factor along its rays, exp(k (ln sₜ − m̄)), of every track `wanted` keeps
/// ([`super::temporal::box2d_shrinkage`] over all the sequence's `logs`, `spread` the
/// static cars' own); empty where the shrinkage cannot be measured.
fn box2d_factors(
    logs: &BTreeMap<u32, f64>,
    spread: f64,
    wanted: impl Fn(u32) -> bool,
) -> BTreeMap<u32, f64> {
    let all: Vec<f64> = logs.values().copied().collect();
    let Some((mean, k)) = super::temporal::box2d_shrinkage(&all, spread) else {
        return BTreeMap::new();
    };
    logs.iter()
        .filter(|(id, _)| wanted(**id))
        .map(|(&id, &m)| (id, (k * (m - mean)).exp()))
        .collect()
}

/// Moves a track's refined boxes (its labels and its report's) along their camera rays by
/// `factor`, and records it.
fn rescale_track(r: &mut TrackReport, labels: &mut [Label], factor: f64) {
    for l in labels.iter_mut() {
        l.box3d.location.coords *= factor;
    }
    for o in &mut r.observations {
        o.refined.location.coords *= factor;
    }
    r.box2d_scale = Some(factor);
}

/// The depth scale of every track the classifier calls static (reviewers' overrides left
/// out, so that one override moves no other car): its id, b and σ
/// ([`super::temporal::static_depth_scale`] with a wide prior); empty when
/// `static_depth_scale_sigma` is 0.
fn static_scale_fits(
    tracks: &[TrackOut],
    evidence: &BTreeMap<u32, MotionEvidence>,
    world: &[WorldDet],
    cfg: &RefineConfig,
) -> Vec<(u32, (f64, f64))> {
    if cfg.static_depth_scale_sigma <= 0.0 {
        return Vec::new();
    }
    tracks
        .par_iter()
        .filter_map(|t| {
            let ds: Vec<&WorldDet> = t.dets.iter().map(|&k| &world[k]).collect();
            if ds.iter().any(|d| d.lidar_sigma.is_some()) {
                return None;
            }
            if evidence.get(&t.id)?.state != MotionState::Static {
                return None;
            }
            let ground: Vec<Point2<f64>> = ds.iter().map(|d| Point2::new(d.p.x, d.p.z)).collect();
            let cams: Vec<Point2<f64>> = ds.iter().map(|d| d.cam).collect();
            let covs: Vec<_> = ds
                .iter()
                .map(|d| super::track::ground_cov(d, &cfg.tracker))
                .collect();
            let fit = super::temporal::static_depth_scale(
                &ground,
                &cams,
                &covs,
                0.0,
                super::temporal::COMMON_SCALE_PRIOR_SIGMA,
            )?;
            Some((t.id, fit))
        })
        .collect()
}

/// What a static track's depth scale is measured against: the scale the sequence's
/// other static cars share (their slide with the ego poses' travel) and the σ by which
/// cars' own scales spread about it, the prior of each car's own.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SequenceScale {
    common: f64,
    own_sigma: f64,
}

/// [`SequenceScale`] for track `t`: the run's common scale for the sequence's poses where
/// one is given (`run_common`), else the other static tracks' ([`common_without`]), and
/// the `spread` of the cars' own about it, at most `static_depth_scale_sigma`; `None`
/// when that is 0.
fn sequence_scale_of(
    fits: &[(u32, (f64, f64))],
    spread: f64,
    run_common: Option<f64>,
    t: &TrackOut,
    cfg: &RefineConfig,
) -> Option<SequenceScale> {
    let max = cfg.static_depth_scale_sigma;
    if max <= 0.0 {
        return None;
    }
    let common = run_common.unwrap_or_else(|| common_without(fits, t.id, max));
    let own_sigma = spread.clamp(MIN_OWN_SCALE_SIGMA, max);
    Some(SequenceScale { common, own_sigma })
}

/// The common depth scale of every static track's fit but track `id`'s.
fn common_without(fits: &[(u32, (f64, f64))], id: u32, max: f64) -> f64 {
    let others: Vec<(f64, f64)> = fits.iter().filter(|f| f.0 != id).map(|f| f.1).collect();
    super::temporal::common_depth_scale(&others, max)
}

/// The detector's spread of per-car depth scales where it was measured over many
/// sequences (`static_depth_scale_spread`), else the spread of this sequence's `fits`.
fn detector_spread(fits: &[(u32, (f64, f64))], cfg: &RefineConfig) -> f64 {
    cfg.static_depth_scale_spread
        .unwrap_or_else(|| own_scale_spread(fits, cfg))
}

/// How far the static cars' own depth scales spread ([`super::temporal::own_scale_spread`]),
/// each measured against the common scale of the others.
fn own_scale_spread(fits: &[(u32, (f64, f64))], cfg: &RefineConfig) -> f64 {
    let max = cfg.static_depth_scale_sigma;
    if max <= 0.0 {
        return 0.0;
    }
    let all: Vec<(f64, f64)> = fits.iter().map(|f| f.1).collect();
    let commons: Vec<f64> = fits
        .iter()
        .map(|f| common_without(fits, f.0, max))
        .collect();
    super::temporal::own_scale_spread(&all, &commons)
}

/// The least prior σ of a car's own depth scale (a detector without per-car bias).
const MIN_OWN_SCALE_SIGMA: f64 = 0.002;

/// What one track's refinement is given from outside it.
#[derive(Debug, Clone)]
struct Given {
    /// The reviewer's motion state, if one was forced.
    forced: Option<MotionState>,
    /// What its depth scale is measured against (`None`: not fitted).
    scale: Option<SequenceScale>,
    /// The classifier's evidence on its observations.
    evidence: MotionEvidence,
    /// The frames its boxes may be propagated or extrapolated into ([`handover_bounds`]).
    fill: (u32, u32),
}

/// Within this distance (metres, ground plane) a track that ends and another that starts
/// soon after are one car handed from one track to the next (a car that stops, or starts).
pub const HANDOVER_RADIUS_M: f64 = 3.0;

/// Per track, the frames (first, last, inclusive) that its filled boxes may take: a track
/// that another one of another state, ended at most `within` frames before its first
/// detection and within [`HANDOVER_RADIUS_M`] of it, handed the car to (a car that drove
/// up and stopped: the moving track ends, a static one starts) fills nothing back into
/// the frames the other track saw, nor into the first half of the gap between them;
/// likewise forward, up to the middle of the gap before a track that takes the car over
/// after it. Otherwise a parked car's propagated box would stand where the car was still
/// driving, and a moving track's extrapolation would drive on past where the car stopped.
fn handover_bounds(
    tracks: &[TrackOut],
    world: &[WorldDet],
    states: &BTreeMap<u32, MotionState>,
    within: u32,
) -> BTreeMap<u32, (u32, u32)> {
    // (id, (first frame, where), (last frame, where)).
    type End = (u32, Point2<f64>);
    let ends: Vec<(u32, End, End)> = tracks
        .iter()
        .filter_map(|t| {
            let (a, b) = (&world[*t.dets.first()?], &world[*t.dets.last()?]);
            let g = |d: &WorldDet| Point2::new(d.p.x, d.p.z);
            Some((t.id, (a.frame, g(a)), (b.frame, g(b))))
        })
        .collect();
    ends.iter()
        .map(|&(id, (f0, p0), (f1, p1))| {
            let near = |a: Point2<f64>, b: Point2<f64>| (a - b).norm() <= HANDOVER_RADIUS_M;
            let other = |o: u32| o != id && states.get(&o) != states.get(&id);
            let lo = ends
                .iter()
                .filter(|&&(o, _, (g1, q1))| {
                    other(o) && g1 < f0 && f0 - g1 <= within && near(q1, p0)
                })
                .map(|&(_, _, (g1, _))| (g1 + f0) / 2 + 1)
                .max()
                .unwrap_or(0);
            let hi = ends
                .iter()
                .filter(|&&(o, (g0, q0), _)| {
                    other(o) && g0 > f1 && g0 - f1 <= within && near(q0, p1)
                })
                .map(|&(_, (g0, _), _)| (f1 + g0) / 2)
                .min()
                .unwrap_or(u32::MAX);
            (id, (lo, hi))
        })
        .collect()
}

/// The factor on the score of a Car box that no static or moving track placed: the
/// configuration's in `--mode temporal`, 1 in the modes without temporal targets (where
/// no box is placed by one, and a lidar detector's boxes keep their scores as they are).
fn unplaced_score_factor(cfg: &RefineConfig) -> f64 {
    if cfg.mode == Mode::Temporal {
        cfg.unplaced_score_factor
    } else {
        1.0
    }
}

/// Whether the Car detections in no track go to the label files: in `--mode temporal` as
/// `keep_untracked` says, in the modes without temporal targets always.
fn keeps_untracked(cfg: &RefineConfig) -> bool {
    cfg.mode != Mode::Temporal || cfg.keep_untracked
}

/// Scales the scores of `labels` by `factor` (boxes without a score keep none).
fn rescore(labels: &mut [Label], factor: f64) {
    for l in labels {
        l.score = l.score.map(|s| s * factor);
    }
}

fn refine_track(
    t: &TrackOut,
    world: &[WorldDet],
    world_idx: &[usize],
    input: &SequenceInput,
    originals: &[Label],
    cfg: &RefineConfig,
    given: Given,
) -> (TrackReport, Vec<Label>) {
    let Given {
        forced,
        scale,
        evidence,
        fill,
    } = given;
    let ds: Vec<&WorldDet> = t.dets.iter().map(|&k| &world[k]).collect();
    let obs = ground_observations(&ds, cfg);
    let state = forced.unwrap_or(evidence.state);
    let dets: Vec<&Label> = t
        .dets
        .iter()
        .map(|&k| &input.detections[world_idx[k]])
        .collect();
    let med_dims = median_dims(&ds);
    let depth_scale = (state == MotionState::Static)
        .then(|| {
            let ground: Vec<Point2<f64>> = obs.iter().map(|o| o.p).collect();
            let covs: Vec<_> = ds
                .iter()
                .map(|d| super::track::ground_cov(d, &cfg.tracker))
                .collect();
            static_scale(&ds, &ground, &covs, scale)
        })
        .flatten()
        .map(|(own, common)| DepthScale { own, common });
    let track = TrackFit {
        id: t.id,
        input,
        cfg,
        // A reviewer who calls a track static means one place: no drift for a forced state.
        targets: track_targets(
            state,
            &ds,
            &obs,
            cfg,
            t.id,
            if forced.is_some() {
                0.0
            } else {
                cfg.static_drift
            },
            depth_scale,
        ),
        slide: depth_scale.map_or(0.0, |d| d.common),
        med_dims,
        model: input
            .shape_space
            .as_ref()
            .filter(|_| cfg.mode != Mode::None)
            .and_then(|space| track_model(space, &dets, &med_dims, t.id, !cfg.ignore_codes)),
        mean_score: dets.iter().map(|d| d.score.unwrap_or(0.0)).sum::<f64>()
            / t.dets.len().max(1) as f64,
    };
    // Observations are refined in parallel too: one re-refined track (after a reviewer's
    // override) uses every core.
    let per_obs: Vec<(Label, ObservationReport)> = ds
        .par_iter()
        .with_max_len(1)
        .enumerate()
        .map(|(k, d)| {
            let i = world_idx[t.dets[k]];
            let initial = originals.get(i).map_or(dets[k].box3d, |o| o.box3d);
            track.refine_observation(k, d, i, initial)
        })
        .collect();
    let (mut labels, mut observations): (Vec<Label>, Vec<ObservationReport>) =
        per_obs.into_iter().unzip();
    if cfg.propagate && cfg.mode == Mode::Temporal {
        let frames: Vec<u32> = ds.iter().map(|d| d.frame).collect();
        let extra = match state {
            MotionState::Static => track.propagate_static(&frames, dets[0]),
            MotionState::Moving => {
                let mut boxes = Vec::new();
                if cfg.interpolate_moving {
                    boxes.extend(
                        track
                            .interpolate_moving(&frames, dets[0])
                            .unwrap_or_default(),
                    );
                }
                boxes.extend(
                    track
                        .extrapolate_moving(&frames, dets[0])
                        .unwrap_or_default(),
                );
                Some(boxes)
            }
            _ => None,
        };
        if let Some(extra) = extra {
            for (l, o) in extra
                .into_iter()
                .filter(|(_, o)| (fill.0..=fill.1).contains(&o.frame.0))
            {
                labels.push(l);
                observations.push(o);
            }
            observations.sort_by_key(|o| o.frame);
        }
    }
    (
        TrackReport {
            id: t.id,
            state,
            evidence,
            observations,
            depth_scale,
            box2d_scale: None,
        },
        labels,
    )
}

/// The factor `s` by which a detection's 3D box, moved along its viewing ray, projects to
/// the height of its 2D box (bisection: the projected height falls with `s`), and σ of
/// `s` for 2D edges of σ `sigma_px`. `None` for boxes under 12 px tall, touching the top or
/// bottom of the image (cut off), or when `sigma_px` is 0.
pub fn range_from_box2d(
    p2: &Matrix3x4<f64>,
    d: &Label,
    size: crate::geometry::ImageSize,
    sigma_px: f64,
) -> Option<(f64, f64)> {
    let h = d.bbox.height();
    if sigma_px <= 0.0
        || h < 12.0
        || d.bbox.y1 <= 1.0
        || d.bbox.y2 >= f64::from(size.height) - 1.0
        || d.box3d.location.z < 2.0
    {
        return None;
    }
    let height_at = |s: f64| {
        let b = Box3d {
            location: d.box3d.location * s,
            ..d.box3d
        };
        project_box_unclipped(p2, &b).map(|r| r.height())
    };
    let (mut lo, mut hi) = (0.25, 4.0);
    // Out of range at either end: the 3D and 2D boxes disagree beyond use.
    if height_at(lo)? < h || height_at(hi)? > h {
        return None;
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if height_at(mid)? > h {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let s = 0.5 * (lo + hi);
    // The height ∝ 1/s: σ_s / s = σ_h / h, with σ_h = √2 σ_px (two edges).
    Some((s, s * std::f64::consts::SQRT_2 * sigma_px / h))
}

/// A track's detections as ground-plane observations (world x, z; time from the frame).
fn ground_observations(ds: &[&WorldDet], cfg: &RefineConfig) -> Vec<GroundObs> {
    ds.iter()
        .map(|d| GroundObs {
            t: f64::from(d.frame) * cfg.frame_dt,
            p: Point2::new(d.p.x, d.p.z),
            cam: d.cam,
            lidar_sigma: d.lidar_sigma,
        })
        .collect()
}

/// The temporal targets of a track's observations: a static pose (median position, yaw
/// histogram; drifting by `static_drift` per √frame, 0: one pose for all), a smooth path
/// for a moving track, none when undecided.
fn track_targets(
    state: MotionState,
    ds: &[&WorldDet],
    obs: &[GroundObs],
    cfg: &RefineConfig,
    id: u32,
    static_drift: f64,
    depth_scale: Option<DepthScale>,
) -> Option<Vec<Target>> {
    let ground: Vec<Point2<f64>> = obs.iter().map(|o| o.p).collect();
    let ys: Vec<f64> = ds.iter().map(|d| d.p.y).collect();
    let yaws: Vec<f64> = ds.iter().map(|d| d.yaw).collect();
    match state {
        MotionState::Static => {
            let frames: Vec<u32> = ds.iter().map(|d| d.frame).collect();
            let mut covs: Vec<_> = ds
                .iter()
                .map(|d| super::track::ground_cov(d, &cfg.tracker))
                .collect();
            let Some(DepthScale { own: scale, common }) = depth_scale else {
                let anchor = static_target(&ground, &ys, &yaws, cfg);
                return Some(super::temporal::drifting_static_targets(
                    &ground,
                    &frames,
                    &covs,
                    anchor,
                    static_drift,
                ));
            };
            // The car's own depth scale undone about each camera; the slide all static
            // cars share (the ego poses' scale) taken out before the pose is fitted and
            // put back after, so that each frame's box stays where its camera sees it.
            let cams: Vec<Point2<f64>> = ds.iter().map(|d| d.cam).collect();
            let mean_cam = mean_point(&cams);
            for c in &mut covs {
                *c /= (1.0 + scale) * (1.0 + scale);
            }
            let held: Vec<Point2<f64>> =
                super::temporal::rescaled_about_cameras(&ground, &cams, scale)
                    .iter()
                    .zip(&cams)
                    .map(|(q, c)| q + (c - mean_cam) * common)
                    .collect();
            let anchor = static_target(&held, &ys, &yaws, cfg);
            let targets = super::temporal::drifting_static_targets(
                &held,
                &frames,
                &covs,
                anchor,
                static_drift,
            );
            Some(
                targets
                    .into_iter()
                    .zip(&cams)
                    .map(|(mut g, c)| {
                        g.p -= (c - mean_cam) * common;
                        g
                    })
                    .collect(),
            )
        }
        MotionState::Moving => {
            let frames: Vec<u32> = ds.iter().map(|d| d.frame).collect();
            let times: Vec<f64> = obs.iter().map(|o| o.t).collect();
            Some(moving_targets(
                &frames,
                &times,
                &ground,
                &ys,
                &yaws,
                cfg,
                u64::from(id),
            ))
        }
        MotionState::Undecided => None,
    }
}

/// The mean of points.
fn mean_point(p: &[Point2<f64>]) -> Point2<f64> {
    let n = p.len().max(1) as f64;
    Point2::from(p.iter().fold(Vector2::zeros(), |s, q| s + q.coords) / n)
}

/// A static track's own depth scale (its fit, with the prior N(common, own σ²), less the
/// sequence's common one) and the common one; `None` when off or for lidar-fitted
/// positions, whose depth is measured.
fn static_scale(
    ds: &[&WorldDet],
    ground: &[Point2<f64>],
    covs: &[nalgebra::Matrix2<f64>],
    scale: Option<SequenceScale>,
) -> Option<(f64, f64)> {
    let s = scale?;
    if ds.iter().any(|d| d.lidar_sigma.is_some()) {
        return None;
    }
    let cams: Vec<Point2<f64>> = ds.iter().map(|d| d.cam).collect();
    let (b, _) = super::temporal::static_depth_scale(ground, &cams, covs, s.common, s.own_sigma)?;
    Some((b - s.common, s.common))
}

/// The median box size of a track's detections (size smoothing).
fn median_dims(ds: &[&WorldDet]) -> Dimensions {
    Dimensions {
        h: median(&ds.iter().map(|d| d.lwh[2]).collect::<Vec<_>>()),
        w: median(&ds.iter().map(|d| d.lwh[1]).collect::<Vec<_>>()),
        l: median(&ds.iter().map(|d| d.lwh[0]).collect::<Vec<_>>()),
    }
}

/// What every observation of one track is refined with.
struct TrackFit<'a> {
    id: u32,
    input: &'a SequenceInput,
    cfg: &'a RefineConfig,
    /// Per observation, the temporal target (`None`: undecided, no temporal term).
    targets: Option<Vec<Target>>,
    med_dims: Dimensions,
    /// A static track's targets slide by −this × the camera's travel (the depth scale all
    /// static cars share, [`common_static_scale`]); 0 for others.
    slide: f64,
    /// The track's shape model (absent without a shape space or in `--mode none`).
    model: Option<super::chamfer::ShapeCloud>,
    mean_score: f64,
}

const NO_LOSS: Losses = Losses {
    temporal: 0.0,
    chamfer: None,
};

impl TrackFit<'_> {
    fn refines(&self) -> bool {
        self.cfg.mode == Mode::Temporal || self.cfg.mode == Mode::Chamfer
    }

    /// Observation `k` (world detection `d`, input detection `i`): the temporal step
    /// (Eq. temporal: the box moved onto its target), then the lidar term L = L_CD
    /// (+ L_temporal towards that target, Eq. total).
    fn refine_observation(
        &self,
        k: usize,
        d: &WorldDet,
        i: usize,
        initial: Box3d,
    ) -> (Label, ObservationReport) {
        let (input, cfg) = (self.input, self.cfg);
        let det = &input.detections[i];
        let (mut loss_before, mut loss_after, mut refined) = self.temporal_step(k, d, det);
        let lidar = input.lidar.get(i).and_then(|x| x.as_ref());
        let mut fallback = false;
        if let (true, Some((pts, _)), Some(calib), Some(model)) = (
            self.refines(),
            lidar,
            input.calib.as_ref(),
            self.model.as_ref(),
        ) {
            if pts.len() >= cfg.chamfer_min_points {
                let reference =
                    (cfg.mode == Mode::Temporal && self.targets.is_some()).then_some(refined);
                let (b, before_cd, after_cd) = chamfer_refine(
                    model,
                    pts,
                    calib,
                    input.image_size,
                    &det.box3d,
                    reference.as_ref(),
                    cfg,
                );
                loss_before.chamfer = Some(before_cd);
                loss_after.chamfer = Some(after_cd);
                if let Some(r) = reference {
                    loss_after.temporal = box_temporal(&b, &r, cfg);
                }
                refined = Box3d {
                    dims: refined.dims,
                    ..b
                };
            } else {
                fallback = true;
            }
        }
        let mut out = det.clone();
        out.track_id = Some(TrackId(self.id));
        out.box3d = refined;
        if refined != det.box3d {
            out.alpha =
                wrap_angle(refined.rotation_y - refined.location.x.atan2(refined.location.z));
            if cfg.track_score {
                out.score = Some(self.mean_score);
            }
        }
        (
            out,
            ObservationReport {
                frame: FrameIdx(d.frame),
                detection: Some(i),
                initial: Some(initial),
                refined,
                score: det.score.unwrap_or(0.0),
                propagated: false,
                loss_before,
                loss_after,
                points: lidar.map_or(0, |l| l.0.len()),
                point_path: lidar.map(|l| l.1),
                lidar_fallback: fallback,
            },
        )
    }

    /// The temporal step of observation `k`: its losses before and after and its box —
    /// in `--mode temporal` the target's pose in the frame's camera (Eq. temporal's
    /// minimum), otherwise the detection's box with its temporal loss reported.
    fn temporal_step(&self, k: usize, d: &WorldDet, det: &Label) -> (Losses, Losses, Box3d) {
        let cfg = self.cfg;
        let Some(g) = self.targets.as_ref().map(|tg| tg[k]) else {
            return (NO_LOSS, NO_LOSS, det.box3d);
        };
        let target_w = Point3::new(g.p.x, g.y, g.p.y);
        let before = temporal_loss(&d.p, d.yaw, &target_w, g.yaw, cfg);
        let losses = |temporal| Losses {
            temporal,
            chamfer: None,
        };
        if !(self.refines() && cfg.mode == Mode::Temporal) {
            return (losses(before), losses(before), det.box3d);
        }
        let pose = self.input.poses.cam0_from_cami[d.frame as usize];
        let dims = if cfg.smooth_size {
            self.med_dims
        } else {
            det.box3d.dims
        };
        let refined = Box3d {
            location: rigid_inverse(&pose).transform_point(&target_w),
            dims,
            rotation_y: wrap_angle(camera_yaw(&pose, g.yaw)),
        };
        (losses(before), losses(0.0), refined)
    }
}

/// The model point cloud of a track: the decoded median shape code when the detections
/// carry one of the space's length, else the mean shape scaled to the median box.
fn track_model(
    space: &crate::shape::ShapeSpace,
    dets: &[&Label],
    dims: &Dimensions,
    seed: u32,
    use_codes: bool,
) -> Option<super::chamfer::ShapeCloud> {
    use rand::SeedableRng;
    let k = space.k();
    let mesh = if use_codes && k > 0 && dets.iter().all(|d| d.extra.len() == k) {
        let code: Vec<f64> = (0..k)
            .map(|i| median(&dets.iter().map(|d| d.extra[i]).collect::<Vec<_>>()))
            .collect();
        space.decode(&code)
    } else {
        space.mean_scaled(dims.l, dims.w, dims.h)
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(u64::from(seed));
    let samples = mesh.sample_surface(800, &mut rng);
    super::chamfer::ShapeCloud::new(
        samples.iter().map(|(p, _)| [p.x, p.y, p.z]).collect(),
        samples.iter().map(|(_, n)| *n).collect(),
    )
}

/// The information matrices of a detector prior at `detected` (velodyne frame, the sensor
/// at the origin) for a scan of `points` points: `w · (u uᵀ/σ_ray² + v vᵀ/σ_lat² + z zᵀ/σ_h²)`
/// with `u` along the horizontal viewing ray and `v` across it, and `w/σ_yaw²`, `w` the
/// prior's weight (less for scans beyond `full_weight_points`).
fn prior_information(
    detected: &super::chamfer::Pose,
    p: &super::config::ChamferPrior,
    points: usize,
) -> (nalgebra::Matrix3<f64>, f64) {
    let n = points.max(1) as f64;
    let weight = if p.full_weight_points > 0.0 && n > p.full_weight_points {
        p.weight * p.full_weight_points / n
    } else {
        p.weight
    };
    let flat = Vector3::new(detected.t.x, detected.t.y, 0.0);
    let depth = flat.norm().max(0.5);
    let u = flat / depth;
    let v = Vector3::z().cross(&u);
    let z = Vector3::z();
    let s_ray = p.sigma_ray_min + p.sigma_ray_frac * depth;
    let w = u * u.transpose() / (s_ray * s_ray)
        + v * v.transpose() / (p.sigma_lateral * p.sigma_lateral)
        + z * z.transpose() / (p.sigma_height * p.sigma_height);
    (w * weight, weight / (p.sigma_yaw * p.sigma_yaw))
}

/// Camera box → velodyne pose (bottom centre, yaw about the velodyne z axis).
fn box_to_velo(b: &Box3d, calib: &crate::kitti::Calib) -> super::chamfer::Pose {
    let p = calib.cam_to_velo(&b.location);
    let h = calib.velo_from_cam.fixed_view::<3, 3>(0, 0) * heading(b.rotation_y);
    super::chamfer::Pose {
        t: p.coords,
        yaw: h.y.atan2(h.x),
    }
}

/// Velodyne pose → camera box of the given size.
fn velo_to_box(p: &super::chamfer::Pose, dims: Dimensions, calib: &crate::kitti::Calib) -> Box3d {
    let loc = calib.velo_to_cam(&Point3::from(p.t));
    let h =
        calib.cam_from_velo.fixed_view::<3, 3>(0, 0) * Vector3::new(p.yaw.cos(), p.yaw.sin(), 0.0);
    Box3d {
        location: loc,
        dims,
        rotation_y: wrap_angle((-h.z).atan2(h.x)),
    }
}

/// The temporal term between two camera boxes of one frame.
fn box_temporal(b: &Box3d, r: &Box3d, cfg: &RefineConfig) -> f64 {
    temporal_loss(&b.location, b.rotation_y, &r.location, r.rotation_y, cfg)
}

/// Minimises `L_CD` (mean convention) `+ L_temporal` towards `reference` when given, over
/// (t, yaw) in the velodyne frame, starting from the detection. Returns the box and the
/// Chamfer term before and after (the refinement's own last evaluation: a fresh one cost a
/// tenth of the fit and differs by some 1e-13 relative, the order of the sums).
fn chamfer_refine(
    model: &super::chamfer::ShapeCloud,
    pts: &[[f64; 3]],
    calib: &crate::kitti::Calib,
    image: ImageSize,
    init: &Box3d,
    reference: Option<&Box3d>,
    cfg: &RefineConfig,
) -> (Box3d, f64, f64) {
    use super::chamfer::{ChamferProblem, Reduction};
    let sensor = Point3::origin();
    let Some(mut prob) =
        ChamferProblem::new(model, pts, sensor, cfg.chamfer_variant, Reduction::Mean)
    else {
        return (*init, 0.0, 0.0);
    };
    // Lidar frame → pixels: P2 · T_cam_velo.
    let m = calib.p2() * calib.cam_from_velo;
    prob = prob.with_view(m, image.width, image.height);
    let start = box_to_velo(init, calib);
    if let Some(r) = reference {
        prob = prob.with_reference(box_to_velo(r, calib), cfg.lambda_t, cfg.lambda_r);
    } else if let Some(p) = &cfg.chamfer_prior {
        let (w_t, w_yaw) = prior_information(&start, p, pts.len());
        prob = prob.with_prior(start, w_t, w_yaw);
    }
    let before = prob.linearise(&start).chamfer;
    let run = prob.refine_gn_run(start, cfg.steps as usize);
    (
        velo_to_box(&run.pose, init.dims, calib),
        before,
        run.chamfer,
    )
}

/// The lidar pre-pass: each Car detection with enough points is first fitted alone by the
/// Chamfer term (its own shape code, or the mean shape scaled to its box), so that the
/// tracker, the motion rule and the temporal targets see lidar-accurate positions (the
/// paper's rule gets its chance again); the combined loss then starts from these poses.
/// Returns the input with the fitted boxes and, per detection, whether it was fitted.
fn lidar_prepass(input: &SequenceInput, cfg: &RefineConfig) -> (SequenceInput, Vec<bool>) {
    let mut out = input.clone();
    let (Some(calib), Some(space)) = (input.calib.as_ref(), input.shape_space.as_ref()) else {
        return (out, Vec::new());
    };
    let refined: Vec<Option<Box3d>> = input
        .detections
        .par_iter()
        .with_max_len(1)
        .enumerate()
        .map(|(i, d)| {
            let (pts, _) = input.lidar.get(i)?.as_ref()?;
            if d.class != ObjectClass::Car || pts.len() < cfg.chamfer_min_points {
                return None;
            }
            let model = track_model(space, &[d], &d.box3d.dims, i as u32, !cfg.ignore_codes)?;
            Some(chamfer_refine(&model, pts, calib, input.image_size, &d.box3d, None, cfg).0)
        })
        .collect();
    let fitted = refined.iter().map(Option::is_some).collect();
    for (d, r) in out.detections.iter_mut().zip(refined) {
        if let Some(b) = r {
            d.box3d = b;
            d.alpha = wrap_angle(b.rotation_y - b.location.x.atan2(b.location.z));
        }
    }
    (out, fitted)
}

/// The lidar-only refinement of a Car detection in no track (`None` for other classes, in
/// `--mode none`, or with fewer than `chamfer_min_points` points).
fn chamfer_untracked(
    input: &SequenceInput,
    det: &Label,
    i: usize,
    cfg: &RefineConfig,
) -> Option<Box3d> {
    if cfg.mode == Mode::None || det.class != ObjectClass::Car {
        return None;
    }
    let (pts, _) = input.lidar.get(i)?.as_ref()?;
    if pts.len() < cfg.chamfer_min_points {
        return None;
    }
    let space = input.shape_space.as_ref()?;
    let calib = input.calib.as_ref()?;
    chamfer_single(space, det, pts, calib, input.image_size, cfg, i as u32)
}

/// One detection fitted alone by the Chamfer term (its shape code, or the mean shape
/// scaled to its box): the box, or `None` when no model could be built.
pub fn chamfer_single(
    space: &crate::shape::ShapeSpace,
    det: &Label,
    pts: &[[f64; 3]],
    calib: &crate::kitti::Calib,
    image: ImageSize,
    cfg: &RefineConfig,
    seed: u32,
) -> Option<Box3d> {
    let model = track_model(space, &[det], &det.box3d.dims, seed, !cfg.ignore_codes)?;
    Some(chamfer_refine(&model, pts, calib, image, &det.box3d, None, cfg).0)
}

mod fill;

#[cfg(test)]
mod tests;
