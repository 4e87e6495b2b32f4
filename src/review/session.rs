//! Review sessions: one JSON file per (dataset, sequence, detections), holding the
//! refinement the reviewer saw and every decision with its time. Written atomically; a
//! damaged file or one from a newer version is reported and set aside, never overwritten.
//!
//! Schema (`time-to-label/review-session`, version 1), documented in docs/formats.md:
//! `dataset`, `sequence`, `detections` (absolute paths / names), `config` (the
//! [`RefineConfig`]), `frames`, `created_ms`, `modified_ms`, `tracks` (per track the
//! refinement report and its refined `label_02` lines), `untracked`, `decisions`
//! (`tracks`: current decision per touched track with its time; `undo` / `redo`: every
//! change with its time, before and after).

use super::decision::{Decisions, Verdict, now_ms};
use crate::error::{Error, Result};
use crate::fsutil::{fnv1a, read_text, write_atomic};
use crate::kitti::labels::{Label, LabelFormat, TrackId};
use crate::pipeline::config::RefineConfig;
use crate::pipeline::motion::MotionState;
use crate::pipeline::refine::{RefinedSequence, TrackReport};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The session schema name.
pub const SESSION_SCHEMA: &str = "time-to-label/review-session";
/// The session schema version this build reads and writes.
pub const SESSION_VERSION: u32 = 1;
/// Environment variable that moves the sessions folder (tests, shared machines).
pub const SESSIONS_DIR_ENV: &str = "TTL_SESSIONS_DIR";

/// Which review a session belongs to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SessionKey {
    /// The dataset root (absolute).
    pub dataset: PathBuf,
    /// The sequence.
    pub sequence: String,
    /// The detections file the refinement started from (absolute).
    pub detections: PathBuf,
}

impl SessionKey {
    /// Makes a key with absolute paths (as given when they cannot be resolved).
    pub fn new(dataset: &Path, sequence: &str, detections: &Path) -> Self {
        let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
        Self {
            dataset: abs(dataset),
            sequence: sequence.to_string(),
            detections: abs(detections),
        }
    }

    /// The session's file name: `NAME-SSSS-HASH.json`.
    pub fn file_name(&self) -> String {
        let name = self
            .dataset
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "dataset".into());
        let name: String = name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect();
        let key = format!(
            "{}\n{}\n{}",
            self.dataset.display(),
            self.sequence,
            self.detections.display()
        );
        format!(
            "{name}-{}-{:016x}.json",
            self.sequence,
            fnv1a(key.as_bytes())
        )
    }
}

/// One track of the refinement the reviewer saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionTrack {
    /// The refinement report of the track (state, evidence, observations, losses).
    pub report: TrackReport,
    /// Its refined boxes as `label_02` lines (exactly what an export writes).
    pub labels: Vec<String>,
}

impl SessionTrack {
    /// The track id.
    pub fn id(&self) -> TrackId {
        TrackId(self.report.id)
    }

    /// The refined labels, parsed.
    pub fn parsed_labels(&self, session_path: &Path) -> Result<Vec<Label>> {
        self.labels
            .iter()
            .enumerate()
            .map(|(i, l)| Label::parse_line(session_path, i + 1, l, LabelFormat::Tracking))
            .collect()
    }
}

/// A review session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Session {
    /// [`SESSION_SCHEMA`].
    pub schema: String,
    /// [`SESSION_VERSION`].
    pub version: u32,
    /// Which review.
    #[serde(flatten)]
    pub key: SessionKey,
    /// The refinement configuration.
    pub config: RefineConfig,
    /// Frames in the sequence.
    pub frames: u32,
    /// Created, Unix ms.
    pub created_ms: u64,
    /// Last change, Unix ms.
    pub modified_ms: u64,
    /// The refinement, track by track.
    pub tracks: Vec<SessionTrack>,
    /// Detections in no track.
    pub untracked: usize,
    /// The reviewer's decisions.
    pub decisions: Decisions,
}

