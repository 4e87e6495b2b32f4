//! A dataset on disk: its layout, sequences and frames, read lazily.
//!
//! Nothing here holds a whole sequence of points or images: a [`Frame`] reads its scan or
//! image when asked. Small per-sequence text (labels, poses, calibration) is read once and
//! kept.

use super::calib::Calib;
use super::detections::{Detections, read_detections};
use super::labels::{FrameIdx, Label, read_label_02, read_label_2};
use super::oxts::{OxtsPacket, read_oxts_dir, read_oxts_file};
use super::poses::read_poses_file;
use super::velodyne::{VeloPoint, read_velodyne};
use crate::error::{Error, Result};
use crate::geometry::ImageSize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// The folder layouts the tool reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// The 3D object benchmark: independent samples `NNNNNN`.
    Object,
    /// The tracking benchmark: sequences `SSSS` of frames `NNNNNN`.
    Tracking,
    /// Raw recordings: `YYYY_MM_DD/YYYY_MM_DD_drive_DDDD_sync`.
    Raw,
}

/// Where a sequence's per-frame files live.
#[derive(Debug, Clone)]
struct FrameFiles {
    dir: PathBuf,
    digits: usize,
    ext: &'static str,
    present: BTreeSet<u32>,
}

impl FrameFiles {
    fn scan(dir: PathBuf, digits: usize, ext: &'static str) -> Option<Self> {
        let rd = std::fs::read_dir(&dir).ok()?;
        let present = rd
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let p = e.path();
                (p.extension()? == ext).then_some(())?;
                p.file_stem()?.to_str()?.parse::<u32>().ok()
            })
            .collect();
        Some(Self {
            dir,
            digits,
            ext,
            present,
        })
    }
    fn path(&self, f: FrameIdx) -> PathBuf {
        self.dir
            .join(format!("{:0w$}.{}", f.0, self.ext, w = self.digits))
    }
    fn get(&self, f: FrameIdx) -> Option<PathBuf> {
        self.present.contains(&f.0).then(|| self.path(f))
    }
    fn end(&self) -> Option<u32> {
        self.present.last().map(|l| l + 1)
    }
}

/// The oxts of a sequence: a tracking file or a raw folder.
#[derive(Debug, Clone)]
enum OxtsFiles {
    File(PathBuf),
    Dir(PathBuf),
}

/// Where the calibration comes from.
#[derive(Debug, Clone)]
enum CalibFiles {
    /// One file for the whole sequence (tracking).
    File(PathBuf),
    /// One file per frame (object).
    PerFrame(PathBuf),
    /// The raw day folder's three files.
    RawDay(PathBuf),
}

/// Where the ground truth comes from.
#[derive(Debug, Clone)]
enum LabelFiles {
    /// A `label_02/SSSS.txt`.
    Sequence(PathBuf),
    /// A `label_2` folder of per-frame files.
    PerFrame(FrameFiles),
    /// A raw drive's `tracklet_labels.xml`.
    Tracklets(PathBuf),
}

/// A named poses file of a sequence (e.g. `ego_poses_orbslam3_stereo`).
#[derive(Debug, Clone)]
pub struct PosesFile {
    /// The folder name it came from.
    pub name: String,
    /// The file.
    pub path: PathBuf,
}

/// One sequence (tracking), one split's samples (object) or one drive (raw).
#[derive(Debug)]
pub struct Sequence {
    /// The split (`training`, `testing`, or empty), or the raw day.
    pub split: String,
    /// The sequence name (`0000`, the drive folder, or the split name for object samples).
    pub name: String,
    /// The layout.
    pub layout: Layout,
    calib: Option<CalibFiles>,
    labels: Option<LabelFiles>,
    velodyne: Option<FrameFiles>,
    images: Option<FrameFiles>,
    masks: Option<FrameFiles>,
    oxts: Option<OxtsFiles>,
    /// Poses files for this sequence, in folder-name order.
    pub poses_files: Vec<PosesFile>,
    calib_cache: OnceLock<Arc<Calib>>,
    labels_cache: OnceLock<Arc<Vec<Label>>>,
    oxts_cache: OnceLock<Arc<Vec<OxtsPacket>>>,
}

