//! Tracking quality against ground-truth tracks: how many ground-truth tracks one predicted
//! track covers for most of their length, and identity switches. Boxes are matched per
//! frame as in the motion metrics ([`super::motion::match_boxes`]).

use super::motion::match_boxes;
use crate::geometry::Box3d;
use crate::kitti::labels::{FrameIdx, Label, ObjectClass, TrackId};
use serde::Serialize;
use std::collections::BTreeMap;

/// Tracking figures over one or more sequences.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TrackingStats {
    /// Ground-truth tracks of the class.
    pub gt_tracks: usize,
    /// Of those, covered for at least 80 % of their frames by a single predicted track
    /// (CLEAR-MOT "mostly tracked").
    pub mostly_tracked: usize,
    /// Of those, covered for at least 50 % of their frames by a single predicted track.
    pub half_tracked: usize,
    /// Changes of the matched predicted id along a ground-truth track.
    pub id_switches: usize,
    /// Distinct predicted tracks matched to each ground-truth track, summed (over
    /// `gt_tracks`: how many tracks a car is split into).
    pub fragments: usize,
    /// Ground-truth boxes matched to some predicted track.
    pub matched_boxes: usize,
    /// Ground-truth boxes.
    pub gt_boxes: usize,
    /// Ground-truth tracks with a predicted box (in a track or not) in at least 80 % of
    /// their frames: what the detector itself covers, whatever the tracker does.
    pub detected: usize,
    /// Ground-truth tracks whose first and last frames with a predicted box span at least
    /// 80 % of their frames: the most that one track per car with every gap filled covers.
    pub spanned: usize,
}

/// Adds one sequence: `gt` and `pred` are `label_02` labels (pred with track ids).
pub fn add_sequence(stats: &mut TrackingStats, gt: &[Label], pred: &[Label], class: &ObjectClass) {
    let mut frames: BTreeMap<FrameIdx, (Vec<&Label>, Vec<&Label>)> = BTreeMap::new();
    for g in gt
        .iter()
        .filter(|l| &l.class == class && l.track_id.is_some())
    {
        frames
            .entry(g.frame.unwrap_or(FrameIdx(0)))
            .or_default()
            .0
            .push(g);
    }
    for p in pred.iter().filter(|l| &l.class == class) {
        frames
            .entry(p.frame.unwrap_or(FrameIdx(0)))
            .or_default()
            .1
            .push(p);
    }
    // Per GT track: the predicted id of each of its frames (None when unmatched).
    // Per GT track and frame: whether any predicted box matched it (all boxes matched).
    let mut any: BTreeMap<TrackId, Vec<bool>> = BTreeMap::new();
    for (g, p) in frames.values_mut() {
        let gb: Vec<Box3d> = g.iter().map(|l| l.box3d).collect();
        let pb: Vec<Box3d> = p.iter().map(|l| l.box3d).collect();
        let m = match_boxes(&gb, &pb);
        for (k, l) in g.iter().enumerate() {
            if let Some(t) = l.track_id {
                any.entry(t).or_default().push(m[k].is_some());
            }
        }
        // Identities are judged among the tracked boxes alone.
        p.retain(|l| l.track_id.is_some());
    }
    for hits in any.values() {
        let n = hits.len() as f64;
        if hits.iter().filter(|h| **h).count() as f64 >= 0.8 * n {
            stats.detected += 1;
        }
        let first = hits.iter().position(|h| *h);
        let last = hits.iter().rposition(|h| *h);
        if let (Some(a), Some(b)) = (first, last)
            && (b - a + 1) as f64 >= 0.8 * n
        {
            stats.spanned += 1;
        }
    }
    let mut seen: BTreeMap<TrackId, Vec<Option<TrackId>>> = BTreeMap::new();
    for (g, p) in frames.values() {
        let gb: Vec<Box3d> = g.iter().map(|l| l.box3d).collect();
        let pb: Vec<Box3d> = p.iter().map(|l| l.box3d).collect();
        let m = match_boxes(&gb, &pb);
        for (k, l) in g.iter().enumerate() {
            let id = m[k].and_then(|j| p[j].track_id);
            if let Some(t) = l.track_id {
                seen.entry(t).or_default().push(id);
            }
        }
    }
    for ids in seen.values() {
        stats.gt_tracks += 1;
        stats.gt_boxes += ids.len();
        let mut count: BTreeMap<TrackId, usize> = BTreeMap::new();
        for id in ids.iter().flatten() {
            *count.entry(*id).or_default() += 1;
        }
        stats.matched_boxes += count.values().sum::<usize>();
        let best = count.values().copied().max().unwrap_or(0) as f64 / ids.len().max(1) as f64;
        if best >= 0.8 {
            stats.mostly_tracked += 1;
        }
        if best >= 0.5 {
            stats.half_tracked += 1;
        }
        stats.fragments += count.len();
        let matched: Vec<TrackId> = ids.iter().flatten().copied().collect();
        stats.id_switches += matched.windows(2).filter(|w| w[0] != w[1]).count();
    }
}

