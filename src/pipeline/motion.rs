//! Motion state of a track from its velocity profile in the world ground plane (x–z of
//! frame 0's camera): the paper's rule and a robust whole-track rule.

use super::config::{MotionRule, RefineConfig};
use nalgebra::{Matrix2, Matrix4, Point2, Vector2, Vector4};
use serde::{Deserialize, Serialize};

pub use crate::state::MotionState;

/// One observation of a track as the classifier sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundObs {
    /// Time, seconds.
    pub t: f64,
    /// World ground-plane position (x, z), metres.
    pub p: Point2<f64>,
    /// The camera's world ground-plane position at that time.
    pub cam: Point2<f64>,
    /// The σ of a position fitted to lidar (isotropic, metres); `None`: monocular, with
    /// the ray-aligned covariance of the tracker settings.
    pub lidar_sigma: Option<f64>,
}

/// Why a track got its state (kept for the report and the app).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionEvidence {
    /// The rule that decided.
    pub rule: MotionRule,
    /// The decided state.
    pub state: MotionState,
    /// Observations.
    pub observations: usize,
    /// Seconds from the first to the last observation.
    pub duration_s: f64,
    /// Σ vᵢ·Δtᵢ per ground axis (x, z): the distance traversed along each, metres.
    pub traversed: [f64; 2],
    /// Norm of `traversed`, metres.
    pub distance: f64,
    /// Share of consecutive velocity samples whose velocity along the track's dominant
    /// direction of motion changes sign ([`zero_crossing_rate`]).
    pub zero_crossing_rate: f64,
    /// Robust constant-velocity fit: speed, m/s.
    pub speed: f64,
    /// Its standard deviation, m/s.
    pub speed_sigma: f64,
    /// Mean speed of the ego car over the track, m/s.
    pub ego_speed: f64,
    /// The apparent speed a static car can show from the detector's depth bias, m/s.
    pub bias_speed: f64,
    /// Robust net displacement between the first and the last third of the track, metres.
    pub displacement: f64,
    /// Its standard deviation, metres.
    pub displacement_sigma: f64,
    /// The apparent displacement a static car can show from the depth bias, metres.
    pub bias_displacement: f64,
    /// Whether [`STRAY_RUN`] consecutive lidar-fitted positions lie surely beyond
    /// [`STRAY_RADIUS_M`] of the track's robust mean (the car stood only part of the time,
    /// so the robust rule does not call it static).
    #[serde(default)]
    pub strayed: bool,
    /// The probability, under the fit's Gaussian errors, that the car is static: both its
    /// speed and its net displacement are below the static bounds (0 when it strayed).
    #[serde(default)]
    pub p_static: f64,
    /// The probability that it moves: its speed or its net displacement is beyond the
    /// moving bounds.
    #[serde(default)]
    pub p_moving: f64,
    /// The speed within the track's runs of consecutive frames
    /// ([`within_run_velocity`]), m/s; `None` where the runs cannot tell.
    #[serde(default)]
    pub within_speed: Option<f64>,
    /// Whether the track moves only across its gaps ([`moves_between_runs`]): a track
    /// hopping along a row of parked cars, undecided under the robust rule.
    #[serde(default)]
    pub hops: bool,
}

impl MotionEvidence {
    /// How sure the decided state is: `p_static` for static, `p_moving` for moving, 0 for
    /// undecided.
    pub fn confidence(&self) -> f64 {
        match self.state {
            MotionState::Static => self.p_static,
            MotionState::Moving => self.p_moving,
            MotionState::Undecided => 0.0,
        }
    }
}

/// The standard normal CDF Φ(z) (Abramowitz & Stegun 7.1.26, |error| < 1.5·10⁻⁷); NaN → ½.
pub fn normal_cdf(z: f64) -> f64 {
    if z.is_nan() {
        return 0.5;
    }
    let x = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-x * x).exp();
    if z >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

/// P(value > bound) for a Gaussian estimate `value ± sigma`.
fn p_above(value: f64, bound: f64, sigma: f64) -> f64 {
    normal_cdf((value - bound) / sigma)
}

/// A static car's lidar-fitted positions stay within this distance of the track's robust
/// mean (the ground truth's static radius), metres…
pub const STRAY_RADIUS_M: f64 = 1.5;
/// …and a run of this many consecutive ones beyond it (by `confidence_sigmas` of their σ)
/// means the car moved: one mis-fit does not.
pub const STRAY_RUN: usize = 3;