/// A named detection set: a folder of per-sequence (`SSSS.txt`) or per-frame
/// (`NNNNNN.txt`) files in any format [`read_detections`] reads.
#[derive(Debug, Clone)]
pub struct DetectionSet {
    /// The name it is shown and referred to by.
    pub name: String,
    /// The folder.
    pub dir: PathBuf,
}

/// A dataset root.
#[derive(Debug)]
pub struct Dataset {
    /// The folder opened.
    pub root: PathBuf,
    /// Its layout.
    pub layout: Layout,
    /// Its sequences, sorted by split and name.
    pub sequences: Vec<Sequence>,
    /// Detection sets registered with [`Dataset::add_detections`].
    pub detection_sets: Vec<DetectionSet>,
    /// Things found that are not an error but worth saying (unused folders).
    pub notes: Vec<String>,
}

fn is_dir(p: &Path) -> bool {
    p.is_dir()
}

fn file_stems(dir: &Path, ext: &str) -> Vec<String> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<String> = rd
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let p = e.path();
            (p.is_file() && p.extension()? == ext).then_some(())?;
            Some(p.file_stem()?.to_str()?.to_string())
        })
        .collect();
    v.sort();
    v
}

fn sub_dirs(dir: &Path) -> Vec<String> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<String> = rd
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .collect();
    v.sort();
    v
}

/// Whether `dir` is a raw date folder (it holds `calib_cam_to_cam.txt`).
pub fn is_raw_day(dir: &Path) -> bool {
    dir.join("calib_cam_to_cam.txt").is_file()
}

const TRACKING_DIRS: [&str; 4] = ["label_02", "image_02", "oxts", "velodyne"];
const OBJECT_DIRS: [&str; 4] = ["label_2", "image_2", "calib", "velodyne"];

fn split_layout(dir: &Path) -> Option<Layout> {
    if ["label_02", "image_02", "oxts"]
        .iter()
        .any(|d| is_dir(&dir.join(d)))
    {
        return Some(Layout::Tracking);
    }
    if ["label_2", "image_2"].iter().any(|d| is_dir(&dir.join(d))) {
        return Some(Layout::Object);
    }
    // calib only: tell by the name length (SSSS vs NNNNNN)
    let stems = file_stems(&dir.join("calib"), "txt");
    if let Some(s) = stems.first() {
        return Some(if s.len() == 4 {
            Layout::Tracking
        } else {
            Layout::Object
        });
    }
    let velo = dir.join("velodyne");
    if is_dir(&velo) {
        return Some(if sub_dirs(&velo).is_empty() {
            Layout::Object
        } else {
            Layout::Tracking
        });
    }
    None
}

