//! The detector's own position noise, estimated from its tracks. A monocular detector's
//! depth error grows with range (σ_ray = σ_min + f·depth along the viewing ray, σ_lat
//! across it); a lidar detector's is a few centimetres at any range. Set wrong, the
//! tracker's gate is metres wide for a lidar detector (tracks hop between neighbours) or
//! too tight for a monocular one (tracks break). The estimate reads the frame-to-frame
//! scatter of the positions a first tracking pass chains together: for three consecutive
//! frames of a track, the second difference `r = pᵢ − (pᵢ₋₁ + pᵢ₊₁)/2` has no part of a
//! constant velocity, of a per-car depth bias, or of a slow drift, and has the covariance
//! `Σᵢ + (Σᵢ₋₁ + Σᵢ₊₁)/4` of the per-frame noise (docs/method.md, the detector's noise).

use super::track::{TrackOut, WorldDet};
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

/// The per-frame position noise of monocular detections (the tracker's
/// `sigma_ray_min`, `sigma_ray_frac`, `sigma_lateral`), as estimated, times [`MARGIN`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseEstimate {
    /// σ along the viewing ray, constant part (m).
    pub sigma_ray_min: f64,
    /// σ along the viewing ray per metre of depth.
    pub sigma_ray_frac: f64,
    /// σ across the viewing ray (m).
    pub sigma_lateral: f64,
    /// Second differences it was estimated from.
    pub samples: usize,
}

/// Fewer second differences than this leave the configured noise as it is.
pub const MIN_SAMPLES: usize = 50;
/// The estimate's floors: what ego poses and box centres carry whatever the detector
/// (metres, and per metre of depth). A σ below them would make one pose error break a
/// track.
pub const FLOOR_MIN_M: f64 = 0.2;
/// Floor of the depth-proportional part.
pub const FLOOR_FRAC: f64 = 0.01;
/// Floor of the lateral σ (m).
pub const FLOOR_LATERAL_M: f64 = 0.2;
/// The σ the tracker and the motion rule use are the estimate's times this: a gate a
/// little wider than the noise leaves room for what the constant-velocity prediction
/// misses. Chosen on the tune split (sequences 0000–0010; 1.0, 1.25 and 1.5 tried: 1.0
/// split per-frame-noise cars into 1.23 tracks each against 1.14 at 1.5).
pub const MARGIN: f64 = 1.5;
/// Huber's k of the robust scale fits (an association error or a heavy-tailed outlier
/// weighs linearly, not quadratically).
const HUBER_K: f64 = 2.5;

/// One second difference: depth of the middle detection and the residual's components
/// along and across its viewing ray, each divided by √1.5 (the variance of
/// `pᵢ − (pᵢ₋₁ + pᵢ₊₁)/2` for equal per-frame σ is 1.5 σ²).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    depth: f64,
    along: f64,
    across: f64,
}

