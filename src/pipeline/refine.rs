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
use super::track::{TrackOut, WorldDet, track};
use crate::ego::EgoPoses;
use crate::error::{Error, Result};
use crate::geometry::{
    Box3d, Dimensions, ImageSize, project_box, project_box_unclipped, wrap_angle,
};
use crate::kitti::labels::{FrameIdx, Label, ObjectClass, TrackId};
use nalgebra::{Matrix3x4, Matrix4, Point2, Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The report schema name.
pub const REPORT_SCHEMA: &str = "time-to-label/refine-report";
/// The report schema version.
pub const REPORT_VERSION: u32 = 1;

/// What one sequence's refinement needs.
#[derive(Debug, Clone)]
pub struct SequenceInput {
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
    /// The image size.
    pub image_size: ImageSize,
}

/// The loss terms of one observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Losses {
    /// The temporal term (0 for undecided tracks, which have none).
    pub temporal: f64,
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
    /// Detections in no confirmed track (written through unchanged, track id −1).
    pub untracked_detections: usize,
    /// Tracks per state: static, moving, undecided.
    pub tracks_per_state: [usize; 3],
    /// The tracks.
    pub tracks: Vec<TrackReport>,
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

/// Refines one sequence.
pub fn refine_sequence(input: &SequenceInput, cfg: &RefineConfig) -> Result<RefinedSequence> {
    cfg.validate().map_err(Error::Usage)?;
    let poses = &input.poses.t_cam0_cami;
    let mut world = Vec::new();
    let mut world_idx = Vec::new();
    for (i, d) in input.detections.iter().enumerate() {
        let Some(f) = d.frame else { continue };
        if d.class != ObjectClass::Car || d.score.unwrap_or(0.0) < cfg.tracker.min_score {
            continue;
        }
        let t = poses.get(f.0 as usize).ok_or_else(|| {
            Error::Usage(format!(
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
        });
        world_idx.push(i);
    }
    let tracks = track(&world, &cfg.tracker, cfg.frame_dt);
    let mut in_track = vec![false; input.detections.len()];
    for t in &tracks {
        for &k in &t.dets {
            in_track[world_idx[k]] = true;
        }
    }
    let results: Vec<(TrackReport, Vec<Label>)> = tracks
        .par_iter()
        .map(|t| refine_track(t, &world, &world_idx, input, cfg))
        .collect();
    let mut labels: Vec<Label> = Vec::new();
    let mut reports = Vec::new();
    let mut per_state = [0usize; 3];
    for (r, l) in results {
        per_state[match r.state {
            MotionState::Static => 0,
            MotionState::Moving => 1,
            MotionState::Undecided => 2,
        }] += 1;
        reports.push(r);
        labels.extend(l);
    }
    let untracked: Vec<Label> = input
        .detections
        .iter()
        .enumerate()
        .filter(|(i, _)| !in_track[*i])
        .map(|(_, d)| {
            let mut d = d.clone();
            d.track_id = None;
            d
        })
        .collect();
    let n_untracked = untracked.len();
    labels.extend(untracked);
    labels.sort_by_key(|l| (l.frame, l.track_id.map_or(u32::MAX, |t| t.0)));
    Ok(RefinedSequence {
        report: RefineReport {
            schema: REPORT_SCHEMA.into(),
            version: REPORT_VERSION,
            sequence: input.name.clone(),
            config: cfg.clone(),
            poses: input.poses_source.clone(),
            detections: input.detections.len(),
            untracked_detections: n_untracked,
            tracks_per_state: per_state,
            tracks: reports,
        },
        labels,
    })
}

fn refine_track(
    t: &TrackOut,
    world: &[WorldDet],
    world_idx: &[usize],
    input: &SequenceInput,
    cfg: &RefineConfig,
) -> (TrackReport, Vec<Label>) {
    let poses = &input.poses.t_cam0_cami;
    let ds: Vec<&WorldDet> = t.dets.iter().map(|&k| &world[k]).collect();
    let obs: Vec<GroundObs> = ds
        .iter()
        .map(|d| GroundObs {
            t: f64::from(d.frame) * cfg.frame_dt,
            p: Point2::new(d.p.x, d.p.z),
            cam: d.cam,
        })
        .collect();
    let evidence = classify(&obs, cfg);
    let state = evidence.state;
    let ground: Vec<Point2<f64>> = obs.iter().map(|o| o.p).collect();
    let ys: Vec<f64> = ds.iter().map(|d| d.p.y).collect();
    let yaws: Vec<f64> = ds.iter().map(|d| d.yaw).collect();
    let frames: Vec<u32> = ds.iter().map(|d| d.frame).collect();
    let times: Vec<f64> = obs.iter().map(|o| o.t).collect();
    let targets: Option<Vec<Target>> = match state {
        MotionState::Static => Some(vec![static_target(&ground, &ys, &yaws, cfg); ds.len()]),
        MotionState::Moving => Some(moving_targets(
            &frames,
            &times,
            &ground,
            &ys,
            &yaws,
            cfg,
            u64::from(t.id),
        )),
        MotionState::Undecided => None,
    };
    let refine = cfg.mode == Mode::Temporal || cfg.mode == Mode::Chamfer;
    let med_dims = Dimensions {
        h: median(&ds.iter().map(|d| d.lwh[2]).collect::<Vec<_>>()),
        w: median(&ds.iter().map(|d| d.lwh[1]).collect::<Vec<_>>()),
        l: median(&ds.iter().map(|d| d.lwh[0]).collect::<Vec<_>>()),
    };
    let mean_score = t
        .dets
        .iter()
        .map(|&k| input.detections[world_idx[k]].score.unwrap_or(0.0))
        .sum::<f64>()
        / t.dets.len().max(1) as f64;
    let mut observations = Vec::new();
    let mut labels = Vec::new();
    for (k, d) in ds.iter().enumerate() {
        let det = &input.detections[world_idx[t.dets[k]]];
        let pose = poses[d.frame as usize];
        let (loss_before, loss_after, refined) = match &targets {
            Some(tg) => {
                let g = tg[k];
                let target_w = Point3::new(g.p.x, g.y, g.p.y);
                let before = temporal_loss(&d.p, d.yaw, &target_w, g.yaw, cfg);
                if refine && cfg.mode == Mode::Temporal {
                    let inv = rigid_inverse(&pose);
                    let loc = inv.transform_point(&target_w);
                    let ry = wrap_angle(camera_yaw(&pose, g.yaw));
                    let dims = if cfg.smooth_size {
                        med_dims
                    } else {
                        det.box3d.dims
                    };
                    (
                        before,
                        0.0,
                        Box3d {
                            location: loc,
                            dims,
                            rotation_y: ry,
                        },
                    )
                } else {
                    (before, before, det.box3d)
                }
            }
            None => (0.0, 0.0, det.box3d),
        };
        let mut out = det.clone();
        out.track_id = Some(TrackId(t.id));
        out.box3d = refined;
        if refined != det.box3d {
            out.alpha =
                wrap_angle(refined.rotation_y - refined.location.x.atan2(refined.location.z));
            if cfg.track_score {
                out.score = Some(mean_score);
            }
        }
        labels.push(out);
        observations.push(ObservationReport {
            frame: FrameIdx(d.frame),
            detection: Some(world_idx[t.dets[k]]),
            initial: Some(det.box3d),
            refined,
            score: det.score.unwrap_or(0.0),
            propagated: false,
            loss_before: Losses {
                temporal: loss_before,
            },
            loss_after: Losses {
                temporal: loss_after,
            },
        });
    }
    // Propagate a static pose into nearby frames where the car was missed.
    if let (MotionState::Static, Some(tg), Some(p2), true) = (
        state,
        &targets,
        input.p2.as_ref(),
        cfg.propagate && cfg.mode == Mode::Temporal,
    ) {
        let g = tg[0];
        let target_w = Point3::new(g.p.x, g.y, g.p.y);
        let dims = med_dims;
        // A propagated box scores 0.8 × the track's mean score.
        let score = 0.8 * mean_score;
        let first = frames[0].saturating_sub(cfg.propagate_frames);
        let last = (frames[frames.len() - 1] + cfg.propagate_frames)
            .min(poses.len().saturating_sub(1) as u32);
        let template = &input.detections[world_idx[t.dets[0]]];
        for f in first..=last {
            if frames.contains(&f) {
                continue;
            }
            let pose = poses[f as usize];
            let loc = rigid_inverse(&pose).transform_point(&target_w);
            let dist = (loc.x * loc.x + loc.z * loc.z).sqrt();
            if loc.z < 1.0 || dist > cfg.propagate_max_distance {
                continue;
            }
            let ry = wrap_angle(camera_yaw(&pose, g.yaw));
            let b = Box3d {
                location: loc,
                dims,
                rotation_y: ry,
            };
            let Some(bbox) = project_box(p2, &b, input.image_size) else {
                continue;
            };
            let full = project_box_unclipped(p2, &b).map_or(f64::INFINITY, |r| r.area());
            if bbox.area() < 0.5 * full || bbox.height() < 10.0 {
                continue;
            }
            let alpha = wrap_angle(ry - loc.x.atan2(loc.z));
            let mut l = Label::new(
                Some(FrameIdx(f)),
                Some(TrackId(t.id)),
                ObjectClass::Car,
                -1.0,
                -1,
                alpha,
                bbox,
                b,
                Some(score),
            );
            l.extra = template.extra.clone();
            labels.push(l);
            observations.push(ObservationReport {
                frame: FrameIdx(f),
                detection: None,
                initial: None,
                refined: b,
                score,
                propagated: true,
                loss_before: Losses { temporal: 0.0 },
                loss_after: Losses { temporal: 0.0 },
            });
        }
        observations.sort_by_key(|o| o.frame);
    }
    (
        TrackReport {
            id: t.id,
            state,
            evidence,
            observations,
        },
        labels,
    )
}
