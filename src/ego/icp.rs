//! Ego-motion from the lidar itself (`--poses lidar`): scan-to-scan point-to-plane ICP,
//! each pair initialised by constant velocity (the previous pair's motion).
//!
//! Each scan is cropped to 3–60 m (the ego car's own returns and the sparse far field
//! out), voxel-downsampled, and given normals from the principal axes of its neighbours;
//! the next scan's points are aligned to those planes by Gauss–Newton on se(3) with Cauchy
//! weights (moving cars and noise are outliers), correspondences from a KD-tree (kiddo).

use super::{EgoPoses, PoseSource, rigid_inverse};
use crate::error::{Error, Result};
use crate::kitti::calib::Calib;
use crate::kitti::velodyne::read_velodyne;
use crate::kitti::{FrameIdx, Label, Sequence};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Matrix4, Matrix6, Rotation3, SymmetricEigen, Vector3, Vector6};
use rayon::prelude::*;
use std::collections::HashMap;
use std::num::NonZeroUsize;

/// Boxes whose points the odometry leaves out grow by this on every side, metres.
pub const EXCLUDE_MARGIN_M: f64 = 0.5;

/// Settings of the lidar odometry.
#[derive(Debug, Clone, Copy)]
pub struct IcpConfig {
    /// Points nearer than this to the sensor are dropped, metres.
    pub min_range_m: f64,
    /// …and those farther than this.
    pub max_range_m: f64,
    /// Voxel size of the target (the scan with normals), metres.
    pub target_voxel_m: f64,
    /// Voxel size of the source (the scan being aligned), metres.
    pub source_voxel_m: f64,
    /// Neighbours for each normal.
    pub normal_neighbours: usize,
    /// Correspondences farther apart than this are ignored, metres.
    pub max_correspondence_m: f64,
    /// Scale of the Cauchy weight `1 / (1 + (r/c)²)` on point-to-plane residuals, metres.
    pub cauchy_m: f64,
    /// Gauss–Newton iterations at most per scan pair.
    pub max_iterations: usize,
}

impl Default for IcpConfig {
    fn default() -> Self {
        Self {
            min_range_m: 3.0,
            max_range_m: 60.0,
            target_voxel_m: 0.25,
            source_voxel_m: 0.5,
            normal_neighbours: 10,
            max_correspondence_m: 1.0,
            cauchy_m: 0.1,
            max_iterations: 30,
        }
    }
}

/// One point per occupied voxel: the one nearest the voxel's centroid (a real return on
/// a surface; a centroid at an edge would sit off both surfaces and bias the alignment).
pub fn voxel_downsample(points: &[[f64; 3]], voxel: f64) -> Vec<[f64; 3]> {
    let key = |p: &[f64; 3]| [0, 1, 2].map(|i| (p[i] / voxel).floor() as i64);
    let mut cells: HashMap<[i64; 3], ([f64; 3], u32)> = HashMap::new();
    for p in points {
        let e = cells.entry(key(p)).or_insert(([0.0; 3], 0));
        for (sum, v) in e.0.iter_mut().zip(p) {
            *sum += v;
        }
        e.1 += 1;
    }
    let mut best: HashMap<[i64; 3], (f64, [f64; 3])> = HashMap::with_capacity(cells.len());
    for p in points {
        let k = key(p);
        let Some((s, n)) = cells.get(&k) else {
            continue;
        };
        let d: f64 = (0..3).map(|i| (p[i] - s[i] / f64::from(*n)).powi(2)).sum();
        let e = best.entry(k).or_insert((f64::INFINITY, *p));
        if d < e.0 {
            *e = (d, *p);
        }
    }
    let mut out: Vec<([i64; 3], [f64; 3])> = best.into_iter().map(|(k, (_, p))| (k, p)).collect();
    // Deterministic order (the map's is not).
    out.sort_unstable_by_key(|(k, _)| *k);
    out.into_iter().map(|(_, p)| p).collect()
}

/// A scan prepared as an ICP target: points with unit normals and a KD-tree.
pub struct PlaneCloud {
    points: Vec<[f64; 3]>,
    normals: Vec<Vector3<f64>>,
    tree: ImmutableKdTree<f64, 3>,
}

