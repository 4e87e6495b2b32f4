//! Offline fragment linking: the tracker runs online (a track dies after `max_age` missed
//! frames), but refinement sees the whole sequence, so a car missed for a run of frames —
//! at range, misses come in runs — is one car again. Each fragment's ends get a position
//! and velocity from a line fitted to its detections nearest that end; a fragment's end is
//! linked to a later fragment's start when each, extrapolated across the gap (forward and
//! backward), lands within the other's uncertainty, their velocities agree, and their
//! sizes (and shape codes) match; the links are one assignment (Hungarian) over all ends
//! and starts, so a fragment continues at most one other and is continued by at most one.

use super::config::TrackerConfig;
use super::temporal::median;
use super::track::{TrackOut, WorldDet, code_gate, ground_cov, hungarian, renumbered};
use nalgebra::{Matrix2, Vector2};

/// Detections fitted at each end of a fragment.
const END_FIT: usize = 10;
/// Prior σ of a fragment's velocity (m/s): keeps a short fragment's line from extrapolating
/// a noisy slope across the gap.
const VELOCITY_PRIOR: f64 = 8.0;
/// χ² (2 dof) at 0.999: the gate of the velocity agreement.
const CHI2_2_999: f64 = 13.816;
/// χ² (2 dof) at 0.99: a fragment whose velocity is within this of zero may be standing.
const CHI2_2_99: f64 = 9.210;
/// How far a parked car's estimated position may wander between fragments beyond their
/// noise (m): the detector sees another side of it as the ego car passes.
const PARKED_SLACK_M: f64 = 0.5;

/// A fragment's state at one of its ends (ground plane x, z).
#[derive(Debug, Clone, Copy)]
struct EndState {
    frame: u32,
    p: Vector2<f64>,
    v: Vector2<f64>,
    /// Covariances of `p` and `v`.
    pc: Matrix2<f64>,
    vc: Matrix2<f64>,
}

impl EndState {
    /// A line p(t) = p₀ + v t through the detections (t from the end's frame), its slope
    /// shrunk towards 0 by the velocity prior; each position's covariance is the
    /// tracker's measurement covariance, their mean standing for all.
    fn fit(ds: &[&WorldDet], end_frame: u32, frame_dt: f64, cfg: &TrackerConfig) -> Self {
        let obs: Vec<(u32, Vector2<f64>, Matrix2<f64>)> = ds
            .iter()
            .map(|d| (d.frame, Vector2::new(d.p.x, d.p.z), ground_cov(d, cfg)))
            .collect();
        Self::fit_positions(&obs, end_frame, frame_dt)
    }

    /// The same line through the positions the 2D boxes imply; `None` unless at least half
    /// of the detections (and 3) have one.
    fn fit_2d(
        ds: &[&WorldDet],
        end_frame: u32,
        frame_dt: f64,
        cfg: &TrackerConfig,
    ) -> Option<Self> {
        let obs: Vec<(u32, Vector2<f64>, Matrix2<f64>)> = ds
            .iter()
            .filter_map(|d| {
                let (q, c) = d.ground_2d(cfg.sigma_lateral)?;
                Some((d.frame, q.coords, c))
            })
            .collect();
        (obs.len() >= 3 && 2 * obs.len() >= ds.len())
            .then(|| Self::fit_positions(&obs, end_frame, frame_dt))
    }

