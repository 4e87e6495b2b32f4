//! What a review opens: one sequence of a dataset with its detections, calibration, poses,
//! ground truth (when there is any), and frame by frame its image, scan and mask.

use super::session::{Session, SessionKey};
use crate::ego::EgoPoses;
use crate::error::{Error, Result};
use crate::eval::motion::{gt_states, match_boxes};
use crate::fsutil::read_text;
use crate::kitti::detections::{Detections, read_detections};
use crate::kitti::labels::{FrameIdx, Label, ObjectClass, TrackId, read_label_02};
use crate::kitti::velodyne::VeloPoint;
use crate::kitti::{Calib, Dataset};
use crate::pipeline::batch::{LidarPoints, Posed, PosesChoice, load_sequence_posed, resolve_poses};
use crate::pipeline::config::RefineConfig;
use crate::pipeline::motion::MotionState;
use crate::pipeline::points::Mask;
use crate::pipeline::refine::{RefineReport, RefinedSequence, SequenceInput};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One sequence opened for review.
#[derive(Debug)]
pub struct ReviewSource {
    /// The dataset.
    pub dataset: Dataset,
    /// The sequence name.
    pub sequence: String,
    /// The detections file.
    pub detections_path: PathBuf,
    /// Frames in the sequence.
    pub frames: u32,
    /// Calibration (frame 0).
    pub calib: Option<Arc<Calib>>,
    /// Ego poses (as `--poses` says; `auto`: oxts, else the first poses file, else lidar
    /// odometry from the scans).
    pub poses: Option<EgoPoses>,
    /// Where the poses came from, in words (for the status bar and the report).
    pub poses_source: String,
    /// The detections.
    pub detections: Vec<Label>,
    /// Ground-truth labels (empty without).
    pub ground_truth: Vec<Label>,
    /// What is missing, in words, for the views to show.
    pub missing: Vec<String>,
    /// Where the ego poses were asked to come from (`--poses`).
    pub poses_choice: PosesChoice,
}

/// One frame's heavy data, loaded in the background.
#[derive(Debug, Default)]
pub struct FrameData {
    /// The frame.
    pub frame: u32,
    /// Camera 2's image.
    pub image: Option<image::RgbImage>,
    /// The lidar scan (velodyne frame).
    pub points: Option<Vec<VeloPoint>>,
    /// The instance mask.
    pub mask: Option<Mask>,
    /// What could not be read.
    pub errors: Vec<String>,
}

/// The detections file of `seq`: `detections` (a file, or a folder of `SSSS.txt`), else
/// `SPLIT/detections/SSSS.txt` or `ROOT/detections/SSSS.txt`.
pub fn find_detections(root: &Path, seq: &str, detections: Option<&Path>) -> Result<PathBuf> {
    let candidates: Vec<PathBuf> = match detections {
        Some(d) if d.is_file() => vec![d.to_path_buf()],
        Some(d) => vec![d.join(format!("{seq}.txt"))],
        None => vec![
            root.join("training")
                .join("detections")
                .join(format!("{seq}.txt")),
            root.join("detections").join(format!("{seq}.txt")),
        ],
    };
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| {
            Error::dataset(
                candidates.first().map_or(root, |p| p.as_path()),
                format!("no detections for sequence {seq}: pass --detections FILE|DIR"),
            )
        })
}

impl ReviewSource {
    /// Opens `seq` (the first sequence when `None`) of the dataset at `root`.
    pub fn open(
        root: &Path,
        seq: Option<&str>,
        detections: Option<&Path>,
        poses_choice: &PosesChoice,
    ) -> Result<Self> {
        // The session (JSON) records these paths: refuse what it cannot hold before any work.
        for p in [Some(root), detections].into_iter().flatten() {
            crate::review::session::check_utf8_path(p)?;
        }
        let dataset = Dataset::open(root)?;
        let sequence = match seq {
            Some(s) => s.to_string(),
            None => dataset
                .sequences
                .first()
                .map(|s| s.name.clone())
                .ok_or_else(|| Error::dataset(root, "the dataset has no sequences"))?,
        };
        let s = dataset.sequence(&sequence).ok_or_else(|| {
            Error::Usage(format!(
                "no sequence {sequence} in {}; there are: {}",
                root.display(),
                dataset.sequence_names().join(", ")
            ))
        })?;
        let detections_path = find_detections(root, &sequence, detections)?;
        let dets = match read_detections(&detections_path)?.1 {
            Detections::Boxes3d(v) => v,
            Detections::Boxes2d(_) => {
                return Err(Error::dataset(
                    &detections_path,
                    "2D-only detections have no 3D boxes to review",
                ));
            }
        };
        let frames = s.frame_end()?;
        let inputs = s.inputs();
        let mut missing = Vec::new();
        let calib = match s.calib(FrameIdx(0)) {
            Ok(c) => Some(c),
            Err(e) => {
                missing.push(format!("no calibration: {e}"));
                None
            }
        };
        let (poses, poses_source) = match resolve_poses(&dataset, s, &dets, poses_choice) {
            Ok((p, source)) => (Some(p), source),
            // Without a choice of the user's, the views open all the same and say why.
            Err(e) if *poses_choice == PosesChoice::Auto => {
                missing.push(format!(
                    "no ego poses ({e}): trajectories and motion states need them"
                ));
                (None, "none".to_string())
            }
            Err(e) => return Err(e),
        };
        if inputs.images == 0 {
            missing.push("no camera images".into());
        }
        if inputs.velodyne == 0 {
            missing.push("no lidar scans".into());
        }
        let ground_truth = if s.has_labels() {
            s.ground_truth_all()?.as_ref().clone()
        } else {
            Vec::new()
        };
        Ok(Self {
            sequence,
            detections_path,
            frames,
            calib,
            poses,
            poses_source,
            detections: dets,
            ground_truth,
            missing,
            dataset,
            poses_choice: poses_choice.clone(),
        })
    }

