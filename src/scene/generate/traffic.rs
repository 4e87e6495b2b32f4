//! The demo's traffic: car colours, speed profiles (free driving, following a leader, stop
//! and go), the ego car's profile, unusual car shapes.

use super::*;

pub(super) fn colour_for(i: u32) -> [u8; 3] {
    // Hues spread by the golden ratio, mid saturation.
    let h = (i as f64 * 0.618_033_988_75).fract() * 6.0;
    let (s, v) = (0.65, 0.85);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [
        ((r + m) * 255.0) as u8,
        ((g + m) * 255.0) as u8,
        ((b + m) * 255.0) as u8,
    ]
}

/// How a driving car chooses its speed.
#[derive(Debug, Clone, Copy)]
pub(super) struct Drive {
    pub(super) q0: f64,
    pub(super) v: f64,
    pub(super) stop: Option<(f64, f64)>,
}

/// The leader's arc length at time `t` (linear between frames).
pub(super) fn leader_at(leader: &[f64], t: f64) -> f64 {
    let f = (t / DT).max(0.0);
    let i = (f.floor() as usize).min(leader.len().saturating_sub(1));
    let j = (i + 1).min(leader.len().saturating_sub(1));
    let w = (f - i as f64).clamp(0.0, 1.0);
    leader[i] * (1.0 - w) + leader[j] * w
}

/// The speed that keeps a safe gap to a leader `gap` metres ahead (bumper to centre).
pub(super) fn following_speed(gap: f64) -> f64 {
    ((gap - 9.0) / 1.2).max(0.0)
}

/// Arc lengths at each frame for a car that cruises at `v`, optionally stops at time
/// `stop.0` for `stop.1` seconds (2.5 m/s² both ways), and keeps its distance to a leader
/// on the same path.
pub(super) fn speed_profile(frames: usize, d: Drive, leader: Option<&[f64]>) -> Vec<f64> {
    let (mut q, mut speed) = (d.q0, d.v);
    let mut out = Vec::with_capacity(frames);
    let sub = 10;
    let dt = DT / sub as f64;
    for f in 0..frames {
        out.push(q);
        for k in 0..sub {
            let t = f as f64 * DT + k as f64 * dt;
            let mut target = match d.stop {
                Some((t0, dur)) if t >= t0 - d.v / 2.5 && t < t0 + dur => 0.0,
                _ => d.v,
            };
            if let Some(l) = leader {
                target = target.min(following_speed(leader_at(l, t) - q));
            }
            speed += (target - speed).clamp(-6.0 * dt, 2.5 * dt);
            q += speed.max(0.0) * dt;
        }
    }
    out
}

/// The ego car's arc lengths on its lane: cruise, approach the crossing and (if `stops`)
/// halt 12 m before its centre for 2 s, then pull away to `v1`.
pub(super) fn ego_profile(
    frames: usize,
    q0: f64,
    v0: f64,
    v1: f64,
    stop_q: f64,
    stops: bool,
    leader: Option<&[f64]>,
) -> Vec<f64> {
    let (mut q, mut v) = (q0, v0);
    let mut waited = 0.0;
    let mut passed = false;
    let mut out = Vec::with_capacity(frames);
    let sub = 10;
    let dt = DT / sub as f64;
    for f in 0..frames {
        out.push(q);
        for k in 0..sub {
            let t = f as f64 * DT + k as f64 * dt;
            let to_stop = stop_q - q;
            let follow = leader.map_or(f64::INFINITY, |l| following_speed(leader_at(l, t) - q));
            let target = if !passed && to_stop > 0.0 {
                if stops {
                    // v² = 2 a d with a = 1.8 m/s²
                    (2.0 * 1.8 * (to_stop - 0.5).max(0.0)).sqrt().min(v0)
                } else {
                    (4.0f64).max((2.0 * 1.8 * to_stop).sqrt()).min(v0)
                }
            } else {
                v1
            };
            let target: f64 = target.min(follow);
            if !passed && stops && to_stop < 0.6 && v < 0.3 {
                v = 0.0;
                waited += dt;
                if waited >= 2.0 {
                    passed = true;
                }
                continue;
            }
            if !stops && to_stop <= 0.0 {
                passed = true;
            }
            if stops && to_stop <= 0.0 {
                passed = true;
            }
            v += (target - v).clamp(-6.0 * dt, 1.8 * dt);
            q += v.max(0.0) * dt;
        }
    }
    out
}

/// Random body parameters outside the built-in models (for cars not in the space).
pub(super) fn odd_params(rng: &mut impl Rng) -> CarParams {
    let models = builtin_models();
    let base = models[rng.random_range(0..models.len())].1;
    let mut p = base;
    p.length = (base.length * rng.random_range(0.85..1.2)).clamp(3.0, 6.0);
    p.height = (base.height * rng.random_range(0.85..1.2)).clamp(1.15, 2.2);
    p.hood = (base.hood + rng.random_range(-0.08..0.08)).clamp(0.08, 0.35);
    p.tumblehome = rng.random_range(0.0..0.3);
    p.rear_window = (base.rear_window + rng.random_range(-0.05..0.1)).clamp(0.0, 0.3);
    p
}