impl Dataset {
    /// Opens a dataset root, detecting its layout: a folder with `training/` and/or
    /// `testing/` (object or tracking), one such split folder itself, a raw root (date
    /// folders), a raw date folder, or one raw drive folder.
    pub fn open(root: &Path) -> Result<Self> {
        if !root.is_dir() {
            return Err(Error::dataset(root, "not a folder"));
        }
        let mut notes = Vec::new();
        // Raw layouts.
        let raw_days: Vec<PathBuf> = if is_raw_day(root) {
            vec![root.to_path_buf()]
        } else {
            sub_dirs(root)
                .into_iter()
                .map(|d| root.join(d))
                .filter(|d| is_raw_day(d))
                .collect()
        };
        let drive_only = root.parent().filter(|p| is_raw_day(p)).filter(|_| {
            ["oxts", "velodyne_points", "image_02"]
                .iter()
                .any(|d| root.join(d).is_dir())
        });
        if let Some(day) = drive_only.filter(|_| raw_days.is_empty()) {
            let seq = raw_sequence(day, root)?;
            return Ok(Self {
                root: root.to_path_buf(),
                layout: Layout::Raw,
                sequences: vec![seq],
                detection_sets: Vec::new(),
                notes,
            });
        }
        if !raw_days.is_empty() {
            let mut sequences = Vec::new();
            for day in &raw_days {
                for d in sub_dirs(day) {
                    let drive = day.join(&d);
                    if drive.join("oxts").is_dir()
                        || drive.join("velodyne_points").is_dir()
                        || drive.join("image_02").is_dir()
                    {
                        sequences.push(raw_sequence(day, &drive)?);
                    }
                }
            }
            return Ok(Self {
                root: root.to_path_buf(),
                layout: Layout::Raw,
                sequences,
                detection_sets: Vec::new(),
                notes,
            });
        }
        // Benchmark layouts.
        let mut splits: Vec<(String, PathBuf)> = ["training", "testing"]
            .iter()
            .map(|s| (s.to_string(), root.join(s)))
            .filter(|(_, p)| p.is_dir())
            .collect();
        if splits.is_empty() {
            splits.push((String::new(), root.to_path_buf()));
        }
        let mut layout = None;
        let mut sequences = Vec::new();
        for (split, dir) in &splits {
            let Some(l) = split_layout(dir) else {
                notes.push(format!(
                    "{}: no KITTI folders found (looked for {} or {})",
                    dir.display(),
                    TRACKING_DIRS.join(", "),
                    OBJECT_DIRS.join(", ")
                ));
                continue;
            };
            if layout.is_some_and(|x| x != l) {
                return Err(Error::dataset(
                    dir,
                    "this split has a different layout (object vs tracking) than the other split",
                ));
            }
            layout = Some(l);
            match l {
                Layout::Tracking => sequences.extend(tracking_split(split, dir, &mut notes)),
                Layout::Object => sequences.push(object_split(split, dir)),
                Layout::Raw => {}
            }
        }
        let layout = layout.ok_or_else(|| {
            Error::dataset(
                root,
                "not a KITTI dataset: expected training/ or testing/ with label_02, calib, oxts, velodyne, image_02 (tracking) or label_2, calib, velodyne, image_2 (object), or raw date folders with calib_cam_to_cam.txt",
            )
        })?;
        Ok(Self {
            root: root.to_path_buf(),
            layout,
            sequences,
            detection_sets: Vec::new(),
            notes,
        })
    }

    /// Registers a named detection set (a folder of detection files).
    pub fn add_detections(
        &mut self,
        name: impl Into<String>,
        dir: impl Into<PathBuf>,
    ) -> Result<()> {
        let dir = dir.into();
        if !dir.is_dir() {
            return Err(Error::dataset(&dir, "detection set folder not found"));
        }
        self.detection_sets.push(DetectionSet {
            name: name.into(),
            dir,
        });
        Ok(())
    }

    /// Finds a sequence by name (`0000`), or by `split/name` (`training/0000`).
    pub fn sequence(&self, name: &str) -> Option<&Sequence> {
        let (split, name) = match name.split_once('/') {
            Some((s, n)) => (Some(s), n),
            None => (None, name),
        };
        let matches = |s: &&Sequence| s.name == name && split.is_none_or(|sp| sp == s.split);
        // Prefer the training split when the name alone is given.
        self.sequences
            .iter()
            .filter(matches)
            .min_by_key(|s| (s.split != "training", s.split.clone()))
    }

    /// The names of all sequences, `split/name`.
    pub fn sequence_names(&self) -> Vec<String> {
        self.sequences
            .iter()
            .map(Sequence::qualified_name)
            .collect()
    }
}