    /// The session key of this review.
    pub fn key(&self) -> SessionKey {
        SessionKey::new(&self.dataset.root, &self.sequence, &self.detections_path)
    }

    fn seq(&self) -> Result<&crate::kitti::Sequence> {
        self.dataset
            .sequence(&self.sequence)
            .ok_or_else(|| Error::Usage(format!("no sequence {}", self.sequence)))
    }

    /// Whether the sequence has images / scans / masks.
    pub fn has(&self) -> (bool, bool, bool) {
        let Ok(s) = self.seq() else {
            return (false, false, false);
        };
        let i = s.inputs();
        (
            i.images > 0,
            i.velodyne > 0,
            s.mask_file(FrameIdx(0)).is_some(),
        )
    }

    /// Loads one frame's image, scan and mask (what exists).
    pub fn frame_data(&self, frame: u32) -> FrameData {
        let mut out = FrameData {
            frame,
            ..FrameData::default()
        };
        let Ok(s) = self.seq() else {
            return out;
        };
        let f = s.frame(FrameIdx(frame));
        match f.image() {
            Ok(i) => out.image = i,
            Err(e) => out.errors.push(e.to_string()),
        }
        match f.points() {
            Ok(p) => out.points = p,
            Err(e) => out.errors.push(e.to_string()),
        }
        if let Some(m) = s.mask_file(FrameIdx(frame)).filter(|p| p.is_file()) {
            match Mask::read(&m) {
                Ok(m) => out.mask = Some(m),
                Err(e) => out.errors.push(e.to_string()),
            }
        }
        out
    }

    /// The refinement input (with lidar points when the config uses them).
    pub fn refine_input(&self, cfg: &RefineConfig) -> Result<SequenceInput> {
        let poses = self.poses.as_ref().ok_or_else(|| {
            Error::dataset(
                &self.dataset.root,
                format!(
                    "sequence {} has no ego poses (no oxts, no poses file, no scans): pass --poses DIR",
                    self.sequence
                ),
            )
        })?;
        let mut input = load_sequence_posed(
            &self.dataset,
            &self.sequence,
            &self.detections_path,
            Posed::Given(poses, &self.poses_source),
            LidarPoints::for_config(cfg),
        )?;
        input.shape_space = Some(Arc::new(cfg.load_shape_space()?));
        Ok(input)
    }

    /// A refinement written by `ttl refine --out DIR` (its report and `label_02` file).
    pub fn read_refined(&self, dir: &Path) -> Result<RefinedSequence> {
        let rp = dir.join("report").join(format!("{}.json", self.sequence));
        let report: RefineReport =
            serde_json::from_str(&read_text(&rp)?).map_err(|e| Error::Json {
                path: rp.clone(),
                source: e,
            })?;
        let labels = read_label_02(
            &dir.join("label_02").join(format!("{}.txt", self.sequence)),
            Some(self.frames),
        )?;
        Ok(RefinedSequence { report, labels })
    }

    /// The detections of one frame, with their index in the file.
    pub fn detections_at(&self, frame: u32) -> impl Iterator<Item = (usize, &Label)> {
        self.detections
            .iter()
            .enumerate()
            .filter(move |(_, d)| d.frame == Some(FrameIdx(frame)))
    }

    /// The ground-truth labels of one frame (Cars and Vans, what the views draw).
    pub fn ground_truth_at(&self, frame: u32) -> impl Iterator<Item = &Label> {
        self.ground_truth
            .iter()
            .filter(move |d| d.frame == Some(FrameIdx(frame)) && !d.is_dont_care())
    }

    /// The ground-truth motion state of each of the session's tracks: its refined boxes
    /// matched to ground-truth Cars frame by frame, the ground-truth track most matched.
    pub fn gt_states_of(&self, session: &Session) -> BTreeMap<TrackId, MotionState> {
        let Some(poses) = &self.poses else {
            return BTreeMap::new();
        };
        if self.ground_truth.is_empty() {
            return BTreeMap::new();
        }
        let states = gt_states(&self.ground_truth, poses, &ObjectClass::Car);
        let mut by_frame: BTreeMap<FrameIdx, Vec<&Label>> = BTreeMap::new();
        for g in &self.ground_truth {
            if let (Some(f), ObjectClass::Car) = (g.frame, &g.class) {
                by_frame.entry(f).or_default().push(g);
            }
        }
        let mut out = BTreeMap::new();
        for t in &session.tracks {
            let mut votes: BTreeMap<TrackId, usize> = BTreeMap::new();
            for o in &t.report.observations {
                let Some(gts) = by_frame.get(&o.frame) else {
                    continue;
                };
                let boxes: Vec<_> = gts.iter().map(|g| g.box3d).collect();
                if let Some(Some(j)) = match_boxes(&[o.refined], &boxes).first()
                    && let Some(id) = gts[*j].track_id
                {
                    *votes.entry(id).or_default() += 1;
                }
            }
            if let Some((gt, _)) = votes
                .iter()
                .max_by_key(|(id, n)| (**n, std::cmp::Reverse(**id)))
                && let Some(s) = states.get(gt)
            {
                out.insert(t.id(), *s);
            }
        }
        out
    }
}