impl Session {
    /// A fresh session over a refinement.
    pub fn new(
        key: SessionKey,
        config: RefineConfig,
        frames: u32,
        refined: &RefinedSequence,
    ) -> Self {
        let now = now_ms();
        let mut s = Self {
            schema: SESSION_SCHEMA.into(),
            version: SESSION_VERSION,
            key,
            config,
            frames,
            created_ms: now,
            modified_ms: now,
            tracks: Vec::new(),
            untracked: refined.report.untracked_detections,
            decisions: Decisions::default(),
        };
        s.replace_tracks(refined);
        s
    }

    /// Replaces the refinement of every track `refined` holds (a whole or a partial
    /// re-refinement), keeping the others.
    pub fn replace_tracks(&mut self, refined: &RefinedSequence) {
        for r in &refined.report.tracks {
            let labels = refined
                .labels
                .iter()
                .filter(|l| l.track_id == Some(TrackId(r.id)))
                .map(|l| l.to_line(LabelFormat::Tracking))
                .collect();
            let t = SessionTrack {
                report: r.clone(),
                labels,
            };
            match self.tracks.iter_mut().find(|x| x.report.id == r.id) {
                Some(x) => *x = t,
                None => self.tracks.push(t),
            }
        }
        self.tracks.sort_by_key(|t| t.report.id);
    }

    /// The track with id `id`.
    pub fn track(&self, id: TrackId) -> Option<&SessionTrack> {
        self.tracks.iter().find(|t| t.report.id == id.0)
    }

    /// The state a track has now: the reviewer's, else the automatic one.
    pub fn state(&self, id: TrackId) -> Option<MotionState> {
        let auto = self.track(id)?.report.evidence.state;
        Some(self.decisions.get(id).state.unwrap_or(auto))
    }

    /// The pending tracks whose automatic motion state is at least `threshold` sure
    /// ([`crate::pipeline::motion::MotionEvidence::confidence`]) and not overridden by the
    /// reviewer: the ones a bulk accept takes.
    pub fn confident_tracks(&self, threshold: f64) -> Vec<TrackId> {
        self.tracks
            .iter()
            .filter(|t| {
                let d = self.decisions.get(t.id());
                d.verdict == Verdict::Pending
                    && d.state.is_none()
                    && t.report.evidence.confidence() >= threshold
            })
            .map(SessionTrack::id)
            .collect()
    }

    /// Accepts every [`Self::confident_tracks`] in one step (one undo takes it back);
    /// returns how many.
    pub fn accept_confident(&mut self, threshold: f64, time_ms: u64) -> usize {
        let tracks = self.confident_tracks(threshold);
        self.decisions.apply_all(
            tracks
                .into_iter()
                .map(|track| crate::review::Action::Accept { track }),
            time_ms,
        )
    }

    /// Tracks with a verdict (accepted or rejected).
    pub fn decided(&self) -> usize {
        self.tracks
            .iter()
            .filter(|t| self.decisions.get(t.id()).verdict != Verdict::Pending)
            .count()
    }

