//! Splitting a track that hops between two cars. Along a row of parked cars the online
//! tracker can take one car's detection in one frame and its neighbour's in the next; the
//! track's positions then alternate between two places, and its velocity profile looks
//! like a car moving back and forth. Refinement sees the whole track, so it can tell: the
//! positions fall into two clusters (2-means in each detection's own ray-aligned noise),
//! each position lies far outside the other cluster's noise, the clusters stand at least a
//! car apart, and the track switches between them again and again. A car that drives from
//! one place to the other switches once; a hopping track switches back and forth. Such a
//! track becomes two, one per cluster (fragment linking may join either to other pieces of
//! its car afterwards).

use super::config::TrackerConfig;
use super::track::{TrackOut, WorldDet, ground_cov, renumbered};
use nalgebra::{Matrix2, Vector2};

/// Fewest detections in each part of a split.
const MIN_PART: usize = 3;
/// Rounds of 2-means.
const ROUNDS: usize = 20;

/// One detection's ground position and its information matrix (inverse covariance).
struct Obs {
    p: Vector2<f64>,
    info: Matrix2<f64>,
}

/// (p − c)ᵀ Σ⁻¹ (p − c): the squared Mahalanobis distance of an observation from `c`.
fn d2(o: &Obs, c: &Vector2<f64>) -> f64 {
    let e = o.p - c;
    (e.transpose() * o.info * e)[0]
}

/// The information-weighted mean of `obs` where `keep` holds: (Σ Σᵢ⁻¹)⁻¹ Σ Σᵢ⁻¹ pᵢ.
fn weighted_mean<'a>(obs: impl Iterator<Item = &'a Obs>) -> Option<Vector2<f64>> {
    let (mut a, mut b) = (Matrix2::zeros(), Vector2::zeros());
    for o in obs {
        a += o.info;
        b += o.info * o.p;
    }
    a.try_inverse().map(|ai| ai * b)
}

/// The 2-means split of `obs` (each assigned to the centre nearest in its own noise),
/// started from the two positions farthest apart from the mean and from each other;
/// `None` when a part would hold fewer than [`MIN_PART`].
fn two_means(obs: &[Obs]) -> Option<(Vec<bool>, [Vector2<f64>; 2])> {
    let mean = obs.iter().map(|o| o.p).sum::<Vector2<f64>>() / obs.len() as f64;
    let far = |from: Vector2<f64>| {
        obs.iter().map(|o| o.p).max_by(|a, b| {
            (a - from)
                .norm_squared()
                .total_cmp(&(b - from).norm_squared())
        })
    };
    let c0 = far(mean)?;
    let mut c = [c0, far(c0)?];
    let mut second = vec![false; obs.len()];
    for _ in 0..ROUNDS {
        let next: Vec<bool> = obs.iter().map(|o| d2(o, &c[1]) < d2(o, &c[0])).collect();
        let n1 = next.iter().filter(|&&s| s).count();
        if n1 < MIN_PART || obs.len() - n1 < MIN_PART {
            return None;
        }
        let done = next == second;
        second = next;
        c = [
            weighted_mean(
                obs.iter()
                    .zip(&second)
                    .filter(|(_, s)| !**s)
                    .map(|(o, _)| o),
            )?,
            weighted_mean(obs.iter().zip(&second).filter(|(_, s)| **s).map(|(o, _)| o))?,
        ];
        if done {
            break;
        }
    }
    Some((second, c))
}

