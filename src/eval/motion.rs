//! Motion-state metrics (the paper's motion table) and AP stratified by motion state.
//!
//! **Ground-truth motion state** of a track (`label_02` + ego poses): the box centres are
//! moved into frame 0's camera (`t_glob = T_{i,0} t_i`) and looked at in the ground plane
//! (x–z). A track with fewer than [`MIN_GT_OBSERVATIONS`] boxes is *ambiguous*. Otherwise
//! it is *static* when every position lies within [`STATIC_RADIUS_M`] of the median
//! position, *moving* when the distance between its first and last positions exceeds
//! [`MOVING_DISPLACEMENT_M`], and *ambiguous* (left out of every metric) otherwise.
//!
//! **Matching** a refined box to ground truth, per frame: greedy one-to-one by ground-plane
//! centre distance (closest pair first), at most [`MATCH_GATE_M`] apart, against ground
//! truth of the evaluated class.

use crate::ego::EgoPoses;
use crate::error::{Error, Result};
use crate::geometry::Box3d;
use crate::kitti::labels::{FrameIdx, Label, ObjectClass, TrackId};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// A static GT track's positions all lie within this distance of their median, metres.
pub const STATIC_RADIUS_M: f64 = 1.5;
/// A moving GT track's first and last positions are further apart than this, metres.
pub const MOVING_DISPLACEMENT_M: f64 = 3.0;
/// Fewer boxes than this make a GT track ambiguous.
pub const MIN_GT_OBSERVATIONS: usize = 3;
/// Boxes further apart than this (ground-plane centre distance) do not match, metres.
pub const MATCH_GATE_M: f64 = 2.0;

pub use crate::state::MotionState;

/// The ground-truth state of a track (`Undecided` = ambiguous, left out).
pub fn gt_track_state(world_centres: &[Point3<f64>]) -> MotionState {
    if world_centres.len() < MIN_GT_OBSERVATIONS {
        return MotionState::Undecided;
    }
    let median = |f: fn(&Point3<f64>) -> f64| {
        let mut v: Vec<f64> = world_centres.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    };
    let (mx, mz) = (median(|p| p.x), median(|p| p.z));
    let ground = |a: &Point3<f64>, x: f64, z: f64| ((a.x - x).powi(2) + (a.z - z).powi(2)).sqrt();
    if world_centres
        .iter()
        .all(|p| ground(p, mx, mz) <= STATIC_RADIUS_M)
    {
        return MotionState::Static;
    }
    let (first, last) = (world_centres[0], world_centres[world_centres.len() - 1]);
    if ground(&first, last.x, last.z) > MOVING_DISPLACEMENT_M {
        MotionState::Moving
    } else {
        MotionState::Undecided
    }
}

/// The box centre (not its bottom) in the camera frame.
pub fn box_centre(b: &Box3d) -> Point3<f64> {
    Point3::new(b.location.x, b.location.y - b.dims.h / 2.0, b.location.z)
}

/// Ground-truth states of every track of `class` in one sequence.
pub fn gt_states(
    gt: &[Label],
    poses: &EgoPoses,
    class: &ObjectClass,
) -> BTreeMap<TrackId, MotionState> {
    gt_world(gt, poses, class)
        .into_iter()
        .map(|(t, v)| {
            (
                t,
                gt_track_state(&v.iter().map(|x| x.1).collect::<Vec<_>>()),
            )
        })
        .collect()
}

/// Greedy one-to-one matching by ground-plane centre distance within [`MATCH_GATE_M`]:
/// returns, per box of `a`, the index of its match in `b`.
pub fn match_boxes(a: &[Box3d], b: &[Box3d]) -> Vec<Option<usize>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            let d = ((x.location.x - y.location.x).powi(2) + (x.location.z - y.location.z).powi(2))
                .sqrt();
            if d <= MATCH_GATE_M {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)).then(p.2.cmp(&q.2)));
    let mut out = vec![None; a.len()];
    let mut used = vec![false; b.len()];
    for (_, i, j) in pairs {
        if out[i].is_none() && !used[j] {
            out[i] = Some(j);
            used[j] = true;
        }
    }
    out
}

/// One refined box of a report, as the motion metrics read it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReportObservation {
    /// Frame.
    pub frame: FrameIdx,
    /// The refined box.
    pub refined: Box3d,
}

/// One track of a report, as the motion metrics read it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReportTrack {
    /// Track id.
    pub id: u32,
    /// Decided state.
    pub state: MotionState,
    /// Its boxes.
    pub observations: Vec<ReportObservation>,
}

/// The part of a refinement report (`report/SSSS.json`) the motion metrics read.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MotionReport {
    /// The sequence.
    pub sequence: String,
    /// Its tracks.
    pub tracks: Vec<ReportTrack>,
}