fn tracking_split(split: &str, dir: &Path, notes: &mut Vec<String>) -> Vec<Sequence> {
    let mut names: BTreeSet<String> = BTreeSet::new();
    let label_dir = dir.join("label_02");
    let calib_dir = dir.join("calib");
    let oxts_dir = dir.join("oxts");
    names.extend(file_stems(&label_dir, "txt"));
    names.extend(file_stems(&calib_dir, "txt"));
    names.extend(file_stems(&oxts_dir, "txt"));
    names.extend(sub_dirs(&dir.join("velodyne")));
    names.extend(sub_dirs(&dir.join("image_02")));
    // Poses folders: any folder whose name starts with "ego_poses" or is "poses".
    let pose_dirs: Vec<String> = sub_dirs(dir)
        .into_iter()
        .filter(|d| d.starts_with("ego_poses") || d == "poses")
        .collect();
    for d in sub_dirs(dir) {
        let known = [
            "label_02",
            "calib",
            "oxts",
            "velodyne",
            "image_02",
            "masks",
            "detections",
        ];
        if !known.contains(&d.as_str()) && !pose_dirs.contains(&d) {
            notes.push(format!(
                "{}: folder {d} is not part of the tracking layout; not used",
                dir.display()
            ));
        }
    }
    names
        .into_iter()
        .filter(|n| n.parse::<u32>().is_ok())
        .map(|name| {
            let calib = calib_dir.join(format!("{name}.txt"));
            let labels = label_dir.join(format!("{name}.txt"));
            let oxts = oxts_dir.join(format!("{name}.txt"));
            Sequence {
                split: split.to_string(),
                layout: Layout::Tracking,
                calib: calib.is_file().then_some(CalibFiles::File(calib)),
                labels: labels.is_file().then_some(LabelFiles::Sequence(labels)),
                velodyne: FrameFiles::scan(dir.join("velodyne").join(&name), 6, "bin"),
                images: FrameFiles::scan(dir.join("image_02").join(&name), 6, "png"),
                masks: FrameFiles::scan(dir.join("masks").join(&name), 6, "png")
                    .filter(|m| !m.present.is_empty())
                    .or_else(|| FrameFiles::scan(dir.join("masks").join(&name), 6, "json")),
                oxts: oxts.is_file().then_some(OxtsFiles::File(oxts)),
                poses_files: pose_dirs
                    .iter()
                    .map(|d| PosesFile {
                        name: d.clone(),
                        path: dir.join(d).join(format!("{name}.txt")),
                    })
                    .filter(|p| p.path.is_file())
                    .collect(),
                name,
                calib_cache: OnceLock::new(),
                labels_cache: OnceLock::new(),
                oxts_cache: OnceLock::new(),
            }
        })
        .collect()
}

fn object_split(split: &str, dir: &Path) -> Sequence {
    Sequence {
        split: String::new(),
        name: if split.is_empty() {
            "samples".into()
        } else {
            split.to_string()
        },
        layout: Layout::Object,
        calib: dir
            .join("calib")
            .is_dir()
            .then(|| CalibFiles::PerFrame(dir.join("calib"))),
        labels: FrameFiles::scan(dir.join("label_2"), 6, "txt").map(LabelFiles::PerFrame),
        velodyne: FrameFiles::scan(dir.join("velodyne"), 6, "bin"),
        images: FrameFiles::scan(dir.join("image_2"), 6, "png"),
        masks: FrameFiles::scan(dir.join("masks"), 6, "png"),
        oxts: None,
        poses_files: Vec::new(),
        calib_cache: OnceLock::new(),
        labels_cache: OnceLock::new(),
        oxts_cache: OnceLock::new(),
    }
}

fn raw_sequence(day: &Path, drive: &Path) -> Result<Sequence> {
    let name = drive
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| Error::dataset(drive, "drive folder name is not UTF-8"))?
        .to_string();
    let split = day
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default()
        .to_string();
    let oxts = drive.join("oxts").join("data");
    let tracklets = drive.join(super::tracklets::TRACKLETS_FILE);
    Ok(Sequence {
        split,
        name,
        layout: Layout::Raw,
        calib: Some(CalibFiles::RawDay(day.to_path_buf())),
        labels: tracklets
            .is_file()
            .then_some(LabelFiles::Tracklets(tracklets)),
        velodyne: FrameFiles::scan(drive.join("velodyne_points").join("data"), 10, "bin"),
        images: FrameFiles::scan(drive.join("image_02").join("data"), 10, "png"),
        masks: None,
        oxts: oxts.is_dir().then_some(OxtsFiles::Dir(oxts)),
        poses_files: Vec::new(),
        calib_cache: OnceLock::new(),
        labels_cache: OnceLock::new(),
        oxts_cache: OnceLock::new(),
    })
}

