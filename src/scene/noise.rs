//! The detector noise model: turns ground truth into detections like a monocular 3D
//! detector trained in simulation would give (`ttl perturb`, and `ttl demo`'s
//! `detections/`).
//!
//! Per detection: the depth error grows with distance (σ = `depth_sigma` × depth) on top of
//! a per-track bias (σ = `depth_bias_sigma` × depth), applied along the viewing ray (a
//! monocular detector misjudges distance, not direction); lateral and height noise; yaw
//! noise with occasional flips by π; size noise (per track and per frame); shape-code noise;
//! misses that grow with distance, occlusion and truncation; false positives; and a score
//! that falls with the error. Detections carry no track ids (−1) and, when the truth has a
//! shape code, the noisy code as extra columns after the score.

use crate::geometry::Dimensions;
use crate::geometry::{Box3d, ImageSize, project_box, wrap_angle};
use crate::kitti::labels::{FrameIdx, Label, ObjectClass};
use nalgebra::{Matrix3x4, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Noise parameters (JSON with these field names; missing fields take the defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseModel {
    /// Per-frame depth error σ as a fraction of the depth.
    pub depth_sigma: f64,
    /// Per-track depth bias σ as a fraction of the depth.
    pub depth_bias_sigma: f64,
    /// Lateral error σ, metres.
    pub lateral_sigma: f64,
    /// Height error σ, metres.
    pub height_sigma: f64,
    /// Yaw error σ, radians.
    pub yaw_sigma: f64,
    /// Probability of a yaw flipped by π.
    pub flip_probability: f64,
    /// Relative size error σ per frame.
    pub size_sigma: f64,
    /// Relative size bias σ per track.
    pub size_bias_sigma: f64,
    /// Shape-code error σ (code units).
    pub code_sigma: f64,
    /// 2D box corner error σ, pixels.
    pub bbox_sigma: f64,
    /// Miss probability of a near, visible car.
    pub miss_base: f64,
    /// Added miss probability at `miss_far_depth` metres (quadratic in depth).
    pub miss_far: f64,
    /// The depth at which `miss_far` applies.
    pub miss_far_depth: f64,
    /// Added miss probability per occlusion level.
    pub miss_per_occlusion: f64,
    /// Added miss probability per truncation level (tracking) or per 0.5 truncation.
    pub miss_per_truncation: f64,
    /// Mean false positives per frame.
    pub false_positives_per_frame: f64,
    /// Per-track depth bias drawn uniform in magnitude from `[a, b]` (fractions of the
    /// depth, either sign) instead of a normal of σ `depth_bias_sigma` (absent: the normal).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_bias_range: Option<[f64; 2]>,
    /// Misses in runs: a car that is missed stays missed for a uniform number of frames in
    /// `[a, b]`, a run starting as often as keeps the same share of missed frames (absent:
    /// each frame on its own).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub miss_run_frames: Option<[u32; 2]>,
    /// Share of detections that are heavy-tailed outliers: their depth and lateral errors
    /// get a Cauchy-distributed extra of scale `outlier_scale` × depth.
    #[serde(skip_serializing_if = "is_zero")]
    pub outlier_probability: f64,
    /// The outliers' Cauchy scale, a fraction of the depth.
    #[serde(skip_serializing_if = "is_zero")]
    pub outlier_scale: f64,
    /// False positives per true detection of the frame, on top of
    /// `false_positives_per_frame`.
    #[serde(skip_serializing_if = "is_zero")]
    pub false_positive_ratio: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// The built-in noise models (`ttl perturb --noise-model`, `ttl demo --noise-model`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum NoisePreset {
    /// The default model: per-track and per-frame depth error, misses growing with range,
    /// occlusion and truncation, flips, few false positives.
    #[default]
    Default,
    /// A second model from a different idea: a per-track depth bias uniform in ±10 %,
    /// small per-frame depth noise, misses in runs of 3–15 frames, 4 px 2D-box jitter, 5 %
    /// heavy-tailed (Cauchy) outliers, 5 % false positives, 8 % heading flips.
    Runs,
    /// Per-frame depth noise of 4 % and no per-track bias (the default model otherwise).
    PerFrame,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            depth_sigma: 0.05,
            depth_bias_sigma: 0.05,
            lateral_sigma: 0.2,
            height_sigma: 0.08,
            yaw_sigma: 0.12,
            flip_probability: 0.06,
            size_sigma: 0.04,
            size_bias_sigma: 0.05,
            code_sigma: 0.35,
            bbox_sigma: 2.0,
            miss_base: 0.05,
            miss_far: 0.35,
            miss_far_depth: 60.0,
            miss_per_occlusion: 0.15,
            miss_per_truncation: 0.15,
            false_positives_per_frame: 0.3,
            depth_bias_range: None,
            miss_run_frames: None,
            outlier_probability: 0.0,
            outlier_scale: 0.0,
            false_positive_ratio: 0.0,
        }
    }
}