/// The second differences of every run of three consecutive frames in `tracks`
/// (monocular detections only: lidar-fitted positions have their own σ).
fn samples(dets: &[WorldDet<'_>], tracks: &[TrackOut]) -> Vec<Sample> {
    let g = |d: &WorldDet| Point2::new(d.p.x, d.p.z);
    let mut out = Vec::new();
    for t in tracks {
        for w in t.dets.windows(3) {
            let (a, b, c) = (&dets[w[0]], &dets[w[1]], &dets[w[2]]);
            if b.frame != a.frame + 1 || c.frame != b.frame + 1 {
                continue;
            }
            if a.lidar_sigma.is_some() || b.lidar_sigma.is_some() || c.lidar_sigma.is_some() {
                continue;
            }
            let mid = g(b);
            let r: Vector2<f64> = mid - Point2::from((g(a).coords + g(c).coords) / 2.0);
            let ray = mid - b.cam;
            let depth = ray.norm();
            if depth < 0.5 {
                continue;
            }
            let u = ray / depth;
            let s = 1.5f64.sqrt();
            out.push(Sample {
                depth,
                along: r.dot(&u) / s,
                across: (r.x * u.y - r.y * u.x) / s,
            });
        }
    }
    out
}

/// Huber's ρ.
fn huber(z: f64) -> f64 {
    let a = z.abs();
    if a <= HUBER_K {
        0.5 * a * a
    } else {
        HUBER_K * (a - 0.5 * HUBER_K)
    }
}

/// The robust negative log-likelihood of residuals `r` with σ `s` each: Σ ln s + ρ(r/s).
fn cost(samples: &[Sample], sigma: impl Fn(&Sample) -> f64, r: impl Fn(&Sample) -> f64) -> f64 {
    samples
        .iter()
        .map(|x| {
            let s = sigma(x);
            s.ln() + huber(r(x) / s)
        })
        .sum()
}

/// A log-spaced grid from `lo` to `hi`, `n` values.
fn grid(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f64> + Clone {
    (0..n).map(move |k| lo * (hi / lo).powf(k as f64 / (n - 1) as f64))
}

/// σ_ray(d) = σ_min + f·d minimising Σ ln σ_ray(dᵢ) + ρ(rᵢ/σ_ray(dᵢ)) over a log grid
/// (σ_min from its floor to 3 m, f from its floor to 0.2), refined by a finer grid around
/// the best.
fn fit_ray(s: &[Sample]) -> (f64, f64) {
    let along = |x: &Sample| x.along;
    let ray_cost = |m: f64, f: f64| cost(s, |x| m + f * x.depth, along);
    let mut best = (f64::INFINITY, FLOOR_MIN_M, FLOOR_FRAC);
    for m in grid(FLOOR_MIN_M, 3.0, 24) {
        for f in grid(FLOOR_FRAC, 0.2, 24) {
            let c = ray_cost(m, f);
            if c < best.0 {
                best = (c, m, f);
            }
        }
    }
    // One finer pass: the coarse grid's step either side.
    let (_, m0, f0) = best;
    for m in grid(m0 / 1.16, m0 * 1.16, 9) {
        for f in grid(f0 / 1.17, f0 * 1.17, 9) {
            let (m, f) = (m.max(FLOOR_MIN_M), f.max(FLOOR_FRAC));
            let c = ray_cost(m, f);
            if c < best.0 {
                best = (c, m, f);
            }
        }
    }
    (best.1, best.2)
}

/// The constant σ_lat minimising Σ ln σ + ρ(rᵢ/σ) (a log grid from its floor to 3 m).
fn fit_lateral(s: &[Sample]) -> f64 {
    grid(FLOOR_LATERAL_M, 3.0, 200)
        .map(|l| (cost(s, |_| l, |x| x.across), l))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map_or(FLOOR_LATERAL_M, |x| x.1)
}

/// Samples beyond this many σ of the last fit are another car's position, not noise, and
/// are left out of the next (Huber's linear tail alone still lets a 20 m hop widen σ).
const TRIM_SIGMAS: f64 = 3.0;

/// Estimates the monocular detections' per-frame noise from the second differences of
/// `tracks` (a first pass by position). `None` with fewer than [`MIN_SAMPLES`].
///
/// [`fit_ray`] and [`fit_lateral`], refitted without the samples beyond [`TRIM_SIGMAS`]
/// of the last fit until none more drop out (at most 8 rounds); each σ is held at its
/// floor at least, then widened by [`MARGIN`].
pub fn estimate(dets: &[WorldDet<'_>], tracks: &[TrackOut]) -> Option<NoiseEstimate> {
    let all = samples(dets, tracks);
    if all.len() < MIN_SAMPLES {
        return None;
    }
    let mut kept = all.clone();
    let ((mut m, mut f), mut lat) = (fit_ray(&kept), fit_lateral(&kept));
    for _ in 0..8 {
        let next: Vec<Sample> = all
            .iter()
            .filter(|x| {
                x.along.abs() <= TRIM_SIGMAS * (m + f * x.depth)
                    && x.across.abs() <= TRIM_SIGMAS * lat
            })
            .copied()
            .collect();
        if next.len() == kept.len() || next.len() < MIN_SAMPLES {
            break;
        }
        kept = next;
        (m, f) = fit_ray(&kept);
        lat = fit_lateral(&kept);
    }
    Some(NoiseEstimate {
        sigma_ray_min: MARGIN * m,
        sigma_ray_frac: MARGIN * f,
        sigma_lateral: MARGIN * lat,
        samples: all.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// Straight tracks at depths 10–60 m seen from a camera at the origin, with per-frame
    /// noise σ_min + f·depth along the ray and `lat` across it.
    fn noisy_tracks(
        min: f64,
        frac: f64,
        lat: f64,
        seed: u64,
    ) -> (Vec<WorldDet<'static>>, Vec<TrackOut>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let n01 = Normal::new(0.0, 1.0).unwrap();
        let mut dets = Vec::new();
        let mut tracks = Vec::new();
        for k in 0..12u32 {
            let depth0 = 10.0 + 5.0 * f64::from(k);
            let x0 = -6.0 + f64::from(k);
            let mut t = TrackOut {
                id: k,
                dets: Vec::new(),
            };
            for f in 0..30u32 {
                let p = Point2::new(
                    x0 + 0.3 * f64::from(f) * 0.1,
                    depth0 + 0.8 * f64::from(f) * 0.1,
                );
                let u = p.coords / p.coords.norm();
                let v = Vector2::new(-u.y, u.x);
                let s_ray = min + frac * p.coords.norm();
                let q = p + u * s_ray * n01.sample(&mut rng) + v * lat * n01.sample(&mut rng);
                t.dets.push(dets.len());
                dets.push(WorldDet {
                    frame: f,
                    p: Point3::new(q.x, 1.5, q.y),
                    yaw: 0.0,
                    lwh: [4.0, 1.7, 1.5],
                    cam: Point2::origin(),
                    lidar_sigma: None,
                    code: &[],
                    range_2d: None,
                });
            }
            tracks.push(t);
        }
        (dets, tracks)
    }

    #[test]
    fn the_estimate_finds_a_monocular_noise_and_floors_a_lidar_one() {
        let at = |m: f64, f: f64| m + f * 35.0;
        let rel = |a: f64, b: f64| (a - b).abs() / b;
        for (min, frac, lat) in [(0.3, 0.05, 0.3), (0.5, 0.02, 0.4), (0.25, 0.03, 0.25)] {
            let (dets, tracks) = noisy_tracks(min, frac, lat, 7);
            let e = estimate(&dets, &tracks).expect("enough samples");
            // σ_ray at 35 m (the tracks' middle depth) within 15 %, σ_lat within 15 %.
            assert!(
                rel(
                    at(e.sigma_ray_min, e.sigma_ray_frac) / MARGIN,
                    at(min, frac)
                ) < 0.15,
                "{e:?} for {min} + {frac}·d"
            );
            assert!(
                rel(e.sigma_lateral / MARGIN, lat) < 0.15,
                "{e:?} for lateral {lat}"
            );
            assert_eq!(e.samples, 12 * 28);
        }
        // A lidar detector's few centimetres: the floors (times the margin).
        let (dets, tracks) = noisy_tracks(0.05, 0.001, 0.05, 7);
        let e = estimate(&dets, &tracks).unwrap();
        assert!(rel(e.sigma_ray_min, MARGIN * FLOOR_MIN_M) < 1e-9, "{e:?}");
        assert!(rel(e.sigma_ray_frac, MARGIN * FLOOR_FRAC) < 1e-9, "{e:?}");
        assert!(
            rel(e.sigma_lateral, MARGIN * FLOOR_LATERAL_M) < 1e-9,
            "{e:?}"
        );
    }

    #[test]
    fn outliers_and_gaps_do_not_move_it_much() {
        let (mut dets, mut tracks) = noisy_tracks(0.3, 0.05, 0.3, 9);
        // Every 20th position 20 m off (a hop to another car; 5 % of the positions, 15 %
        // of the second differences).
        for (i, d) in dets.iter_mut().enumerate() {
            if i % 20 == 0 {
                d.p.z += 20.0;
            }
        }
        let e = estimate(&dets, &tracks).unwrap();
        let at35 = (e.sigma_ray_min + e.sigma_ray_frac * 35.0) / MARGIN;
        assert!((at35 - 2.05).abs() / 2.05 < 0.15, "{e:?}");
        // Frames that do not follow each other give no samples.
        for t in &mut tracks {
            t.dets.retain(|&k| dets[k].frame % 2 == 0);
        }
        assert!(estimate(&dets, &tracks).is_none());
    }
}