    /// The line by weighted least squares, reweighted (Huber, at 2.5 σ of each
    /// position's covariance) so that an outlying detection near the end does not throw
    /// the end off.
    fn fit_positions(
        obs: &[(u32, Vector2<f64>, Matrix2<f64>)],
        end_frame: u32,
        frame_dt: f64,
    ) -> Self {
        let n = obs.len().max(1) as f64;
        let r = obs.iter().map(|o| o.2).fold(Matrix2::zeros(), |a, b| a + b) / n;
        let lambda = 0.5 * r.trace() / VELOCITY_PRIOR.powi(2);
        let t: Vec<f64> = obs
            .iter()
            .map(|o| (f64::from(o.0) - f64::from(end_frame)) * frame_dt)
            .collect();
        let info: Vec<Matrix2<f64>> = obs
            .iter()
            .map(|o| o.2.try_inverse().unwrap_or_else(Matrix2::zeros))
            .collect();
        let mut w = vec![1.0; obs.len()];
        let mut line = (Vector2::zeros(), Vector2::zeros(), 0.0, 0.0, n);
        for _ in 0..5 {
            let sw: f64 = w.iter().sum::<f64>().max(1e-9);
            let tbar = t.iter().zip(&w).map(|(t, w)| t * w).sum::<f64>() / sw;
            let pbar = obs
                .iter()
                .zip(&w)
                .fold(Vector2::zeros(), |a, (o, w)| a + o.1 * *w)
                / sw;
            let sxx: f64 = t.iter().zip(&w).map(|(t, w)| w * (t - tbar).powi(2)).sum();
            let v = t
                .iter()
                .zip(obs)
                .zip(&w)
                .fold(Vector2::zeros(), |a, ((t, o), w)| {
                    a + (o.1 - pbar) * (t - tbar) * *w
                })
                / (sxx + lambda);
            line = (pbar, v, tbar, sxx, sw);
            for (k, o) in obs.iter().enumerate() {
                let e = o.1 - (pbar + v * (t[k] - tbar));
                let m = (e.transpose() * info[k] * e)[(0, 0)].max(0.0).sqrt();
                w[k] = if m <= 2.5 { 1.0 } else { 2.5 / m };
            }
        }
        let (pbar, v, tbar, sxx, sw) = line;
        let vc = r / (sxx + lambda);
        Self {
            frame: end_frame,
            p: pbar - v * tbar,
            v,
            pc: r / sw + vc * tbar * tbar,
            vc,
        }
    }

    /// `Some` (the mean position, as a state at rest) when the velocity is within the
    /// 99 % gate of zero.
    fn standing(self) -> Option<Self> {
        (mahalanobis(self.v, self.vc) < CHI2_2_99).then_some(Self {
            v: Vector2::zeros(),
            vc: Matrix2::zeros(),
            ..self
        })
    }

    /// Position and covariance `dt` seconds on (negative: back), with the unmodelled
    /// acceleration's spread.
    fn at(&self, dt: f64, accel_sigma: f64) -> (Vector2<f64>, Matrix2<f64>) {
        let q = (0.5 * accel_sigma * dt * dt).powi(2);
        (
            self.p + self.v * dt,
            self.pc + self.vc * dt * dt + Matrix2::identity() * q,
        )
    }
}

fn mahalanobis(d: Vector2<f64>, c: Matrix2<f64>) -> f64 {
    c.try_inverse()
        .map_or(f64::INFINITY, |ci| (d.transpose() * ci * d)[(0, 0)])
}

/// One fragment as the linker sees it.
struct Fragment {
    start: EndState,
    end: EndState,
    /// The same from the 2D boxes' ranges, where enough detections have them.
    start_2d: Option<EndState>,
    end_2d: Option<EndState>,
    /// Where the fragment stands if it stands still: the line through all its positions
    /// (from the 2D boxes where it has them), when its velocity is consistent with zero.
    still: Option<EndState>,
    /// Median length, width, height.
    lwh: [f64; 3],
    /// Mean shape code and how many codes it is the mean of (empty: none).
    code: Vec<f64>,
    codes: usize,
}

