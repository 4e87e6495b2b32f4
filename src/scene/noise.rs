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
        }
    }
}

impl NoiseModel {
    /// Reads a noise model JSON (missing fields keep their defaults, unknown ones are an
    /// error).
    pub fn read(path: &std::path::Path) -> crate::Result<Self> {
        let text = crate::fsutil::read_text(path)?;
        serde_json::from_str(&text).map_err(|e| crate::Error::Json {
            path: path.to_path_buf(),
            source: e,
        })
    }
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
            (
                t,
                (
                    gauss(&mut rng) * model.depth_bias_sigma,
                    gauss(&mut rng) * model.size_bias_sigma,
                ),
            )
        })
        .collect();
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
        for l in by_frame(f) {
            if l.class != ObjectClass::Car {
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
            if rng.random_bool(p_miss) {
                continue;
            }
            let (db, sb) = l
                .track_id
                .and_then(|t| bias.get(&t.0))
                .copied()
                .unwrap_or((0.0, 0.0));
            let depth_err = depth * (db + gauss(&mut rng) * model.depth_sigma);
            // Along the ray through the box centre (ground plane), then lateral and height.
            let ray = nalgebra::Vector2::new(b.location.x, b.location.z) / depth;
            let lat = gauss(&mut rng) * model.lateral_sigma;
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
        let n_fp = Poisson::new(model.false_positives_per_frame.max(1e-9))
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