/// Reads one report file, or every `*.json` of a folder (a `report/` folder, or a refine
/// output folder that holds one).
pub fn read_reports(path: &Path) -> Result<Vec<MotionReport>> {
    let read_one = |p: &Path| -> Result<MotionReport> {
        let text = crate::fsutil::read_text(p)?;
        serde_json::from_str(&text).map_err(|e| Error::Json {
            path: p.to_path_buf(),
            source: e,
        })
    };
    if path.is_file() {
        return Ok(vec![read_one(path)?]);
    }
    let dir = if path.join("report").is_dir() {
        path.join("report")
    } else {
        path.to_path_buf()
    };
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .map_err(|e| Error::io(&dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::dataset(&dir, "no report files (*.json)"));
    }
    files.iter().map(|p| read_one(p)).collect()
}

/// The paper's motion table for one predicted state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StateRow {
    /// Boxes with this predicted state matched to a GT box of known state.
    pub boxes: usize,
    /// Of those, how many have this GT state.
    pub correct: usize,
    /// `correct / boxes` in percent (0 when there are none).
    pub precision: f64,
    /// Boxes with this state that matched no GT box, or an ambiguous one.
    pub unmatched: usize,
}

/// The motion table.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MotionTable {
    /// Boxes predicted static.
    #[serde(rename = "static")]
    pub static_: StateRow,
    /// Boxes predicted moving.
    pub moving: StateRow,
    /// Boxes of undecided tracks.
    pub undecided: usize,
    /// Ground-truth tracks per state (static, moving, ambiguous).
    pub gt_tracks: [usize; 3],
}

/// Over which frames a ground-truth track's state is judged in the motion table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum GtScope {
    /// The frames the predicted track spans (what the car did while it was tracked): a
    /// car that waits in a queue while it is tracked is static then. The default.
    Interval,
    /// The whole ground-truth track.
    Track,
}

/// World centres per frame of every ground-truth track of `class`.
fn gt_world(
    gt: &[Label],
    poses: &EgoPoses,
    class: &ObjectClass,
) -> BTreeMap<TrackId, Vec<(FrameIdx, Point3<f64>)>> {
    let mut world: BTreeMap<TrackId, Vec<(FrameIdx, Point3<f64>)>> = BTreeMap::new();
    for l in gt {
        let (Some(t), Some(f)) = (l.track_id, l.frame) else {
            continue;
        };
        if &l.class != class {
            continue;
        }
        if let Some(p) = poses.to_world(f.0 as usize, &box_centre(&l.box3d)) {
            world.entry(t).or_default().push((f, p));
        }
    }
    world
}

/// Builds the motion table for one sequence's report against its ground truth, judging
/// ground-truth states over `scope`. Boxes are matched per frame, one to one
/// ([`match_boxes`]), all of the frame's refined boxes against its ground truth.
pub fn motion_table_add_scoped(
    table: &mut MotionTable,
    report: &MotionReport,
    gt: &[Label],
    poses: &EgoPoses,
    class: &ObjectClass,
    scope: GtScope,
) {
    let world = gt_world(gt, poses, class);
    let whole: BTreeMap<TrackId, MotionState> = world
        .iter()
        .map(|(t, v)| {
            (
                *t,
                gt_track_state(&v.iter().map(|x| x.1).collect::<Vec<_>>()),
            )
        })
        .collect();
    for s in whole.values() {
        table.gt_tracks[match s {
            MotionState::Static => 0,
            MotionState::Moving => 1,
            MotionState::Undecided => 2,
        }] += 1;
    }
    // The frames each predicted track spans.
    let spans: BTreeMap<u32, (FrameIdx, FrameIdx)> = report
        .tracks
        .iter()
        .filter_map(|t| {
            let f0 = t.observations.iter().map(|o| o.frame).min()?;
            let f1 = t.observations.iter().map(|o| o.frame).max()?;
            Some((t.id, (f0, f1)))
        })
        .collect();
    let mut cache: BTreeMap<(u32, TrackId), MotionState> = BTreeMap::new();
    let mut truth_of = |track: u32, gid: TrackId| -> MotionState {
        match scope {
            GtScope::Track => whole.get(&gid).copied().unwrap_or(MotionState::Undecided),
            GtScope::Interval => *cache.entry((track, gid)).or_insert_with(|| {
                let (f0, f1) = spans
                    .get(&track)
                    .copied()
                    .unwrap_or((FrameIdx(0), FrameIdx(u32::MAX)));
                let pts: Vec<Point3<f64>> = world
                    .get(&gid)
                    .map(|v| {
                        v.iter()
                            .filter(|(f, _)| *f >= f0 && *f <= f1)
                            .map(|x| x.1)
                            .collect()
                    })
                    .unwrap_or_default();
                gt_track_state(&pts)
            }),
        }
    };
    let mut by_frame: BTreeMap<FrameIdx, Vec<(u32, MotionState, Box3d)>> = BTreeMap::new();
    for t in &report.tracks {
        for o in &t.observations {
            by_frame
                .entry(o.frame)
                .or_default()
                .push((t.id, t.state, o.refined));
        }
    }
    for (frame, boxes) in by_frame {
        let g: Vec<&Label> = gt
            .iter()
            .filter(|l| l.frame == Some(frame) && &l.class == class)
            .collect();
        let gb: Vec<Box3d> = g.iter().map(|l| l.box3d).collect();
        let pb: Vec<Box3d> = boxes.iter().map(|b| b.2).collect();
        for (k, m) in match_boxes(&pb, &gb).into_iter().enumerate() {
            let (track, pred, _) = boxes[k];
            let row = match pred {
                MotionState::Static => &mut table.static_,
                MotionState::Moving => &mut table.moving,
                MotionState::Undecided => {
                    table.undecided += 1;
                    continue;
                }
            };
            match m
                .and_then(|j| g[j].track_id)
                .map(|gid| truth_of(track, gid))
            {
                Some(MotionState::Undecided) | None => row.unmatched += 1,
                Some(s) => {
                    row.boxes += 1;
                    if s == pred {
                        row.correct += 1;
                    }
                }
            }
        }
    }
    for row in [&mut table.static_, &mut table.moving] {
        row.precision = if row.boxes > 0 {
            100.0 * row.correct as f64 / row.boxes as f64
        } else {
            0.0
        };
    }
}

