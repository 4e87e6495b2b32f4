//! The temporal terms: the static target (median position, yaw histogram mode) and the
//! moving targets (piecewise-linear RANSAC lines, one global line, or an adaptive
//! polynomial), and the losses that pull each observation towards them.

use super::config::{MotionModel, RefineConfig};
use crate::geometry::{angle_diff, wrap_angle};
use nalgebra::{DMatrix, DVector, Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Where the temporal term wants an observation: ground position (x, z), height (camera y
/// of the bottom), world yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Ground-plane position (world x, z).
    pub p: Point2<f64>,
    /// World y of the box bottom.
    pub y: f64,
    /// World yaw.
    pub yaw: f64,
}

/// `L_temporal = λ_t ‖t − t*‖² + λ_r (yaw − yaw*)²` — Eq. (loss_static) and Eq.
/// (loss_moving) of the paper (the same form, different targets); angle wrapped.
pub fn temporal_loss(
    t: &nalgebra::Point3<f64>,
    yaw: f64,
    target: &nalgebra::Point3<f64>,
    target_yaw: f64,
    cfg: &RefineConfig,
) -> f64 {
    cfg.lambda_t * (t - target).norm_squared() + cfg.lambda_r * angle_diff(yaw, target_yaw).powi(2)
}

/// The median of a slice (mean of the middle two for even lengths).
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        return 0.0;
    }
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// The static yaw: a `bins`-bin histogram over [−π, π), the most frequent bin (the first on
/// ties), and the circular mean of the angles in it.
pub fn yaw_mode(yaws: &[f64], bins: usize) -> f64 {
    let w = 2.0 * PI / bins as f64;
    let bin = |a: f64| (((wrap_angle(a) + PI) / w).floor() as usize).min(bins - 1);
    let mut counts = vec![0usize; bins];
    for &a in yaws {
        counts[bin(a)] += 1;
    }
    let best = counts
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
        .map_or(0, |x| x.0);
    let (s, c) = yaws
        .iter()
        .filter(|&&a| bin(a) == best)
        .fold((0.0, 0.0), |acc, a| (acc.0 + a.sin(), acc.1 + a.cos()));
    s.atan2(c)
}

/// The static target: the component-wise median position and the yaw histogram mode.
pub fn static_target(p: &[Point2<f64>], y: &[f64], yaws: &[f64], cfg: &RefineConfig) -> Target {
    let xs: Vec<f64> = p.iter().map(|q| q.x).collect();
    let zs: Vec<f64> = p.iter().map(|q| q.y).collect();
    Target {
        p: Point2::new(median(&xs), median(&zs)),
        y: median(y),
        yaw: yaw_mode(yaws, cfg.yaw_bins),
    }
}

/// A static car's per-car depth scale as a monocular detector misjudges it: every
/// detection is the true position seen from its camera with the distance scaled,
/// `p_t = c_t + (1 + b)(p − c_t) = a − b c_t` with `a = (1 + b) p` (linear in a and b).
/// Weighted least squares over the detections' ground covariances, with a prior
/// `b ~ N(prior_mean, prior_sigma²)` (a camera that does not move leaves b unobserved: the
/// prior's mean), a detection beyond χ²₂ 13.8 of the fit weighed down by how far beyond
/// (re-fitted five times). Returns b and its σ; `None` without detections or a prior.
pub fn static_depth_scale(
    p: &[Point2<f64>],
    cams: &[Point2<f64>],
    covs: &[nalgebra::Matrix2<f64>],
    prior_mean: f64,
    prior_sigma: f64,
) -> Option<(f64, f64)> {
    use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector3};
    /// χ²₂ at 0.999.
    const GATE: f64 = 13.8;
    if p.is_empty() || prior_sigma <= 0.0 || p.len() != cams.len() || p.len() != covs.len() {
        return None;
    }
    // Centred on the mean camera, for conditioning.
    let n = p.len() as f64;
    let o = cams.iter().fold(Vector2::zeros(), |s, c| s + c.coords) / n;
    let inv: Vec<Matrix2<f64>> = covs.iter().filter_map(|c| c.try_inverse()).collect();
    if inv.len() != p.len() {
        return None;
    }
    let mut weight = vec![1.0; p.len()];
    let mut fit = (Vector3::zeros(), Matrix3::zeros());
    for _ in 0..5 {
        let mut a = Matrix3::zeros();
        a[(2, 2)] = 1.0 / (prior_sigma * prior_sigma);
        let mut rhs = Vector3::new(0.0, 0.0, prior_mean / (prior_sigma * prior_sigma));
        for k in 0..p.len() {
            let c = cams[k].coords - o;
            // H = [I | −c]: p_t − o = a' − b (c_t − o).
            let h = Matrix2x3::new(1.0, 0.0, -c.x, 0.0, 1.0, -c.y);
            let w = inv[k] * weight[k];
            a += h.transpose() * w * h;
            rhs += h.transpose() * w * (p[k].coords - o);
        }
        let cov = a.try_inverse()?;
        let theta = cov * rhs;
        fit = (theta, cov);
        for k in 0..p.len() {
            let c = cams[k].coords - o;
            let r = p[k].coords - o - Vector2::new(theta.x, theta.y) + c * theta.z;
            let m = (r.transpose() * inv[k] * r)[(0, 0)];
            weight[k] = (GATE / m.max(1e-12)).min(1.0);
        }
    }
    let b = fit.0.z;
    (b.is_finite() && b > -0.9).then(|| (b, fit.1[(2, 2)].max(0.0).sqrt()))
}