impl NoiseModel {
    /// A built-in model.
    pub fn preset(p: NoisePreset) -> Self {
        match p {
            NoisePreset::Default => Self::default(),
            NoisePreset::PerFrame => Self {
                depth_sigma: 0.04,
                depth_bias_sigma: 0.0,
                ..Self::default()
            },
            NoisePreset::Runs => Self {
                depth_sigma: 0.02,
                depth_bias_sigma: 0.0,
                depth_bias_range: Some([0.0, 0.10]),
                lateral_sigma: 0.25,
                height_sigma: 0.1,
                yaw_sigma: 0.15,
                flip_probability: 0.08,
                bbox_sigma: 4.0,
                miss_base: 0.05,
                miss_far: 0.3,
                miss_run_frames: Some([3, 15]),
                outlier_probability: 0.05,
                outlier_scale: 0.15,
                false_positives_per_frame: 0.0,
                false_positive_ratio: 0.05,
                ..Self::default()
            },
        }
    }

    /// Reads a noise model JSON (missing fields keep their defaults, unknown ones are an
    /// error).
    pub fn read(path: &std::path::Path) -> crate::Result<Self> {
        Self::read_over(path, NoisePreset::Default)
    }

    /// Reads a noise model JSON over a built-in model (the fields it names replace the
    /// model's; unknown ones are an error).
    pub fn read_over(path: &std::path::Path, base: NoisePreset) -> crate::Result<Self> {
        let text = crate::fsutil::read_text(path)?;
        let json = |e| crate::Error::Json {
            path: path.to_path_buf(),
            source: e,
        };
        if base == NoisePreset::Default {
            return serde_json::from_str(&text).map_err(json);
        }
        let over: serde_json::Value = serde_json::from_str(&text).map_err(json)?;
        let mut merged = serde_json::to_value(Self::preset(base)).map_err(json)?;
        match (merged.as_object_mut(), over) {
            (Some(m), serde_json::Value::Object(o)) => m.extend(o),
            (_, other) => {
                // Not an object: let the parser say what it expected.
                return serde_json::from_value(other).map_err(json);
            }
        }
        serde_json::from_value(merged).map_err(json)
    }

    /// The share of frames a car is missed in for a per-frame miss probability `p`, and
    /// with runs, the probability that a run starts in a frame where the car is seen.
    fn run_start_probability(&self, p: f64) -> f64 {
        match self.miss_run_frames {
            Some([a, b]) => {
                let mean = 0.5 * f64::from(a.max(1) + b.max(a.max(1)));
                // A share p of missed frames: runs of mean length L starting with
                // probability s in seen frames give s·L / (1 + s·L) = p.
                (p / (mean * (1.0 - p).max(1e-9))).clamp(0.0, 1.0)
            }
            None => p,
        }
    }
}

/// A standard Cauchy sample, clamped to ±20 (a detector's outlier is wrong, not infinite).
fn cauchy(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = rng.random_range(-0.5..0.5);
    (std::f64::consts::PI * u).tan().clamp(-20.0, 20.0)
}