    /// Serialises, checks that the text reads back, and writes atomically over the file
    /// `path` names (through a symlink, to its target). Only the holder of the session's
    /// [`SessionLock`] may save, so two writers never lose each other's decisions.
    pub fn save(&self, path: &Path, lock: &SessionLock) -> Result<()> {
        let target = follow_link(path);
        if lock.session != target {
            return Err(Error::Internal(format!(
                "saving {} under the lock of {}",
                target.display(),
                lock.session.display()
            )));
        }
        check_utf8_path(&self.key.dataset)?;
        check_utf8_path(&self.key.detections)?;
        // Never over (or inside) the dataset or the detections it reviews.
        crate::guard::check_file(
            &target,
            crate::guard::OutputKind::Session,
            &[&self.key.dataset, &self.key.detections],
            crate::guard::Allow::default(),
        )?;
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
        // A value JSON cannot carry (a NaN would become null) must not reach the disk.
        let back: Session = serde_json::from_str(&text).map_err(|e| Error::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
        if back.tracks.len() != self.tracks.len() {
            return Err(Error::dataset(
                path,
                "session does not read back; not saved",
            ));
        }
        write_atomic(&target, text.as_bytes())
    }

    /// Reads a session, checking its schema, its version and every field that can be
    /// checked without the dataset ([`Session::validate`]).
    pub fn load(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        let head: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
        let schema = head.get("schema").and_then(|v| v.as_str()).unwrap_or("");
        if schema != SESSION_SCHEMA {
            return Err(Error::dataset(
                path,
                format!("not a review session (schema {schema:?}, expected {SESSION_SCHEMA:?})"),
            ));
        }
        let version = head
            .get("version")
            .and_then(serde_json::Value::as_u64)
            .unwrap_or(0);
        if version > u64::from(SESSION_VERSION) {
            return Err(Error::dataset(
                path,
                format!(
                    "session version {version} is newer than this build reads ({SESSION_VERSION}); update time-to-label"
                ),
            ));
        }
        if version == 0 {
            return Err(Error::dataset(
                path,
                format!(
                    "session version {} is not one this build knows (it reads version {SESSION_VERSION})",
                    head.get("version")
                        .map_or("(none)".to_string(), |v| v.to_string())
                ),
            ));
        }
        let s: Session = serde_json::from_value(head).map_err(|e| Error::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
        s.validate(path)?;
        Ok(s)
    }

    /// Checks what a session file could get wrong: the sequence a plain name, the frame
    /// count within [`MAX_FRAMES`], track ids unique, every refined box on a frame of the
    /// sequence and of its own track, every decision about a track and a frame that exist.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |what: String| Err(Error::dataset(path, what));
        if !crate::kitti::is_plain_sequence_name(&self.key.sequence) {
            return bad(format!(
                "sequence {:?} is not a sequence name (letters, digits, '_', '-' and '.', at most split/name)",
                self.key.sequence
            ));
        }
        if self.frames == 0 || self.frames > MAX_FRAMES {
            return bad(format!(
                "frames {} is not a frame count (1 to {MAX_FRAMES})",
                self.frames
            ));
        }
        let mut ids = std::collections::BTreeSet::new();
        for t in &self.tracks {
            if !ids.insert(t.report.id) {
                return bad(format!("track {} is listed twice", t.report.id));
            }
            for l in t.parsed_labels(path)? {
                let frame = l.frame.map_or(0, |f| f.0);
                if frame >= self.frames {
                    return bad(format!(
                        "track {}: a box on frame {frame}, but the sequence has {} frames",
                        t.report.id, self.frames
                    ));
                }
                if l.track_id != Some(t.id()) {
                    return bad(format!(
                        "track {}: a box labelled as track {}",
                        t.report.id,
                        l.track_id.map_or(-1, |x| i64::from(x.0))
                    ));
                }
            }
        }
        let known = |t: TrackId| ids.contains(&t.0);
        for (t, d) in self.decisions.touched() {
            if !known(t) {
                return bad(format!(
                    "a decision about track {}, which the session does not have",
                    t.0
                ));
            }
            if let Some(f) = d.rejected_frames.iter().find(|f| f.0 >= self.frames) {
                return bad(format!(
                    "track {}: a rejected box on frame {}, but the sequence has {} frames",
                    t.0, f.0, self.frames
                ));
            }
        }
        for c in self
            .decisions
            .history()
            .iter()
            .chain(self.decisions.redo_stack())
        {
            if !known(c.action.track()) {
                return bad(format!(
                    "the history holds a change of track {}, which the session does not have",
                    c.action.track().0
                ));
            }
        }
        Ok(())
    }

    /// Checks the session against its dataset where the dataset is still there: the
    /// sequence must exist and have the session's frame count (a session edited by hand, or
    /// made for another copy of the data, must not export boxes onto the wrong frames).
    pub fn check_against_dataset(&self, path: &Path) -> Result<()> {
        if !self.key.dataset.exists() {
            return Ok(());
        }
        let ds = crate::kitti::Dataset::open(&self.key.dataset)?;
        let seq = ds.sequence(&self.key.sequence).ok_or_else(|| {
            Error::dataset(
                path,
                format!(
                    "the dataset {} has no sequence {}",
                    self.key.dataset.display(),
                    self.key.sequence
                ),
            )
        })?;
        let frames = seq.frame_end()?;
        if frames != self.frames {
            return Err(Error::dataset(
                path,
                format!(
                    "the session says sequence {} has {} frames, the dataset {} has {frames}",
                    self.key.sequence,
                    self.frames,
                    self.key.dataset.display()
                ),
            ));
        }
        Ok(())
    }
}

/// Refuses a path a session file cannot record (JSON holds UTF-8 text only).
pub fn check_utf8_path(p: &Path) -> Result<()> {
    if p.to_str().is_none() {
        return Err(Error::dataset(
            p,
            "the path is not UTF-8 text, so a review session (JSON) cannot record it; rename the folder",
        ));
    }
    Ok(())
}

/// The most frames a session may claim (KITTI's longest sequences have about 5 000).
pub const MAX_FRAMES: u32 = 100_000;

/// The file a session path names: its target when it is a symlink.
fn follow_link(path: &Path) -> PathBuf {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => {
            std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
        }
        _ => crate::guard::resolve(path),
    }
}