/// The depth scale the static cars of a sequence share: the weighted Huber location
/// ([`weighted_huber_location`]) of the cars' [`static_depth_scale`]s `(b, σ)` (each
/// fitted without a prior to speak of), a car
/// weighed by 1 / (σ² + `spread`²), `spread` the σ by which cars' own scales differ; cars
/// whose scale is not measured to [`COMMON_SCALE_MAX_SIGMA`] are left out; 0 without one.
/// A detector misjudges each car differently, while ego poses whose travel is off by a
/// factor (1 + s) (a visual odometry's scale) make every static car slide by the same −s,
/// which no car's box should be moved for.
pub fn common_depth_scale(fits: &[(f64, f64)], spread: f64) -> f64 {
    let weighed: Vec<(f64, f64)> = fits
        .iter()
        .filter(|f| is_measured(f))
        .map(|&(b, s)| (b, 1.0 / (s * s + spread * spread)))
        .collect();
    if weighed.len() < MIN_SCALE_FITS {
        return 0.0;
    }
    weighted_huber_location(weighed).unwrap_or(0.0)
}

/// Huber's k of [`weighted_huber_location`], in robust σ of the values about it.
const LOCATION_HUBER_K: f64 = 1.5;
/// Values further than this many robust σ from the weighted median take no part in
/// [`weighted_huber_location`].
const LOCATION_TRIM: f64 = 3.0;

/// The weighted Huber M-estimate of location of (value, weight) pairs: from the weighted
/// median `m`, with `s` 1.4826 × the weighted median absolute deviation, the values within
/// [`LOCATION_TRIM`] `s` of `m` reweighted (each weight times min(1, k·s / |v − m|)) to
/// convergence. Within k·s of the centre it is the weighted mean — of a detector whose
/// cars are misjudged by ±5 … 10 % either way the median lands on one side or the other,
/// the mean between — and a value far out (a queue of slow traffic among parked cars)
/// takes no part. `None` when empty.
fn weighted_huber_location(v: Vec<(f64, f64)>) -> Option<f64> {
    let median = weighted_median(v.clone())?;
    let dev: Vec<(f64, f64)> = v.iter().map(|&(b, w)| ((b - median).abs(), w)).collect();
    let s = (1.4826 * weighted_median(dev)?).max(1e-4);
    let near: Vec<(f64, f64)> = v
        .into_iter()
        .filter(|(b, _)| (b - median).abs() <= LOCATION_TRIM * s)
        .collect();
    let k = LOCATION_HUBER_K * s;
    let mut m = median;
    for _ in 0..50 {
        let (mut num, mut den) = (0.0, 0.0);
        for &(b, w) in &near {
            let r = (b - m).abs();
            let w = if r > k { w * k / r } else { w };
            num += w * b;
            den += w;
        }
        if den <= 0.0 {
            break;
        }
        let next = num / den;
        let done = (next - m).abs() < 1e-7;
        m = next;
        if done {
            break;
        }
    }
    Some(m)
}

/// The σ by which static cars' own depth scales spread about the `common` one (each
/// fit's own): the robust σ of the fits' `(b, σ)` deviations (1.4826 × their median absolute deviation)
/// with their typical measurement error (the median σ) taken out in quadrature; 0 with
/// fewer than 3 fits measured to [`COMMON_SCALE_MAX_SIGMA`]. A detector without per-car
/// depth bias gives about 0 here, and its cars' boxes are then not rescaled.
pub fn own_scale_spread(fits: &[(f64, f64)], common: &[f64]) -> f64 {
    let usable: Vec<(&(f64, f64), f64)> = fits
        .iter()
        .zip(common.iter().copied())
        .filter(|(f, _)| is_measured(f))
        .collect();
    if usable.len() < MIN_SCALE_FITS {
        return 0.0;
    }
    let dev: Vec<f64> = usable.iter().map(|((b, _), c)| (b - c).abs()).collect();
    let sig: Vec<f64> = usable.iter().map(|((_, s), _)| *s).collect();
    let robust = 1.4826 * median(&dev);
    let noise = median(&sig);
    (robust * robust - noise * noise).max(0.0).sqrt()
}

/// Fewest 2D boxes of a track for its 2D-box depth scale ([`box2d_log_scale`]).
pub const MIN_BOX2D_BOXES: usize = 5;
/// Fewest tracks with a 2D-box depth scale before any is used ([`box2d_shrinkage`]).
pub const MIN_BOX2D_TRACKS: usize = 8;