/// Per-axis signed velocities between consecutive observations, with true time gaps:
/// (mid time, vx, vz).
pub fn velocity_profile(obs: &[GroundObs]) -> Vec<(f64, f64, f64)> {
    obs.windows(2)
        .filter(|w| w[1].t > w[0].t)
        .map(|w| {
            let dt = w[1].t - w[0].t;
            let v = (w[1].p - w[0].p) / dt;
            ((w[0].t + w[1].t) / 2.0, v.x, v.y)
        })
        .collect()
}

/// The track's dominant direction of motion in the ground plane: the principal axis of its
/// positions, pointing the way the track went (unit; the x axis when they do not spread).
pub fn dominant_direction(obs: &[GroundObs]) -> Vector2<f64> {
    let n = obs.len() as f64;
    if obs.len() < 2 {
        return Vector2::x();
    }
    let mean = obs.iter().fold(Vector2::zeros(), |s, o| s + o.p.coords) / n;
    let (mut sxx, mut sxz, mut szz) = (0.0, 0.0, 0.0);
    for o in obs {
        let d = o.p.coords - mean;
        sxx += d.x * d.x;
        sxz += d.x * d.y;
        szz += d.y * d.y;
    }
    // The major axis of the 2×2 scatter matrix, pointing from the first position to the last.
    let theta = 0.5 * (2.0 * sxz).atan2(sxx - szz);
    let d = Vector2::new(theta.cos(), theta.sin());
    match (obs.first(), obs.last()) {
        (Some(a), Some(b)) if (b.p - a.p).dot(&d) < 0.0 => -d,
        _ => d,
    }
}

/// Mid times between consecutive velocity samples whose velocity along `dir` changes sign.
pub fn zero_crossings(v: &[(f64, f64, f64)], dir: Vector2<f64>) -> Vec<f64> {
    let along = |s: &(f64, f64, f64)| s.1 * dir.x + s.2 * dir.y;
    v.windows(2)
        .filter(|w| along(&w[0]) * along(&w[1]) < 0.0)
        .map(|w| 0.5 * (w[0].0 + w[1].0))
        .collect()
}

/// The paper's zero-crossing rate: sign changes of the velocity along the track's dominant
/// direction of motion between consecutive samples, divided by (samples − 1). A parked
/// car's velocity is noise and flips sign about two times in three; a driving car's, along
/// its path, keeps its sign, whichever world axis it drives along (counting a flip on
/// either axis would call a car driving along one axis static: the other axis is noise).
pub fn zero_crossing_rate(v: &[(f64, f64, f64)], dir: Vector2<f64>) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    zero_crossings(v, dir).len() as f64 / (v.len() - 1) as f64
}

/// The covariance of a monocular position in the ground plane: σ_ray along the viewing ray
/// (growing with depth), σ_lat across it.
pub fn ray_covariance(
    p: Point2<f64>,
    cam: Point2<f64>,
    sigma_ray_frac: f64,
    sigma_ray_min: f64,
    sigma_lat: f64,
) -> Matrix2<f64> {
    let d = p - cam;
    let depth = d.norm().max(0.5);
    let r = d / depth;
    let s_ray = sigma_ray_min + sigma_ray_frac * depth;
    let rr = r * r.transpose();
    rr * s_ray * s_ray + (Matrix2::identity() - rr) * sigma_lat * sigma_lat
}

/// The information matrices (inverse ray-aligned covariances) of the observations.
fn information(obs: &[GroundObs], cfg: &RefineConfig) -> Vec<Matrix2<f64>> {
    let tc = &cfg.tracker;
    obs.iter()
        .map(|o| {
            match o.lidar_sigma {
                Some(s) => Matrix2::identity() * s * s,
                None => ray_covariance(
                    o.p,
                    o.cam,
                    tc.sigma_ray_frac,
                    tc.sigma_ray_min,
                    tc.sigma_lateral,
                ),
            }
            .try_inverse()
            .unwrap_or_else(Matrix2::identity)
        })
        .collect()
}

