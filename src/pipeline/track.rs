//! An AB3DMOT-style tracker in the world frame (frame 0's camera, ego-motion removed): a
//! constant-velocity Kalman filter on (x, y, z, yaw, l, w, h, vx, vy, vz), Hungarian
//! association (pathfinding's Kuhn–Munkres) on the Mahalanobis distance in the ground
//! plane with a χ² gate (plus the shape codes' distance and gate, where the detector
//! gives codes: see [`CodeSigma`]), birth after `min_hits`, death after `max_age` misses,
//! yaw flips by π undone before the update. Monocular positions are far noisier along the
//! viewing ray than across it, so the measurement covariance is ray-aligned and grows with
//! depth.

use super::config::{CodeSigma, TrackerConfig};
use super::motion::ray_covariance;
use crate::geometry::angle_diff;
use nalgebra::{Point2, SMatrix, SVector};
use std::f64::consts::PI;

type S10 = SVector<f64, 10>;
type M10 = SMatrix<f64, 10, 10>;
type M7x10 = SMatrix<f64, 7, 10>;
type M7 = SMatrix<f64, 7, 7>;

/// One detection as the tracker sees it (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldDet<'a> {
    /// Frame index.
    pub frame: u32,
    /// Bottom centre, world (x right, y down, z forward of frame 0's camera).
    pub p: nalgebra::Point3<f64>,
    /// World yaw.
    pub yaw: f64,
    /// Length, width, height.
    pub lwh: [f64; 3],
    /// The camera's world ground position (x, z) at that frame.
    pub cam: Point2<f64>,
    /// The ground-plane σ of a position fitted to lidar (isotropic, metres); `None` for a
    /// monocular position, whose covariance is ray-aligned and grows with depth.
    pub lidar_sigma: Option<f64>,
    /// The detector's shape code (empty: none). With `code_sigma` set, a detection whose
    /// code is surely not the track's (another car's) is not associated with it.
    pub code: &'a [f64],
    /// What the 2D box says of the range: the factor `s` by which the box moved along its
    /// viewing ray projects to the detected 2D box's height, and σ of `s` (`None`: no
    /// usable 2D box). A monocular detector's 2D box is accurate where its depth is not,
    /// and carries none of its per-car depth bias.
    pub range_2d: Option<(f64, f64)>,
}

impl WorldDet<'_> {
    /// The ground position the 2D box implies (`p` moved along the ray by `s`), and its
    /// covariance (σ `s`·range along the ray, `sigma_lateral` across); `None` without one.
    pub fn ground_2d(&self, sigma_lateral: f64) -> Option<(Point2<f64>, nalgebra::Matrix2<f64>)> {
        let (s, ss) = self.range_2d?;
        let p = Point2::new(self.p.x, self.p.z);
        let q = self.cam + (p - self.cam) * s;
        let range = (q - self.cam).norm().max(0.5);
        let r = (q - self.cam) / range;
        let rr = r * r.transpose();
        let along = ss / s.max(1e-3) * range;
        let c = rr * along * along
            + (nalgebra::Matrix2::identity() - rr) * sigma_lateral * sigma_lateral;
        Some((q, c))
    }
}

/// A finished track: its id and the indices of its detections (time order).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackOut {
    /// Track id (0, 1, … in order of confirmation).
    pub id: u32,
    /// Indices into the detection list.
    pub dets: Vec<usize>,
}

struct Live {
    x: S10,
    p: M10,
    last_frame: u32,
    hits: u32,
    id: Option<u32>,
    dets: Vec<usize>,
    /// Σ of its detections' shape codes, and how many there were.
    code_sum: Vec<f64>,
    codes: usize,
    /// Σ ln s and Σ (σ_s / s)² of its detections' 2D-box range factors
    /// ([`WorldDet::range_2d`]), and how many there were.
    ratio: (f64, f64, usize),
}

fn measurement(d: &WorldDet, yaw: f64) -> SVector<f64, 7> {
    SVector::<f64, 7>::from_column_slice(&[d.p.x, d.p.y, d.p.z, yaw, d.lwh[0], d.lwh[1], d.lwh[2]])
}

/// A detection's ground-plane (x, z) covariance: isotropic for a lidar fit, else
/// ray-aligned and growing with depth.
pub(super) fn ground_cov(d: &WorldDet, cfg: &TrackerConfig) -> nalgebra::Matrix2<f64> {
    match d.lidar_sigma {
        Some(s) => nalgebra::Matrix2::identity() * s * s,
        None => ray_covariance(
            Point2::new(d.p.x, d.p.z),
            d.cam,
            cfg.sigma_ray_frac,
            cfg.sigma_ray_min,
            cfg.sigma_lateral,
        ),
    }
}

