//! Boxes where a tracked car was not detected: a static track's pose propagated past its
//! ends, a moving track's gaps filled on its path.

use super::{NO_LOSS, ObservationReport, TrackFit, camera_yaw, rigid_inverse};
use crate::geometry::{Box3d, project_box, project_box_unclipped, wrap_angle};
use crate::kitti::labels::{FrameIdx, Label, ObjectClass, TrackId};
use nalgebra::Point3;

impl TrackFit<'_> {
    /// A static track's pose propagated into the nearby frames where the car was missed
    /// (within `propagate_frames` of its ends), scored `filled_score_factor` × the track's
    /// mean score. `None` without targets or a camera projection.
    pub(super) fn propagate_static(
        &self,
        frames: &[u32],
        template: &Label,
    ) -> Option<Vec<(Label, ObservationReport)>> {
        let tg = self.targets.as_ref()?;
        let (cfg, poses) = (self.cfg, &self.input.poses.cam0_from_cami);
        let first = frames[0].saturating_sub(cfg.propagate_frames);
        let last = (frames[frames.len() - 1] + cfg.propagate_frames)
            .min(poses.len().saturating_sub(1) as u32);
        Some(
            (first..=last)
                .filter(|f| !frames.contains(f))
                .filter_map(|f| {
                    // The target of the nearest observation (one pose for all unless the
                    // static pose drifts with the ego poses, `static_drift`).
                    let k = (0..frames.len()).min_by_key(|&k| frames[k].abs_diff(f))?;
                    let g = tg[k];
                    // On along the slide all static cars share (`slide`).
                    let cam = |i: u32| {
                        poses
                            .get(i as usize)
                            .map(|t| t.transform_point(&Point3::origin()))
                    };
                    let (cf, ck) = (cam(f)?, cam(frames[k])?);
                    let target_w = Point3::new(
                        g.p.x - self.slide * (cf.x - ck.x),
                        g.y,
                        g.p.y - self.slide * (cf.z - ck.z),
                    );
                    self.filled_box(f, target_w, g.yaw, template)
                })
                .collect(),
        )
    }

    /// A moving track's boxes in the frames it was missed between two observations (gaps
    /// of up to `propagate_frames`): on the path between the two targets, the yaw turned
    /// the shorter way, scored `filled_score_factor` × the track's
    /// mean score. `None` without targets.
    pub(super) fn interpolate_moving(
        &self,
        frames: &[u32],
        template: &Label,
    ) -> Option<Vec<(Label, ObservationReport)>> {
        let tg = self.targets.as_ref()?;
        let mut out = Vec::new();
        for k in 1..frames.len() {
            let (fa, fb) = (frames[k - 1], frames[k]);
            if fb - fa < 2 || fb - fa > self.cfg.propagate_frames {
                continue;
            }
            let (a, b) = (tg[k - 1], tg[k]);
            for f in fa + 1..fb {
                // Linear between the two targets (t_glob at frame f, Eq. temporal's path).
                let u = f64::from(f - fa) / f64::from(fb - fa);
                let p = a.p + (b.p - a.p) * u;
                let target_w = Point3::new(p.x, a.y + (b.y - a.y) * u, p.y);
                let yaw = a.yaw + crate::geometry::angle_diff(b.yaw, a.yaw) * u;
                out.extend(self.filled_box(f, target_w, yaw, template));
            }
        }
        Some(out)
    }

    /// A moving track's boxes in the `extrapolate_moving` frames before its first and after
    /// its last observation: its end target moved on at the velocity between the end target
    /// and the one up to 5 observations in (the last stretch's direction), its height and
    /// yaw the end target's, scored `filled_score_factor` × the track's
    /// mean score. `None` without targets.
    pub(super) fn extrapolate_moving(
        &self,
        frames: &[u32],
        template: &Label,
    ) -> Option<Vec<(Label, ObservationReport)>> {
        let tg = self.targets.as_ref()?;
        let (n, k) = (self.cfg.extrapolate_moving, frames.len());
        if n == 0 || k < 2 {
            return Some(Vec::new());
        }
        let last_frame = self.input.poses.cam0_from_cami.len().saturating_sub(1) as u32;
        let inner = 5.min(k - 1);
        let mut out = Vec::new();
        // (end index, the index it is extrapolated from, the direction in frames).
        for (end, from, dir) in [(0, inner, -1i64), (k - 1, k - 1 - inner, 1)] {
            let (a, b) = (tg[end], tg[from]);
            let df = f64::from(frames[end]) - f64::from(frames[from]);
            let v = (a.p - b.p) / df;
            for step in 1..=i64::from(n) {
                let f = i64::from(frames[end]) + dir * step;
                if f < 0 || f > i64::from(last_frame) {
                    break;
                }
                let dt = (f - i64::from(frames[end])) as f64;
                let p = a.p + v * dt;
                let target_w = Point3::new(p.x, a.y, p.y);
                out.extend(self.filled_box(f as u32, target_w, a.yaw, template));
            }
        }
        Some(out)
    }

    /// The box of frame `f` for a world target (position, yaw) where the car was not
    /// detected: in front of the camera, within range, at least half inside the image and
    /// 10 px tall, else `None`.
    fn filled_box(
        &self,
        f: u32,
        target_w: Point3<f64>,
        yaw_w: f64,
        template: &Label,
    ) -> Option<(Label, ObservationReport)> {
        let (input, cfg) = (self.input, self.cfg);
        let p2 = input.p2.as_ref()?;
        let pose = *input.poses.cam0_from_cami.get(f as usize)?;
        let score = cfg.filled_score_factor * self.mean_score;
        let loc = rigid_inverse(&pose).transform_point(&target_w);
        let dist = (loc.x * loc.x + loc.z * loc.z).sqrt();
        if loc.z < 1.0 || dist > cfg.propagate_max_distance {
            return None;
        }
        let ry = wrap_angle(camera_yaw(&pose, yaw_w));
        let b = Box3d {
            location: loc,
            dims: self.med_dims,
            rotation_y: ry,
        };
        let bbox = project_box(p2, &b, input.image_size)?;
        let full = project_box_unclipped(p2, &b).map_or(f64::INFINITY, |r| r.area());
        if bbox.area() < 0.5 * full || bbox.height() < 10.0 {
            return None;
        }
        let alpha = wrap_angle(ry - loc.x.atan2(loc.z));
        let mut l = Label::new(
            Some(FrameIdx(f)),
            Some(TrackId(self.id)),
            ObjectClass::Car,
            -1.0,
            -1,
            alpha,
            bbox,
            b,
            Some(score),
        );
        l.extra = template.extra.clone();
        Some((
            l,
            ObservationReport {
                frame: FrameIdx(f),
                detection: None,
                initial: None,
                refined: b,
                score,
                propagated: true,
                loss_before: NO_LOSS,
                loss_after: NO_LOSS,
                points: 0,
                point_path: None,
                lidar_fallback: false,
            },
        ))
    }
}
