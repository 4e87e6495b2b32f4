//! What the views draw of a track: its velocity profile (the classifier's evidence, over
//! time) and its world trajectory, observed and smoothed.

use super::session::SessionTrack;
use crate::ego::EgoPoses;
use crate::pipeline::config::RefineConfig;
use crate::pipeline::motion::{GroundObs, MotionState, dominant_direction, velocity_profile};
use crate::pipeline::refine::world_yaw;
use crate::pipeline::temporal::{moving_targets, static_target};
use nalgebra::{Point2, Point3};
use serde::Serialize;

/// A track's profile.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrackProfile {
    /// Per velocity sample: (mid time s, vx m/s, vz m/s), from the detector's boxes.
    pub velocity: Vec<(f64, f64, f64)>,
    /// Per observation: (time s, distance traversed so far m), ‖Σ v·Δt‖ per axis as the rule
    /// counts it.
    pub traversed: Vec<(f64, f64)>,
    /// The track's dominant direction of motion (unit, world x–z): the zero crossings are
    /// of the velocity along it.
    pub direction: [f64; 2],
    /// Mid times of the velocity samples where the velocity along `direction` changes sign.
    pub zero_crossings: Vec<f64>,
    /// World ground-plane (x, z) of the detector's boxes, per observation.
    pub observed: Vec<[f64; 2]>,
    /// World ground-plane (x, z) of the refined boxes, per observation.
    pub smoothed: Vec<[f64; 2]>,
    /// World ground-plane (x, z) of the temporal targets the motion model fitted (the
    /// piecewise-linear segments of a moving track, the one position of a static one), per
    /// observation; empty for undecided tracks.
    pub fitted: Vec<[f64; 2]>,
}

/// Builds a track's profile from its report, the ego poses and the configuration the
/// refinement used (for the fitted targets, recomputed as the refinement computes them).
pub fn track_profile(track: &SessionTrack, poses: &EgoPoses, cfg: &RefineConfig) -> TrackProfile {
    let frame_dt = cfg.frame_dt;
    let mut obs = Vec::new();
    let mut observed = Vec::new();
    let mut smoothed = Vec::new();
    let (mut frames, mut heights, mut yaws) = (Vec::new(), Vec::new(), Vec::new());
    for o in &track.report.observations {
        let f = o.frame.0 as usize;
        let Some(t) = poses.cam0_from_cami.get(f) else {
            continue;
        };
        let cam = t.transform_point(&Point3::origin());
        let r = t.transform_point(&o.refined.location);
        smoothed.push([r.x, r.z]);
        if let Some(i) = o.initial.filter(|_| !o.propagated) {
            let p = t.transform_point(&i.location);
            observed.push([p.x, p.z]);
            frames.push(o.frame.0);
            heights.push(p.y);
            yaws.push(world_yaw(t, i.rotation_y));
            obs.push(GroundObs {
                t: f as f64 * frame_dt,
                p: Point2::new(p.x, p.z),
                cam: Point2::new(cam.x, cam.z),
                lidar_sigma: None,
            });
        }
    }
    let velocity = velocity_profile(&obs);
    let mut traversed = Vec::new();
    let (mut sx, mut sz) = (0.0, 0.0);
    if let Some(first) = obs.first() {
        traversed.push((first.t, 0.0));
    }
    for (w, v) in obs.windows(2).filter(|w| w[1].t > w[0].t).zip(&velocity) {
        let dt = w[1].t - w[0].t;
        sx += v.1 * dt;
        sz += v.2 * dt;
        traversed.push((w[1].t, (sx * sx + sz * sz).sqrt()));
    }
    let dir = dominant_direction(&obs);
    let zero_crossings = crate::pipeline::motion::zero_crossings(&velocity, dir);
    let ground: Vec<Point2<f64>> = obs.iter().map(|o| o.p).collect();
    let times: Vec<f64> = obs.iter().map(|o| o.t).collect();
    let fitted = match track.report.state {
        MotionState::Moving => moving_targets(
            &frames,
            &times,
            &ground,
            &heights,
            &yaws,
            cfg,
            u64::from(track.report.id),
        ),
        MotionState::Static if !ground.is_empty() => {
            vec![static_target(&ground, &heights, &yaws, cfg)]
        }
        _ => Vec::new(),
    }
    .iter()
    .map(|g| [g.p.x, g.p.y])
    .collect();
    TrackProfile {
        fitted,
        velocity,
        traversed,
        direction: [dir.x, dir.y],
        zero_crossings,
        observed,
        smoothed,
    }
}