impl PlaneCloud {
    /// Normals from the smallest principal axis of each point's neighbourhood; points whose
    /// neighbourhood is not flat (the smallest axis over a third of the middle one) or is a
    /// line (the middle one under a tenth of the largest) are dropped. `None` with fewer than 20 planar points.
    pub fn new(points: &[[f64; 3]], cfg: &IcpConfig) -> Option<Self> {
        let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(points).ok()?;
        let k = NonZeroUsize::new(cfg.normal_neighbours.max(3))?;
        let normals: Vec<Option<Vector3<f64>>> = points
            .par_iter()
            .map(|p| {
                let nn = tree
                    .query(p)
                    .nearest_n::<SquaredEuclidean<f64>>(k)
                    .execute();
                if nn.len() < 3 {
                    return None;
                }
                let pts: Vec<Vector3<f64>> = nn
                    .iter()
                    .map(|r| Vector3::from(points[r.item as usize]))
                    .collect();
                let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
                let cov = pts
                    .iter()
                    .map(|q| (q - mean) * (q - mean).transpose())
                    .sum::<Matrix3<f64>>();
                let eig = SymmetricEigen::new(cov);
                let mut order = [0usize, 1, 2];
                order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
                let [l0, l1, l2] = order.map(|i| eig.eigenvalues[i]);
                // Flat (the normal axis small) and not a line (a lidar ring seen alone):
                // a ring's "normal" would tilt at random and hold the scans together along
                // the ring, toward standing still.
                (l1 > 0.0 && l0 < l1 / 3.0 && l1 > l2 / 4.0)
                    .then(|| eig.eigenvectors.column(order[0]).normalize())
            })
            .collect();
        let (points, normals): (Vec<[f64; 3]>, Vec<Vector3<f64>>) = points
            .iter()
            .zip(normals)
            .filter_map(|(p, n)| Some((*p, n?)))
            .unzip();
        if points.len() < 20 {
            return None;
        }
        let tree = ImmutableKdTree::new_from_slice(&points).ok()?;
        Some(Self {
            points,
            normals,
            tree,
        })
    }

    /// Points kept.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether no point was kept.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// `exp(ξ)` for ξ = (v, ω): rotation by the axis-angle ω, then translation v.
fn se3_exp(xi: &Vector6<f64>) -> Matrix4<f64> {
    let w = Vector3::new(xi[3], xi[4], xi[5]);
    let r = Rotation3::new(w);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::new(xi[0], xi[1], xi[2]));
    m
}

/// What one alignment did.
#[derive(Debug, Clone, Copy)]
pub struct Alignment {
    /// Source → target.
    pub transform: Matrix4<f64>,
    /// Iterations taken.
    pub iterations: usize,
    /// Correspondences in the last iteration.
    pub inliers: usize,
    /// Their RMS point-to-plane distance, metres.
    pub rms_m: f64,
}