/// Tracks in order of their ids (a stable sort: tracks sharing an id keep their order),
/// renumbered 0, 1, …: what splitting and linking leave.
pub(super) fn renumbered(mut tracks: Vec<TrackOut>) -> Vec<TrackOut> {
    tracks.sort_by_key(|t| t.id);
    for (k, t) in tracks.iter_mut().enumerate() {
        t.id = k as u32;
    }
    tracks
}

/// Whether two mean shape codes (of `na` and `nb` codes, σ per component) may be one
/// car's: Σ (a − b)² / (σ² (1/na + 1/nb)) under the 99.9 % χ² gate; true without codes of
/// one length on both sides.
pub(super) fn code_gate(a: &[f64], na: usize, b: &[f64], nb: usize, sigma: f64) -> bool {
    if a.is_empty() || a.len() != b.len() || na == 0 || nb == 0 {
        return true;
    }
    let scale = sigma * sigma * (1.0 / na as f64 + 1.0 / nb as f64);
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / scale;
    d < chi2_999(a.len())
}

fn meas_cov(d: &WorldDet, cfg: &TrackerConfig) -> M7 {
    let g = ground_cov(d, cfg);
    let mut r = M7::zeros();
    r[(0, 0)] = g[(0, 0)];
    r[(0, 2)] = g[(0, 1)];
    r[(2, 0)] = g[(1, 0)];
    r[(2, 2)] = g[(1, 1)];
    r[(1, 1)] = 0.2f64.powi(2);
    r[(3, 3)] = 0.35f64.powi(2);
    for k in 4..7 {
        r[(k, k)] = 0.3f64.powi(2);
    }
    r
}

fn h() -> M7x10 {
    let mut h = M7x10::zeros();
    for k in 0..7 {
        h[(k, k)] = 1.0;
    }
    h
}

impl Live {
    fn new(d: &WorldDet, idx: usize, cfg: &TrackerConfig) -> Self {
        let mut x = S10::zeros();
        x.fixed_rows_mut::<7>(0).copy_from(&measurement(d, d.yaw));
        let mut p = M10::zeros();
        p.fixed_view_mut::<7, 7>(0, 0).copy_from(&meas_cov(d, cfg));
        for k in 7..10 {
            p[(k, k)] = 10.0f64.powi(2);
        }
        p[(8, 8)] = 0.5;
        Self {
            x,
            p,
            last_frame: d.frame,
            hits: 1,
            id: None,
            dets: vec![idx],
            code_sum: d.code.to_vec(),
            codes: usize::from(!d.code.is_empty()),
            ratio: (0.0, 0.0, 0),
        }
        .with_ratio(d)
    }

    fn with_ratio(mut self, d: &WorldDet) -> Self {
        self.add_ratio(d);
        self
    }

    /// Adds a detection's 2D-box range factor.
    fn add_ratio(&mut self, d: &WorldDet) {
        if let Some((s, ss)) = d.range_2d {
            self.ratio.0 += s.ln();
            self.ratio.1 += (ss / s).powi(2);
            self.ratio.2 += 1;
        }
    }

    /// Squared distance (1 dof) of the range a detection's 2D box gives to the range the
    /// track's prediction gives it: the detection's `s` × its 3D range against the
    /// track's mean factor × its predicted range (both at the detection's frame). The
    /// 2D box's range carries neither the depth head's per-frame error nor its per-car
    /// bias (the track's mean factor absorbs the car's), so a car further along the same
    /// ray — the next car of a parked row, where the track's own car was missed — shows
    /// as a jump in range the 3D depth, metres uncertain, hides. `None` without factors
    /// on both sides.
    fn range_distance(&self, x: &S10, p: &M10, d: &WorldDet, cfg: &TrackerConfig) -> Option<f64> {
        let (s, ss) = d.range_2d?;
        let (sum, var_sum, n) = self.ratio;
        if n == 0 {
            return None;
        }
        let n = n as f64;
        let det_range = (Point2::new(d.p.x, d.p.z) - d.cam).norm().max(0.5);
        let ray = nalgebra::Vector2::new(x[0] - d.cam.x, x[2] - d.cam.y);
        let pred_range = ray.norm().max(0.5);
        let u = ray / pred_range;
        let pxz = nalgebra::Matrix2::new(p[(0, 0)], p[(0, 2)], p[(2, 0)], p[(2, 2)]);
        let var_pred = (u.transpose() * pxz * u)[(0, 0)].max(0.0) / pred_range.powi(2);
        // Each of the track's factors: its 2D edges' σ and its 3D depth's per-frame σ.
        let per_frame_factor = var_sum / n + cfg.sigma_ray_frac.powi(2) + RATIO_SLACK.powi(2);
        let var = (ss / s).powi(2) + RATIO_SLACK.powi(2) + per_frame_factor / n + var_pred;
        // ln(s·r_det) − ln(r̄·r_pred): the 2D box's range against the track's.
        let innovation = (s * det_range).ln() - (sum / n + pred_range.ln());
        Some(innovation.powi(2) / var)
    }

