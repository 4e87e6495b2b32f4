//! Export of a review: the accepted tracks' refined boxes as KITTI `label_02` (per sequence)
//! and `label_2` (per frame, the object layout detector trainers read), plus
//! `manifest.json`. Written into a temporary folder renamed at the end, so that an export
//! folder is either absent or complete; never into a dataset or over ground truth.

use super::decision::{Verdict, now_ms};
use super::session::Session;
use crate::error::{Error, Result};
use crate::fsutil::{read_text, write_atomic};
use crate::guard::{self, Input, OutputKind};
use crate::kitti::labels::{Label, LabelFormat, format_labels, read_label_02};
use crate::pipeline::config::RefineConfig;
use crate::pipeline::motion::MotionState;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The manifest schema name.
pub const MANIFEST_SCHEMA: &str = "time-to-label/export-manifest";
/// The manifest schema version.
pub const MANIFEST_VERSION: u32 = 1;

/// Who decided a track's motion state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DecidedBy {
    /// The motion classifier.
    Automatic,
    /// A reviewer's override.
    Reviewer,
}

/// One track in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestTrack {
    /// Track id (as in `label_02`).
    pub id: u32,
    /// Its motion state.
    pub state: MotionState,
    /// Who decided the state.
    pub state_by: DecidedBy,
    /// Accepted, rejected or pending (only accepted tracks are written).
    pub verdict: Verdict,
    /// Boxes written.
    pub boxes: usize,
    /// Boxes the reviewer rejected one by one.
    pub rejected_boxes: usize,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_SCHEMA`].
    pub schema: String,
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// When, Unix ms.
    pub created_ms: u64,
    /// The session exported.
    pub session: PathBuf,
    /// Dataset root.
    pub dataset: PathBuf,
    /// Sequence.
    pub sequence: String,
    /// The source detections.
    pub detections: PathBuf,
    /// The self-training iteration these labels belong to.
    pub iteration: u32,
    /// The refinement configuration.
    pub config: RefineConfig,
    /// Frames (one `label_2` file each).
    pub frames: u32,
    /// Tracks per verdict: accepted, rejected, pending.
    pub tracks_per_verdict: [usize; 3],
    /// Boxes written.
    pub boxes: usize,
    /// Every track of the session.
    pub tracks: Vec<ManifestTrack>,
}

/// Whether `dir` holds an export of this tool.
pub fn is_export(dir: &Path) -> bool {
    guard::output_kind(dir) == Some(OutputKind::Export)
}

/// Checks that an export may go to `out`: the shared output guard ([`guard::check`]) with
/// the session's dataset, detections and file as inputs; an existing export only with
/// `force`, and only when it holds nothing but what an export writes (a replace must not
/// delete a user's files).
pub fn check_destination(
    session: &Session,
    session_path: &Path,
    out: &Path,
    force: bool,
) -> Result<()> {
    guard::check(
        out,
        OutputKind::Export,
        // The whole dataset is refused (an export is never stored inside it).
        &[
            Input::Read(&session.key.dataset),
            Input::Read(&session.key.detections),
            Input::Read(session_path),
        ],
        guard::Allow::default(),
    )?;
    let abs = guard::resolve(out);
    let empty = std::fs::read_dir(&abs)
        .map(|mut r| r.next().is_none())
        .unwrap_or(true);
    if abs.exists() && !empty {
        if !force {
            return Err(Error::dataset(
                out,
                "an export is already there; pass --force to replace it",
            ));
        }
        let foreign = foreign_files(&abs)?;
        if let Some(first) = foreign.first() {
            return Err(Error::dataset(
                out,
                format!(
                    "the old export holds {} file(s) an export does not write ({}{}); move them out before replacing it",
                    foreign.len(),
                    first.display(),
                    if foreign.len() > 1 { ", …" } else { "" }
                ),
            ));
        }
    }
    Ok(())
}

/// The files under an old export folder that an export does not write (anything but
/// `manifest.json`, the mark, `label_02/*.txt` and `label_2/*.txt`), relative to it.
fn foreign_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for e in rd {
        let e = e.map_err(|e| Error::io(dir, e))?;
        let name = e.file_name();
        let is_dir = e.file_type().map_err(|x| Error::io(e.path(), x))?.is_dir();
        match name.to_str() {
            Some("manifest.json") | Some(guard::MARK) if !is_dir => {}
            Some("label_02") | Some("label_2") if is_dir => {
                let sub = e.path();
                for f in std::fs::read_dir(&sub).map_err(|x| Error::io(&sub, x))? {
                    let f = f.map_err(|x| Error::io(&sub, x))?;
                    let txt = f.path().extension().is_some_and(|x| x == "txt");
                    if !txt || f.file_type().map_or(true, |t| !t.is_file()) {
                        out.push(PathBuf::from(&name).join(f.file_name()));
                    }
                }
            }
            _ => out.push(PathBuf::from(name)),
        }
    }
    out.sort();
    Ok(out)
}

/// What an export wrote.
#[derive(Debug, Clone, Serialize)]
pub struct ExportSummary {
    /// The export folder.
    pub out: PathBuf,
    /// Tracks written.
    pub tracks: usize,
    /// Boxes written.
    pub boxes: usize,
    /// `label_2` files written.
    pub frames: u32,
}

/// The accepted boxes of a session, in frame order (rejected single boxes left out).
pub fn accepted_labels(session: &Session, session_path: &Path) -> Result<Vec<Label>> {
    let mut out = Vec::new();
    for t in &session.tracks {
        let d = session.decisions.get(t.id());
        if d.verdict != Verdict::Accepted {
            continue;
        }
        for l in t.parsed_labels(session_path)? {
            if l.frame.is_some_and(|f| !d.rejected_frames.contains(&f)) {
                out.push(l);
            }
        }
    }
    out.sort_by_key(|l| (l.frame, l.track_id));
    Ok(out)
}

/// Builds the manifest of a session's export.
pub fn manifest(session: &Session, session_path: &Path, iteration: u32) -> Result<Manifest> {
    let mut per = [0usize; 3];
    let mut tracks = Vec::new();
    let mut boxes = 0;
    for t in &session.tracks {
        let d = session.decisions.get(t.id());
        per[match d.verdict {
            Verdict::Accepted => 0,
            Verdict::Rejected => 1,
            Verdict::Pending => 2,
        }] += 1;
        let rejected = t
            .parsed_labels(session_path)?
            .iter()
            .filter(|l| l.frame.is_some_and(|f| d.rejected_frames.contains(&f)))
            .count();
        let n = if d.verdict == Verdict::Accepted {
            t.labels.len() - rejected
        } else {
            0
        };
        boxes += n;
        tracks.push(ManifestTrack {
            id: t.report.id,
            state: d.state.unwrap_or(t.report.evidence.state),
            state_by: if d.state.is_some() {
                DecidedBy::Reviewer
            } else {
                DecidedBy::Automatic
            },
            verdict: d.verdict,
            boxes: n,
            rejected_boxes: rejected,
        });
    }
    Ok(Manifest {
        schema: MANIFEST_SCHEMA.into(),
        version: MANIFEST_VERSION,
        created_ms: now_ms(),
        session: session_path.to_path_buf(),
        dataset: session.key.dataset.clone(),
        sequence: session.key.sequence.clone(),
        detections: session.key.detections.clone(),
        iteration,
        config: session.config.clone(),
        frames: session.frames,
        tracks_per_verdict: per,
        boxes,
        tracks,
    })
}

/// Exports a session to `out` (see the module docs).
pub fn export_session(
    session: &Session,
    session_path: &Path,
    out: &Path,
    force: bool,
    iteration: u32,
) -> Result<ExportSummary> {
    session.validate(session_path)?;
    session.check_against_dataset(session_path)?;
    check_destination(session, session_path, out, force)?;
    let labels = accepted_labels(session, session_path)?;
    let man = manifest(session, session_path, iteration)?;
    let abs = guard::resolve(out);
    let parent = abs
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    let name = abs
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "export".into());
    std::fs::create_dir_all(&parent).map_err(|e| Error::io(&parent, e))?;
    let tmp = parent.join(format!(".{name}.export-tmp-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    let written = (|| -> Result<()> {
        let seq = &session.key.sequence;
        write_atomic(
            &tmp.join("label_02").join(format!("{seq}.txt")),
            format_labels(&labels, LabelFormat::Tracking).as_bytes(),
        )?;
        let dir2 = tmp.join("label_2");
        std::fs::create_dir_all(&dir2).map_err(|e| Error::io(&dir2, e))?;
        let mut by_frame: Vec<Vec<Label>> = vec![Vec::new(); session.frames as usize];
        for l in &labels {
            if let Some(v) = l.frame.and_then(|f| by_frame.get_mut(f.0 as usize)) {
                let mut o = l.clone();
                o.track_id = None;
                v.push(o);
            }
        }
        for (f, v) in by_frame.iter().enumerate() {
            write_atomic(
                &dir2.join(format!("{f:06}.txt")),
                format_labels(v, LabelFormat::Object).as_bytes(),
            )?;
        }
        let text = serde_json::to_string_pretty(&man).map_err(|e| Error::Json {
            path: tmp.join("manifest.json"),
            source: e,
        })?;
        guard::mark(&tmp, OutputKind::Export)?;
        // The manifest last: a folder with a manifest is complete.
        write_atomic(&tmp.join("manifest.json"), text.as_bytes())
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if abs.exists() {
        let old = parent.join(format!(".{name}.export-old-{}", std::process::id()));
        std::fs::rename(&abs, &old).map_err(|e| Error::io(&abs, e))?;
        std::fs::rename(&tmp, &abs).map_err(|e| Error::io(&abs, e))?;
        std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
    } else {
        std::fs::rename(&tmp, &abs).map_err(|e| Error::io(&abs, e))?;
    }
    if let Ok(d) = std::fs::File::open(&parent) {
        let _ = d.sync_all();
    }
    Ok(ExportSummary {
        out: abs,
        tracks: man.tracks_per_verdict[0],
        boxes: labels.len(),
        frames: session.frames,
    })
}

/// Reads an export back: its manifest and its `label_02` boxes.
pub fn read_export(dir: &Path) -> Result<(Manifest, Vec<Label>)> {
    let mp = dir.join("manifest.json");
    let man: Manifest = serde_json::from_str(&read_text(&mp)?).map_err(|e| Error::Json {
        path: mp.clone(),
        source: e,
    })?;
    if man.schema != MANIFEST_SCHEMA {
        return Err(Error::dataset(&mp, "not an export manifest"));
    }
    let labels = read_label_02(
        &dir.join("label_02").join(format!("{}.txt", man.sequence)),
        Some(man.frames),
    )?;
    Ok((man, labels))
}