impl Fragment {
    fn new(t: &TrackOut, dets: &[WorldDet<'_>], frame_dt: f64, cfg: &TrackerConfig) -> Self {
        let ds: Vec<&WorldDet> = t.dets.iter().map(|&i| &dets[i]).collect();
        let k = ds.len().min(END_FIT);
        let first = ds.first().map_or(0, |d| d.frame);
        let last = ds.last().map_or(0, |d| d.frame);
        let lwh = [0, 1, 2].map(|j| median(&ds.iter().map(|d| d.lwh[j]).collect::<Vec<_>>()));
        let len = ds.first().map_or(0, |d| d.code.len());
        let with_code: Vec<&&WorldDet> = ds
            .iter()
            .filter(|d| len > 0 && d.code.len() == len)
            .collect();
        let code = (0..len)
            .map(|j| with_code.iter().map(|d| d.code[j]).sum::<f64>() / with_code.len() as f64)
            .collect();
        Self {
            start: EndState::fit(&ds[..k], first, frame_dt, cfg),
            end: EndState::fit(&ds[ds.len() - k..], last, frame_dt, cfg),
            start_2d: EndState::fit_2d(&ds[..k], first, frame_dt, cfg),
            end_2d: EndState::fit_2d(&ds[ds.len() - k..], last, frame_dt, cfg),
            still: {
                let mid = ds[ds.len() / 2].frame;
                EndState::fit_2d(&ds, mid, frame_dt, cfg)
                    .unwrap_or_else(|| EndState::fit(&ds, mid, frame_dt, cfg))
                    .standing()
            },
            lwh,
            code,
            codes: with_code.len(),
        }
    }
}

/// The cost of `b` continuing `a` (`None`: not the same car): the two extrapolations'
/// squared Mahalanobis distances, averaged, plus the velocities' disagreement.
fn link_cost(
    a: &Fragment,
    b: &Fragment,
    frame_dt: f64,
    cfg: &TrackerConfig,
    code_sigma: Option<f64>,
) -> Option<f64> {
    if b.start.frame <= a.end.frame || b.start.frame - a.end.frame > cfg.link_gap_frames {
        return None;
    }
    let ratio_ok = a
        .lwh
        .iter()
        .zip(&b.lwh)
        .all(|(x, y)| (x - y).abs() <= cfg.link_size_ratio * x.max(*y));
    if !ratio_ok {
        return None;
    }
    if let Some(s) = code_sigma
        && !code_gate(&a.code, a.codes, &b.code, b.codes, s)
    {
        return None;
    }
    let dt = f64::from(b.start.frame - a.end.frame) * frame_dt;
    let (m, mv) = gap_distances(&a.end, &b.start, dt, cfg.link_accel_sigma);
    if m >= cfg.link_gate_chi2 || mv >= CHI2_2_999 {
        return None;
    }
    // The 2D boxes' ranges hold no per-car depth bias: two parked cars a few metres apart
    // along a row, whose biased depths overlap, are told apart here.
    let m2 = match (&a.end_2d, &b.start_2d) {
        (Some(e), Some(s)) => {
            let (m2, _) = gap_distances(e, s, dt, cfg.link_accel_sigma);
            if m2 >= cfg.link_gate_chi2 {
                return None;
            }
            m2
        }
        _ => 0.0,
    };
    // Two fragments that both stand still are one parked car only where they stand in
    // one place: their mean positions, without extrapolating a velocity of zero ± metres a
    // second across the gap.
    let ms = match (&a.still, &b.still) {
        (Some(x), Some(y)) => {
            let slack = Matrix2::identity() * PARKED_SLACK_M.powi(2);
            let ms = mahalanobis(x.p - y.p, x.pc + y.pc + slack);
            if ms >= cfg.link_gate_chi2 {
                return None;
            }
            ms
        }
        _ => 0.0,
    };
    Some(m + mv + m2 + ms)
}

/// The squared Mahalanobis distances of an end and a later start `dt` seconds apart: of the
/// positions (each extrapolated across the gap, forward and backward, averaged) and of the
/// velocities.
fn gap_distances(end: &EndState, start: &EndState, dt: f64, accel_sigma: f64) -> (f64, f64) {
    let (pa, ca) = end.at(dt, accel_sigma);
    let forward = mahalanobis(pa - start.p, ca + start.pc);
    let (pb, cb) = start.at(-dt, accel_sigma);
    let backward = mahalanobis(pb - end.p, cb + end.pc);
    let qv = Matrix2::identity() * (accel_sigma * dt).powi(2);
    let mv = mahalanobis(end.v - start.v, end.vc + start.vc + qv);
    (0.5 * (forward + backward), mv)
}

/// Links fragments across gaps of up to `link_gap_frames` (see the module's text) and
/// returns the tracks, numbered 0, 1, … in the order of their first fragment's id.
pub fn link_fragments(
    tracks: Vec<TrackOut>,
    dets: &[WorldDet<'_>],
    cfg: &TrackerConfig,
    frame_dt: f64,
    code_sigma: Option<f64>,
) -> Vec<TrackOut> {
    if cfg.link_gap_frames == 0 || tracks.len() < 2 {
        return tracks;
    }
    let frags: Vec<Fragment> = tracks
        .iter()
        .map(|t| Fragment::new(t, dets, frame_dt, cfg))
        .collect();
    let forbidden = 3.0 * cfg.link_gate_chi2 + CHI2_2_999;
    let cost: Vec<Vec<f64>> = frags
        .iter()
        .map(|a| {
            frags
                .iter()
                .map(|b| link_cost(a, b, frame_dt, cfg, code_sigma).unwrap_or(forbidden))
                .collect()
        })
        .collect();
    let mut next: Vec<Option<usize>> = vec![None; tracks.len()];
    let mut has_prev = vec![false; tracks.len()];
    for (a, b) in hungarian(&cost, forbidden) {
        next[a] = Some(b);
        has_prev[b] = true;
    }
    let mut out = Vec::new();
    for head in (0..tracks.len()).filter(|&i| !has_prev[i]) {
        let mut dets_of = Vec::new();
        let mut at = Some(head);
        while let Some(i) = at {
            dets_of.extend_from_slice(&tracks[i].dets);
            at = next[i];
        }
        out.push(TrackOut {
            id: tracks[head].id,
            dets: dets_of,
        });
    }
    renumbered(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::track::tests::det;

    fn frag(
        dets: &mut Vec<WorldDet<'static>>,
        id: u32,
        frames: std::ops::Range<u32>,
        at: impl Fn(f64) -> (f64, f64),
    ) -> TrackOut {
        let mut idx = Vec::new();
        for f in frames {
            let (x, z) = at(f64::from(f) * 0.1);
            idx.push(dets.len());
            dets.push(det(f, x, z, 0.0));
        }
        TrackOut { id, dets: idx }
    }

    #[test]
    fn a_car_missed_for_a_second_is_one_track_again() {
        // A car at 8 m/s across the view, 25 m ahead, missed in frames 20–31; a parked car
        // 6 m behind it along the ray, seen throughout.
        let mut dets = Vec::new();
        let a = frag(&mut dets, 0, 0..20, |t| (-10.0 + 8.0 * t, 25.0));
        let p = frag(&mut dets, 1, 0..50, |_| (2.0, 31.0));
        let b = frag(&mut dets, 2, 32..50, |t| (-10.0 + 8.0 * t, 25.0));
        let cfg = TrackerConfig::default();
        let out = link_fragments(
            vec![a.clone(), p.clone(), b.clone()],
            &dets,
            &cfg,
            0.1,
            None,
        );
        assert_eq!(out.len(), 2, "{out:?}");
        let moving = out.iter().find(|t| t.dets.len() == 38).expect("linked");
        assert_eq!(moving.dets, [a.dets, b.dets].concat());
        assert!(out.iter().any(|t| t.dets == p.dets));
    }

    #[test]
    fn fragments_far_apart_or_too_late_stay_apart() {
        let mut dets = Vec::new();
        // Parked 20 m ahead, then a parked car 10 m further on the same ray.
        let a = frag(&mut dets, 0, 0..20, |_| (0.0, 20.0));
        let b = frag(&mut dets, 1, 25..45, |_| (0.0, 30.0));
        // The same place as `a`, but 4 s later.
        let c = frag(&mut dets, 2, 60..80, |_| (0.0, 20.0));
        let cfg = TrackerConfig::default();
        let out = link_fragments(vec![a, b, c], &dets, &cfg, 0.1, None);
        assert_eq!(out.len(), 3, "{out:?}");
        // Off: nothing links.
        let off = TrackerConfig {
            link_gap_frames: 0,
            ..TrackerConfig::default()
        };
        let mut dets = Vec::new();
        let a = frag(&mut dets, 0, 0..20, |_| (0.0, 20.0));
        let b = frag(&mut dets, 1, 25..45, |_| (0.0, 20.0));
        assert_eq!(
            link_fragments(vec![a.clone(), b.clone()], &dets, &off, 0.1, None).len(),
            2
        );
        assert_eq!(
            link_fragments(vec![a, b], &dets, &TrackerConfig::default(), 0.1, None).len(),
            1
        );
    }
}