/// Robust constant-velocity fit `p(t) = p₀ + v (t − t̄)` by iteratively reweighted
/// generalised least squares (Huber, k = 2.5) with ray-aligned covariances. Returns
/// (v, covariance of v).
pub fn fit_constant_velocity(
    obs: &[GroundObs],
    cfg: &RefineConfig,
) -> Option<(Vector2<f64>, Matrix2<f64>)> {
    if obs.len() < 3 {
        return None;
    }
    let tbar = obs.iter().map(|o| o.t).sum::<f64>() / obs.len() as f64;
    let w_info = information(obs, cfg);
    let mut huber = vec![1.0; obs.len()];
    let mut theta = Vector4::zeros();
    let mut jinv = Matrix4::identity();
    for _ in 0..10 {
        let mut j = Matrix4::zeros();
        let mut b = Vector4::zeros();
        for (k, o) in obs.iter().enumerate() {
            let dt = o.t - tbar;
            let w = w_info[k] * huber[k];
            // A = [I, dt·I]
            let mut a = nalgebra::Matrix2x4::zeros();
            a[(0, 0)] = 1.0;
            a[(1, 1)] = 1.0;
            a[(0, 2)] = dt;
            a[(1, 3)] = dt;
            j += a.transpose() * w * a;
            b += a.transpose() * w * o.p.coords;
        }
        jinv = j.try_inverse()?;
        theta = jinv * b;
        for (k, o) in obs.iter().enumerate() {
            let dt = o.t - tbar;
            let pred = Vector2::new(theta[0] + dt * theta[2], theta[1] + dt * theta[3]);
            let r = o.p.coords - pred;
            let m = (r.transpose() * w_info[k] * r)[(0, 0)].max(0.0).sqrt();
            huber[k] = if m <= 2.5 { 1.0 } else { 2.5 / m };
        }
    }
    // Scale the covariance when the residuals are larger than the noise model says.
    let mut chi2 = 0.0;
    for (k, o) in obs.iter().enumerate() {
        let dt = o.t - tbar;
        let r = o.p.coords - Vector2::new(theta[0] + dt * theta[2], theta[1] + dt * theta[3]);
        chi2 += huber[k] * (r.transpose() * w_info[k] * r)[(0, 0)];
    }
    let dof = (2 * obs.len()).saturating_sub(4).max(1) as f64;
    let scale = (chi2 / dof).max(1.0);
    let cov_v = jinv.fixed_view::<2, 2>(2, 2).into_owned() * scale;
    Some((Vector2::new(theta[2], theta[3]), cov_v))
}

/// Robust (Huber-weighted, ray-covariance) mean position of observations, with its
/// covariance (scaled up when the residuals exceed the noise model).
pub fn robust_mean(obs: &[GroundObs], cfg: &RefineConfig) -> Option<(Point2<f64>, Matrix2<f64>)> {
    if obs.is_empty() {
        return None;
    }
    let info = information(obs, cfg);
    let mut w = vec![1.0; obs.len()];
    let mut mean = obs[0].p.coords;
    let mut cov = Matrix2::identity();
    for _ in 0..8 {
        let mut j = Matrix2::zeros();
        let mut b = Vector2::zeros();
        for (k, o) in obs.iter().enumerate() {
            j += info[k] * w[k];
            b += info[k] * w[k] * o.p.coords;
        }
        cov = j.try_inverse()?;
        mean = cov * b;
        for (k, o) in obs.iter().enumerate() {
            let r = o.p.coords - mean;
            let m = (r.transpose() * info[k] * r)[(0, 0)].max(0.0).sqrt();
            w[k] = if m <= 2.5 { 1.0 } else { 2.5 / m };
        }
    }
    let chi2: f64 = obs
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let r = o.p.coords - mean;
            w[k] * (r.transpose() * info[k] * r)[(0, 0)]
        })
        .sum();
    let dof = (2 * obs.len()).saturating_sub(2).max(1) as f64;
    Some((Point2::from(mean), cov * (chi2 / dof).max(1.0)))
}