/// Which inputs a sequence has.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Inputs {
    /// A calibration.
    pub calib: bool,
    /// Ground-truth labels.
    pub labels: bool,
    /// Oxts packets.
    pub oxts: bool,
    /// Names of poses files.
    pub poses: Vec<String>,
    /// Number of velodyne scans.
    pub velodyne: usize,
    /// Number of images.
    pub images: usize,
}

impl Sequence {
    /// `split/name` (or just the name when there is no split).
    pub fn qualified_name(&self) -> String {
        if self.split.is_empty() {
            self.name.clone()
        } else {
            format!("{}/{}", self.split, self.name)
        }
    }

    /// What this sequence has.
    pub fn inputs(&self) -> Inputs {
        Inputs {
            calib: self.calib.is_some(),
            labels: self.labels.is_some(),
            oxts: self.oxts.is_some(),
            poses: self.poses_files.iter().map(|p| p.name.clone()).collect(),
            velodyne: self.velodyne.as_ref().map_or(0, |v| v.present.len()),
            images: self.images.as_ref().map_or(0, |v| v.present.len()),
        }
    }

    /// The calibration (tracking and raw: one per sequence; object: of `frame`).
    pub fn calib(&self, frame: FrameIdx) -> Result<Arc<Calib>> {
        let files = self.calib.as_ref().ok_or_else(|| {
            Error::dataset(
                self.base_hint(),
                format!("sequence {} has no calibration", self.qualified_name()),
            )
        })?;
        match files {
            CalibFiles::PerFrame(dir) => {
                Calib::read(&dir.join(format!("{:06}.txt", frame.0))).map(Arc::new)
            }
            CalibFiles::File(p) => cached(&self.calib_cache, || Calib::read(p)),
            CalibFiles::RawDay(d) => cached(&self.calib_cache, || Calib::read_raw(d)),
        }
    }

    fn base_hint(&self) -> PathBuf {
        PathBuf::from(self.qualified_name())
    }

    /// The oxts packets, if the sequence has them.
    pub fn oxts(&self) -> Result<Option<Arc<Vec<OxtsPacket>>>> {
        let Some(files) = &self.oxts else {
            return Ok(None);
        };
        cached(&self.oxts_cache, || match files {
            OxtsFiles::File(p) => read_oxts_file(p),
            OxtsFiles::Dir(d) => read_oxts_dir(d),
        })
        .map(Some)
    }

    /// The number of frames, from the inputs that define it: oxts packets, else velodyne
    /// scans, else the first poses file. `None` when only labels or images exist (their
    /// extent then bounds the frames, see [`Sequence::frame_end`]).
    pub fn authoritative_frames(&self) -> Result<Option<u32>> {
        if let Some(o) = self.oxts()? {
            return Ok(Some(o.len() as u32));
        }
        if self.layout != Layout::Object
            && let Some(end) = self.velodyne.as_ref().and_then(FrameFiles::end)
        {
            return Ok(Some(end));
        }
        if let Some(p) = self.poses_files.first() {
            return Ok(Some(read_poses_file(&p.path)?.len() as u32));
        }
        Ok(None)
    }

    /// One past the last frame any input has.
    pub fn frame_end(&self) -> Result<u32> {
        if let Some(n) = self.authoritative_frames()? {
            return Ok(n);
        }
        let mut end = 0;
        for f in [&self.velodyne, &self.images].into_iter().flatten() {
            end = end.max(f.end().unwrap_or(0));
        }
        if let Some(LabelFiles::PerFrame(f)) = &self.labels {
            end = end.max(f.end().unwrap_or(0));
        }
        if let Some(LabelFiles::Sequence(_) | LabelFiles::Tracklets(_)) = &self.labels {
            let labels = self.ground_truth_all()?;
            end = end.max(
                labels
                    .iter()
                    .filter_map(|l| l.frame)
                    .map(|f| f.0 + 1)
                    .max()
                    .unwrap_or(0),
            );
        }
        Ok(end)
    }