/// One writer at a time on a session: an advisory lock (`.NAME.lock` beside the session
/// file, held with the OS's file lock) that the app and `ttl decide` take before they change
/// the session, released when dropped or when the process ends.
#[derive(Debug)]
pub struct SessionLock {
    /// The session file the lock is for (symlinks followed).
    session: PathBuf,
    _file: std::fs::File,
}

impl SessionLock {
    /// Takes the lock of the session at `path` for `who` (e.g. "ttl decide"); an error
    /// naming the other process when another one holds it.
    pub fn acquire(path: &Path, who: &str) -> Result<Self> {
        use std::io::{Read, Seek, Write};
        let session = follow_link(path);
        let name = session
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "session".into());
        let dir = session
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let lock_path = dir.join(format!(".{name}.lock"));
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&lock_path)
            .map_err(|e| Error::io(&lock_path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                // The holder writes who it is just after it takes the lock: wait for that
                // a moment rather than name no one.
                let mut holder = String::new();
                for _ in 0..25 {
                    holder.clear();
                    let _ = file.rewind();
                    let _ = file.read_to_string(&mut holder);
                    if !holder.trim().is_empty() {
                        break;
                    }
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                let holder = holder.trim();
                return Err(Error::dataset(
                    path,
                    format!(
                        "the session is open in another process ({}); close it there first, so that neither loses the other's decisions",
                        if holder.is_empty() { "unknown" } else { holder }
                    ),
                ));
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&lock_path, e)),
        }
        let me = format!("pid {}, {who}", std::process::id());
        let written = file
            .set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| file.write_all(me.as_bytes()));
        written.map_err(|e| Error::io(&lock_path, e))?;
        Ok(Self {
            session,
            _file: file,
        })
    }
}

/// The sessions folder: `$TTL_SESSIONS_DIR`, else the user's data folder.
pub fn sessions_dir() -> PathBuf {
    if let Some(d) = std::env::var_os(SESSIONS_DIR_ENV) {
        return PathBuf::from(d);
    }
    dirs::data_dir()
        .unwrap_or_else(std::env::temp_dir)
        .join("time-to-label")
        .join("sessions")
}

/// What opening a session found.
#[derive(Debug)]
pub enum Opened {
    /// No session yet.
    Fresh,
    /// The saved session.
    Restored(Box<Session>),
    /// The file could not be used; it was moved to `kept` and a new session starts.
    SetAside {
        /// Where the unreadable file now is.
        kept: PathBuf,
        /// Why it could not be used.
        error: String,
    },
}