/// Aligns `source` to `target` from `init`: point-to-plane Gauss–Newton, minimising
/// `Σ w(r) r²`, `r = nᵀ(T p − q)` (q the nearest target point, n its normal), with the
/// update `T ← exp(ξ) T` and `∂r/∂ξ = (n, (T p) × n)`.
pub fn align(
    source: &[[f64; 3]],
    target: &PlaneCloud,
    init: Matrix4<f64>,
    cfg: &IcpConfig,
) -> Alignment {
    let mut t = init;
    let mut out = Alignment {
        transform: t,
        iterations: 0,
        inliers: 0,
        rms_m: f64::NAN,
    };
    let max_d2 = cfg.max_correspondence_m * cfg.max_correspondence_m;
    for it in 0..cfg.max_iterations {
        let (h, g, n, sq) = source
            .par_chunks(512)
            .map(|chunk| {
                let mut h = Matrix6::zeros();
                let mut g = Vector6::zeros();
                let (mut n, mut sq) = (0usize, 0.0);
                for p in chunk {
                    let q = t.transform_point(&nalgebra::Point3::from(*p));
                    let nn = target
                        .tree
                        .query(&[q.x, q.y, q.z])
                        .nearest_one::<SquaredEuclidean<f64>>()
                        .execute();
                    if nn.distance > max_d2 {
                        continue;
                    }
                    let x = Vector3::from(target.points[nn.item as usize]);
                    let nrm = target.normals[nn.item as usize];
                    let r = nrm.dot(&(q.coords - x));
                    let w = 1.0 / (1.0 + (r / cfg.cauchy_m).powi(2));
                    let rot = q.coords.cross(&nrm);
                    let j = Vector6::new(nrm.x, nrm.y, nrm.z, rot.x, rot.y, rot.z);
                    h += j * j.transpose() * w;
                    g += j * (w * r);
                    n += 1;
                    sq += r * r;
                }
                (h, g, n, sq)
            })
            .reduce(
                || (Matrix6::zeros(), Vector6::zeros(), 0, 0.0),
                |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3),
            );
        out.iterations = it + 1;
        out.inliers = n;
        out.rms_m = (sq / n.max(1) as f64).sqrt();
        if n < 6 {
            break;
        }
        // (JᵀWJ) ξ = −JᵀW r
        let Some(xi) = h.cholesky().map(|c| -c.solve(&g)) else {
            break;
        };
        t = se3_exp(&xi) * t;
        out.transform = t;
        if xi.fixed_rows::<3>(0).norm() < 1e-5 && xi.fixed_rows::<3>(3).norm() < 1e-6 {
            break;
        }
    }
    out
}

/// A scan's points as the odometry uses them: within the range band.
pub fn crop(points: impl Iterator<Item = [f64; 3]>, cfg: &IcpConfig) -> Vec<[f64; 3]> {
    points
        .filter(|p| {
            let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
            r >= cfg.min_range_m && r <= cfg.max_range_m
        })
        .collect()
}

/// The per-frame result of [`lidar_odometry`].
#[derive(Debug, Clone)]
pub struct Odometry {
    /// Camera poses, as from oxts.
    pub poses: EgoPoses,
    /// Each scan pair's alignment (frame k → k−1), `frames − 1` of them.
    pub pairs: Vec<Alignment>,
}

/// Lidar odometry over `frames` scans given by `scan(k)` (velodyne frame, metres):
/// `V_k = V_{k−1} · T_{k→k−1}`, each `T` initialised by the previous one (constant
/// velocity), and the camera poses `T_cam0_camk = T_cam_velo · V_k · T_velo_cam`.
pub fn lidar_odometry(
    frames: usize,
    mut scan: impl FnMut(usize) -> Result<Vec<[f64; 3]>>,
    calib: &Calib,
    cfg: &IcpConfig,
) -> Result<Odometry> {
    let prepare = |k: usize, pts: Vec<[f64; 3]>| -> Result<(Vec<[f64; 3]>, PlaneCloud)> {
        let cropped = crop(pts.into_iter(), cfg);
        let target = PlaneCloud::new(&voxel_downsample(&cropped, cfg.target_voxel_m), cfg)
            .ok_or_else(|| {
                Error::Inputs(format!(
                    "frame {k}: too few planar lidar points within {}–{} m for lidar odometry",
                    cfg.min_range_m, cfg.max_range_m
                ))
            })?;
        Ok((voxel_downsample(&cropped, cfg.source_voxel_m), target))
    };
    let mut v = vec![Matrix4::identity()];
    let mut pairs = Vec::new();
    if frames == 0 {
        return Err(Error::Inputs("lidar odometry of an empty sequence".into()));
    }
    let (_, mut prev) = prepare(0, scan(0)?)?;
    let mut velocity = Matrix4::identity();
    for k in 1..frames {
        let (source, target) = prepare(k, scan(k)?)?;
        let a = align(&source, &prev, velocity, cfg);
        velocity = a.transform;
        let last = v.last().copied().unwrap_or_else(Matrix4::identity);
        v.push(last * a.transform);
        pairs.push(a);
        prev = target;
    }
    let velo_from_cam = rigid_inverse(&calib.cam_from_velo);
    Ok(Odometry {
        poses: EgoPoses {
            source: PoseSource::Lidar,
            cam0_from_cami: v
                .iter()
                .map(|m| calib.cam_from_velo * m * velo_from_cam)
                .collect(),
        },
        pairs,
    })
}