impl TrackingStats {
    /// Predicted tracks per ground-truth track that any of them matched (1 is ideal).
    pub fn tracks_per_gt_track(&self) -> f64 {
        self.fragments as f64 / self.gt_tracks.max(1) as f64
    }

    /// The figures as text.
    pub fn format(&self) -> String {
        format!(
            "tracking: {} ground-truth tracks; covered by one track for ≥ 80 % of their frames: {} ({:.1} %), for ≥ 50 %: {} ({:.1} %); tracks per ground-truth track: {:.2}; identity switches: {}; boxes matched: {} of {}; with a box in ≥ 80 % of their frames: {} ({:.1} %), boxes spanning ≥ 80 %: {} ({:.1} %)\n",
            self.gt_tracks,
            self.mostly_tracked,
            100.0 * self.mostly_tracked as f64 / self.gt_tracks.max(1) as f64,
            self.half_tracked,
            100.0 * self.half_tracked as f64 / self.gt_tracks.max(1) as f64,
            self.tracks_per_gt_track(),
            self.id_switches,
            self.matched_boxes,
            self.gt_boxes,
            self.detected,
            100.0 * self.detected as f64 / self.gt_tracks.max(1) as f64,
            self.spanned,
            100.0 * self.spanned as f64 / self.gt_tracks.max(1) as f64
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Dimensions, Rect};
    use nalgebra::Point3;

    fn l(frame: u32, id: u32, x: f64) -> Label {
        Label::new(
            Some(FrameIdx(frame)),
            Some(TrackId(id)),
            ObjectClass::Car,
            0.0,
            0,
            0.0,
            Rect {
                x1: 0.0,
                y1: 0.0,
                x2: 10.0,
                y2: 10.0,
            },
            Box3d {
                location: Point3::new(x, 1.6, 20.0),
                dims: Dimensions {
                    h: 1.5,
                    w: 1.8,
                    l: 4.0,
                },
                rotation_y: 0.0,
            },
            None,
        )
    }

    #[test]
    fn coverage_and_switches_by_hand() {
        // GT track 0 over 10 frames; predicted: id 5 for frames 0–6, id 6 for 7–9.
        let gt: Vec<Label> = (0..10).map(|f| l(f, 0, 0.0)).collect();
        let pred: Vec<Label> = (0..10)
            .map(|f| l(f, if f < 7 { 5 } else { 6 }, 0.2))
            .collect();
        let mut s = TrackingStats::default();
        add_sequence(&mut s, &gt, &pred, &ObjectClass::Car);
        assert_eq!(
            (s.gt_tracks, s.mostly_tracked, s.half_tracked, s.id_switches),
            (1, 0, 1, 1)
        );
        assert_eq!(s.matched_boxes, 10);
        // Split into two tracks.
        assert_eq!((s.fragments, s.tracks_per_gt_track()), (2, 2.0));
    }

    #[test]
    fn what_the_detections_cover_counts_untracked_boxes_too() {
        // GT track 0 over 10 frames: tracked boxes (id 5) on frames 1–3, boxes in no track
        // on 4–8, none on 0 and 9. GT track 1 over 10 frames: boxes on 0–4 only.
        let mut gt: Vec<Label> = (0..10).map(|f| l(f, 0, 0.0)).collect();
        gt.extend((0..10).map(|f| l(f, 1, 10.0)));
        let mut pred: Vec<Label> = (1..=8)
            .map(|f| {
                let mut p = l(f, 5, 0.2);
                if f >= 4 {
                    p.track_id = None;
                }
                p
            })
            .collect();
        pred.extend((0..5).map(|f| l(f, 7, 10.1)));
        let mut s = TrackingStats::default();
        add_sequence(&mut s, &gt, &pred, &ObjectClass::Car);
        // Track 0: boxes on 8 of 10 frames, spanning 1–8; track 1: 5 of 10.
        assert_eq!((s.gt_tracks, s.detected, s.spanned), (2, 1, 1));
        // Identities among tracked boxes only: id 5 covers 3 frames, id 7 five.
        assert_eq!(
            (s.mostly_tracked, s.half_tracked, s.matched_boxes),
            (0, 1, 8)
        );
    }
}