    /// Squared Mahalanobis distance of a detection's shape code to the mean of the track's,
    /// each code σ per component: Σ (c − c̄)² / (σ² (1 + 1/n)). `None` without codes (of
    /// one length) on both sides.
    fn code_distance(&self, d: &WorldDet, sigma: f64) -> Option<f64> {
        if self.codes == 0 || d.code.is_empty() || d.code.len() != self.code_sum.len() {
            return None;
        }
        let n = self.codes as f64;
        let ss: f64 = d
            .code
            .iter()
            .zip(&self.code_sum)
            .map(|(c, s)| (c - s / n).powi(2))
            .sum();
        Some(ss / (sigma * sigma * (1.0 + 1.0 / n)))
    }

    fn predicted(&self, frame: u32, dt_frame: f64, cfg: &TrackerConfig) -> (S10, M10) {
        let dt = f64::from(frame.saturating_sub(self.last_frame)) * dt_frame;
        let mut f = M10::identity();
        for k in 0..3 {
            f[(k, 7 + k)] = dt;
        }
        let q_a = cfg.accel_sigma.powi(2);
        let mut q = M10::zeros();
        for k in 0..3 {
            let qa = if k == 1 { q_a * 0.01 } else { q_a };
            q[(k, k)] = qa * dt.powi(4) / 4.0;
            q[(k, 7 + k)] = qa * dt.powi(3) / 2.0;
            q[(7 + k, k)] = qa * dt.powi(3) / 2.0;
            q[(7 + k, 7 + k)] = qa * dt.powi(2);
        }
        q[(3, 3)] = 0.05 * dt.max(0.1);
        for k in 4..7 {
            q[(k, k)] = 1e-3;
        }
        (f * self.x, f * self.p * f.transpose() + q)
    }

    fn update(&mut self, d: &WorldDet, idx: usize, x: S10, p: M10, cfg: &TrackerConfig) {
        // A heading more than 90° off the track's is taken as flipped by π.
        let mut yaw = d.yaw;
        if angle_diff(yaw, x[3]).abs() > PI / 2.0 {
            yaw += PI;
        }
        let hm = h();
        let z = measurement(d, yaw);
        let mut y = z - hm * x;
        y[3] = angle_diff(z[3], x[3]);
        let s = hm * p * hm.transpose() + meas_cov(d, cfg);
        let Some(s_inv) = s.try_inverse() else { return };
        let k = p * hm.transpose() * s_inv;
        self.x = x + k * y;
        self.x[3] = crate::geometry::wrap_angle(self.x[3]);
        self.p = (M10::identity() - k * hm) * p;
        self.last_frame = d.frame;
        self.hits += 1;
        self.dets.push(idx);
        self.add_ratio(d);
        if !d.code.is_empty() {
            if self.codes == 0 {
                self.code_sum = vec![0.0; d.code.len()];
            }
            if d.code.len() == self.code_sum.len() {
                for (s, c) in self.code_sum.iter_mut().zip(d.code) {
                    *s += c;
                }
                self.codes += 1;
            }
        }
    }
}

/// What else moves a car's 2D-box range factor from frame to frame (its projection's
/// shape changes with the viewpoint), relative.
const RATIO_SLACK: f64 = 0.05;

/// The ground-plane association distance of a detection to a predicted track: the squared
/// Mahalanobis distance v' S⁻¹ v, plus, with `association_log_det`, ln det S − ln det R
/// (≥ 0): how much wider the track's prediction makes the innovation S than the
/// detection's own covariance R, the part of the Gaussian negative log-likelihood the
/// distance leaves out. Not for positions fitted to lidar: against a σ of decimetres any
/// track's prediction is wide, and the term would shut the gate on every track that
/// missed a frame.
fn ground_distance(x: &S10, p: &M10, d: &WorldDet, cfg: &TrackerConfig) -> f64 {
    let r = meas_cov(d, cfg);
    let rr = nalgebra::Matrix2::new(r[(0, 0)], r[(0, 2)], r[(2, 0)], r[(2, 2)]);
    let s = rr + nalgebra::Matrix2::new(p[(0, 0)], p[(0, 2)], p[(2, 0)], p[(2, 2)]);
    let v = nalgebra::Vector2::new(d.p.x - x[0], d.p.z - x[2]);
    let Some(si) = s.try_inverse() else {
        return f64::INFINITY;
    };
    let d2 = (v.transpose() * si * v)[(0, 0)];
    if !cfg.association_log_det || d.lidar_sigma.is_some() {
        return d2;
    }
    let (ds, dr) = (s.determinant(), rr.determinant());
    d2 + if ds > 0.0 && dr > 0.0 {
        (ds / dr).ln().max(0.0)
    } else {
        0.0
    }
}

