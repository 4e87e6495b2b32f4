//! A reviewer's decisions on a sequence's tracks, with undo and redo of every action.
//!
//! The decisions are a map from track to [`TrackDecision`]; every [`Action`] is recorded as
//! a [`Change`] holding the track's decision before and after, so that undo restores the
//! before, redo the after, and the history says who decided what and when.

use crate::kitti::labels::{FrameIdx, TrackId};
use crate::pipeline::motion::MotionState;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// What the reviewer decided about a whole track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Not looked at yet.
    #[default]
    Pending,
    /// Its refined boxes go into the export.
    Accepted,
    /// Left out of the export.
    Rejected,
}

/// One track's decision.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TrackDecision {
    /// The motion state the reviewer set (`None`: the automatic classification stands).
    pub state: Option<MotionState>,
    /// Accepted, rejected or pending.
    pub verdict: Verdict,
    /// Single observations rejected (left out of the export even when the track is accepted).
    pub rejected_frames: BTreeSet<FrameIdx>,
}

impl TrackDecision {
    /// Whether the reviewer has done anything to this track.
    pub fn is_touched(&self) -> bool {
        self.state.is_some() || self.verdict != Verdict::Pending || !self.rejected_frames.is_empty()
    }
}

/// A review action.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "action", rename_all = "snake_case")]
pub enum Action {
    /// Override the motion state.
    SetState {
        /// Track.
        track: TrackId,
        /// The reviewer's state.
        state: MotionState,
    },
    /// Accept the track.
    Accept {
        /// Track.
        track: TrackId,
    },
    /// Reject the track.
    Reject {
        /// Track.
        track: TrackId,
    },
    /// Reject one observation of a track.
    RejectBox {
        /// Track.
        track: TrackId,
        /// Frame of the observation.
        frame: FrameIdx,
    },
    /// Take back the rejection of one observation.
    RestoreBox {
        /// Track.
        track: TrackId,
        /// Frame of the observation.
        frame: FrameIdx,
    },
}

impl Action {
    /// The track the action is about.
    pub fn track(&self) -> TrackId {
        match self {
            Action::SetState { track, .. }
            | Action::Accept { track }
            | Action::Reject { track }
            | Action::RejectBox { track, .. }
            | Action::RestoreBox { track, .. } => *track,
        }
    }

    /// The decision `before` becomes under this action.
    pub fn apply_to(&self, before: &TrackDecision) -> TrackDecision {
        let mut d = before.clone();
        match self {
            Action::SetState { state, .. } => d.state = Some(*state),
            Action::Accept { .. } => d.verdict = Verdict::Accepted,
            Action::Reject { .. } => d.verdict = Verdict::Rejected,
            Action::RejectBox { frame, .. } => {
                d.rejected_frames.insert(*frame);
            }
            Action::RestoreBox { frame, .. } => {
                d.rejected_frames.remove(frame);
            }
        }
        d
    }
}

/// One applied action: the track's decision before and after, and when (Unix ms).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Change {
    /// When the action was taken, milliseconds since the Unix epoch.
    pub time_ms: u64,
    /// The action.
    pub action: Action,
    /// The track's decision before.
    pub before: TrackDecision,
    /// The track's decision after.
    pub after: TrackDecision,
}

/// One track's entry in the saved decisions.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DecisionEntry {
    /// Track.
    pub track: TrackId,
    /// Its decision.
    #[serde(flatten)]
    pub decision: TrackDecision,
    /// When it last changed (Unix ms).
    pub time_ms: u64,
}

/// Every decision of a session, with the undo and redo stacks.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(from = "DecisionsFile", into = "DecisionsFile")]
pub struct Decisions {
    current: BTreeMap<TrackId, (TrackDecision, u64)>,
    undo: Vec<Change>,
    redo: Vec<Change>,
}

/// The saved form of [`Decisions`].
#[derive(Debug, Clone, Serialize, Deserialize)]
struct DecisionsFile {
    tracks: Vec<DecisionEntry>,
    undo: Vec<Change>,
    #[serde(default)]
    redo: Vec<Change>,
}

impl From<DecisionsFile> for Decisions {
    fn from(f: DecisionsFile) -> Self {
        Self {
            current: f
                .tracks
                .into_iter()
                .map(|e| (e.track, (e.decision, e.time_ms)))
                .collect(),
            undo: f.undo,
            redo: f.redo,
        }
    }
}

