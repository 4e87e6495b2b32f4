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
    /// The bulk step this change belongs to (its changes are undone and redone together);
    /// `None` for a single action.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group: Option<u64>,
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
            group: None,
        });
        self.redo.clear();
        true
    }

    /// Applies `actions` as one step (undone and redone together); returns how many
    /// changed something. Clears the redo stack when any did.
    pub fn apply_all(&mut self, actions: impl IntoIterator<Item = Action>, time_ms: u64) -> usize {
        let group = self
            .undo
            .iter()
            .chain(&self.redo)
            .filter_map(|c| c.group)
            .max()
            .map_or(1, |g| g + 1);
        let mut n = 0;
        for action in actions {
            let before_len = self.undo.len();
            if self.apply(action, time_ms) {
                if let Some(c) = self.undo.get_mut(before_len) {
                    c.group = Some(group);
                }
                n += 1;
            }
        }
        n
    }

    fn set(&mut self, track: TrackId, d: TrackDecision, time_ms: u64) {
        if d.is_touched() {
            self.current.insert(track, (d, time_ms));
        } else {
            self.current.remove(&track);
        }
    }

    /// Undoes the last action (or the last bulk step, whole); returns its first change.
    pub fn undo(&mut self, time_ms: u64) -> Option<Change> {
        self.undo_step(time_ms).into_iter().last()
    }

    /// Undoes the last step: one action, or every change of a bulk step. Returns the
    /// changes undone, last applied first.
    pub fn undo_step(&mut self, time_ms: u64) -> Vec<Change> {
        let mut out = Vec::new();
        while let Some(c) = self.undo.pop() {
            let group = c.group;
            self.set(c.action.track(), c.before.clone(), time_ms);
            self.redo.push(c.clone());
            out.push(c);
            if group.is_none() || self.undo.last().and_then(|n| n.group) != group {
                break;
            }
        }
        out
    }

    /// Redoes the last undone action (or bulk step, whole); returns its last change.
    pub fn redo(&mut self, time_ms: u64) -> Option<Change> {
        self.redo_step(time_ms).into_iter().last()
    }

    /// Redoes the last undone step; returns its changes in the order applied.
    pub fn redo_step(&mut self, time_ms: u64) -> Vec<Change> {
        let mut out = Vec::new();
        while let Some(c) = self.redo.pop() {
            let group = c.group;
            self.set(c.action.track(), c.after.clone(), time_ms);
            self.undo.push(c.clone());
            out.push(c);
            if group.is_none() || self.redo.last().and_then(|n| n.group) != group {
                break;
            }
        }
        out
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
    fn a_bulk_step_is_undone_and_redone_whole() {
        let mut d = Decisions::default();
        d.apply(Action::Reject { track: TrackId(9) }, 1);
        let n = d.apply_all(
            [1, 2, 3, 9].map(|t| Action::Accept { track: TrackId(t) }),
            2,
        );
        assert_eq!(n, 4);
        d.apply(Action::Accept { track: TrackId(4) }, 3);
        // Undo: first the single action, then the whole bulk step, then the rejection.
        assert_eq!(d.undo_step(4).len(), 1);
        assert_eq!(d.get(TrackId(3)).verdict, Verdict::Accepted);
        let undone = d.undo_step(5);
        assert_eq!(undone.len(), 4);
        for t in [1, 2, 3] {
            assert!(!d.get(TrackId(t)).is_touched(), "track {t}");
        }
        assert_eq!(d.get(TrackId(9)).verdict, Verdict::Rejected);
        assert_eq!(d.undo_step(6).len(), 1);
        assert_eq!(d.touched().count(), 0);
        // Redo in order: the rejection, then the bulk step whole.
        assert_eq!(d.redo_step(7).len(), 1);
        assert_eq!(d.redo_step(8).len(), 4);
        assert_eq!(d.get(TrackId(9)).verdict, Verdict::Accepted);
        assert_eq!(d.get(TrackId(4)).verdict, Verdict::Pending);
        // Two bulk steps in a row stay two steps, also after a save and load.
        d.apply_all([Action::Reject { track: TrackId(5) }], 9);
        let back: Decisions = serde_json::from_str(&serde_json::to_string(&d).unwrap()).unwrap();
        let mut back = back;
        assert_eq!(back.undo_step(10).len(), 1);
        assert_eq!(back.undo_step(11).len(), 4);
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
