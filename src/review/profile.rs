//! What the views draw of a track: its velocity profile (the classifier's evidence, over
//! time) and its world trajectory, observed and smoothed.

use super::session::SessionTrack;
use crate::ego::EgoPoses;
use crate::pipeline::motion::{GroundObs, velocity_profile};
use nalgebra::Point3;
use serde::Serialize;

/// A track's profile.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrackProfile {
    /// Per velocity sample: (mid time s, vx m/s, vz m/s), from the detector's boxes.
    pub velocity: Vec<(f64, f64, f64)>,
    /// Per observation: (time s, distance traversed so far m), ‖Σ v·Δt‖ per axis as the rule
    /// counts it.
    pub traversed: Vec<(f64, f64)>,
    /// Mid times of the velocity samples where vx or vz changes sign.
    pub zero_crossings: Vec<f64>,
    /// World ground-plane (x, z) of the detector's boxes, per observation.
    pub observed: Vec<[f64; 2]>,
    /// World ground-plane (x, z) of the refined boxes, per observation.
    pub smoothed: Vec<[f64; 2]>,
}

/// Builds a track's profile from its report and the ego poses.
pub fn track_profile(track: &SessionTrack, poses: &EgoPoses, frame_dt: f64) -> TrackProfile {
    let mut obs = Vec::new();
    let mut observed = Vec::new();
    let mut smoothed = Vec::new();
    for o in &track.report.observations {
        let f = o.frame.0 as usize;
        let Some(t) = poses.t_cam0_cami.get(f) else {
            continue;
        };
        let cam = t.transform_point(&Point3::origin());
        let r = t.transform_point(&o.refined.location);
        smoothed.push([r.x, r.z]);
        if let Some(i) = o.initial.filter(|_| !o.propagated) {
            let p = t.transform_point(&i.location);
            observed.push([p.x, p.z]);
            obs.push(GroundObs {
                t: f as f64 * frame_dt,
                p: nalgebra::Point2::new(p.x, p.z),
                cam: nalgebra::Point2::new(cam.x, cam.z),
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
    let zero_crossings = velocity
        .windows(2)
        .filter(|w| w[0].1 * w[1].1 < 0.0 || w[0].2 * w[1].2 < 0.0)
        .map(|w| 0.5 * (w[0].0 + w[1].0))
        .collect();
    TrackProfile {
        velocity,
        traversed,
        zero_crossings,
        observed,
        smoothed,
    }
}