/// A track's depth scale as its 2D boxes tell it: the median of ln sᵢ over its
/// detections' 2D-box range factors (sᵢ moves the 3D box along its ray until it projects
/// to the 2D box's height, [`super::track::WorldDet::range_2d`]); `None` with fewer than
/// [`MIN_BOX2D_BOXES`]. The 3D box's own height enters sᵢ, so each car's ln s carries its
/// size bias beside its depth bias: ln s ≈ −b + e.
pub fn box2d_log_scale(factors: &[f64]) -> Option<f64> {
    let logs: Vec<f64> = factors
        .iter()
        .filter(|s| s.is_finite() && **s > 0.0)
        .map(|s| s.ln())
        .collect();
    (logs.len() >= MIN_BOX2D_BOXES).then(|| median(&logs))
}

/// How far to trust the tracks' 2D-box log scales `logs` ([`box2d_log_scale`]) as a
/// measure of each car's depth bias: (m̄, k), m̄ their median (what the detector's 2D and
/// 3D boxes disagree on for every car) and k = spread² / σₘ² in [0, 1], σₘ their robust σ
/// (1.4826 × the median absolute deviation about m̄) and `spread` the σ of the cars' own
/// depth biases ([`own_scale_spread`]). With ln s = −b + e, b and e independent, the
/// posterior mean of −b is k (ln s − m̄) (σₘ² = spread² + σₑ²: a car's 2D boxes count as
/// much as the noise they carry beside its bias). `None` with fewer than
/// [`MIN_BOX2D_TRACKS`] tracks or no spread.
pub fn box2d_shrinkage(logs: &[f64], spread: f64) -> Option<(f64, f64)> {
    if logs.len() < MIN_BOX2D_TRACKS || spread <= 0.0 {
        return None;
    }
    let m = median(logs);
    let dev: Vec<f64> = logs.iter().map(|l| (l - m).abs()).collect();
    let sigma = 1.4826 * median(&dev);
    (sigma > 0.0).then(|| (m, (spread * spread / (sigma * sigma)).min(1.0)))
}

/// The weighted median of (value, weight) pairs; `None` when empty.
fn weighted_median(mut v: Vec<(f64, f64)>) -> Option<f64> {
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = v.iter().map(|x| x.1).sum();
    let mut acc = 0.0;
    for (b, w) in v {
        acc += w;
        if acc >= total / 2.0 {
            return Some(b);
        }
    }
    None
}

/// The σ to which a static car's depth scale must be measured to count towards the
/// sequence's common one.
pub const COMMON_SCALE_MAX_SIGMA: f64 = 0.03;

/// Whether a depth-scale fit `(b, σ)` is measured well enough to count: finite, to
/// [`COMMON_SCALE_MAX_SIGMA`].
pub fn is_measured(&(b, s): &(f64, f64)) -> bool {
    b.is_finite() && s > 0.0 && s < COMMON_SCALE_MAX_SIGMA
}

/// Fewer static cars measured to [`COMMON_SCALE_MAX_SIGMA`] than this say nothing of the
/// common scale or the spread (0 for both: no box is rescaled).
pub const MIN_SCALE_FITS: usize = 5;

/// The prior σ of a car's depth scale when the common one is measured: wide enough to say
/// nothing where the camera moved, narrow enough to keep a still camera's fit finite.
pub const COMMON_SCALE_PRIOR_SIGMA: f64 = 1.0;

/// Detections rescaled about their cameras by `1 / (1 + b)` ([`static_depth_scale`]): where
/// a static car with the depth scale b stands in each frame.
pub fn rescaled_about_cameras(p: &[Point2<f64>], cams: &[Point2<f64>], b: f64) -> Vec<Point2<f64>> {
    p.iter()
        .zip(cams)
        .map(|(q, c)| c + (q - c) / (1.0 + b))
        .collect()
}

/// A static car's apparent position as it drifts with the ego poses' error: a random walk
/// of σ `drift` m per √frame, observed through each detection's ground covariance,
/// smoothed both ways (Rauch–Tung–Striebel). Starts at `anchor` (the median) with a σ of
/// 10 m; a detection beyond χ²₂ 13.8 of the prediction weighs less, by how far beyond. The
/// targets keep the anchor's height and yaw. `drift` 0 gives the anchor for all (the
/// paper's one pose).
pub fn drifting_static_targets(
    p: &[Point2<f64>],
    frames: &[u32],
    covs: &[nalgebra::Matrix2<f64>],
    anchor: Target,
    drift: f64,
) -> Vec<Target> {
    use nalgebra::Matrix2;
    /// χ²₂ at 0.999.
    const GATE: f64 = 13.8;
    let n = p.len();
    if drift <= 0.0 || n == 0 {
        return vec![anchor; n];
    }
    // Forward: filtered (x, P) and predicted (x⁻, P⁻) per observation.
    let mut filt: Vec<(Vector2<f64>, Matrix2<f64>)> = Vec::with_capacity(n);
    let mut pred: Vec<(Vector2<f64>, Matrix2<f64>)> = Vec::with_capacity(n);
    let (mut x, mut cov) = (anchor.p.coords, Matrix2::identity() * 100.0);
    for k in 0..n {
        if k > 0 {
            let gap = f64::from(frames[k].saturating_sub(frames[k - 1]).max(1));
            cov += Matrix2::identity() * drift * drift * gap;
        }
        pred.push((x, cov));
        let r = p[k].coords - x;
        if let Some(si) = (cov + covs[k]).try_inverse() {
            // Beyond the gate, the detection's covariance is scaled up by how far beyond
            // (Huber's weight): an outlier moves the estimate little, and a real change of
            // place is followed instead of locked out.
            let m = (r.transpose() * si * r)[(0, 0)];
            let rk = covs[k] * (m / GATE).max(1.0);
            if let Some(si) = (cov + rk).try_inverse() {
                let gain = cov * si;
                x += gain * r;
                cov = (Matrix2::identity() - gain) * cov;
            }
        }
        filt.push((x, cov));
    }
    // Backward: x_k = x_k|k + C (x_{k+1} − x⁻_{k+1}), C = P_k|k (P⁻_{k+1})⁻¹.
    let mut smooth = vec![filt[n - 1].0; n];
    for k in (0..n - 1).rev() {
        let c = pred[k + 1]
            .1
            .try_inverse()
            .map_or(Matrix2::zeros(), |pi| filt[k].1 * pi);
        smooth[k] = filt[k].0 + c * (smooth[k + 1] - pred[k + 1].0);
    }
    smooth
        .into_iter()
        .map(|q| Target {
            p: Point2::from(q),
            ..anchor
        })
        .collect()
}

