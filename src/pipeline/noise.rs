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
    /// The 2D boxes' range noise ([`estimate_box2d`]), where it was estimated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub box2d: Option<Box2dNoise>,
}

/// The per-frame noise of the range a detection's 2D box gives (σ of ln(s·r), [`WorldDet::range_2d`]):
/// `√((√2 σ_px / h)² + σ_rel²)` for a box `h` pixels high — its edges' pixel σ, and
/// what moves with neither (the detector's box height, the projection's shape), as
/// estimated, times [`MARGIN`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Box2dNoise {
    /// σ of a 2D box edge (pixels).
    pub sigma_px: f64,
    /// The relative part.
    pub sigma_rel: f64,
    /// Second differences it was estimated from.
    pub samples: usize,
}

impl Box2dNoise {
    /// The relative σ of the range of a 2D box `h` pixels high.
    pub fn sigma(&self, h: f64) -> f64 {
        ((std::f64::consts::SQRT_2 * self.sigma_px / h.max(1.0)).powi(2) + self.sigma_rel.powi(2))
            .sqrt()
    }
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

/// Every run of three detections of one track on consecutive frames.
fn consecutive_triples<'d, 'a>(
    dets: &'d [WorldDet<'a>],
    tracks: &'d [TrackOut],
) -> impl Iterator<Item = [&'d WorldDet<'a>; 3]> {
    tracks.iter().flat_map(move |t| {
        t.dets.windows(3).filter_map(move |w| {
            let (a, b, c) = (&dets[w[0]], &dets[w[1]], &dets[w[2]]);
            (b.frame == a.frame + 1 && c.frame == b.frame + 1).then_some([a, b, c])
        })
    })
}