/// A track's two parts (detection indices, each in frame order, the part seen first
/// first) when its positions alternate between two places (see the module documentation); `None` when it does not.
pub fn alternating_parts(
    t: &TrackOut,
    dets: &[WorldDet<'_>],
    cfg: &TrackerConfig,
) -> Option<(Vec<usize>, Vec<usize>)> {
    if cfg.split_min_switches == 0 || t.dets.len() < 2 * MIN_PART {
        return None;
    }
    // A track's detections are in time order (`TrackOut`).
    let order = &t.dets;
    let obs: Vec<Obs> = order
        .iter()
        .map(|&k| {
            let d = &dets[k];
            Some(Obs {
                p: Vector2::new(d.p.x, d.p.z),
                info: ground_cov(d, cfg).try_inverse()?,
            })
        })
        .collect::<Option<_>>()?;
    let (second, c) = two_means(&obs)?;
    // At least a car apart.
    if (c[1] - c[0]).norm() < cfg.split_min_distance {
        return None;
    }
    // Every position (but a tenth) far outside the other place, in its own noise.
    let mut apart: Vec<f64> = obs
        .iter()
        .zip(&second)
        .map(|(o, &s)| d2(o, &c[usize::from(!s)]))
        .collect();
    apart.sort_by(f64::total_cmp);
    if apart[apart.len() / 10] < cfg.split_gate_chi2 {
        return None;
    }
    // Back and forth, not once from one place to the other.
    let switches = second.windows(2).filter(|w| w[0] != w[1]).count();
    if switches < cfg.split_min_switches as usize {
        return None;
    }
    let part = |want: bool| -> Vec<usize> {
        order
            .iter()
            .zip(&second)
            .filter(|(_, s)| **s == want)
            .map(|(&k, _)| k)
            .collect()
    };
    let (a, b) = (part(false), part(true));
    // The part seen first comes first.
    Some(if dets[a[0]].frame <= dets[b[0]].frame {
        (a, b)
    } else {
        (b, a)
    })
}

/// Every track that alternates between two places split into two (the part seen first
/// keeps the track's place in the order); ids renumbered 0, 1, … in that order.
pub fn split_alternating(
    tracks: Vec<TrackOut>,
    dets: &[WorldDet<'_>],
    cfg: &TrackerConfig,
) -> Vec<TrackOut> {
    if cfg.split_min_switches == 0 {
        return tracks;
    }
    let mut out = Vec::with_capacity(tracks.len());
    for t in tracks {
        match alternating_parts(&t, dets, cfg) {
            Some((a, b)) => {
                let first = |p: &[usize]| p.first().map_or(u32::MAX, |&k| dets[k].frame);
                let (a, b) = if first(&a) <= first(&b) {
                    (a, b)
                } else {
                    (b, a)
                };
                out.push(TrackOut { id: t.id, dets: a });
                out.push(TrackOut { id: t.id, dets: b });
            }
            None => out.push(t),
        }
    }
    // Each split's first-seen part stays ahead of the other.
    renumbered(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::track::tests::det;

    /// The defaults with splitting on (as `split_min_switches` 4 turns it on).
    fn cfg() -> TrackerConfig {
        TrackerConfig {
            split_min_switches: 4,
            ..TrackerConfig::default()
        }
    }

    /// A small deterministic jitter (metres).
    fn jitter(i: u32) -> f64 {
        ((i * 7919 % 13) as f64 - 6.0) * 0.05
    }

    #[test]
    fn a_track_hopping_between_two_parked_cars_is_split() {
        // Two cars parked in a row 6 m apart, 20 m ahead, 4 m to the right; the track takes
        // one, then the other, back and forth (runs of 1–3 frames).
        let pattern = [0, 0, 1, 0, 1, 1, 1, 0, 0, 1, 0, 1, 1, 0, 0, 0, 1, 0];
        let dets: Vec<WorldDet> = pattern
            .iter()
            .enumerate()
            .map(|(i, &which)| {
                let i = i as u32;
                det(
                    i,
                    4.0 + jitter(i),
                    20.0 + 6.0 * which as f64 + jitter(i + 5),
                    0.0,
                )
            })
            .collect();
        let t = TrackOut {
            id: 0,
            dets: (0..dets.len()).collect(),
        };
        let (a, b) = alternating_parts(&t, &dets, &cfg()).expect("split");
        let first_car: Vec<usize> = (0..pattern.len()).filter(|&i| pattern[i] == 0).collect();
        let second_car: Vec<usize> = (0..pattern.len()).filter(|&i| pattern[i] == 1).collect();
        assert_eq!((a.clone(), b.clone()), (first_car, second_car));
        let out = split_alternating(vec![t], &dets, &cfg());
        assert_eq!(out.len(), 2);
        assert_eq!((out[0].id, out[1].id), (0, 1));
        assert_eq!((&out[0].dets, &out[1].dets), (&a, &b));
    }

    #[test]
    fn a_car_driving_from_one_place_to_another_is_kept() {
        // 12 m/s away from the camera for 20 frames: two clusters, one switch.
        let dets: Vec<WorldDet> = (0..20)
            .map(|i| {
                det(
                    i,
                    3.0 + jitter(i),
                    15.0 + 1.2 * i as f64 + jitter(i + 3),
                    0.0,
                )
            })
            .collect();
        let t = TrackOut {
            id: 0,
            dets: (0..20).collect(),
        };
        assert!(alternating_parts(&t, &dets, &cfg()).is_none());
        assert_eq!(split_alternating(vec![t.clone()], &dets, &cfg()), vec![t]);
    }

    #[test]
    fn one_car_with_noisy_depth_is_kept() {
        // One parked car 30 m ahead whose depth jumps by ±1.5 m along the ray (within its
        // monocular noise): the two clusters are not apart in their own noise.
        let dets: Vec<WorldDet> = (0..20)
            .map(|i| {
                det(
                    i,
                    2.0 + jitter(i),
                    30.0 + if i % 3 == 0 { 1.5 } else { -1.5 },
                    0.0,
                )
            })
            .collect();
        let t = TrackOut {
            id: 0,
            dets: (0..20).collect(),
        };
        assert!(alternating_parts(&t, &dets, &cfg()).is_none());
    }

    #[test]
    fn off_splits_nothing() {
        let pattern = [0, 1, 0, 1, 0, 1, 0, 1];
        let dets: Vec<WorldDet> = pattern
            .iter()
            .enumerate()
            .map(|(i, &w)| det(i as u32, 4.0, 20.0 + 6.0 * w as f64, 0.0))
            .collect();
        let t = TrackOut {
            id: 0,
            dets: (0..8).collect(),
        };
        let off = TrackerConfig {
            split_min_switches: 0,
            ..cfg()
        };
        assert!(alternating_parts(&t, &dets, &cfg()).is_some());
        assert!(alternating_parts(&t, &dets, &off).is_none());
    }
}