/// The velocity within a track's runs of consecutive frames (a gap of a missed frame or
/// more starts a new run): `p(t) = aᵣ + v t` with one offset aᵣ per run and one velocity,
/// by Huber-reweighted generalised least squares (k = 2.5) with ray-aligned covariances,
/// the offsets eliminated (`J = Σᵣ (Dᵣ − Bᵣ Aᵣ⁻¹ Bᵣ)`, `b = Σᵣ (eᵣ − Bᵣ Aᵣ⁻¹ cᵣ)`, with
/// `Aᵣ = Σ Wᵢ`, `Bᵣ = Σ tᵢ Wᵢ`, `cᵣ = Σ Wᵢ pᵢ`, `Dᵣ = Σ tᵢ² Wᵢ`, `eᵣ = Σ tᵢ Wᵢ pᵢ` over
/// run r). Returns (v, covariance of v, scaled up when the residuals exceed the noise
/// model); `None` when the runs leave too few degrees of freedom. What a car does between
/// its runs takes no part: a car that drives moves within them as well, a track that
/// hops from one parked car to the next across its gaps does not.
pub fn within_run_velocity(
    obs: &[GroundObs],
    cfg: &RefineConfig,
) -> Option<(Vector2<f64>, Matrix2<f64>)> {
    let n = obs.len();
    if n < 3 {
        return None;
    }
    let gap = 1.5 * cfg.frame_dt;
    let mut run = Vec::with_capacity(n);
    let mut r = 0usize;
    for (k, o) in obs.iter().enumerate() {
        if k > 0 && o.t - obs[k - 1].t > gap {
            r += 1;
        }
        run.push(r);
    }
    let runs = r + 1;
    let dof = (2 * n).checked_sub(2 * runs + 2).filter(|&d| d > 0)? as f64;
    let t0 = obs[0].t;
    let info = information(obs, cfg);
    // Observation k's squared Mahalanobis residual from the runs' fit.
    let mahalanobis2 = |k: usize, offsets: &[Vector2<f64>], v: Vector2<f64>| {
        let res = obs[k].p.coords - offsets[run[k]] - v * (obs[k].t - t0);
        (res.transpose() * info[k] * res)[(0, 0)]
    };
    let mut huber = vec![1.0; n];
    let mut v = Vector2::zeros();
    let mut jinv = Matrix2::identity();
    let mut offsets = vec![Vector2::zeros(); runs];
    for _ in 0..10 {
        // Per run: A, B, c, D, e.
        let mut a = vec![Matrix2::zeros(); runs];
        let mut b = vec![Matrix2::zeros(); runs];
        let mut c = vec![Vector2::zeros(); runs];
        let mut d = vec![Matrix2::zeros(); runs];
        let mut e = vec![Vector2::zeros(); runs];
        for (k, o) in obs.iter().enumerate() {
            let (w, t, g) = (info[k] * huber[k], o.t - t0, run[k]);
            a[g] += w;
            b[g] += w * t;
            c[g] += w * o.p.coords;
            d[g] += w * t * t;
            e[g] += w * o.p.coords * t;
        }
        let mut j = Matrix2::zeros();
        let mut rhs = Vector2::zeros();
        let mut ainv = Vec::with_capacity(runs);
        for g in 0..runs {
            let ai = a[g].try_inverse()?;
            j += d[g] - b[g] * ai * b[g];
            rhs += e[g] - b[g] * ai * c[g];
            ainv.push(ai);
        }
        jinv = j.try_inverse()?;
        v = jinv * rhs;
        for g in 0..runs {
            offsets[g] = ainv[g] * (c[g] - b[g] * v);
        }
        for (k, h) in huber.iter_mut().enumerate() {
            let m = mahalanobis2(k, &offsets, v).max(0.0).sqrt();
            *h = if m <= 2.5 { 1.0 } else { 2.5 / m };
        }
    }
    let chi2: f64 = (0..n)
        .map(|k| huber[k] * mahalanobis2(k, &offsets, v))
        .sum();
    Some((v, jinv * (chi2 / dof).max(1.0)))
}

/// Whether a track moves only across its gaps: its velocity within its runs
/// ([`within_run_velocity`], v_w ± C_w) is within `gate` of zero, `v_wᵀ C_w⁻¹ v_w < gate`,
/// and its whole-track velocity `v` beyond `gate` of it, `(v − v_w)ᵀ C_w⁻¹ (v − v_w) >
/// gate` (a test of the constant-velocity model against the within-run one, with C_w
/// for the difference's covariance: the within-run fit is the less certain one). A track
/// without gaps, or with runs too short to tell, never hops.
pub fn moves_between_runs(
    v: Vector2<f64>,
    within: Option<(Vector2<f64>, Matrix2<f64>)>,
    gate: f64,
) -> bool {
    let Some((vw, cw)) = within else {
        return false;
    };
    let Some(ci) = cw.try_inverse() else {
        return false;
    };
    let m2 = |x: Vector2<f64>| (x.transpose() * ci * x)[(0, 0)];
    gate > 0.0 && m2(vw) < gate && m2(v - vw) > gate
}

/// Net displacement between the robust means of the first and last thirds of a track:
/// (displacement, σ along it, the ego car's displacement between the thirds' mean times).
pub fn net_displacement(obs: &[GroundObs], cfg: &RefineConfig) -> Option<(f64, f64, f64)> {
    let n = obs.len();
    if n < 3 {
        return None;
    }
    let k = (n / 3).max(1);
    let (a, ca) = robust_mean(&obs[..k], cfg)?;
    let (b, cb) = robust_mean(&obs[n - k..], cfg)?;
    let d = b - a;
    let len = d.norm();
    let u = if len > 1e-9 { d / len } else { Vector2::x() };
    let sigma = (u.transpose() * (ca + cb) * u)[(0, 0)].max(0.0).sqrt();
    let mean_cam =
        |o: &[GroundObs]| o.iter().fold(Vector2::zeros(), |s, x| s + x.cam.coords) / o.len() as f64;
    let ego = (mean_cam(&obs[n - k..]) - mean_cam(&obs[..k])).norm();
    Some((len, sigma, ego))
}