/// The second differences of every run of three consecutive frames in `tracks`
/// (monocular detections only: lidar-fitted positions have their own σ).
fn samples(dets: &[WorldDet<'_>], tracks: &[TrackOut]) -> Vec<Sample> {
    let g = |d: &WorldDet| Point2::new(d.p.x, d.p.z);
    let mut out = Vec::new();
    for [a, b, c] in consecutive_triples(dets, tracks) {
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

/// `fit` of `all`, refitted without the samples `keep` rejects under the last fit until
/// none more drop out (at most 8 rounds, never below [`MIN_SAMPLES`]).
fn trimmed_fit<S: Copy, F>(all: &[S], fit: impl Fn(&[S]) -> F, keep: impl Fn(&S, &F) -> bool) -> F {
    let mut kept = all.to_vec();
    let mut f = fit(&kept);
    for _ in 0..8 {
        let next: Vec<S> = all.iter().filter(|x| keep(x, &f)).copied().collect();
        if next.len() == kept.len() || next.len() < MIN_SAMPLES {
            break;
        }
        kept = next;
        f = fit(&kept);
    }
    f
}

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
    let ((m, f), lat) = trimmed_fit(
        &all,
        |kept| (fit_ray(kept), fit_lateral(kept)),
        |x, &((m, f), lat)| {
            x.along.abs() <= TRIM_SIGMAS * (m + f * x.depth) && x.across.abs() <= TRIM_SIGMAS * lat
        },
    );
    Some(NoiseEstimate {
        sigma_ray_min: MARGIN * m,
        sigma_ray_frac: MARGIN * f,
        sigma_lateral: MARGIN * lat,
        samples: all.len(),
        box2d: None,
    })
}

/// The height (pixels) of the 2D box a range factor `(s, σ_s)` was read from, its σ having
/// been computed at edge σ `px` (σ_s / s = √2 px / h).
pub fn box_height((s, ss): (f64, f64), px: f64) -> f64 {
    std::f64::consts::SQRT_2 * px / (ss / s)
}

/// Floors of the 2D noise: half a pixel, and half a per cent.
const FLOOR_PX: f64 = 0.5;
const FLOOR_REL: f64 = 0.005;

/// One second difference of the 2D boxes' log range: `ln Rᵢ − (ln Rᵢ₋₁ + ln Rᵢ₊₁)/2`, and
/// the three boxes' heights (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample2d {
    r: f64,
    h: [f64; 3],
}

impl Sample2d {
    /// Its σ under edge σ `px` and relative σ `rel`: σᵢ² + (σᵢ₋₁² + σᵢ₊₁²)/4.
    fn sigma(&self, px: f64, rel: f64) -> f64 {
        let v = |h: f64| (std::f64::consts::SQRT_2 * px / h).powi(2) + rel * rel;
        (v(self.h[1]) + (v(self.h[0]) + v(self.h[2])) / 4.0).sqrt()
    }
}

/// The second differences of the 2D boxes' log range over every run of three consecutive
/// frames in `tracks`; `px` is the edge σ the detections' `range_2d` σ were computed
/// with (σ_s / s = √2 px / h gives back each box's height).
fn samples_2d(dets: &[WorldDet<'_>], tracks: &[TrackOut], px: f64) -> Vec<Sample2d> {
    let range = |d: &WorldDet| -> Option<(f64, f64)> {
        let (s, ss) = d.range_2d?;
        let r = (Point2::new(d.p.x, d.p.z) - d.cam).norm();
        (r > 0.5 && s > 0.0 && ss > 0.0).then(|| ((s * r).ln(), box_height((s, ss), px)))
    };
    let mut out = Vec::new();
    for [a, b, c] in consecutive_triples(dets, tracks) {
        let (Some(ra), Some(rb), Some(rc)) = (range(a), range(b), range(c)) else {
            continue;
        };
        out.push(Sample2d {
            r: rb.0 - (ra.0 + rc.0) / 2.0,
            h: [ra.1, rb.1, rc.1],
        });
    }
    out
}

/// (σ_px, σ_rel) minimising Σ ln σᵢ + ρ(rᵢ/σᵢ) over log grids (σ_px from its floor to
/// 20 px, σ_rel from its floor to 0.3).
fn fit_2d(s: &[Sample2d]) -> (f64, f64) {
    let cost = |px: f64, rel: f64| -> f64 {
        s.iter()
            .map(|x| {
                let sg = x.sigma(px, rel);
                sg.ln() + huber(x.r / sg)
            })
            .sum()
    };
    let mut best = (f64::INFINITY, FLOOR_PX, FLOOR_REL);
    for px in grid(FLOOR_PX, 20.0, 24) {
        for rel in grid(FLOOR_REL, 0.3, 24) {
            let c = cost(px, rel);
            if c < best.0 {
                best = (c, px, rel);
            }
        }
    }
    best.1 = best.1.max(FLOOR_PX);
    (best.1, best.2)
}

/// Estimates the 2D boxes' range noise from the second differences of `tracks` (a first
/// pass), the detections' `range_2d` σ having been computed with edge σ `px`; `None`
/// with fewer than [`MIN_SAMPLES`] or without 2D boxes. Trimmed at [`TRIM_SIGMAS`] as
/// [`estimate`] is, then widened by [`MARGIN`].
pub fn estimate_box2d(dets: &[WorldDet<'_>], tracks: &[TrackOut], px: f64) -> Option<Box2dNoise> {
    if px <= 0.0 {
        return None;
    }
    let all = samples_2d(dets, tracks, px);
    if all.len() < MIN_SAMPLES {
        return None;
    }
    let (p, rel) = trimmed_fit(&all, fit_2d, |x, &(p, rel)| {
        x.r.abs() <= TRIM_SIGMAS * x.sigma(p, rel)
    });
    Some(Box2dNoise {
        sigma_px: MARGIN * p,
        sigma_rel: MARGIN * rel,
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

    /// 2D ranges on [`noisy_tracks`]: each box `h` = 721 × 1.5 / range pixels high, its
    /// 2D range the true range times e^ε, ε ~ N(0, (√2 px / h)² + rel²), its `range_2d` σ
    /// computed at 3 px (s = the 2D range / the detected 3D range).
    fn with_2d(dets: &mut [WorldDet<'static>], tracks: &[TrackOut], px: f64, rel: f64) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let n01 = Normal::new(0.0, 1.0).unwrap();
        for (k, t) in tracks.iter().enumerate() {
            for (f, &i) in t.dets.iter().enumerate() {
                let (k, f) = (k as f64, f as f64);
                let truth = Vector2::new(-6.0 + k + 0.03 * f, 10.0 + 5.0 * k + 0.08 * f).norm();
                let d = &mut dets[i];
                let r = (Point2::new(d.p.x, d.p.z) - d.cam).norm();
                let h = 721.0 * 1.5 / truth;
                let sd = ((std::f64::consts::SQRT_2 * px / h).powi(2) + rel * rel).sqrt();
                let s = truth * (sd * n01.sample(&mut rng)).exp() / r;
                d.range_2d = Some((s, s * std::f64::consts::SQRT_2 * 3.0 / h));
            }
        }
    }

    #[test]
    fn the_2d_boxes_noise_is_estimated_in_pixels_and_in_proportion() {
        for (px, rel) in [(2.0, 0.04), (5.0, 0.02), (1.0, 0.08)] {
            let (mut dets, tracks) = noisy_tracks(0.3, 0.05, 0.3, 11);
            with_2d(&mut dets, &tracks, px, rel);
            let b = estimate_box2d(&dets, &tracks, 3.0).expect("enough samples");
            // The σ of a 40 px and of a 20 px box within 15 % of the truth.
            for h in [20.0, 40.0] {
                let want = ((std::f64::consts::SQRT_2 * px / h).powi(2) + rel * rel).sqrt();
                let got = b.sigma(h) / MARGIN;
                assert!(
                    (got - want).abs() / want < 0.15,
                    "{b:?} at {h} px: {got} for {want}"
                );
            }
        }
        // Without 2D boxes, or without an edge σ to read their heights by: none.
        let (dets, tracks) = noisy_tracks(0.3, 0.05, 0.3, 11);
        assert_eq!(estimate_box2d(&dets, &tracks, 3.0), None);
        let (mut dets, tracks) = noisy_tracks(0.3, 0.05, 0.3, 11);
        with_2d(&mut dets, &tracks, 2.0, 0.04);
        assert_eq!(estimate_box2d(&dets, &tracks, 0.0), None);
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