    /// The frames of the sequence (object layout: the sample ids that have any file).
    pub fn frames(&self) -> Result<Vec<FrameIdx>> {
        if self.layout == Layout::Object {
            let mut ids = BTreeSet::new();
            for f in [&self.velodyne, &self.images].into_iter().flatten() {
                ids.extend(f.present.iter().copied());
            }
            if let Some(LabelFiles::PerFrame(f)) = &self.labels {
                ids.extend(f.present.iter().copied());
            }
            if let Some(CalibFiles::PerFrame(d)) = &self.calib {
                ids.extend(
                    file_stems(d, "txt")
                        .iter()
                        .filter_map(|s| s.parse::<u32>().ok()),
                );
            }
            return Ok(ids.into_iter().map(FrameIdx).collect());
        }
        Ok((0..self.frame_end()?).map(FrameIdx).collect())
    }

    /// All ground truth of a tracking sequence (`None` when it has none). For the object
    /// layout use [`Frame::ground_truth`].
    pub fn ground_truth_all(&self) -> Result<Arc<Vec<Label>>> {
        match &self.labels {
            Some(LabelFiles::Sequence(p)) => cached(&self.labels_cache, || {
                let frames = self.authoritative_frames()?;
                read_label_02(p, frames)
            }),
            Some(LabelFiles::Tracklets(p)) => cached(&self.labels_cache, || {
                let calib = self.calib(FrameIdx(0))?;
                let size = match self.images.as_ref().and_then(|f| f.present.first()) {
                    Some(&f) => self.frame(FrameIdx(f)).image_size()?,
                    None => None,
                };
                let tracklets = super::tracklets::read_tracklets(p)?;
                let mut labels = super::tracklets::to_labels(
                    &tracklets,
                    &calib,
                    size.unwrap_or(ImageSize::KITTI),
                );
                if let Some(n) = self.authoritative_frames()? {
                    labels.retain(|l| l.frame.is_some_and(|f| f.0 < n));
                }
                Ok(labels)
            }),
            Some(LabelFiles::PerFrame(_)) => Err(Error::Internal(
                "object-layout labels are per frame: use Frame::ground_truth".into(),
            )),
            None => Ok(Arc::new(Vec::new())),
        }
    }

    /// Whether the sequence has ground truth.
    pub fn has_labels(&self) -> bool {
        self.labels.is_some()
    }

    /// The label file of a tracking sequence.
    pub fn label_file(&self) -> Option<&Path> {
        match &self.labels {
            Some(LabelFiles::Sequence(p)) => Some(p),
            _ => None,
        }
    }

    /// The per-frame label file of an object-layout sample, if present.
    pub fn label_file_at(&self, frame: FrameIdx) -> Option<PathBuf> {
        match &self.labels {
            Some(LabelFiles::PerFrame(f)) => f.get(frame),
            _ => None,
        }
    }

    /// Whether the sequence has lidar scans.
    pub fn has_scans(&self) -> bool {
        self.velodyne.is_some()
    }

    /// The velodyne file of `frame`, if present.
    pub fn velodyne_file(&self, frame: FrameIdx) -> Option<PathBuf> {
        self.velodyne.as_ref()?.get(frame)
    }

    /// The instance-mask file of `frame` (16-bit PNG with an id per pixel, or COCO RLE
    /// JSON), if present.
    pub fn mask_file(&self, frame: FrameIdx) -> Option<PathBuf> {
        self.masks.as_ref()?.get(frame)
    }

    /// The image file of `frame`, if present.
    pub fn image_file(&self, frame: FrameIdx) -> Option<PathBuf> {
        self.images.as_ref()?.get(frame)
    }

