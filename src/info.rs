//! `ttl info`: what a dataset holds and every problem found in it.

use crate::ego::PoseSource;
use crate::error::Result;
use crate::kitti::dataset::{Dataset, Inputs, Layout, Sequence, image_size};
use crate::kitti::labels::{FrameIdx, read_label_2};
use crate::kitti::velodyne::check_size;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};

/// What one sequence holds.
#[derive(Debug, Clone, Serialize)]
pub struct SequenceReport {
    /// `split/name`.
    pub name: String,
    /// Number of frames (0 when no input defines any).
    pub frames: u32,
    /// Which inputs exist.
    pub inputs: Inputs,
    /// Ground-truth objects per class.
    pub objects: BTreeMap<String, usize>,
    /// Distinct ground-truth track ids (tracking layout).
    pub tracks: usize,
    /// Ego path length from oxts (else the first poses file), metres.
    pub ego_path_m: Option<f64>,
    /// Image sizes found.
    pub image_sizes: Vec<(u32, u32)>,
    /// Every problem found (each names a file).
    pub problems: Vec<String>,
}

/// What a dataset holds.
#[derive(Debug, Clone, Serialize)]
pub struct InfoReport {
    /// The root opened.
    pub root: String,
    /// Its layout.
    pub layout: Layout,
    /// Per sequence.
    pub sequences: Vec<SequenceReport>,
    /// Things that are not problems (unused folders).
    pub notes: Vec<String>,
}

impl InfoReport {
    /// All problems, in order.
    pub fn problems(&self) -> impl Iterator<Item = &String> {
        self.sequences.iter().flat_map(|s| s.problems.iter())
    }

    /// Ground-truth objects per class over all sequences.
    pub fn objects(&self) -> BTreeMap<String, usize> {
        let mut m = BTreeMap::new();
        for s in &self.sequences {
            for (k, v) in &s.objects {
                *m.entry(k.clone()).or_insert(0) += v;
            }
        }
        m
    }
}

/// Inspects every file of every sequence (scans by size only, images by header only).
pub fn inspect(ds: &Dataset) -> InfoReport {
    use rayon::prelude::*;
    let sequences = ds.sequences.par_iter().map(inspect_sequence).collect();
    InfoReport {
        root: ds.root.display().to_string(),
        layout: ds.layout,
        sequences,
        notes: ds.notes.clone(),
    }
}

/// Records `r`'s error as a problem (once: a broken file that several checks read, such as a
/// calibration the oxts poses need too, is one problem).
fn push_err<T>(problems: &mut Vec<String>, r: Result<T>) -> Option<T> {
    r.map_err(|e| {
        let msg = e.to_string();
        if !problems.contains(&msg) {
            problems.push(msg);
        }
    })
    .ok()
}