/// Opens the session at `path`: restores it, or sets a damaged or newer one aside.
pub fn open_session(path: &Path) -> Result<Opened> {
    if !path.exists() {
        return Ok(Opened::Fresh);
    }
    match Session::load(path) {
        Ok(s) => Ok(Opened::Restored(Box::new(s))),
        Err(e) => {
            let kept = set_aside(path)?;
            Ok(Opened::SetAside {
                kept,
                error: e.to_string(),
            })
        }
    }
}

/// Moves an unusable file to `NAME.damaged-MS.json` beside it (a new name each time).
pub fn set_aside(path: &Path) -> Result<PathBuf> {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut n = 0u32;
    loop {
        let kept = path.with_file_name(format!("{stem}.damaged-{}-{n}.json", now_ms()));
        if !kept.exists() {
            std::fs::rename(path, &kept).map_err(|e| Error::io(path, e))?;
            return Ok(kept);
        }
        n += 1;
    }
}

/// One line of `ttl sessions`.
#[derive(Debug, Clone, Serialize)]
pub struct SessionInfo {
    /// The session file.
    pub path: PathBuf,
    /// Dataset root.
    pub dataset: PathBuf,
    /// Sequence.
    pub sequence: String,
    /// Tracks accepted or rejected.
    pub decided: usize,
    /// Tracks in all.
    pub tracks: usize,
    /// Last change, Unix ms.
    pub modified_ms: u64,
    /// Why the file could not be read, when it could not.
    pub error: Option<String>,
}

/// Every session file in `dir` (damaged ones listed with their error), newest first.
pub fn list_sessions(dir: &Path) -> Result<Vec<SessionInfo>> {
    let mut out = Vec::new();
    let rd = match std::fs::read_dir(dir) {
        Ok(r) => r,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(Error::io(dir, e)),
    };
    for e in rd {
        let p = e.map_err(|e| Error::io(dir, e))?.path();
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if !name.ends_with(".json") || name.starts_with('.') {
            continue;
        }
        out.push(match Session::load(&p) {
            Ok(s) => SessionInfo {
                path: p,
                dataset: s.key.dataset.clone(),
                sequence: s.key.sequence.clone(),
                decided: s.decided(),
                tracks: s.tracks.len(),
                modified_ms: s.modified_ms,
                error: None,
            },
            Err(err) => SessionInfo {
                path: p,
                dataset: PathBuf::new(),
                sequence: String::new(),
                decided: 0,
                tracks: 0,
                modified_ms: 0,
                error: Some(err.to_string()),
            },
        });
    }
    out.sort_by(|a, b| b.modified_ms.cmp(&a.modified_ms).then(a.path.cmp(&b.path)));
    Ok(out)
}

/// `YYYY-MM-DDTHH:MM:SSZ` of Unix milliseconds (UTC).
pub fn format_time(ms: u64) -> String {
    let secs = ms / 1000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Civil from days (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_format_known_dates() {
        assert_eq!(format_time(0), "1970-01-01T00:00:00Z");
        assert_eq!(format_time(951_782_400_000), "2000-02-29T00:00:00Z");
        assert_eq!(format_time(1_797_124_223_000), "2026-12-13T01:10:23Z");
    }

    #[test]
    fn file_name_is_stable_and_distinct() {
        let a = SessionKey {
            dataset: "/d/kitti".into(),
            sequence: "0001".into(),
            detections: "/d/det/0001.txt".into(),
        };
        let mut b = a.clone();
        b.detections = "/d/det2/0001.txt".into();
        // FNV-1a 64 as published (test vectors of the FNV authors), so the names of
        // sessions saved by earlier builds stay the names this build looks for.
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
        assert_eq!(
            a.file_name(),
            format!(
                "kitti-0001-{:016x}.json",
                fnv1a(b"/d/kitti\n0001\n/d/det/0001.txt")
            )
        );
        assert_ne!(a.file_name(), b.file_name());
    }
}
