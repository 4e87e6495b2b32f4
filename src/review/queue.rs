//! The review queue: tracks sorted by how much they need a human look.
//!
//! A track's priority adds up reasons, each scored in [0, 1] (ground-truth disagreement 2):
//! a traversed distance near the 3 m threshold, a zero-crossing rate near 40 %, few
//! observations, an automatic state undecided (1.5) or less than [`BULK_ACCEPT_CONFIDENCE`]
//! sure, a large correction by the refinement, a high Chamfer residual, and a state that
//! disagrees with ground truth when it is loaded. Decided tracks go last.

use super::decision::Verdict;
use super::session::Session;
use crate::kitti::labels::TrackId;
use crate::pipeline::motion::MotionState;
use crate::pipeline::temporal::median;
use serde::Serialize;
use std::collections::BTreeMap;

/// The confidence a bulk accept asks of a track's automatic state by default (the app's
/// Shift+A; `ttl decide accept-confident:P` names its own).
pub const BULK_ACCEPT_CONFIDENCE: f64 = 0.95;

/// The paper's traversed-distance threshold, metres.
pub const DISTANCE_THRESHOLD_M: f64 = 3.0;
/// The paper's zero-crossing-rate threshold.
pub const ZERO_CROSSING_THRESHOLD: f64 = 0.4;

/// Why a track is in the queue where it is.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QueueEntry {
    /// The track.
    pub track: TrackId,
    /// Higher first.
    pub priority: f64,
    /// Whether it has a verdict (decided tracks come after all pending ones).
    pub decided: bool,
    /// The reasons, most important first, e.g. "distance 2.8 m near 3 m".
    pub reasons: Vec<String>,
}

/// A bump centred at `c` with width `w`: 1 at the centre, → 0 away from it.
fn near(x: f64, c: f64, w: f64) -> f64 {
    (-((x - c) / w).powi(2)).exp()
}

/// One track's priority and reasons.
pub fn track_priority(
    session: &Session,
    id: TrackId,
    gt: Option<&BTreeMap<TrackId, MotionState>>,
) -> Option<QueueEntry> {
    let t = session.track(id)?;
    let ev = &t.report.evidence;
    let mut parts: Vec<(f64, String)> = Vec::new();
    let dist = near(ev.distance, DISTANCE_THRESHOLD_M, 1.0);
    if dist > 0.1 {
        parts.push((dist, format!("distance {:.1} m near 3 m", ev.distance)));
    }
    let zcr = near(ev.zero_crossing_rate, ZERO_CROSSING_THRESHOLD, 0.1);
    if zcr > 0.1 {
        parts.push((
            zcr,
            format!(
                "zero crossings {:.0} % near 40 %",
                100.0 * ev.zero_crossing_rate
            ),
        ));
    }
    // The automatic state, unless the reviewer set one: undecided (1.5), or less than
    // BULK_ACCEPT_CONFIDENCE sure.
    let c = ev.confidence();
    let overridden = session.decisions.get(id).state.is_some();
    if !overridden && ev.state == MotionState::Undecided {
        parts.push((1.5, "state undecided".to_string()));
    } else if !overridden && c < BULK_ACCEPT_CONFIDENCE {
        parts.push(((1.0 - c).min(1.0), format!("state {:.0} % sure", 100.0 * c)));
    }
    let n = t.report.observations.len();
    if n < 10 {
        parts.push(((10 - n) as f64 / 10.0, format!("{n} observations")));
    }
    let shifts: Vec<f64> = t
        .report
        .observations
        .iter()
        .filter_map(|o| {
            let i = o.initial?;
            let (a, b) = (i.location, o.refined.location);
            Some(((a.x - b.x).powi(2) + (a.z - b.z).powi(2)).sqrt())
        })
        .collect();
    if !shifts.is_empty() {
        let m = median(&shifts);
        if m > 0.5 {
            parts.push(((m / 2.0).min(1.0), format!("moved {m:.1} m by refinement")));
        }
    }
    let cds: Vec<f64> = t
        .report
        .observations
        .iter()
        .filter_map(|o| o.loss_after.chamfer)
        .collect();
    if !cds.is_empty() {
        let m = median(&cds);
        if m > 0.05 {
            parts.push(((m / 0.25).min(1.0), format!("Chamfer residual {m:.2}")));
        }
    }
    let state = session.state(id)?;
    if let Some(g) = gt.and_then(|g| g.get(&id))
        && *g != MotionState::Undecided
        && *g != state
    {
        parts.push((2.0, format!("ground truth says {g:?}").to_lowercase()));
    }
    parts.sort_by(|a, b| b.0.total_cmp(&a.0));
    Some(QueueEntry {
        track: id,
        priority: parts.iter().map(|p| p.0).sum(),
        decided: session.decisions.get(id).verdict != Verdict::Pending,
        reasons: parts.into_iter().map(|p| p.1).collect(),
    })
}

/// Every track, pending ones first, each group by priority (ties by id).
pub fn review_queue(
    session: &Session,
    gt: Option<&BTreeMap<TrackId, MotionState>>,
) -> Vec<QueueEntry> {
    let mut q: Vec<QueueEntry> = session
        .tracks
        .iter()
        .filter_map(|t| track_priority(session, t.id(), gt))
        .collect();
    q.sort_by(|a, b| {
        a.decided
            .cmp(&b.decided)
            .then(b.priority.total_cmp(&a.priority))
            .then(a.track.cmp(&b.track))
    });
    q
}

/// The next pending track after `current` in queue order (wrapping), if any is pending.
pub fn next_pending(queue: &[QueueEntry], current: Option<TrackId>) -> Option<TrackId> {
    let start = current
        .and_then(|c| queue.iter().position(|e| e.track == c))
        .map_or(0, |i| i + 1);
    (0..queue.len())
        .map(|k| &queue[(start + k) % queue.len()])
        .find(|e| !e.decided && Some(e.track) != current)
        .map(|e| e.track)
}