/// A line `a + s·u` (unit `u`) fitted to points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// A point on the line.
    pub a: Point2<f64>,
    /// Unit direction.
    pub u: Vector2<f64>,
}

impl Line {
    /// The orthogonal projection of `p` on the line.
    pub fn project(&self, p: &Point2<f64>) -> Point2<f64> {
        self.a + self.u * (p - self.a).dot(&self.u)
    }
    /// Distance of `p` from the line.
    pub fn distance(&self, p: &Point2<f64>) -> f64 {
        (p - self.project(p)).norm()
    }
}

/// Total-least-squares line through points (principal direction).
pub fn fit_line(pts: &[Point2<f64>]) -> Option<Line> {
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / n;
    let (mut sxx, mut sxz, mut szz) = (0.0, 0.0, 0.0);
    for p in pts {
        let d = p.coords - c;
        sxx += d.x * d.x;
        sxz += d.x * d.y;
        szz += d.y * d.y;
    }
    let angle = 0.5 * (2.0 * sxz).atan2(sxx - szz);
    let u = Vector2::new(angle.cos(), angle.sin());
    if !(u.x.is_finite() && u.y.is_finite()) {
        return None;
    }
    Some(Line {
        a: Point2::from(c),
        u,
    })
}

/// RANSAC line: two-point hypotheses, the largest inlier set within `threshold`, refit on
/// the inliers by total least squares. Deterministic for a seed.
pub fn ransac_line(
    pts: &[Point2<f64>],
    iterations: usize,
    threshold: f64,
    seed: u64,
) -> Option<Line> {
    if pts.len() < 3 {
        return fit_line(pts);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut best: Vec<usize> = Vec::new();
    for _ in 0..iterations {
        let i = rng.random_range(0..pts.len());
        let j = rng.random_range(0..pts.len());
        if i == j || (pts[j] - pts[i]).norm() < 1e-6 {
            continue;
        }
        let u = (pts[j] - pts[i]).normalize();
        let l = Line { a: pts[i], u };
        let inliers: Vec<usize> = (0..pts.len())
            .filter(|&k| l.distance(&pts[k]) <= threshold)
            .collect();
        if inliers.len() > best.len() {
            best = inliers;
        }
    }
    if best.len() < 2 {
        return fit_line(pts);
    }
    fit_line(&best.iter().map(|&k| pts[k]).collect::<Vec<_>>())
}

/// Orients a line along the motion: `u` points from earlier to later observations.
pub fn orient(mut l: Line, pts_in_time_order: &[Point2<f64>]) -> Line {
    let s: Vec<f64> = pts_in_time_order
        .iter()
        .map(|p| (p - l.a).dot(&l.u))
        .collect();
    let trend: f64 = s.windows(2).map(|w| w[1] - w[0]).sum();
    if trend < 0.0 {
        l.u = -l.u;
    }
    l
}

/// The line direction as a world yaw (same convention as KITTI's rotation_y in frame 0's
/// camera: heading (cos ψ, −sin ψ) in the x–z plane).
pub fn yaw_of(u: &Vector2<f64>) -> f64 {
    (-u.y).atan2(u.x)
}

/// Moving targets for a track's observations (time order): `frames` are frame indices,
/// `t` times, `p` ground positions, `y` bottom heights.
pub fn moving_targets(
    frames: &[u32],
    t: &[f64],
    p: &[Point2<f64>],
    y: &[f64],
    yaws: &[f64],
    cfg: &RefineConfig,
    seed: u64,
) -> Vec<Target> {
    let mut out = moving_targets_paper(frames, t, p, y, cfg, seed);
    if cfg.fuse_detected_yaw && yaws.len() == p.len() {
        fuse_yaws(&mut out, frames, p, yaws, cfg);
    }
    out
}

/// Fuses each target's motion-direction yaw with the detected yaws around it (a window of
/// `segment_frames`), weighting each by its uncertainty: the direction of a short, noisy
/// stretch of positions is poorly known, while a detector's yaw has σ ≈
/// `detected_yaw_sigma`. Detected yaws more than 90° off the motion are flipped first.
fn fuse_yaws(
    out: &mut [Target],
    frames: &[u32],
    p: &[Point2<f64>],
    yaws: &[f64],
    cfg: &RefineConfig,
) {
    let n = p.len();
    let half = cfg.segment_frames / 2;
    let fused: Vec<f64> = (0..n)
        .map(|k| {
            let idx: Vec<usize> = (0..n)
                .filter(|&j| frames[j] + half >= frames[k] && frames[j] <= frames[k] + half)
                .collect();
            let psi = out[k].yaw;
            let u = Vector2::new(psi.cos(), -psi.sin());
            let along: Vec<f64> = idx.iter().map(|&j| (p[j] - p[idx[0]]).dot(&u)).collect();
            let extent = along.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                - along.iter().copied().fold(f64::INFINITY, f64::min);
            let m = idx.len() as f64;
            let mean_across = idx
                .iter()
                .map(|&j| (p[j] - p[idx[0]]).perp(&u))
                .sum::<f64>()
                / m;
            let across = (idx
                .iter()
                .map(|&j| ((p[j] - p[idx[0]]).perp(&u) - mean_across).powi(2))
                .sum::<f64>()
                / m)
                .sqrt()
                .max(0.05);
            let sigma_line = (across / (extent.max(0.1) * (m / 12.0).sqrt()))
                .atan()
                .max(1e-3);
            let (mut sn, mut cs) = (0.0, 0.0);
            for &j in &idx {
                let mut a = yaws[j];
                if angle_diff(a, psi).abs() > PI / 2.0 {
                    a += PI;
                }
                sn += a.sin();
                cs += a.cos();
            }
            let det = sn.atan2(cs);
            let sigma_det = cfg.detected_yaw_sigma / m.sqrt();
            let (wl, wd) = (1.0 / sigma_line.powi(2), 1.0 / sigma_det.powi(2));
            wrap_angle(psi + angle_diff(det, psi) * wd / (wl + wd))
        })
        .collect();
    for (t, y) in out.iter_mut().zip(fused) {
        t.yaw = y;
    }
}

/// The paper's moving targets: `t_smoothed` on the motion model, `yaw_line` its direction.
pub fn moving_targets_paper(
    frames: &[u32],
    t: &[f64],
    p: &[Point2<f64>],
    y: &[f64],
    cfg: &RefineConfig,
    seed: u64,
) -> Vec<Target> {
    let n = p.len();
    match cfg.motion_model {
        MotionModel::Linear => line_targets(&(0..n).collect::<Vec<_>>(), p, y, cfg, seed),
        MotionModel::Pwlinear => {
            // Segments of `segment_frames` frames from the first observation; a segment
            // with fewer than 3 observations joins the one before it.
            let f0 = frames.first().copied().unwrap_or(0);
            let seg = |f: u32| (f - f0) / cfg.segment_frames;
            let mut groups: Vec<Vec<usize>> = Vec::new();
            for k in 0..n {
                match groups.last_mut() {
                    Some(g) if seg(frames[g[0]]) == seg(frames[k]) => g.push(k),
                    _ => groups.push(vec![k]),
                }
            }
            let mut merged: Vec<Vec<usize>> = Vec::new();
            for g in groups {
                match merged.last_mut() {
                    Some(last) if g.len() < 3 || last.len() < 3 => last.extend(g),
                    _ => merged.push(g),
                }
            }
            let mut out = vec![
                Target {
                    p: Point2::origin(),
                    y: 0.0,
                    yaw: 0.0
                };
                n
            ];
            for (gi, g) in merged.iter().enumerate() {
                for (k, tg) in
                    g.iter()
                        .zip(line_targets(g, p, y, cfg, seed.wrapping_add(gi as u64)))
                {
                    out[*k] = tg;
                }
            }
            out
        }
        MotionModel::Spline => spline_targets(t, p, y),
    }
}

fn line_targets(
    idx: &[usize],
    p: &[Point2<f64>],
    y: &[f64],
    cfg: &RefineConfig,
    seed: u64,
) -> Vec<Target> {
    let pts: Vec<Point2<f64>> = idx.iter().map(|&k| p[k]).collect();
    let ys: Vec<f64> = idx.iter().map(|&k| y[k]).collect();
    let ymed = median(&ys);
    match ransac_line(&pts, cfg.ransac_iterations, cfg.ransac_threshold, seed)
        .map(|l| orient(l, &pts))
    {
        Some(l) => pts
            .iter()
            .map(|q| Target {
                p: l.project(q),
                y: ymed,
                yaw: yaw_of(&l.u),
            })
            .collect(),
        None => pts
            .iter()
            .map(|q| Target {
                p: *q,
                y: ymed,
                yaw: 0.0,
            })
            .collect(),
    }
}

/// Polynomial fit in time per ground axis; the degree (1…3) with the lowest mean squared
/// error on the held-out half (every other observation) is refit on all observations.
fn spline_targets(t: &[f64], p: &[Point2<f64>], y: &[f64]) -> Vec<Target> {
    let n = t.len();
    let ymed = median(y);
    let t0 = t.first().copied().unwrap_or(0.0);
    let fit = |idx: &[usize], deg: usize, axis: usize| -> Option<DVector<f64>> {
        let a = DMatrix::from_fn(idx.len(), deg + 1, |r, c| (t[idx[r]] - t0).powi(c as i32));
        let b = DVector::from_fn(
            idx.len(),
            |r, _| if axis == 0 { p[idx[r]].x } else { p[idx[r]].y },
        );
        a.svd(true, true).solve(&b, 1e-12).ok()
    };
    let eval = |c: &DVector<f64>, tt: f64| {
        c.iter()
            .enumerate()
            .map(|(k, ck)| ck * (tt - t0).powi(k as i32))
            .sum::<f64>()
    };
    let deriv = |c: &DVector<f64>, tt: f64| {
        c.iter()
            .enumerate()
            .skip(1)
            .map(|(k, ck)| ck * k as f64 * (tt - t0).powi(k as i32 - 1))
            .sum::<f64>()
    };
    let all: Vec<usize> = (0..n).collect();
    let train: Vec<usize> = (0..n).step_by(2).collect();
    let test: Vec<usize> = (1..n).step_by(2).collect();
    let mut best = (1usize, f64::INFINITY);
    for deg in 1..=3usize {
        if train.len() < deg + 2 || test.is_empty() {
            break;
        }
        let (Some(cx), Some(cz)) = (fit(&train, deg, 0), fit(&train, deg, 1)) else {
            continue;
        };
        let mse = test
            .iter()
            .map(|&k| (eval(&cx, t[k]) - p[k].x).powi(2) + (eval(&cz, t[k]) - p[k].y).powi(2))
            .sum::<f64>()
            / test.len() as f64;
        if mse < best.1 {
            best = (deg, mse);
        }
    }
    let (Some(cx), Some(cz)) = (fit(&all, best.0, 0), fit(&all, best.0, 1)) else {
        return p
            .iter()
            .map(|q| Target {
                p: *q,
                y: ymed,
                yaw: 0.0,
            })
            .collect();
    };
    t.iter()
        .map(|&tt| {
            let v = Vector2::new(deriv(&cx, tt), deriv(&cz, tt));
            Target {
                p: Point2::new(eval(&cx, tt), eval(&cz, tt)),
                y: ymed,
                yaw: yaw_of(&v),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A parked car whose apparent position slides 3 m along z over 60 frames (a depth bias
    /// shrinking as the ego car closes in), seen with σ 0.3 m, one detection a hop 20 m off.
    #[test]
    fn a_static_cars_depth_scale_is_seen_through_the_ego_travel() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let unit = Normal::new(0.0, 1.0).unwrap();
        // A car parked at (4, 45), the camera driving from z 0 to 35 m; the detector puts it
        // 8 % too far in every frame, with 4 % depth noise and 0.2 m across the ray.
        let truth = Point2::new(4.0, 45.0);
        let cams: Vec<Point2<f64>> = (0..36).map(|f| Point2::new(0.0, f64::from(f))).collect();
        let b = 0.08;
        let mut covs = Vec::new();
        let p: Vec<Point2<f64>> = cams
            .iter()
            .map(|c| {
                let ray = (truth - c).normalize();
                let across = Vector2::new(ray.y, -ray.x);
                let depth = (truth - c).norm();
                let q = c
                    + (truth - c) * (1.0 + b)
                    + ray * (0.04 * depth * unit.sample(&mut rng))
                    + across * (0.2 * unit.sample(&mut rng));
                covs.push(crate::pipeline::motion::ray_covariance(
                    q, *c, 0.04, 0.0, 0.2,
                ));
                q
            })
            .collect();
        let (fit, sigma) = static_depth_scale(&p, &cams, &covs, 0.0, 0.1).unwrap();
        assert!(
            (fit - b).abs() < 2.5 * sigma && sigma < 0.03,
            "{fit} ± {sigma}"
        );
        // Rescaled, the detections centre on the truth (as detected: metres beyond it).
        let fixed = rescaled_about_cameras(&p, &cams, fit);
        let off = |q: &[Point2<f64>]| {
            let n = q.len() as f64;
            (q.iter().fold(Vector2::zeros(), |s, q| s + (q - truth)) / n).norm()
        };
        assert!(
            off(&p) > 1.5 && off(&fixed) < 0.6,
            "{} {}",
            off(&p),
            off(&fixed)
        );
        // A camera that does not move says nothing of the scale: the prior's mean.
        let still = vec![Point2::origin(); 36];
        let (fit, sigma) = static_depth_scale(&p, &still, &covs, 0.02, 0.05).unwrap();
        assert!(
            (fit - 0.02).abs() < 1e-6 && (sigma - 0.05).abs() < 1e-3,
            "{fit} ± {sigma}"
        );
        assert_eq!(static_depth_scale(&p, &cams, &covs, 0.0, 0.0), None);
    }

    #[test]
    fn a_cars_2d_boxes_tell_its_depth_bias_as_far_as_their_own_noise_allows() {
        // 200 cars: depth bias b of σ 0.06, their 2D boxes' log scale −b + e with e of σ
        // 0.05 (a size bias) and an offset of 0.02 that every car shares.
        let (sb, se) = (0.06, 0.05);
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let n01 = Normal::new(0.0, 1.0).unwrap();
        let b: Vec<f64> = (0..200).map(|_| sb * n01.sample(&mut rng)).collect();
        let logs: Vec<f64> = b
            .iter()
            .map(|x| -x + se * n01.sample(&mut rng) + 0.02)
            .collect();
        let (m, k) = box2d_shrinkage(&logs, sb).expect("enough tracks");
        assert!((m - 0.02).abs() < 0.015, "{m}");
        let ideal = sb * sb / (sb * sb + se * se);
        assert!((k - ideal).abs() < 0.15, "k {k}, ideal {ideal}");
        // The corrected depth errors b + k (ln s − m̄) are smaller than b.
        let rms = |v: Vec<f64>| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        let before = rms(b.clone());
        let after = rms((0..200).map(|i| b[i] + k * (logs[i] - m)).collect());
        assert!(after < 0.85 * before, "{after} vs {before}");
        // No depth bias measured, or too few cars: nothing.
        assert_eq!(box2d_shrinkage(&logs, 0.0), None);
        assert_eq!(box2d_shrinkage(&logs[..MIN_BOX2D_TRACKS - 1], sb), None);
        // 2D boxes no noisier than the bias's spread tells: trusted fully, never more.
        let exact: Vec<f64> = b.iter().map(|x| -x).collect();
        assert!(box2d_shrinkage(&exact, 2.0 * sb).expect("tracks").1 == 1.0);
        // A track's log scale: the median of its boxes', with enough of them.
        assert_eq!(box2d_log_scale(&[1.0, 1.1, 0.9, 1.05, 1.0]), Some(0.0));
        assert_eq!(box2d_log_scale(&[1.0, 1.1, 0.9, 1.05]), None);
        assert_eq!(box2d_log_scale(&[1.0, f64::NAN, 0.9, 1.05, -1.0]), None);
    }

    #[test]
    fn the_scale_all_static_cars_share_and_the_spread_of_their_own() {
        // Ego poses 3 % too long: every car's fit near −0.03; cars' own scales ±5 %.
        let own = [
            0.05, -0.04, 0.06, -0.05, 0.0, 0.03, -0.06, 0.04, -0.02, 0.05, -0.05,
        ];
        let fits: Vec<(f64, f64)> = own.iter().map(|b| (b - 0.03, 0.01)).collect();
        let common = common_depth_scale(&fits, 0.1);
        assert!((common + 0.03).abs() < 0.011, "{common}");
        let spread = own_scale_spread(&fits, &vec![common; fits.len()]);
        assert!((0.03..0.08).contains(&spread), "{spread}");
        // A detector without per-car bias: the fits scatter by their own σ only.
        let even: Vec<(f64, f64)> = [0.005, -0.005, 0.003, -0.003, 0.0, 0.004, -0.004]
            .iter()
            .map(|e| (e - 0.03, 0.01))
            .collect();
        assert!(own_scale_spread(&even, &[-0.03; 7]) < 0.005);
        // Imprecise fits (a still camera) do not count; with none, 0.
        assert_eq!(common_depth_scale(&[(0.5, 0.2)], 0.1), 0.0);
        assert_eq!(common_depth_scale(&[], 0.1), 0.0);
        // Too few cars measured: neither a common scale nor a spread.
        assert_eq!(common_depth_scale(&fits[..4], 0.1), 0.0);
        assert_eq!(own_scale_spread(&fits[..4], &[common; 4]), 0.0);
        assert_eq!(own_scale_spread(&fits[..2], &[common; 2]), 0.0);
    }

    /// A detector that misjudges each car by 5–10 % either way: the cars' scales gather
    /// on both sides of the common one, and the median lands on one side; the Huber
    /// location lands between. A queue of slow traffic far out weighs little.
    #[test]
    fn the_common_scale_lies_between_cars_misjudged_either_way() {
        // Poses 3 % too long; own scales ±(5 … 10 %), six one way, five the other.
        let own = [
            0.05, 0.07, 0.06, 0.09, 0.08, 0.1, -0.06, -0.08, -0.05, -0.1, -0.07,
        ];
        let fits: Vec<(f64, f64)> = own.iter().map(|b| (b - 0.03, 0.01)).collect();
        let median = weighted_median(fits.iter().map(|&(b, _)| (b, 1.0)).collect()).unwrap();
        assert!(median > 0.015, "the median takes a side: {median}");
        let common = common_depth_scale(&fits, 0.1);
        assert!((common + 0.03).abs() < 0.015, "{common}");
        // Parked cars at −3 % ± 1 % and, among them, three queued cars sliding at −30 %.
        let mut with_queue: Vec<(f64, f64)> = [0.01, -0.01, 0.005, -0.005, 0.0, 0.008, -0.008]
            .iter()
            .map(|e| (e - 0.03, 0.01))
            .collect();
        with_queue.extend([(-0.3, 0.01), (-0.32, 0.01), (-0.28, 0.01)]);
        let common = common_depth_scale(&with_queue, 0.1);
        assert!((common + 0.03).abs() < 0.005, "{common}");
    }

    #[test]
    fn a_drifting_static_pose_follows_the_slide_and_not_the_hop() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(0.0, 0.3).unwrap();
        let truth = |f: u32| Point2::new(2.0, 20.0 + 3.0 * f64::from(f) / 59.0);
        let frames: Vec<u32> = (0..60).collect();
        let mut p: Vec<Point2<f64>> = frames
            .iter()
            .map(|&f| truth(f) + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng)))
            .collect();
        p[30].y += 20.0;
        let covs = vec![nalgebra::Matrix2::identity() * 0.09; 60];
        let anchor = Target {
            p: Point2::new(2.0, 21.5),
            y: 1.6,
            yaw: 0.3,
        };
        // No drift: the anchor everywhere, 1.5 m off at either end.
        let one = drifting_static_targets(&p, &frames, &covs, anchor, 0.0);
        assert!(one.iter().all(|t| *t == anchor));
        // Drifting: a random walk of 0.03 m per √frame follows a 3 m slide only in part
        // (measured: 0.51 and 0.58 m off at the ends, 0.04 m in the middle, where the hop
        // is): under half the one pose's error at the ends, and the hop moves nothing.
        let tg = drifting_static_targets(&p, &frames, &covs, anchor, 0.03);
        let err: Vec<f64> = tg
            .iter()
            .zip(&frames)
            .map(|(t, &f)| (t.p - truth(f)).norm())
            .collect();
        assert!(err.iter().all(|e| *e < 0.65), "{err:.2?}");
        assert!(err[0] < 0.75 && err[59] < 0.75, "{err:.2?}");
        assert!(err[30] < 0.1, "{err:.2?}");
        assert!(tg.iter().all(|t| (t.y, t.yaw) == (anchor.y, anchor.yaw)));
    }

    #[test]
    fn median_and_histogram_mode_by_hand() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        // Five yaws near 1.0 and three flipped by π (all in one bin, −2.14). Bin 21 is
        // [0.982, 1.178): it holds 0.99, 1.0, 1.01, 1.02 (4 > 3); 0.98 falls in bin 20.
        // The mode is the circular mean of those four: 1.005.
        let y = [0.98, 1.0, 1.02, 0.99, 1.01, 1.0 - PI, 1.0 - PI, 1.0 + PI];
        assert!(
            (yaw_mode(&y, 32) - 1.005).abs() < 1e-6,
            "{}",
            yaw_mode(&y, 32)
        );
        // Across ±π: angles 3.13 and −3.13 share the last/first bins' neighbourhood;
        // the circular mean of {3.13, 3.12} stays near π, not 0.
        let y = [3.13, 3.12, 3.125, -2.0];
        assert!((yaw_mode(&y, 32) - 3.125).abs() < 1e-3);
    }

    #[test]
    fn ransac_line_ignores_outliers() {
        let mut pts: Vec<Point2<f64>> = (0..20)
            .map(|i| Point2::new(i as f64, 2.0 * i as f64 + 1.0))
            .collect();
        pts[3] = Point2::new(3.0, 40.0);
        pts[11] = Point2::new(11.0, -30.0);
        let l = ransac_line(&pts, 100, 0.5, 1).unwrap();
        let expect = Vector2::new(1.0, 2.0).normalize();
        assert!((l.u.dot(&expect).abs() - 1.0).abs() < 1e-9);
        assert!(l.distance(&Point2::new(5.0, 11.0)) < 1e-9);
        // Oriented along the motion: from (0, 1) towards (19, 39).
        let l = orient(l, &pts);
        assert!(l.u.dot(&expect) > 0.0);
    }

    #[test]
    fn yaw_wraps_across_pi() {
        // Heading −x (world yaw π) from a line through points moving towards −x.
        let pts: Vec<Point2<f64>> = (0..10).map(|i| Point2::new(-(i as f64), 0.0)).collect();
        let l = orient(fit_line(&pts).unwrap(), &pts);
        assert!((wrap_angle(yaw_of(&l.u)) - PI).abs() < 1e-9);
        assert!(angle_diff(PI - 0.01, -PI + 0.01).abs() < 0.021);
    }

    #[test]
    fn moving_models_follow_a_curve() {
        let cfg = RefineConfig::default();
        let n = 40;
        let frames: Vec<u32> = (0..n).collect();
        let t: Vec<f64> = frames.iter().map(|&f| f as f64 * 0.1).collect();
        // A circle of radius 30 m at 10 m/s.
        let p: Vec<Point2<f64>> = t
            .iter()
            .map(|&tt| Point2::new(30.0 * (tt / 3.0).sin(), 30.0 * (1.0 - (tt / 3.0).cos())))
            .collect();
        let y = vec![1.6; n as usize];
        let err = |m: MotionModel| {
            let c = RefineConfig {
                motion_model: m,
                ..cfg.clone()
            };
            let tg = moving_targets_paper(&frames, &t, &p, &y, &c, 3);
            tg.iter()
                .zip(&p)
                .map(|(a, b)| (a.p - b).norm())
                .fold(0.0, f64::max)
        };
        let (pw, lin, sp) = (
            err(MotionModel::Pwlinear),
            err(MotionModel::Linear),
            err(MotionModel::Spline),
        );
        assert!(pw < 0.2 && sp < 0.1 && lin > 1.0, "{pw} {lin} {sp}");
    }
}