impl From<Decisions> for DecisionsFile {
    fn from(d: Decisions) -> Self {
        Self {
            tracks: d
                .current
                .into_iter()
                .map(|(track, (decision, time_ms))| DecisionEntry {
                    track,
                    decision,
                    time_ms,
                })
                .collect(),
            undo: d.undo,
            redo: d.redo,
        }
    }
}

impl Decisions {
    /// The decision on `track` (the default, pending, when none was taken).
    pub fn get(&self, track: TrackId) -> TrackDecision {
        self.current
            .get(&track)
            .map(|x| x.0.clone())
            .unwrap_or_default()
    }

    /// When `track`'s decision last changed (Unix ms).
    pub fn changed_at(&self, track: TrackId) -> Option<u64> {
        self.current.get(&track).map(|x| x.1)
    }

    /// Every track with a non-default decision.
    pub fn touched(&self) -> impl Iterator<Item = (TrackId, &TrackDecision)> {
        self.current
            .iter()
            .filter(|(_, d)| d.0.is_touched())
            .map(|(t, d)| (*t, &d.0))
    }

    /// Applies `action` at `time_ms`; returns false (and records nothing) when it changes
    /// nothing. Clears the redo stack.
    pub fn apply(&mut self, action: Action, time_ms: u64) -> bool {
        let track = action.track();
        let before = self.get(track);
        let after = action.apply_to(&before);
        if after == before {
            return false;
        }
        self.set(track, after.clone(), time_ms);
        self.undo.push(Change {
            time_ms,
            action,
            before,
            after,
        });
        self.redo.clear();
        true
    }

    fn set(&mut self, track: TrackId, d: TrackDecision, time_ms: u64) {
        if d.is_touched() {
            self.current.insert(track, (d, time_ms));
        } else {
            self.current.remove(&track);
        }
    }

    /// Undoes the last action; returns it.
    pub fn undo(&mut self, time_ms: u64) -> Option<Change> {
        let c = self.undo.pop()?;
        self.set(c.action.track(), c.before.clone(), time_ms);
        self.redo.push(c.clone());
        Some(c)
    }

    /// Redoes the last undone action; returns it.
    pub fn redo(&mut self, time_ms: u64) -> Option<Change> {
        let c = self.redo.pop()?;
        self.set(c.action.track(), c.after.clone(), time_ms);
        self.undo.push(c.clone());
        Some(c)
    }

    /// Actions that can be undone, oldest first (the history).
    pub fn history(&self) -> &[Change] {
        &self.undo
    }

    /// Actions that can be redone, the next one last.
    pub fn redo_stack(&self) -> &[Change] {
        &self.redo
    }

    /// Whether there is something to redo.
    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    /// The overridden motion states, for re-refinement.
    pub fn state_overrides(&self) -> BTreeMap<u32, MotionState> {
        self.current
            .iter()
            .filter_map(|(t, d)| d.0.state.map(|s| (t.0, s)))
            .collect()
    }
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undo_redo_restore_every_step() {
        let mut d = Decisions::default();
        let t = TrackId(4);
        assert!(d.apply(
            Action::SetState {
                track: t,
                state: MotionState::Moving
            },
            1
        ));
        assert!(d.apply(Action::Accept { track: t }, 2));
        assert!(!d.apply(Action::Accept { track: t }, 3), "no-op recorded");
        assert_eq!(d.get(t).verdict, Verdict::Accepted);
        d.undo(4);
        assert_eq!(d.get(t).verdict, Verdict::Pending);
        assert_eq!(d.get(t).state, Some(MotionState::Moving));
        d.undo(5);
        assert!(!d.get(t).is_touched());
        assert_eq!(d.touched().count(), 0);
        d.redo(6);
        d.redo(7);
        assert_eq!(d.get(t).verdict, Verdict::Accepted);
        assert!(d.redo(8).is_none());
        // A new action clears the redo stack.
        d.undo(9);
        d.apply(Action::Reject { track: t }, 10);
        assert!(!d.can_redo());
        assert_eq!(d.get(t).verdict, Verdict::Rejected);
    }

    #[test]
    fn decisions_round_trip_through_json() {
        let mut d = Decisions::default();
        d.apply(
            Action::RejectBox {
                track: TrackId(1),
                frame: FrameIdx(7),
            },
            11,
        );
        d.apply(Action::Accept { track: TrackId(2) }, 12);
        d.undo(13);
        let s = serde_json::to_string(&d).unwrap();
        let back: Decisions = serde_json::from_str(&s).unwrap();
        assert_eq!(back, d);
        assert!(back.can_redo());
    }
}