/// Whether [`STRAY_RUN`] consecutive lidar-fitted positions lie more than `k` σ beyond
/// [`STRAY_RADIUS_M`] of the robust mean of all. Monocular positions, whose σ along the
/// ray is metres, neither count nor break a run.
pub fn strays(obs: &[GroundObs], cfg: &RefineConfig) -> bool {
    let Some((m, _)) = robust_mean(obs, cfg) else {
        return false;
    };
    let k = cfg.robust.confidence_sigmas;
    let mut run = 0;
    for o in obs {
        let Some(s) = o.lidar_sigma else { continue };
        if (o.p - m).norm() - k * s > STRAY_RADIUS_M {
            run += 1;
            if run >= STRAY_RUN {
                return true;
            }
        } else {
            run = 0;
        }
    }
    false
}

/// Classifies a track (observations in time order).
pub fn classify(obs: &[GroundObs], cfg: &RefineConfig) -> MotionEvidence {
    let n = obs.len();
    let prof = velocity_profile(obs);
    let traversed = prof
        .iter()
        .zip(obs.windows(2).filter(|w| w[1].t > w[0].t))
        .fold([0.0, 0.0], |acc, (v, w)| {
            let dt = w[1].t - w[0].t;
            [acc[0] + v.1 * dt, acc[1] + v.2 * dt]
        });
    let distance = (traversed[0].powi(2) + traversed[1].powi(2)).sqrt();
    let zcr = zero_crossing_rate(&prof, dominant_direction(obs));
    let duration = if n > 0 { obs[n - 1].t - obs[0].t } else { 0.0 };
    let ego_speed = if n > 1 && duration > 0.0 {
        (obs[n - 1].cam - obs[0].cam).norm() / duration
    } else {
        0.0
    };
    let bias_speed = cfg.robust.depth_bias * ego_speed;
    let cv = fit_constant_velocity(obs, cfg);
    let (speed, speed_sigma) = match cv {
        Some((v, cov)) => {
            let s = v.norm();
            let sigma = if s > 1e-6 {
                let u = v / s;
                (u.transpose() * cov * u)[(0, 0)].max(0.0).sqrt()
            } else {
                (cov.trace() / 2.0).max(0.0).sqrt()
            };
            (s, sigma)
        }
        None => (0.0, f64::INFINITY),
    };
    let within = within_run_velocity(obs, cfg);
    let hops = cfg.motion_rule == MotionRule::Robust
        && cv.is_some_and(|(v, _)| moves_between_runs(v, within, cfg.robust.hop_chi2));
    let (displacement, displacement_sigma, ego_disp) =
        net_displacement(obs, cfg).unwrap_or((0.0, f64::INFINITY, 0.0));
    let bias_displacement = cfg.robust.depth_bias * ego_disp;
    let strayed = strays(obs, cfg);
    // The robust rule's four tests as probabilities (whatever rule decides the state).
    let (p_static, p_moving) = {
        let r = &cfg.robust;
        let moving_thr = r.moving_speed.max(bias_speed);
        let p_fast = if speed * duration >= r.min_displacement {
            p_above(speed, moving_thr, speed_sigma)
        } else {
            0.0
        };
        let p_far = p_above(
            displacement,
            r.min_displacement.max(bias_displacement + 1.0),
            displacement_sigma,
        );
        let p_slow = 1.0 - p_above(speed, r.static_speed + bias_speed, speed_sigma);
        let p_near = 1.0
            - p_above(
                displacement,
                r.min_displacement + bias_displacement,
                displacement_sigma,
            );
        let p_static = if strayed { 0.0 } else { p_slow.min(p_near) };
        (p_static, p_fast.max(p_far))
    };
    let state = if n < cfg.min_frames {
        MotionState::Undecided
    } else {
        match cfg.motion_rule {
            MotionRule::Paper => {
                if distance < cfg.static_distance || zcr >= cfg.zero_crossing_rate {
                    MotionState::Static
                } else {
                    MotionState::Moving
                }
            }
            MotionRule::Robust => {
                let r = &cfg.robust;
                let k = r.confidence_sigmas;
                let moving_thr = r.moving_speed.max(bias_speed);
                // Moving: a confidently high constant-velocity speed, or a confidently long
                // net displacement (stop-and-go tracks fit a constant velocity badly).
                let fast =
                    speed - k * speed_sigma > moving_thr && speed * duration >= r.min_displacement;
                let far = displacement - k * displacement_sigma
                    > r.min_displacement.max(bias_displacement + 1.0);
                // Static: both surely small, and no stretch of the track surely elsewhere.
                let slow = speed + k * speed_sigma < r.static_speed + bias_speed;
                let near =
                    displacement + k * displacement_sigma < r.min_displacement + bias_displacement;
                if fast || far {
                    if hops {
                        // It moved, but only across its gaps: a hop along parked cars.
                        MotionState::Undecided
                    } else {
                        MotionState::Moving
                    }
                } else if slow && near && !strayed {
                    MotionState::Static
                } else if p_static >= r.static_lean && p_moving < 0.5 && !strayed {
                    // Leaning static: the moving tests failed, the static ones nearly
                    // passed. (No such lean to moving: a parked car called moving is
                    // smeared along a path, the costlier mistake.)
                    MotionState::Static
                } else {
                    MotionState::Undecided
                }
            }
        }
    };
    MotionEvidence {
        rule: cfg.motion_rule,
        state,
        observations: n,
        duration_s: duration,
        traversed,
        distance,
        zero_crossing_rate: zcr,
        speed,
        speed_sigma,
        ego_speed,
        bias_speed,
        displacement,
        displacement_sigma,
        bias_displacement,
        strayed,
        p_static,
        p_moving,
        within_speed: within.map(|(v, _)| v.norm()),
        hops,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_normal_cdf_matches_its_table() {
        for (z, p) in [
            (0.0, 0.5),
            (1.0, 0.841_344_7),
            (-1.96, 0.024_997_9),
            (3.0, 0.998_650_1),
        ] {
            assert!(
                (normal_cdf(z) - p).abs() < 2e-7,
                "Φ({z}) = {}",
                normal_cdf(z)
            );
        }
        assert_eq!(normal_cdf(f64::INFINITY), 1.0);
        assert_eq!(normal_cdf(f64::NEG_INFINITY), 0.0);
        assert_eq!(normal_cdf(f64::NAN), 0.5);
    }
    use rand_distr::{Distribution, Normal};

    fn cfg(rule: MotionRule) -> RefineConfig {
        RefineConfig {
            motion_rule: rule,
            ..RefineConfig::default()
        }
    }

    /// A track at `p(t)`, observed every frame for `n` frames from an ego car driving
    /// along x at `ego_v`, with monocular noise of σ = `frac` × depth along the ray.
    fn track(
        n: usize,
        p: impl Fn(f64) -> Point2<f64>,
        ego_v: f64,
        frac: f64,
        seed: u64,
    ) -> Vec<GroundObs> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let g = Normal::new(0.0, 1.0).unwrap();
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.1;
                let cam = Point2::new(0.0, ego_v * t);
                let truth = p(t);
                let d = truth - cam;
                let depth = d.norm();
                let e: f64 = g.sample(&mut rng);
                let l: f64 = g.sample(&mut rng);
                let r = d / depth;
                let q = truth + r * (e * frac * depth) + Vector2::new(-r.y, r.x) * (l * 4.0 * frac);
                GroundObs {
                    t,
                    p: q,
                    cam,
                    lidar_sigma: None,
                }
            })
            .collect()
    }

    #[test]
    fn the_paper_rule_counts_crossings_along_the_direction_of_motion() {
        let c = cfg(MotionRule::Paper);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let noise = |rng: &mut rand_chacha::ChaCha8Rng, s: f64| {
            let n = Normal::new(0.0, s).unwrap();
            Vector2::new(n.sample(rng), n.sample(rng))
        };
        for axis in [Vector2::x(), Vector2::y(), Vector2::new(0.6, 0.8)] {
            // 10 m/s along one world axis (or a diagonal), 30 cm position noise: moving.
            let moving: Vec<GroundObs> = (0..30)
                .map(|i| {
                    let t = f64::from(i) * 0.1;
                    GroundObs {
                        t,
                        p: Point2::new(5.0, 20.0) + axis * 10.0 * t + noise(&mut rng, 0.3),
                        cam: Point2::origin(),
                        lidar_sigma: None,
                    }
                })
                .collect();
            let e = classify(&moving, &c);
            assert_eq!(e.state, MotionState::Moving, "{axis:?}: {e:?}");
            assert!(e.zero_crossing_rate < 0.1, "{e:?}");
        }
        // Parked, 1 m position noise: static.
        let parked: Vec<GroundObs> = (0..30)
            .map(|i| GroundObs {
                t: f64::from(i) * 0.1,
                p: Point2::new(5.0, 20.0) + noise(&mut rng, 1.0),
                cam: Point2::origin(),
                lidar_sigma: None,
            })
            .collect();
        let e = classify(&parked, &c);
        assert_eq!(e.state, MotionState::Static, "{e:?}");
        assert!(e.zero_crossing_rate >= 0.4, "{e:?}");
    }

    #[test]
    fn paper_rule_on_hand_made_tracks() {
        let c = cfg(MotionRule::Paper);
        // Parked, small noise: distance below 3 m.
        let parked = track(30, |_| Point2::new(4.0, 20.0), 8.0, 0.0, 1);
        let e = classify(&parked, &c);
        assert_eq!(e.state, MotionState::Static);
        assert!(e.distance < 3.0);
        // Moving straight, exact positions: no zero-crossings.
        let moving = track(30, |t| Point2::new(-3.0, 30.0 - 10.0 * t), 8.0, 0.0, 2);
        let e = classify(&moving, &c);
        assert_eq!((e.state, e.zero_crossing_rate), (MotionState::Moving, 0.0));
        // Parked with outliers: the net distance exceeds 3 m (the last observation is
        // 5 m off) but the velocity flips sign all the time: static by zero-crossings.
        let mut jumpy: Vec<GroundObs> = (0..20)
            .map(|i| GroundObs {
                t: i as f64 * 0.1,
                p: Point2::new(4.0, 20.0 + if i % 2 == 0 { 0.8 } else { -0.8 }),
                cam: Point2::new(0.0, 0.0),
                lidar_sigma: None,
            })
            .collect();
        jumpy[19].p.y += 5.0;
        let e = classify(&jumpy, &c);
        assert!(e.distance > 3.0 && e.zero_crossing_rate >= 0.4, "{e:?}");
        assert_eq!(e.state, MotionState::Static);
        // Short: undecided.
        assert_eq!(classify(&moving[..5], &c).state, MotionState::Undecided);
        // True time gaps: a track seen at frames 0, 5, 10 … moves 1 m per 0.5 s.
        let gappy: Vec<GroundObs> = (0..8)
            .map(|i| GroundObs {
                t: i as f64 * 0.5,
                p: Point2::new(0.0, i as f64),
                cam: Point2::origin(),
                lidar_sigma: None,
            })
            .collect();
        let v = velocity_profile(&gappy);
        assert!(v.iter().all(|s| (s.2 - 2.0).abs() < 1e-12));
    }

    #[test]
    fn robust_rule_on_noisy_monocular_tracks() {
        let c = cfg(MotionRule::Robust);
        let p = cfg(MotionRule::Paper);
        let mut paper_wrong = 0;
        for seed in 0..20 {
            // Parked 25 m ahead, ego passing at 8 m/s, 5 % depth noise.
            let parked = track(40, |_| Point2::new(5.0, 30.0), 8.0, 0.05, seed);
            assert_ne!(
                classify(&parked, &c).state,
                MotionState::Moving,
                "seed {seed}"
            );
            // Moving at 8 m/s alongside, 29 m away on average.
            let moving = track(
                40,
                |t| Point2::new(-3.5, 25.0 + 8.0 * t + 8.0 * t),
                8.0,
                0.05,
                100 + seed,
            );
            let e = classify(&moving, &c);
            assert_eq!(e.state, MotionState::Moving, "seed {seed}: {e:?}");
            if classify(&moving, &p).state != MotionState::Moving {
                paper_wrong += 1;
            }
            // Moving in a curve.
            let curve = track(
                40,
                |t| {
                    Point2::new(
                        10.0 * (0.4 * t).sin() * 5.0,
                        20.0 + 30.0 * (1.0 - (0.4 * t).cos()),
                    )
                },
                0.0,
                0.05,
                200 + seed,
            );
            assert_eq!(
                classify(&curve, &c).state,
                MotionState::Moving,
                "seed {seed}"
            );
            // Stop and go: 2 s at 7 m/s, 2 s standing, 2 s at 7 m/s.
            let sg = track(
                60,
                |t| Point2::new(3.5, 15.0 + 7.0 * t.min(2.0) + 7.0 * (t - 4.0).max(0.0)),
                0.0,
                0.05,
                300 + seed,
            );
            assert_eq!(classify(&sg, &c).state, MotionState::Moving, "seed {seed}");
        }
        // The paper's zero-crossing test calls most of the noisy moving cars static.
        assert!(paper_wrong >= 10, "{paper_wrong}");
        // Parked, clean: static with a tight speed.
        let clean = track(40, |_| Point2::new(5.0, 30.0), 8.0, 0.01, 7);
        let e = classify(&clean, &c);
        assert_eq!(e.state, MotionState::Static, "{e:?}");
        // Short tracks stay undecided.
        assert_eq!(classify(&clean[..5], &c).state, MotionState::Undecided);
    }

    #[test]
    fn lidar_sigma_weighs_fitted_positions_by_their_own_noise() {
        let c = cfg(MotionRule::Robust);
        let fitted = |obs: Vec<GroundObs>, s: f64| -> Vec<GroundObs> {
            obs.into_iter()
                .map(|o| GroundObs {
                    lidar_sigma: Some(s),
                    ..o
                })
                .collect()
        };
        // A slow car (2 m/s for 4 s, 45 m ahead of a parked ego car), positions 10 cm off:
        // lidar-accurate, its speed is sure; read with the monocular σ (2.5 m) it is not.
        let slow = track(40, |t| Point2::new(2.0, 45.0 + 2.0 * t), 0.0, 0.0, 9);
        let slow: Vec<GroundObs> = slow
            .into_iter()
            .enumerate()
            .map(|(i, o)| GroundObs {
                p: o.p + Vector2::new(0.0, 0.1 * (i as f64 * 2.3).sin()),
                ..o
            })
            .collect();
        let mono = classify(&slow, &c);
        let lidar = classify(&fitted(slow, 0.1), &c);
        assert!(
            lidar.speed_sigma < 0.2 * mono.speed_sigma,
            "{lidar:?} vs {mono:?}"
        );
        assert_eq!(lidar.state, MotionState::Moving, "{lidar:?}");
    }

    #[test]
    fn a_car_that_stood_only_part_of_the_time_is_not_static() {
        let c = cfg(MotionRule::Robust);
        let lidar = |obs: Vec<GroundObs>| -> Vec<GroundObs> {
            obs.into_iter()
                .map(|o| GroundObs {
                    lidar_sigma: Some(0.3),
                    ..o
                })
                .collect()
        };
        // Drives 3 m in its first second, then stands for five (lidar-fitted positions,
        // 20 m ahead of a parked ego car): speed and net displacement look static.
        let stop = |t: f64| Point2::new(2.0, 20.0 + 3.0 * t.min(1.0));
        let stop_and_go = lidar(track(60, stop, 0.0, 0.0, 3));
        let e = classify(&stop_and_go, &c);
        assert!(e.strayed, "{e:?}");
        assert_eq!(e.state, MotionState::Undecided, "{e:?}");
        // Parked, with one position fitted 4 m off: still static.
        let mut parked = lidar(track(60, |_| Point2::new(2.0, 20.0), 0.0, 0.0, 4));
        parked[30].p.y += 4.0;
        let e = classify(&parked, &c);
        assert!(!e.strayed, "{e:?}");
        assert_eq!(e.state, MotionState::Static, "{e:?}");
    }

    #[test]
    fn a_track_that_moves_only_across_its_gaps_hops_and_is_not_moving() {
        let c = cfg(MotionRule::Robust);
        // Runs of 8 frames seen, 5 missed (frames 0–7, 13–20, …).
        let seen = |i: usize| i % 13 < 8;
        let gappy = |obs: Vec<GroundObs>| -> Vec<GroundObs> {
            obs.into_iter()
                .enumerate()
                .filter(|(i, _)| seen(*i))
                .map(|(_, o)| o)
                .collect()
        };
        let mut hopped = 0;
        for seed in 0..20 {
            // Cars parked 6 m apart along the kerb, 4 m to the side; the track holds one
            // through each run and takes the next one after each gap. The ego drives by at
            // 8 m/s; 4 % depth noise.
            let row = |t: f64| Point2::new(4.0, 30.0 + 6.0 * ((t / 1.3).floor()));
            let hop = gappy(track(65, row, 8.0, 0.04, 400 + seed));
            let e = classify(&hop, &c);
            assert_ne!(e.state, MotionState::Moving, "seed {seed}: {e:?}");
            hopped += usize::from(e.hops);
            // The same gaps on a car driving at 4 m/s: moving.
            let car = |t: f64| Point2::new(4.0, 30.0 + 4.0 * t);
            let e = classify(&gappy(track(65, car, 8.0, 0.04, 500 + seed)), &c);
            assert!(!e.hops, "seed {seed}: {e:?}");
            assert_eq!(e.state, MotionState::Moving, "seed {seed}: {e:?}");
        }
        assert!(hopped >= 18, "{hopped} of 20");
        // The test off: the hopping track is moving.
        let off = RefineConfig {
            robust: crate::pipeline::config::RobustRuleConfig {
                hop_chi2: 0.0,
                ..crate::pipeline::config::RobustRuleConfig::default()
            },
            ..c.clone()
        };
        let row = |t: f64| Point2::new(4.0, 30.0 + 6.0 * ((t / 1.3).floor()));
        let e = classify(&gappy(track(65, row, 8.0, 0.04, 400)), &off);
        assert_eq!(e.state, MotionState::Moving, "{e:?}");
        // Without gaps there are no runs to compare: never a hop.
        let moving = track(40, |t| Point2::new(4.0, 30.0 + 4.0 * t), 8.0, 0.04, 9);
        assert_eq!(
            within_run_velocity(&moving, &c).map(|w| w.0.norm() > 3.0),
            Some(true)
        );
        assert!(!classify(&moving, &c).hops);
    }
}
