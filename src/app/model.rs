//! The one model every view reads: the open sequence, its review session, the frame cursor,
//! the selection and the layers. Views never change it directly: they return
//! [`ViewEvent`]s, and the app applies them here.

use super::worker::{Job, PreparedFrame};
use crate::error::Result;
use crate::geometry::Box3d;
use crate::kitti::labels::{FrameIdx, TrackId};
use crate::pipeline::config::RefineConfig;
use crate::pipeline::motion::MotionState;
use crate::pipeline::refine::{Overrides, RefinedSequence};
use crate::review::decision::{Action, TrackDecision, Verdict, now_ms};
use crate::review::profile::{TrackProfile, track_profile};
use crate::review::queue::{QueueEntry, next_pending, review_queue};
use crate::review::session::{Session, SessionLock};
use crate::review::source::ReviewSource;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// What a view asks the app to do.
#[derive(Debug, Clone, PartialEq)]
pub enum ViewEvent {
    /// Select a track (or clear the selection).
    Select(Option<TrackId>),
    /// Select a track and jump to its observation nearest the cursor.
    SelectAndJump(TrackId),
    /// Move the cursor.
    Frame(u32),
    /// A review action.
    Act(Action),
    /// Accept every pending track whose state is at least this sure, as one step.
    AcceptConfident(f64),
}

/// Which layers the views draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Layers {
    /// The detector's boxes.
    pub initial: bool,
    /// The refined boxes.
    pub refined: bool,
    /// Ground truth.
    pub ground_truth: bool,
    /// Lidar points projected into the camera image.
    pub lidar_in_camera: bool,
    /// Instance masks over the camera image.
    pub masks: bool,
}

impl Default for Layers {
    fn default() -> Self {
        Self {
            initial: true,
            refined: true,
            ground_truth: false,
            lidar_in_camera: false,
            masks: false,
        }
    }
}

/// One refined box at a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameBox {
    /// Its track.
    pub track: TrackId,
    /// The refined box.
    pub refined: Box3d,
    /// The detector's box (none when propagated).
    pub initial: Option<Box3d>,
    /// Propagated into a frame where the car was missed.
    pub propagated: bool,
}

/// Frames kept decoded in memory (the cursor's neighbourhood).
pub const FRAME_CACHE: usize = 8;

/// The shared model.
pub struct Model {
    /// The open sequence.
    pub source: Arc<ReviewSource>,
    /// The review session (none until the first refinement arrives).
    pub session: Option<Session>,
    /// Where the session is saved.
    pub session_path: PathBuf,
    /// The session's lock, held while the app has it open (one writer at a time).
    pub session_lock: SessionLock,
    /// The refinement configuration.
    pub config: RefineConfig,
    /// The frame cursor.
    pub frame: u32,
    /// The selected track.
    pub selected: Option<TrackId>,
    /// Layer switches.
    pub layers: Layers,
    /// Ground-truth motion state per track (empty without ground truth).
    pub gt_states: BTreeMap<TrackId, MotionState>,
    /// The review queue.
    pub queue: Vec<QueueEntry>,
    /// Per track: what the velocity view and the trajectory draw.
    pub profiles: BTreeMap<TrackId, TrackProfile>,
    /// Refined boxes per frame.
    pub by_frame: BTreeMap<u32, Vec<FrameBox>>,
    /// Detection index → track.
    pub det_track: HashMap<usize, TrackId>,
    /// Decoded frames near the cursor.
    pub frames: BTreeMap<u32, Arc<PreparedFrame>>,
    /// A line for the status bar.
    pub status: String,
    /// Problems to show (newest last).
    pub errors: Vec<String>,
    /// Unsaved changes since.
    pub dirty_since: Option<Instant>,
    /// Tracks being re-refined.
    pub refining_tracks: BTreeSet<TrackId>,
    /// The worker's current stage.
    pub stage: Option<&'static str>,
    /// Until the first queue exists: select its first track (moving the cursor to it when
    /// `true`), so that the reviewer's first key acts on what the queue shows first.
    pub select_first: Option<bool>,
}