/// How far one trajectory drifts from a reference (KITTI odometry style): over every
/// start frame, the relative motion to the first frame at least `segment_m` further along
/// the reference path, compared.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drift {
    /// The reference's path length, metres.
    pub path_m: f64,
    /// Segments compared.
    pub segments: usize,
    /// Segment length used, metres (the path's, when shorter than asked).
    pub segment_m: f64,
    /// Mean translation error per segment, in % of its length (metres per 100 m).
    pub translation_pct: f64,
    /// Mean rotation error per segment, degrees per 100 m.
    pub rotation_deg_per_100m: f64,
    /// Position error at the last frame, metres.
    pub final_error_m: f64,
}

/// [`Drift`] of `estimate` against `reference` (the same frames).
pub fn drift(estimate: &EgoPoses, reference: &EgoPoses, segment_m: f64) -> Option<Drift> {
    let (a, b) = (&estimate.cam0_from_cami, &reference.cam0_from_cami);
    let n = a.len().min(b.len());
    if n < 2 {
        return None;
    }
    let pos = |m: &Matrix4<f64>| Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    let mut along = vec![0.0];
    for i in 1..n {
        along.push(along[i - 1] + (pos(&b[i]) - pos(&b[i - 1])).norm());
    }
    let path = along[n - 1];
    let seg = segment_m.min(path);
    if seg <= 0.0 {
        return None;
    }
    let (mut te, mut re, mut count) = (0.0, 0.0, 0usize);
    for i in 0..n {
        let Some(j) = (i..n).find(|&j| along[j] - along[i] >= seg) else {
            break;
        };
        let ra = rigid_inverse(&a[i]) * a[j];
        let rb = rigid_inverse(&b[i]) * b[j];
        let e = rigid_inverse(&rb) * ra;
        let len = along[j] - along[i];
        te += pos(&e).norm() / len;
        let rot = e.fixed_view::<3, 3>(0, 0);
        let angle = ((rot.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
        re += angle.to_degrees() / len;
        count += 1;
    }
    Some(Drift {
        path_m: path,
        segments: count,
        segment_m: seg,
        translation_pct: 100.0 * te / count.max(1) as f64,
        rotation_deg_per_100m: 100.0 * re / count.max(1) as f64,
        final_error_m: (pos(&a[n - 1]) - pos(&b[n - 1])).norm(),
    })
}

/// Lidar odometry over the scans of `seq` (an error naming the first frame without
/// one). Points inside the boxes of `exclude` (detections, camera frame, grown by
/// [`EXCLUDE_MARGIN_M`]) are left out: cars may move, and a car driving
/// along with the ego car pulls the estimate toward standing still.
pub fn sequence_odometry(seq: &Sequence, cfg: &IcpConfig, exclude: &[Label]) -> Result<Odometry> {
    // The frames from 0 on while each has a scan: where the scans end (or break off)
    // early, the poses stop at the last one, and what lies past it is left out by the
    // caller (`ttl refine` reports those detections, `ttl poses` the frames).
    let frames: Vec<FrameIdx> = seq
        .frames()?
        .into_iter()
        .take_while(|f| seq.velodyne_file(*f).is_some())
        .collect();
    let calib = seq.calib(FrameIdx(0))?;
    let m = EXCLUDE_MARGIN_M;
    let mut boxes: HashMap<FrameIdx, Vec<crate::geometry::Box3d>> = HashMap::new();
    for (f, b) in exclude.iter().filter_map(|l| Some((l.frame?, l.box3d))) {
        let mut g = b;
        g.dims.l += 2.0 * m;
        g.dims.w += 2.0 * m;
        g.dims.h += 2.0 * m;
        g.location.y += m;
        boxes.entry(f).or_default().push(g);
    }
    lidar_odometry(
        frames.len().max(1),
        |k| {
            let f = frames.get(k).copied().unwrap_or(FrameIdx(0));
            let path = seq.velodyne_file(f).ok_or_else(|| {
                Error::dataset(
                    std::path::PathBuf::from(seq.qualified_name()),
                    format!(
                        "sequence {} frame {}: no velodyne scan, which lidar odometry starts from",
                        seq.qualified_name(),
                        f.0
                    ),
                )
            })?;
            let drop = boxes.get(&f).map_or(&[][..], Vec::as_slice);
            Ok(read_velodyne(&path)?
                .iter()
                .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
                .filter(|p| {
                    drop.is_empty() || {
                        let c = calib.velo_to_cam(&nalgebra::Point3::from(*p));
                        !drop.iter().any(|b| b.contains(&c))
                    }
                })
                .collect())
        },
        &calib,
        cfg,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A street: ground, two facades, a cross wall and poles, sampled every 10 cm.
    fn street() -> Vec<[f64; 3]> {
        let mut p = Vec::new();
        for i in -200..400 {
            let x = i as f64 * 0.1;
            for j in -60..60 {
                p.push([x, j as f64 * 0.1, -1.7]);
            }
            for k in 0..40 {
                let z = -1.7 + k as f64 * 0.1;
                p.push([x, 7.0 + 0.3 * (x / 9.0).sin(), z]);
                p.push([x, -6.0, z]);
            }
        }
        for j in -60..70 {
            for k in 0..40 {
                p.push([41.0, j as f64 * 0.1, -1.7 + k as f64 * 0.1]);
            }
        }
        for pole in [5.0, 13.0, 22.0, 30.0] {
            for a in 0..16 {
                let t = a as f64 * std::f64::consts::PI / 8.0;
                for k in 0..40 {
                    p.push([
                        pole + 0.2 * t.cos(),
                        4.0 + 0.2 * t.sin(),
                        -1.7 + k as f64 * 0.1,
                    ]);
                }
            }
        }
        p
    }

    #[test]
    fn align_recovers_a_known_motion() {
        let cfg = IcpConfig {
            min_range_m: 0.0,
            max_range_m: 100.0,
            ..IcpConfig::default()
        };
        let world = street();
        let target = PlaneCloud::new(&voxel_downsample(&world, cfg.target_voxel_m), &cfg).unwrap();
        // The source is the world seen from a sensor 1.1 m ahead, turned by 2°.
        let truth = se3_exp(&Vector6::new(1.1, 0.05, 0.01, 0.0, 0.002, 0.035));
        let inv = rigid_inverse(&truth);
        let source: Vec<[f64; 3]> = voxel_downsample(&world, cfg.source_voxel_m)
            .iter()
            .map(|p| {
                let q = inv.transform_point(&nalgebra::Point3::from(*p));
                [q.x, q.y, q.z]
            })
            .collect();
        // From constant velocity 0.9 m forward: the truth within 5 mm and 0.06° (voxel
        // centroids at edges sit off the surfaces).
        let init = se3_exp(&Vector6::new(0.9, 0.0, 0.0, 0.0, 0.0, 0.0));
        let a = align(&source, &target, init, &cfg);
        let e = rigid_inverse(&truth) * a.transform;
        assert!(
            Vector3::new(e[(0, 3)], e[(1, 3)], e[(2, 3)]).norm() < 5e-3,
            "{e} after {} iterations",
            a.iterations
        );
        assert!(((e.fixed_view::<3, 3>(0, 0).trace() - 1.0) / 2.0).acos() < 1e-3);
    }

    #[test]
    fn drift_of_a_scaled_path_is_its_scale_error() {
        let straight = |scale: f64| EgoPoses {
            source: PoseSource::Poses,
            cam0_from_cami: (0..50)
                .map(|i| {
                    let mut m = Matrix4::identity();
                    m[(2, 3)] = i as f64 * 2.0 * scale;
                    m
                })
                .collect(),
        };
        let d = drift(&straight(1.02), &straight(1.0), 50.0).unwrap();
        assert!((d.translation_pct - 2.0).abs() < 1e-9, "{d:?}");
        assert!(d.rotation_deg_per_100m.abs() < 1e-9);
        assert!((d.final_error_m - 1.96).abs() < 1e-9);
        assert_eq!(d.segment_m, 50.0);
    }
}