/// A standard normal sample.
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// Turns ground-truth labels (all frames of a sequence) into noisy detections of their
/// Cars, deterministically for a seed. `codes` gives each track's true shape code; `p2`
/// projects false positives (KITTI's default when `None`).
pub fn perturb(
    gt: &[Label],
    model: &NoiseModel,
    seed: u64,
    codes: Option<&BTreeMap<u32, Vec<f64>>>,
    p2: Option<&Matrix3x4<f64>>,
) -> Vec<Label> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let default_p2 = Matrix3x4::from_row_slice(&crate::kitti::calib::KITTI_P2);
    let p2 = p2.unwrap_or(&default_p2);
    // Per-track biases, drawn in track order so that they do not depend on frame order.
    let mut tracks: Vec<u32> = gt.iter().filter_map(|l| l.track_id.map(|t| t.0)).collect();
    tracks.sort_unstable();
    tracks.dedup();
    let bias: BTreeMap<u32, (f64, f64)> = tracks
        .iter()
        .map(|&t| {
            let depth = match model.depth_bias_range {
                Some([a, b]) => {
                    let m = if b > a { rng.random_range(a..b) } else { a };
                    if rng.random_bool(0.5) { m } else { -m }
                }
                None => gauss(&mut rng) * model.depth_bias_sigma,
            };
            (t, (depth, gauss(&mut rng) * model.size_bias_sigma))
        })
        .collect();
    // With misses in runs: per track, the first frame it is seen again.
    let mut missed_until: BTreeMap<u32, u32> = BTreeMap::new();
    let mut out = Vec::new();
    let mut frames: Vec<u32> = gt.iter().filter_map(|l| l.frame.map(|f| f.0)).collect();
    frames.sort_unstable();
    frames.dedup();
    let by_frame = |f: u32| gt.iter().filter(move |l| l.frame.map(|x| x.0) == Some(f));
    let y_ground = {
        let cars: Vec<f64> = gt
            .iter()
            .filter(|l| l.class == ObjectClass::Car)
            .map(|l| l.box3d.location.y)
            .collect();
        if cars.is_empty() {
            1.65
        } else {
            cars.iter().sum::<f64>() / cars.len() as f64
        }
    };
    for f in frames {
        let mut seen_here = 0usize;
        for l in by_frame(f) {
            if l.class != ObjectClass::Car {
                continue;
            }
            let tid = l.track_id.map(|t| t.0);
            if let (Some(t), Some(_)) = (tid, model.miss_run_frames)
                && missed_until.get(&t).is_some_and(|&u| f < u)
            {
                continue;
            }
            let b = l.box3d;
            let depth = (b.location.x.powi(2) + b.location.z.powi(2))
                .sqrt()
                .max(0.5);
            let trunc_level =
                if l.truncated > 0.0 && l.truncated <= 1.0 && l.truncated.fract() != 0.0 {
                    l.truncated * 2.0
                } else {
                    l.truncated.max(0.0)
                };
            let p_miss = (model.miss_base
                + model.miss_far * (depth / model.miss_far_depth).powi(2)
                + model.miss_per_occlusion * f64::from(l.occluded.max(0))
                + model.miss_per_truncation * trunc_level)
                .clamp(0.0, 0.97);
            if let (Some(t), Some([a, b])) = (tid, model.miss_run_frames) {
                if rng.random_bool(model.run_start_probability(p_miss)) {
                    let (a, b) = (a.max(1), b.max(a.max(1)));
                    missed_until.insert(t, f + rng.random_range(a..=b));
                    continue;
                }
            } else if rng.random_bool(p_miss) {
                continue;
            }
            seen_here += 1;
            let (db, sb) = l
                .track_id
                .and_then(|t| bias.get(&t.0))
                .copied()
                .unwrap_or((0.0, 0.0));
            let mut depth_err = depth * (db + gauss(&mut rng) * model.depth_sigma);
            // Along the ray through the box centre (ground plane), then lateral and height.
            let ray = nalgebra::Vector2::new(b.location.x, b.location.z) / depth;
            let mut lat = gauss(&mut rng) * model.lateral_sigma;
            if model.outlier_probability > 0.0
                && rng.random_bool(model.outlier_probability.clamp(0.0, 1.0))
            {
                depth_err += depth * model.outlier_scale * cauchy(&mut rng);
                lat += depth * model.outlier_scale * 0.3 * cauchy(&mut rng);
                // Never behind the camera.
                depth_err = depth_err.max(-0.8 * depth);
            }
            let x = b.location.x + ray.x * depth_err + ray.y * lat;
            let z = b.location.z + ray.y * depth_err - ray.x * lat;
            let y = b.location.y + gauss(&mut rng) * model.height_sigma;
            let mut ry = b.rotation_y + gauss(&mut rng) * model.yaw_sigma;
            if rng.random_bool(model.flip_probability.clamp(0.0, 1.0)) {
                ry += std::f64::consts::PI;
            }
            let ry = wrap_angle(ry);
            let k =
                |rng: &mut ChaCha8Rng| (1.0 + sb + gauss(rng) * model.size_sigma).clamp(0.5, 1.5);
            let dims = Dimensions {
                h: b.dims.h * k(&mut rng),
                w: b.dims.w * k(&mut rng),
                l: b.dims.l * k(&mut rng),
            };
            let box3d = Box3d {
                location: Point3::new(x, y, z),
                dims,
                rotation_y: ry,
            };
            let mut bbox = l.bbox;
            bbox.x1 += gauss(&mut rng) * model.bbox_sigma;
            bbox.x2 += gauss(&mut rng) * model.bbox_sigma;
            bbox.y1 += gauss(&mut rng) * model.bbox_sigma;
            bbox.y2 += gauss(&mut rng) * model.bbox_sigma;
            if bbox.x2 <= bbox.x1 || bbox.y2 <= bbox.y1 {
                bbox = l.bbox;
            }
            let err = (depth_err.powi(2) + lat.powi(2)).sqrt() / (0.05 * depth);
            let score =
                (0.3 + 0.65 * (-err * 0.5).exp() + gauss(&mut rng) * 0.05).clamp(0.01, 0.99);
            let alpha = wrap_angle(ry - x.atan2(z));
            let mut d = Label::new(
                Some(FrameIdx(f)),
                None,
                ObjectClass::Car,
                -1.0,
                -1,
                alpha,
                bbox,
                box3d,
                Some(score),
            );
            if let Some(code) = l.track_id.and_then(|t| codes.and_then(|c| c.get(&t.0))) {
                d.extra = code
                    .iter()
                    .map(|c| c + gauss(&mut rng) * model.code_sigma)
                    .collect();
            }
            out.push(d);
        }
        // False positives.
        let mean_fp =
            model.false_positives_per_frame + model.false_positive_ratio * seen_here as f64;
        let n_fp = Poisson::new(mean_fp.max(1e-9))
            .map(|p| p.sample(&mut rng) as usize)
            .unwrap_or(0);
        for _ in 0..n_fp {
            let z = rng.random_range(8.0..60.0);
            let x = rng.random_range(-0.4..0.4) * z;
            let dims = Dimensions {
                h: rng.random_range(1.3..1.8),
                w: rng.random_range(1.5..1.9),
                l: rng.random_range(3.5..4.8),
            };
            let ry = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let box3d = Box3d {
                location: Point3::new(x, y_ground, z),
                dims,
                rotation_y: ry,
            };
            let Some(bbox) = project_box(p2, &box3d, ImageSize::KITTI) else {
                continue;
            };
            let score = rng.random_range(0.02..0.45);
            let alpha = wrap_angle(ry - x.atan2(z));
            let mut d = Label::new(
                Some(FrameIdx(f)),
                None,
                ObjectClass::Car,
                -1.0,
                -1,
                alpha,
                bbox,
                box3d,
                Some(score),
            );
            if let Some(k) = codes.and_then(|c| c.values().next()).map(Vec::len) {
                d.extra = (0..k).map(|_| gauss(&mut rng)).collect();
            }
            out.push(d);
        }
    }
    out
}