/// The χ² quantile of `dof` degrees of freedom at 0.999: exact for 1 and 2 dof, else
/// Wilson–Hilferty (within 2 %).
fn chi2_999(dof: usize) -> f64 {
    match dof {
        0 | 1 => 10.828,
        // 1 − e^{−x/2} = 0.999
        2 => -2.0 * 0.001f64.ln(),
        _ => {
            let k = dof as f64;
            let a = 2.0 / (9.0 * k);
            // z at 0.999 of the standard normal.
            k * (1.0 - a + 3.090_232 * a.sqrt()).powi(3)
        }
    }
}

/// Association cost of a detection to a predicted track: the ground-plane Mahalanobis
/// distance and its log-det term ([`ground_distance`], gated at `gate_chi2`), plus
/// the shape codes' (σ `code_sigma` per component) where both have them; `None` outside
/// either gate.
fn association_cost(
    t: &Live,
    (x, p): &(S10, M10),
    d: &WorldDet,
    cfg: &TrackerConfig,
    code_sigma: Option<f64>,
) -> Option<f64> {
    // The gate is on the negative log-likelihood: a wide prediction must lie nearer.
    let mut m = ground_distance(x, p, d, cfg);
    if m >= cfg.gate_chi2 {
        return None;
    }
    if cfg.box2d_in_association
        && let Some(r) = t.range_distance(x, p, d, cfg)
    {
        // χ² (1 dof) at 0.999.
        if r >= 10.828 {
            return None;
        }
        m += r;
    }
    match code_sigma.and_then(|s| t.code_distance(d, s)) {
        Some(c) if c >= chi2_999(d.code.len()) => None,
        Some(c) => Some(m + c),
        None => Some(m),
    }
}

/// Minimum-cost assignment of rows to columns (Kuhn–Munkres on a padded square matrix);
/// pairs with cost at or above `forbidden` are dropped.
pub fn hungarian(cost: &[Vec<f64>], forbidden: f64) -> Vec<(usize, usize)> {
    let rows = cost.len();
    let cols = cost.first().map_or(0, Vec::len);
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    let n = rows.max(cols);
    let big = (forbidden * 1000.0).round() as i64 + 1;
    let m = pathfinding::matrix::Matrix::from_fn(n, n, |(i, j)| {
        if i < rows && j < cols && cost[i][j] < forbidden {
            (cost[i][j] * 1000.0).round() as i64
        } else {
            big
        }
    });
    let (_, assign) = pathfinding::kuhn_munkres::kuhn_munkres_min(&m);
    assign
        .into_iter()
        .enumerate()
        .filter(|&(i, j)| i < rows && j < cols && cost[i][j] < forbidden)
        .collect()
}