    /// A lazy view of one frame.
    pub fn frame(&self, idx: FrameIdx) -> Frame<'_> {
        Frame { seq: self, idx }
    }

    /// The detections of a set for this sequence: the per-sequence file `SSSS.txt` of the
    /// set's folder (tracking, raw) — `Ok(None)` when the set has no file for it.
    pub fn detections(&self, set: &DetectionSet) -> Result<Option<Detections>> {
        let p = set.dir.join(format!("{}.txt", self.name));
        if !p.is_file() {
            return Ok(None);
        }
        read_detections(&p).map(|(_, d)| Some(d))
    }
}

fn cached<T>(cell: &OnceLock<Arc<T>>, f: impl FnOnce() -> Result<T>) -> Result<Arc<T>> {
    if let Some(v) = cell.get() {
        return Ok(v.clone());
    }
    let v = Arc::new(f()?);
    Ok(cell.get_or_init(|| v).clone())
}

/// One frame of a sequence; everything is read on demand.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    seq: &'a Sequence,
    /// The frame index.
    pub idx: FrameIdx,
}

impl Frame<'_> {
    /// The calibration.
    pub fn calib(&self) -> Result<Arc<Calib>> {
        self.seq.calib(self.idx)
    }

    /// The velodyne scan, or `None` when the frame has none.
    pub fn points(&self) -> Result<Option<Vec<VeloPoint>>> {
        self.seq
            .velodyne_file(self.idx)
            .map(|p| read_velodyne(&p))
            .transpose()
    }

    /// The left colour image, or `None` when the frame has none.
    pub fn image(&self) -> Result<Option<image::RgbImage>> {
        let Some(p) = self.seq.image_file(self.idx) else {
            return Ok(None);
        };
        let img = image::ImageReader::open(&p)
            .map_err(|e| Error::io(&p, e))?
            .with_guessed_format()
            .map_err(|e| Error::io(&p, e))?
            .decode()
            .map_err(|e| Error::Image {
                path: p.clone(),
                what: e.to_string(),
            })?;
        Ok(Some(img.to_rgb8()))
    }

    /// The image size without decoding the pixels.
    pub fn image_size(&self) -> Result<Option<ImageSize>> {
        let Some(p) = self.seq.image_file(self.idx) else {
            return Ok(None);
        };
        image_size(&p).map(Some)
    }

    /// The ground truth of this frame (empty when the sequence has none).
    pub fn ground_truth(&self) -> Result<Vec<Label>> {
        match &self.seq.labels {
            Some(LabelFiles::PerFrame(f)) => match f.get(self.idx) {
                Some(p) => read_label_2(&p),
                None => Ok(Vec::new()),
            },
            Some(LabelFiles::Sequence(_) | LabelFiles::Tracklets(_)) => Ok(self
                .seq
                .ground_truth_all()?
                .iter()
                .filter(|l| l.frame == Some(self.idx))
                .cloned()
                .collect()),
            None => Ok(Vec::new()),
        }
    }

    /// The detections of a named set for this frame (`Ok(None)` when the set lacks them).
    pub fn detections(&self, set: &DetectionSet) -> Result<Option<Detections>> {
        if self.seq.layout == Layout::Object {
            let p = set.dir.join(format!("{:06}.txt", self.idx.0));
            if !p.is_file() {
                return Ok(None);
            }
            return read_detections(&p).map(|(_, d)| Some(d));
        }
        Ok(self.seq.detections(set)?.map(|d| match d {
            Detections::Boxes3d(v) => Detections::Boxes3d(
                v.into_iter()
                    .filter(|l| l.frame == Some(self.idx))
                    .collect(),
            ),
            Detections::Boxes2d(v) => {
                Detections::Boxes2d(v.into_iter().filter(|l| l.frame == self.idx).collect())
            }
        }))
    }
}

/// An image's size from its header.
pub fn image_size(p: &Path) -> Result<ImageSize> {
    let (width, height) = image::ImageReader::open(p)
        .map_err(|e| Error::io(p, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(p, e))?
        .into_dimensions()
        .map_err(|e| Error::Image {
            path: p.to_path_buf(),
            what: e.to_string(),
        })?;
    Ok(ImageSize { width, height })
}