impl Model {
    /// A model over a source, with an optional restored session.
    pub fn new(
        source: Arc<ReviewSource>,
        session: Option<Session>,
        session_path: PathBuf,
        session_lock: SessionLock,
        fresh_config: RefineConfig,
    ) -> Self {
        let config = session.as_ref().map_or(fresh_config, |s| s.config.clone());
        let mut m = Self {
            source,
            session,
            session_path,
            session_lock,
            config,
            frame: 0,
            selected: None,
            layers: Layers::default(),
            gt_states: BTreeMap::new(),
            queue: Vec::new(),
            profiles: BTreeMap::new(),
            by_frame: BTreeMap::new(),
            det_track: HashMap::new(),
            frames: BTreeMap::new(),
            status: String::new(),
            errors: Vec::new(),
            dirty_since: None,
            refining_tracks: BTreeSet::new(),
            stage: None,
            select_first: Some(true),
        };
        m.layers.ground_truth = !m.source.ground_truth.is_empty();
        m.rebuild();
        m
    }

    /// Frames in the sequence.
    pub fn frame_count(&self) -> u32 {
        self.source.frames
    }

    /// Recomputes everything derived from the session.
    pub fn rebuild(&mut self) {
        self.by_frame.clear();
        self.det_track.clear();
        self.profiles.clear();
        let Some(s) = &self.session else {
            self.queue.clear();
            return;
        };
        for t in &s.tracks {
            for o in &t.report.observations {
                self.by_frame.entry(o.frame.0).or_default().push(FrameBox {
                    track: t.id(),
                    refined: o.refined,
                    initial: o.initial,
                    propagated: o.propagated,
                });
                if let Some(d) = o.detection {
                    self.det_track.insert(d, t.id());
                }
            }
            if let Some(p) = &self.source.poses {
                self.profiles
                    .insert(t.id(), track_profile(t, p, &self.config));
            }
        }
        self.gt_states = self.source.gt_states_of(s);
        self.rebuild_queue();
        if let Some(jump) = self.select_first
            && !self.queue.is_empty()
        {
            self.select_first = None;
            if self.selected.is_none() {
                let first = next_pending(&self.queue, None).or(self.queue.first().map(|e| e.track));
                self.select(first, jump);
            }
        }
    }

    fn rebuild_queue(&mut self) {
        if let Some(s) = &self.session {
            let gt = (!self.gt_states.is_empty()).then_some(&self.gt_states);
            self.queue = review_queue(s, gt);
        }
    }

    /// The current state of a track (the reviewer's, else the automatic one).
    pub fn state_of(&self, t: TrackId) -> MotionState {
        self.session
            .as_ref()
            .and_then(|s| s.state(t))
            .unwrap_or(MotionState::Undecided)
    }

    /// The reviewer's decision on a track.
    pub fn decision(&self, t: TrackId) -> TrackDecision {
        self.session
            .as_ref()
            .map(|s| s.decisions.get(t))
            .unwrap_or_default()
    }

    /// Tracks reviewed (accepted or rejected) and in all.
    pub fn progress(&self) -> (usize, usize) {
        self.session
            .as_ref()
            .map_or((0, 0), |s| (s.decided(), s.tracks.len()))
    }

    /// The decoded current frame, when loaded.
    pub fn current(&self) -> Option<&Arc<PreparedFrame>> {
        self.frames.get(&self.frame)
    }

    /// Keeps a loaded frame, dropping the ones furthest from the cursor.
    pub fn insert_frame(&mut self, f: Arc<PreparedFrame>) {
        self.frames.insert(f.frame, f);
        while self.frames.len() > FRAME_CACHE {
            let cur = self.frame;
            let far = self.frames.keys().copied().max_by_key(|k| k.abs_diff(cur));
            if let Some(k) = far {
                self.frames.remove(&k);
            }
        }
    }

    /// Moves the cursor (clamped).
    pub fn set_frame(&mut self, f: u32) {
        self.frame = f.min(self.frame_count().saturating_sub(1));
    }

    /// Selects a track; with `jump`, moves to its observation nearest the cursor.
    pub fn select(&mut self, t: Option<TrackId>, jump: bool) {
        self.selected = t;
        if let (Some(t), true) = (t, jump)
            && let Some(tr) = self.session.as_ref().and_then(|s| s.track(t))
            && !tr
                .report
                .observations
                .iter()
                .any(|o| o.frame.0 == self.frame)
            && let Some(o) = tr
                .report
                .observations
                .iter()
                .min_by_key(|o| o.frame.0.abs_diff(self.frame))
        {
            self.frame = o.frame.0;
        }
    }