/// Builds the motion table for one sequence's report, judging each ground-truth track
/// over its whole length.
pub fn motion_table_add(
    table: &mut MotionTable,
    report: &MotionReport,
    gt: &[Label],
    poses: &EgoPoses,
    class: &ObjectClass,
) {
    motion_table_add_scoped(table, report, gt, poses, class, GtScope::Track);
}

impl MotionTable {
    /// The table as text.
    pub fn format(&self) -> String {
        format!(
            "motion state   boxes  precision  unmatched\n\
             static       {:>7}  {:>8.2} %  {:>9}\n\
             moving       {:>7}  {:>8.2} %  {:>9}\n\
             undecided    {:>7}\n\
             ground-truth tracks: {} static, {} moving, {} ambiguous\n",
            self.static_.boxes,
            self.static_.precision,
            self.static_.unmatched,
            self.moving.boxes,
            self.moving.precision,
            self.moving.unmatched,
            self.undecided,
            self.gt_tracks[0],
            self.gt_tracks[1],
            self.gt_tracks[2]
        )
    }
}

/// Restricts a frame to one ground-truth state (stratified AP): ground truth of another or
/// ambiguous state becomes ignored (like a Van for Car: it neither counts as a miss nor
/// makes a detection on it a false positive), and detections matched to such ground truth
/// (by [`match_boxes`]) are removed.
pub fn stratify(
    frame: &mut super::ap::EvalFrame,
    states: &BTreeMap<TrackId, MotionState>,
    keep: MotionState,
    class: &ObjectClass,
) {
    let excluded: Vec<bool> = frame
        .gt
        .iter()
        .map(|g| &g.class == class && g.track_id.and_then(|t| states.get(&t)) != Some(&keep))
        .collect();
    let gb: Vec<Box3d> = frame.gt.iter().map(|g| g.box3d).collect();
    let db: Vec<Box3d> = frame.dt.iter().map(|d| d.box3d).collect();
    let m = match_boxes(&db, &gb);
    let mut k = 0;
    frame.dt.retain(|_| {
        let drop = m[k].is_some_and(|j| excluded[j]);
        k += 1;
        !drop
    });
    for (i, e) in excluded.into_iter().enumerate() {
        if e {
            frame.gt_ignored[i] = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, z: f64) -> Point3<f64> {
        Point3::new(x, 0.0, z)
    }

    #[test]
    fn gt_state_rule() {
        let parked: Vec<_> = (0..10).map(|i| p(0.1 * (i % 3) as f64, 20.0)).collect();
        assert_eq!(gt_track_state(&parked), MotionState::Static);
        let moving: Vec<_> = (0..10).map(|i| p(0.0, 20.0 + i as f64)).collect();
        assert_eq!(gt_track_state(&moving), MotionState::Moving);
        // Wanders 4 m away and back: neither.
        let wander = vec![
            p(0.0, 0.0),
            p(0.0, 2.0),
            p(0.0, 4.0),
            p(0.0, 2.0),
            p(0.0, 0.0),
        ];
        assert_eq!(gt_track_state(&wander), MotionState::Undecided);
        assert_eq!(gt_track_state(&parked[..2]), MotionState::Undecided);
    }

    #[test]
    fn matching_is_greedy_by_distance_and_gated() {
        let b = |x: f64, z: f64| Box3d {
            location: Point3::new(x, 1.6, z),
            dims: crate::geometry::Dimensions {
                h: 1.5,
                w: 1.8,
                l: 4.0,
            },
            rotation_y: 0.0,
        };
        let a = [b(0.0, 10.0), b(1.0, 10.0), b(10.0, 10.0)];
        let g = [b(0.9, 10.0), b(0.0, 11.5)];
        // closest pair (1.0 ↔ 0.9) first, then 0.0 ↔ (0, 11.5) at 1.5 m; the third is too far.
        assert_eq!(match_boxes(&a, &g), vec![Some(1), Some(0), None]);
    }
}