/// Tracks detections (any order; processed frame by frame). `frame_dt` is seconds per frame.
/// With [`CodeSigma::Auto`] and shape codes, a first pass by position alone gives the
/// codes' σ ([`code_sigma_within`]) for the second.
pub fn track(dets: &[WorldDet<'_>], cfg: &TrackerConfig, frame_dt: f64) -> Vec<TrackOut> {
    track_and_code_sigma(dets, cfg, frame_dt).0
}

/// [`track`], and the shape codes' σ it used (`None`: codes took no part).
pub fn track_and_code_sigma(
    dets: &[WorldDet<'_>],
    cfg: &TrackerConfig,
    frame_dt: f64,
) -> (Vec<TrackOut>, Option<f64>) {
    let sigma = match cfg.code_sigma {
        CodeSigma::Off => None,
        CodeSigma::Fixed(s) => Some(s),
        CodeSigma::Auto if dets.iter().any(|d| !d.code.is_empty()) => {
            code_sigma_within(dets, &track_with(dets, cfg, frame_dt, None))
        }
        CodeSigma::Auto => None,
    };
    let tracks = track_with(dets, cfg, frame_dt, sigma);
    // Splitting and linking mend monocular tracks; where the lidar fitted positions, the
    // online tracker keeps its tracks, and linking only joined far monocular fragments of
    // neighbouring parked cars (`link_with_lidar`).
    if cfg.link_with_lidar || dets.iter().all(|d| d.lidar_sigma.is_none()) {
        let tracks = super::split::split_alternating(tracks, dets, cfg);
        (
            super::link::link_fragments(tracks, dets, cfg, frame_dt, sigma),
            sigma,
        )
    } else {
        (tracks, sigma)
    }
}

/// The σ of the detections' shape codes around their track's mean code: 1.4826 × the
/// median absolute deviation over every component of every detection, each deviation
/// scaled by √(n / (n − 1)) for the mean of n it is measured from. Tracks with fewer than
/// 3 codes of one length are left out; `None` with fewer than 30 deviations.
pub fn code_sigma_within(dets: &[WorldDet<'_>], tracks: &[TrackOut]) -> Option<f64> {
    let mut dev = Vec::new();
    for t in tracks {
        let codes: Vec<&[f64]> = t.dets.iter().map(|&i| dets[i].code).collect();
        let k = codes.first().map_or(0, |c| c.len());
        let n = codes.len();
        if k == 0 || n < 3 || codes.iter().any(|c| c.len() != k) {
            continue;
        }
        let scale = (n as f64 / (n as f64 - 1.0)).sqrt();
        for j in 0..k {
            let mean = codes.iter().map(|c| c[j]).sum::<f64>() / n as f64;
            dev.extend(codes.iter().map(|c| (c[j] - mean).abs() * scale));
        }
    }
    if dev.len() < 30 {
        return None;
    }
    let mid = dev.len() / 2;
    let (_, median, _) = dev.select_nth_unstable_by(mid, f64::total_cmp);
    let sigma = 1.4826 * *median;
    (sigma > 1e-6).then_some(sigma)
}

/// [`track`] with the shape codes' σ settled (`None`: codes unused).
pub(super) fn track_with(
    dets: &[WorldDet<'_>],
    cfg: &TrackerConfig,
    frame_dt: f64,
    code_sigma: Option<f64>,
) -> Vec<TrackOut> {
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by_key(|&i| dets[i].frame);
    let mut live: Vec<Live> = Vec::new();
    let mut finished: Vec<Live> = Vec::new();
    let mut next_id = 0u32;
    let mut k = 0;
    while k < order.len() {
        let frame = dets[order[k]].frame;
        let mut this: Vec<usize> = Vec::new();
        while k < order.len() && dets[order[k]].frame == frame {
            this.push(order[k]);
            k += 1;
        }
        // A track missed in more than `max_age` frames in a row is finished, one not yet
        // confirmed after `tentative_max_age`.
        let tentative_age = cfg.tentative_max_age.min(cfg.max_age);
        let (dead, alive): (Vec<Live>, Vec<Live>) = live.into_iter().partition(|t| {
            let age = if t.id.is_some() {
                cfg.max_age
            } else {
                tentative_age
            };
            frame - t.last_frame > age + 1
        });
        finished.extend(dead);
        live = alive;
        let preds: Vec<(S10, M10)> = live
            .iter()
            .map(|t| t.predicted(frame, frame_dt, cfg))
            .collect();
        // Costs of gated pairs are at `forbidden`, above any allowed one (the assignment
        // weighs one more match against the costs by it, so without codes it stays at the
        // position gate).
        let longest = this.iter().map(|&i| dets[i].code.len()).max().unwrap_or(0);
        let forbidden = match code_sigma {
            Some(_) if longest > 0 => cfg.gate_chi2 + chi2_999(longest),
            _ => cfg.gate_chi2,
        };
        let cost: Vec<Vec<f64>> = live
            .iter()
            .zip(&preds)
            .map(|(t, pred)| {
                this.iter()
                    .map(|&i| {
                        association_cost(t, pred, &dets[i], cfg, code_sigma).unwrap_or(forbidden)
                    })
                    .collect()
            })
            .collect();
        let pairs = hungarian(&cost, forbidden);
        let mut det_used = vec![false; this.len()];
        for (ti, dj) in pairs {
            let (x, p) = preds[ti];
            live[ti].update(&dets[this[dj]], this[dj], x, p, cfg);
            if live[ti].id.is_none() && live[ti].hits >= cfg.min_hits {
                live[ti].id = Some(next_id);
                next_id += 1;
            }
            det_used[dj] = true;
        }
        for (dj, &i) in this.iter().enumerate() {
            if !det_used[dj] {
                let mut t = Live::new(&dets[i], i, cfg);
                if cfg.min_hits <= 1 {
                    t.id = Some(next_id);
                    next_id += 1;
                }
                live.push(t);
            }
        }
    }
    finished.extend(live);
    let mut out: Vec<TrackOut> = finished
        .into_iter()
        .filter_map(|t| t.id.map(|id| TrackOut { id, dets: t.dets }))
        .collect();
    out.sort_by_key(|t| t.id);
    out
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A monocular car detection at (x, z) on the ground, camera at the origin: the test
    /// detection of the tracker, splitting and linking tests.
    pub(in crate::pipeline) fn det(frame: u32, x: f64, z: f64, yaw: f64) -> WorldDet<'static> {
        WorldDet {
            frame,
            p: nalgebra::Point3::new(x, 1.6, z),
            yaw,
            lwh: [4.2, 1.8, 1.5],
            cam: Point2::new(0.0, 0.0),
            lidar_sigma: None,
            code: &[],
            range_2d: None,
        }
    }

    /// A parked car seen for ten frames, missed for three, and then the car behind it on the
    /// same ray, 6 m further: by position alone (σ 1.7 m along the ray there) the track takes
    /// it; with the 2D boxes in association the jump in the 2D box's range (22 → 28 m, against
    /// a few per cent) keeps it out.
    #[test]
    fn the_2d_range_keeps_the_next_car_on_the_ray_out_of_a_track() {
        let ray = |z: f64| (4.0 * z / 22.0, z);
        let with_2d = |mut d: WorldDet<'static>| {
            d.range_2d = Some((1.0, 0.03));
            d
        };
        let mut dets: Vec<WorldDet<'static>> = (0..10)
            .map(|f| {
                let (x, z) = ray(22.0 + 0.3 * ((f as f64) * 2.1).sin());
                with_2d(det(f, x, z, 0.0))
            })
            .collect();
        let (x, z) = ray(28.0);
        dets.push(with_2d(det(13, x, z, 0.0)));
        let joined = |cfg: &TrackerConfig| {
            track(&dets, cfg, 0.1)
                .iter()
                .any(|t| t.dets.contains(&0) && t.dets.contains(&10))
        };
        let cfg = TrackerConfig::default();
        assert!(joined(&cfg), "by position alone the next car joins");
        let cfg = TrackerConfig {
            box2d_in_association: true,
            ..cfg
        };
        assert!(!joined(&cfg), "the 2D range keeps it out");
    }

    #[test]
    fn hungarian_minimises_total_cost() {
        let c = vec![
            vec![4.0, 1.0, 3.0],
            vec![2.0, 0.0, 5.0],
            vec![3.0, 2.0, 2.0],
        ];
        let mut a = hungarian(&c, 100.0);
        a.sort();
        assert_eq!(a, vec![(0, 1), (1, 0), (2, 2)]);
        // Forbidden pairs are left out.
        assert_eq!(hungarian(&[vec![200.0]], 100.0), vec![]);
    }

    #[test]
    fn crossing_tracks_keep_their_identities_and_flips_are_undone() {
        // Two cars crossing an X at 8 m/s, 20 m ahead; one detection of each per frame,
        // listed in alternating order; the second car's yaw flips by π every 4th frame.
        let mut dets = Vec::new();
        for f in 0..30u32 {
            let t = f as f64 * 0.1;
            let a = det(f, -12.0 + 8.0 * t, 20.0 + 0.3 * t, 0.0);
            let mut b = det(f, 12.0 - 8.0 * t, 20.5 - 0.3 * t, PI);
            if f % 4 == 3 {
                b.yaw -= PI;
            }
            if f % 2 == 0 {
                dets.push(a);
                dets.push(b);
            } else {
                dets.push(b);
                dets.push(a);
            }
        }
        let tracks = track(&dets, &TrackerConfig::default(), 0.1);
        assert_eq!(tracks.len(), 2, "{tracks:?}");
        for t in &tracks {
            assert_eq!(t.dets.len(), 30);
            // All of one car: x moves monotonically one way.
            let xs: Vec<f64> = t.dets.iter().map(|&i| dets[i].p.x).collect();
            let inc = xs.windows(2).all(|w| w[1] > w[0]);
            let dec = xs.windows(2).all(|w| w[1] < w[0]);
            assert!(inc || dec, "{xs:?}");
        }
    }

    #[test]
    fn lidar_fitted_positions_keep_a_track_off_the_next_parked_car() {
        // Two parked cars one behind the other on the viewing ray, 45 and 50.5 m ahead,
        // each detected in some frames only. Monocular positions (5 % depth σ: 2.5 m) let a
        // track wander from one to the other (here one track takes both); lidar-fitted ones
        // (σ 0.3 m) do not.
        let mut dets = Vec::new();
        for f in 0..60u32 {
            let wobble = 0.15 * (f64::from(f) * 1.7).sin();
            if f % 3 != 0 {
                dets.push(det(f, 2.0, 45.0 + wobble, 0.0));
            }
            if f % 4 == 0 || (20..30).contains(&f) {
                dets.push(det(f, 2.1, 50.5 - wobble, 0.0));
            }
        }
        let lidar: Vec<WorldDet> = dets
            .iter()
            .map(|d| WorldDet {
                lidar_sigma: Some(0.3),
                ..*d
            })
            .collect();
        let tracks = track(&lidar, &TrackerConfig::default(), 0.1);
        assert!(!tracks.is_empty());
        for t in &tracks {
            let zs: Vec<f64> = t.dets.iter().map(|&i| lidar[i].p.z).collect();
            let (lo, hi) = zs
                .iter()
                .fold((f64::MAX, f64::MIN), |a, &z| (a.0.min(z), a.1.max(z)));
            assert!(hi - lo < 1.0, "track {} spans {lo}…{hi} m", t.id);
        }
    }

    #[test]
    fn chi2_quantiles_are_close_to_the_tables() {
        // χ²(0.999): 1 dof 10.83, 2 dof 13.82, 3 dof 16.27, 6 dof 22.46, 16 dof 39.25.
        for (dof, q) in [(1, 10.83), (2, 13.82), (3, 16.27), (6, 22.46), (16, 39.25)] {
            let c = chi2_999(dof);
            assert!((c - q).abs() < 0.02 * q, "{dof} dof: {c} vs {q}");
        }
    }

    #[test]
    fn shape_codes_keep_a_track_off_the_next_parked_car() {
        // The parked cars of the lidar test, monocular this time: by position alone one
        // track takes both; their detectors' shape codes (σ 0.3 around each car's) tell
        // them apart.
        let (code_a, code_b) = ([1.2, -0.8, 0.5, 1.0], [-1.0, 0.9, -1.2, -0.4]);
        let mut codes = Vec::new();
        let mut frames = Vec::new();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noisy = |c: &[f64; 4], rng: &mut rand_chacha::ChaCha8Rng| -> Vec<f64> {
            c.iter()
                .map(|v| v + 0.3 * rng.sample::<f64, _>(rand_distr::StandardNormal))
                .collect()
        };
        for f in 0..60u32 {
            let wobble = 0.15 * (f64::from(f) * 1.7).sin();
            if f % 3 != 0 {
                frames.push((f, 2.0, 45.0 + wobble));
                codes.push(noisy(&code_a, &mut rng));
            }
            if f % 4 == 0 || (20..30).contains(&f) {
                frames.push((f, 2.1, 50.5 - wobble));
                codes.push(noisy(&code_b, &mut rng));
            }
        }
        let dets: Vec<WorldDet> = frames
            .iter()
            .zip(&codes)
            .map(|(&(f, x, z), c)| WorldDet {
                code: c,
                ..det(f, x, z, 0.0)
            })
            .collect();
        let spans = |cfg: &TrackerConfig| -> Vec<f64> {
            track(&dets, cfg, 0.1)
                .iter()
                .map(|t| {
                    let zs: Vec<f64> = t.dets.iter().map(|&i| dets[i].p.z).collect();
                    zs.iter().fold(f64::MIN, |a, &z| a.max(z))
                        - zs.iter().fold(f64::MAX, |a, &z| a.min(z))
                })
                .collect()
        };
        let off = TrackerConfig {
            code_sigma: CodeSigma::Off,
            ..TrackerConfig::default()
        };
        assert!(spans(&off).iter().any(|&s| s > 4.0), "{:?}", spans(&off));
        for code_sigma in [CodeSigma::Fixed(0.5), CodeSigma::Auto] {
            let on = TrackerConfig {
                code_sigma,
                ..TrackerConfig::default()
            };
            let s = spans(&on);
            assert!(
                s.len() >= 2 && s.iter().all(|&s| s < 1.0),
                "{code_sigma:?}: {s:?}"
            );
        }
        // The estimate from the first pass: about the codes' σ of 0.3 (the one track that
        // takes both cars widens it).
        let first = track_with(&dets, &off, 0.1, None);
        let sigma = code_sigma_within(&dets, &first).unwrap();
        assert!((0.25..0.6).contains(&sigma), "{sigma}");
        let apart = track_with(&dets, &off, 0.1, Some(0.3));
        let sigma = code_sigma_within(&dets, &apart).unwrap();
        assert!((0.25..0.35).contains(&sigma), "{sigma}");
    }

    #[test]
    fn a_track_just_born_beside_a_car_does_not_take_its_detection() {
        // A parked car detected by a lidar detector (σ 0.3 m + 1.5 % of the depth along the
        // ray, 0.3 m across: PointRCNN's, estimated) in frames 0–20; in frame 10 a stray
        // detection 1 m beside it starts a tentative track, and in frame 11 the car's own
        // detection lies 0.5 m towards the stray. By Mahalanobis distance alone the
        // newcomer, whose prediction is metres wide, is nearer (0.5² / 1.2 against 0.5² /
        // 0.1) and takes it; with the log-det term the car's track keeps it.
        let mut dets: Vec<WorldDet> = (0..=20)
            .map(|f| det(f, if f == 11 { 5.5 } else { 5.0 }, 25.0, 0.0))
            .collect();
        dets.push(det(10, 6.0, 25.0, 0.0));
        let frame_11 = 11;
        let keeps = |cfg: &TrackerConfig| {
            let tracks = track(&dets, cfg, 0.1);
            tracks
                .iter()
                .find(|t| t.dets.contains(&0))
                .is_some_and(|t| t.dets.contains(&frame_11))
        };
        let cfg = TrackerConfig {
            link_gap_frames: 0,
            sigma_ray_frac: 0.015,
            ..TrackerConfig::default()
        };
        assert!(keeps(&cfg));
        let distance_alone = TrackerConfig {
            association_log_det: false,
            ..cfg
        };
        assert!(!keeps(&distance_alone));
    }

    #[test]
    fn stray_detections_do_not_gather_into_a_track() {
        // One detection every 4th frame at one place (a false positive that recurs): with
        // `tentative_max_age` 2 the unconfirmed track dies between them, with 5 (AB3DMOT's
        // way: any 3 hits within its life) it is born. A car seen in 3 frames in a row is
        // born either way and, once confirmed, survives `max_age` misses.
        let stray: Vec<WorldDet> = (0..6).map(|k| det(4 * k, 5.0, 25.0, 0.0)).collect();
        let strict = TrackerConfig {
            tentative_max_age: 2,
            link_gap_frames: 0,
            ..TrackerConfig::default()
        };
        let loose = TrackerConfig {
            tentative_max_age: 5,
            ..strict.clone()
        };
        assert!(track(&stray, &strict, 0.1).is_empty());
        assert_eq!(track(&stray, &loose, 0.1).len(), 1);
        let mut car: Vec<WorldDet> = (0..3).map(|f| det(f, 5.0, 25.0, 0.0)).collect();
        car.push(det(8, 5.0, 25.0, 0.0));
        let tracks = track(&car, &strict, 0.1);
        assert_eq!(tracks.len(), 1, "{tracks:?}");
        assert_eq!(tracks[0].dets, vec![0, 1, 2, 3]);
    }

    #[test]
    fn birth_needs_hits_and_death_follows_misses() {
        // A single detection is never confirmed; a car seen in frames 0–4, unseen 5–9,
        // seen again 10–14 becomes two tracks with max_age 3 (one with max_age 5) — and
        // one again when fragments are linked afterwards.
        let mut dets = vec![det(0, 30.0, 30.0, 0.0)];
        for f in (0..5).chain(10..15) {
            dets.push(det(f, 0.0, 20.0, 0.0));
        }
        let cfg = TrackerConfig {
            max_age: 5,
            ..TrackerConfig::default()
        };
        assert_eq!(track(&dets, &cfg, 0.1).len(), 1);
        let cfg = TrackerConfig {
            max_age: 3,
            link_gap_frames: 0,
            ..TrackerConfig::default()
        };
        let tracks = track(&dets, &cfg, 0.1);
        assert_eq!(tracks.len(), 2, "{tracks:?}");
        assert!(tracks.iter().all(|t| !t.dets.contains(&0)));
        let linked = TrackerConfig {
            max_age: 3,
            ..TrackerConfig::default()
        };
        let tracks = track(&dets, &linked, 0.1);
        assert_eq!(tracks.len(), 1, "{tracks:?}");
        assert_eq!(tracks[0].dets, (1..11).collect::<Vec<_>>());
        // Lidar-fitted positions: not linked unless `link_with_lidar`.
        let fitted: Vec<WorldDet> = dets
            .iter()
            .map(|d| WorldDet {
                lidar_sigma: Some(0.3),
                ..*d
            })
            .collect();
        assert_eq!(track(&fitted, &linked, 0.1).len(), 2);
        let with_lidar = TrackerConfig {
            link_with_lidar: true,
            ..linked
        };
        assert_eq!(track(&fitted, &with_lidar, 0.1).len(), 1);
    }
}