/// The per-sequence seed: the run's seed mixed with the sequence number (or, for a drive
/// name, its bytes).
fn sequence_seed(seed: u64, name: &str) -> u64 {
    let n = name
        .parse::<u64>()
        .unwrap_or_else(|_| crate::fsutil::fnv1a(name.as_bytes()));
    seed.wrapping_mul(0x9E37_79B9).wrapping_add(n)
}

/// `ttl perturb`: turns a `label_02` file (or a folder of them, or a raw drive's tracklets)
/// into detections. A sequence's calibration, when found at `../calib/SSSS.txt` beside the
/// labels' folder (or the raw day's), projects the false positives. Returns the number of
/// detections written per file.
pub fn perturb_path(
    gt: &std::path::Path,
    out: &std::path::Path,
    seed: u64,
    model: &NoiseModel,
    allow: crate::guard::Allow,
) -> crate::Result<Vec<(std::path::PathBuf, usize)>> {
    use crate::guard::{Input, OutputKind, check_file, claim};
    use crate::kitti::labels::{LabelFormat, format_labels, read_label_02};
    // The ground truth read is never the folder (or file) written.
    if gt.is_dir() {
        claim(out, OutputKind::Perturb, &[Input::Read(gt)], allow)?;
    } else {
        check_file(out, OutputKind::Perturb, &[gt], allow)?;
    }
    if let Ok(crate::eval::input::LabelDir::Raw(root)) = crate::eval::input::find_label_dir(gt) {
        let ds = crate::kitti::Dataset::open(&root)?;
        let mut written = Vec::new();
        for (name, labels) in crate::eval::input::raw_truth_of(&ds)? {
            let calib = match ds.sequence(&name) {
                Some(seq) => Some(seq.calib(crate::kitti::FrameIdx(0))?),
                None => None,
            };
            let dets = perturb(
                &labels,
                model,
                sequence_seed(seed, &name),
                None,
                calib.as_deref().map(|c| c.p2()),
            );
            let target = out.join(format!("{name}.txt"));
            crate::fsutil::write_atomic(
                &target,
                format_labels(&dets, LabelFormat::Tracking).as_bytes(),
            )?;
            written.push((target, dets.len()));
        }
        return Ok(written);
    }
    let files: Vec<std::path::PathBuf> = if gt.is_dir() {
        let mut v: Vec<_> = std::fs::read_dir(gt)
            .map_err(|e| crate::Error::io(gt, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "txt"))
            .collect();
        v.sort();
        v
    } else {
        vec![gt.to_path_buf()]
    };
    if files.is_empty() {
        return Err(crate::Error::dataset(
            gt,
            "no label_02 files (SSSS.txt) here",
        ));
    }
    let mut written = Vec::new();
    for f in files {
        let labels = read_label_02(&f, None)?;
        let name = f.file_name().map(|n| n.to_os_string()).unwrap_or_default();
        let stem = f.file_stem().and_then(|s| s.to_str()).unwrap_or("0");
        let calib_path = f
            .parent()
            .and_then(|p| p.parent())
            .map(|p| p.join("calib").join(format!("{stem}.txt")));
        let calib = match calib_path {
            Some(p) if p.is_file() => Some(crate::kitti::Calib::read(&p)?),
            _ => None,
        };
        let seq_seed = match stem.parse::<u64>() {
            Ok(n) => seed.wrapping_mul(0x9E37_79B9).wrapping_add(n),
            Err(_) => sequence_seed(seed, stem),
        };
        let dets = perturb(
            &labels,
            model,
            seq_seed,
            None,
            calib.as_ref().map(|c| c.p2()),
        );
        let target = if gt.is_dir() {
            out.join(name)
        } else {
            out.to_path_buf()
        };
        crate::fsutil::write_atomic(
            &target,
            format_labels(&dets, LabelFormat::Tracking).as_bytes(),
        )?;
        written.push((target, dets.len()));
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Rect;
    use crate::kitti::labels::TrackId;

    /// One car per track, `tracks` of them side by side 20–35 m ahead, on `frames` frames.
    fn truth(tracks: u32, frames: u32) -> Vec<Label> {
        let mut gt = Vec::new();
        for f in 0..frames {
            for t in 0..tracks {
                let z = 20.0 + f64::from(t) * 5.0;
                gt.push(Label::new(
                    Some(FrameIdx(f)),
                    Some(TrackId(t)),
                    ObjectClass::Car,
                    0.0,
                    0,
                    0.0,
                    Rect {
                        x1: 600.0,
                        y1: 170.0,
                        x2: 650.0,
                        y2: 200.0,
                    },
                    Box3d {
                        location: Point3::new(-2.0 + f64::from(t), 1.65, z),
                        dims: Dimensions {
                            h: 1.5,
                            w: 1.7,
                            l: 4.2,
                        },
                        rotation_y: 0.0,
                    },
                    None,
                ));
            }
        }
        gt
    }

    /// The frames of each track that were missed, as runs (start, length).
    fn miss_runs(gt: &[Label], dets: &[Label], frames: u32) -> Vec<u32> {
        let mut runs = Vec::new();
        for t in 0..(gt.len() as u32 / frames) {
            let z = 20.0 + f64::from(t) * 5.0;
            let mut run = 0;
            for f in 0..frames {
                let seen = dets.iter().any(|d| {
                    d.frame == Some(FrameIdx(f))
                        && (d.box3d.location.z - z).abs() < 2.4
                        && d.score.is_some_and(|s| s > 0.3)
                });
                if seen {
                    if run > 0 {
                        runs.push(run);
                    }
                    run = 0;
                } else {
                    run += 1;
                }
            }
        }
        runs
    }

    #[test]
    fn the_runs_model_misses_in_runs_and_keeps_the_share_of_misses() {
        let gt = truth(4, 400);
        let runs_model = NoiseModel {
            false_positive_ratio: 0.0,
            outlier_probability: 0.0,
            ..NoiseModel::preset(NoisePreset::Runs)
        };
        let independent = NoiseModel {
            miss_run_frames: None,
            ..runs_model.clone()
        };
        let r = miss_runs(&gt, &perturb(&gt, &runs_model, 3, None, None), 400);
        let i = miss_runs(&gt, &perturb(&gt, &independent, 3, None, None), 400);
        let missed = |v: &[u32]| v.iter().sum::<u32>();
        let mean = |v: &[u32]| f64::from(missed(v)) / v.len().max(1) as f64;
        // Runs of 3–15 frames (mean 9; two runs may touch), against ~1 frame each.
        assert!(mean(&r) >= 6.0, "mean run {} ({r:?})", mean(&r));
        assert!(mean(&i) < 2.0, "mean run {}", mean(&i));
        // About the same share of missed frames either way (within a factor 1.5).
        let (a, b) = (f64::from(missed(&r)), f64::from(missed(&i)));
        assert!(a > b / 1.5 && a < b * 1.5, "{a} vs {b} missed frames");
    }

    #[test]
    fn biases_in_a_range_outliers_and_false_positives_per_detection() {
        let gt = truth(40, 50);
        let model = NoiseModel {
            depth_sigma: 0.0,
            lateral_sigma: 0.0,
            depth_bias_range: Some([0.05, 0.10]),
            miss_base: 0.0,
            miss_far: 0.0,
            false_positives_per_frame: 0.0,
            false_positive_ratio: 0.0,
            ..NoiseModel::default()
        };
        let dets = perturb(&gt, &model, 5, None, None);
        assert_eq!(dets.len(), gt.len());
        // Every relative depth error is a per-track bias of 5–10 % either way (with no
        // misses and no false positives, the detections come in the truth's order).
        let mut per_track: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
        for (d, t) in dets.iter().zip(&gt) {
            let rel = d.box3d.location.z / t.box3d.location.z - 1.0;
            assert!((0.049..=0.101).contains(&rel.abs()), "{rel}");
            per_track
                .entry(t.track_id.unwrap().0)
                .or_default()
                .push(rel);
        }
        assert!(
            per_track
                .values()
                .all(|v| v.iter().all(|r| (r - v[0]).abs() < 1e-9))
        );
        assert!(per_track.values().any(|v| v[0] < 0.0) && per_track.values().any(|v| v[0] > 0.0));
        // 5 % false positives per detection: about 0.05 × 2000 = 100.
        let fp = NoiseModel {
            false_positive_ratio: 0.05,
            ..model.clone()
        };
        let extra = perturb(&gt, &fp, 5, None, None).len() - gt.len();
        assert!((60..=140).contains(&extra), "{extra} false positives");
        // Outliers: with probability 1, errors far beyond the bias appear.
        let wild = NoiseModel {
            outlier_probability: 1.0,
            outlier_scale: 0.15,
            ..model
        };
        let far = perturb(&gt, &wild, 5, None, None)
            .iter()
            .zip(&gt)
            .filter(|(d, g)| {
                (g.box3d.location.z - d.box3d.location.z).abs() > 0.2 * g.box3d.location.z
            })
            .count();
        // P(|0.15 c| beyond 0.1–0.15 more than the bias) for a standard Cauchy c: ≈ 0.3–0.45.
        assert!((500..=1000).contains(&far), "{far} of 2000 far off");
    }

    #[test]
    fn a_json_over_a_preset_replaces_only_its_fields() {
        let d = tempfile::tempdir().unwrap();
        let f = d.path().join("n.json");
        std::fs::write(&f, r#"{"bbox_sigma": 7.5}"#).unwrap();
        let m = NoiseModel::read_over(&f, NoisePreset::Runs).unwrap();
        assert_eq!(m.bbox_sigma, 7.5);
        assert_eq!(m.miss_run_frames, Some([3, 15]));
        assert_eq!(NoiseModel::read(&f).unwrap().miss_run_frames, None);
        std::fs::write(&f, r#"{"bbox_sigm": 7.5}"#).unwrap();
        let e = NoiseModel::read_over(&f, NoisePreset::Runs)
            .unwrap_err()
            .to_string();
        assert!(e.contains("bbox_sigm") && e.contains("n.json"), "{e}");
        // The default model serialises as before (the new fields absent).
        let j = serde_json::to_string(&NoiseModel::default()).unwrap();
        assert!(
            !j.contains("miss_run_frames") && !j.contains("outlier"),
            "{j}"
        );
    }
}