fn inspect_sequence(seq: &Sequence) -> SequenceReport {
    let mut problems = Vec::new();
    let inputs = seq.inputs();
    let frames = push_err(&mut problems, seq.frames()).unwrap_or_default();
    let mut objects = BTreeMap::new();
    let mut tracks = BTreeSet::new();

    // Calibration and labels.
    if seq.layout == Layout::Object {
        for &f in &frames {
            let has_data = seq.velodyne_file(f).is_some() || seq.label_file_at(f).is_some();
            if inputs.calib && has_data {
                push_err(&mut problems, seq.calib(f));
            }
            if let Some(p) = seq.label_file_at(f) {
                for l in push_err(&mut problems, read_label_2(&p)).unwrap_or_default() {
                    *objects.entry(l.class.to_string()).or_insert(0) += 1;
                }
            }
        }
    } else {
        if inputs.calib {
            push_err(&mut problems, seq.calib(FrameIdx(0)));
        }
        if seq.has_labels()
            && let Some(labels) = push_err(&mut problems, seq.ground_truth_all())
        {
            for l in labels.iter() {
                *objects.entry(l.class.to_string()).or_insert(0) += 1;
                if let Some(t) = l.track_id {
                    tracks.insert(t);
                }
            }
        }
    }

    // Ego-motion sources must agree on the frame count.
    let mut ego_path_m = None;
    let oxts_len = push_err(&mut problems, seq.oxts())
        .flatten()
        .map(|o| o.len());
    if oxts_len.is_some()
        && inputs.calib
        && let Some(p) = push_err(
            &mut problems,
            crate::ego::sequence_poses(seq, PoseSource::Oxts, None),
        )
    {
        ego_path_m = Some(p.path_length());
    }
    for pf in &seq.poses_files {
        if let Some(p) = push_err(&mut problems, crate::ego::read_poses_file(&pf.path)) {
            if ego_path_m.is_none() {
                ego_path_m = Some(p.path_length());
            }
            if let Some(n) = oxts_len
                && n != p.cam0_from_cami.len()
            {
                problems.push(format!(
                    "{}: {} poses, but the oxts file has {n} packets",
                    pf.path.display(),
                    p.cam0_from_cami.len()
                ));
            }
        }
    }

    // Velodyne scans: size only.
    let mut velo_end = 0;
    for &f in &frames {
        if let Some(p) = seq.velodyne_file(f) {
            velo_end = f.0 + 1;
            push_err(&mut problems, check_size(&p));
        }
    }
    if let Some(n) = oxts_len
        && seq.layout == Layout::Tracking
        && velo_end as usize > n
    {
        problems.push(format!(
            "sequence {}: velodyne scans run to frame {}, past the {n} oxts packets",
            seq.qualified_name(),
            velo_end - 1
        ));
    }

    // Images: header only.
    let mut sizes = BTreeSet::new();
    for &f in &frames {
        if let Some(p) = seq.image_file(f)
            && let Some(s) = push_err(&mut problems, image_size(&p))
        {
            sizes.insert((s.width, s.height));
        }
    }
    if seq.layout != Layout::Object && sizes.len() > 1 {
        problems.push(format!(
            "sequence {}: images of different sizes {:?} in one sequence",
            seq.qualified_name(),
            sizes
        ));
    }

    SequenceReport {
        name: seq.qualified_name(),
        frames: frames.len() as u32,
        inputs,
        objects,
        tracks: tracks.len(),
        ego_path_m,
        image_sizes: sizes.into_iter().collect(),
        problems,
    }
}

/// The report as text for the terminal.
pub fn format_report(r: &InfoReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: {:?} layout, {} sequences",
        r.root,
        r.layout,
        r.sequences.len()
    );
    let total: u64 = r.sequences.iter().map(|q| u64::from(q.frames)).sum();
    let _ = writeln!(s, "frames: {total}");
    let objs = r.objects();
    if !objs.is_empty() {
        let list: Vec<String> = objs.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let _ = writeln!(s, "objects: {}", list.join(", "));
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "{:<18} {:>6} {:>6} {:>6} {:>5} {:>4} {:>6} {:>6}  {:<14} ego path",
        "sequence", "frames", "labels", "tracks", "calib", "oxts", "velo", "images", "poses"
    );
    for q in &r.sequences {
        let labels: usize = q.objects.values().sum();
        let yn = |b: bool| if b { "yes" } else { "-" };
        let poses = if q.inputs.poses.is_empty() {
            "-".to_string()
        } else {
            q.inputs.poses.join(",")
        };
        let ego = q.ego_path_m.map_or("-".into(), |m| format!("{m:.1} m"));
        let _ = writeln!(
            s,
            "{:<18} {:>6} {:>6} {:>6} {:>5} {:>4} {:>6} {:>6}  {:<14} {}",
            q.name,
            q.frames,
            if q.inputs.labels {
                labels.to_string()
            } else {
                "-".into()
            },
            if q.tracks > 0 {
                q.tracks.to_string()
            } else {
                "-".into()
            },
            yn(q.inputs.calib),
            yn(q.inputs.oxts),
            q.inputs.velodyne,
            q.inputs.images,
            poses,
            ego
        );
    }
    for n in &r.notes {
        let _ = writeln!(s, "note: {n}");
    }
    let problems: Vec<&String> = r.problems().collect();
    let _ = writeln!(s);
    if problems.is_empty() {
        let _ = writeln!(s, "no problems found");
    } else {
        let _ = writeln!(s, "{} problems:", problems.len());
        for p in problems {
            let _ = writeln!(s, "  {p}");
        }
    }
    s
}