    /// The next (`+1`) or previous (`-1`) track in queue order.
    pub fn step_track(&mut self, dir: i32) {
        if self.queue.is_empty() {
            return;
        }
        let n = self.queue.len() as i64;
        let i = self
            .selected
            .and_then(|s| self.queue.iter().position(|e| e.track == s))
            .map_or(if dir > 0 { -1 } else { 0 }, |i| i as i64);
        let j = (i + i64::from(dir)).rem_euclid(n) as usize;
        let t = self.queue[j].track;
        self.select(Some(t), true);
    }

    /// Applies a review action; returns the re-refinement it calls for.
    pub fn act(&mut self, action: Action) -> Option<Job> {
        let s = self.session.as_mut()?;
        let track = action.track();
        let verdict_action = matches!(action, Action::Accept { .. } | Action::Reject { .. });
        let state_action = matches!(action, Action::SetState { .. });
        if !s.decisions.apply(action, now_ms()) {
            return None;
        }
        s.modified_ms = now_ms();
        self.dirty_since.get_or_insert_with(Instant::now);
        self.rebuild_queue();
        if verdict_action {
            // Auto-advance to the next track that needs a look.
            if let Some(n) = next_pending(&self.queue, Some(track)) {
                self.select(Some(n), true);
            }
        }
        state_action.then(|| self.rerefine_job(track))
    }

    /// Accepts, as one undo step, every pending track whose automatic state is at least
    /// `threshold` sure; returns how many. The selection moves on if its track was taken.
    pub fn accept_confident(&mut self, threshold: f64) -> usize {
        let Some(s) = self.session.as_mut() else {
            return 0;
        };
        let n = s.accept_confident(threshold, now_ms());
        if n == 0 {
            return 0;
        }
        s.modified_ms = now_ms();
        self.dirty_since.get_or_insert_with(Instant::now);
        self.rebuild_queue();
        let sel = self.selected;
        if sel.is_none_or(|t| self.verdict(t) != Verdict::Pending)
            && let Some(t) = next_pending(&self.queue, sel)
        {
            self.select(Some(t), true);
        }
        n
    }

    /// The job that re-refines one track with the session's overrides.
    pub fn rerefine_job(&mut self, track: TrackId) -> Job {
        self.refining_tracks.insert(track);
        let states = self
            .session
            .as_ref()
            .map(|s| s.decisions.state_overrides())
            .unwrap_or_default();
        Job::Tracks {
            config: self.config.clone(),
            overrides: Overrides {
                states,
                only: Some(std::iter::once(track.0).collect()),
            },
        }
    }

    /// Undoes (or with `redo`, redoes) the last action; returns the re-refinement it calls for.
    pub fn undo(&mut self, redo: bool) -> Option<Job> {
        let s = self.session.as_mut()?;
        let c = if redo {
            s.decisions.redo(now_ms())?
        } else {
            s.decisions.undo(now_ms())?
        };
        s.modified_ms = now_ms();
        self.dirty_since.get_or_insert_with(Instant::now);
        self.rebuild_queue();
        let t = c.action.track();
        self.select(Some(t), true);
        (c.before.state != c.after.state).then(|| self.rerefine_job(t))
    }

    /// Takes a refinement result into the session.
    pub fn on_refined(&mut self, result: &RefinedSequence, partial: bool) {
        match &mut self.session {
            Some(s) if partial => {
                s.replace_tracks(result);
                for r in &result.report.tracks {
                    self.refining_tracks.remove(&TrackId(r.id));
                }
            }
            Some(s) => {
                let decisions = std::mem::take(&mut s.decisions);
                let mut fresh = Session::new(s.key.clone(), self.config.clone(), s.frames, result);
                fresh.decisions = decisions;
                fresh.created_ms = s.created_ms;
                *s = fresh;
                self.refining_tracks.clear();
            }
            None => {
                self.session = Some(Session::new(
                    self.source.key(),
                    self.config.clone(),
                    self.source.frames,
                    result,
                ));
            }
        }
        self.dirty_since.get_or_insert_with(Instant::now);
        self.rebuild();
    }

    /// Saves the session now (atomically).
    pub fn save(&mut self) -> Result<()> {
        if let Some(s) = &self.session {
            s.save(&self.session_path, &self.session_lock)?;
        }
        self.dirty_since = None;
        Ok(())
    }

    /// Whether the selected track is decided, for the views' marks.
    pub fn verdict(&self, t: TrackId) -> Verdict {
        self.decision(t).verdict
    }

    /// Whether the observation of `t` at `frame` is rejected.
    pub fn box_rejected(&self, t: TrackId, frame: u32) -> bool {
        self.decision(t).rejected_frames.contains(&FrameIdx(frame))
    }
}
