//! The Chamfer term of Eq. (cd) over a pose (t, yaw) — `P_lidar = R_yaw P + t`, Eq. (trans) —
//! with nearest neighbours from KD-trees built once per observation: the model's in the
//! object frame, the lidar points' in the sensor frame, transforming the other side each
//! step ([`super::kdtree`]: exact, and why not kiddo here). Analytic gradient and
//! Gauss–Newton normal equations; a damped Gauss–Newton (Levenberg–Marquardt) optimiser,
//! coarse to fine, and, for comparison, Adam.
//!
//! Speed without approximation: the coarse stage uses every [`COARSE_STRIDE`]-th point;
//! each point keeps its [`NEIGHBOURS_KEPT`] nearest neighbours from its last KD-tree query
//! and scans them instead of the tree while that provably finds the nearest (triangle
//! inequality), so iterations that move the pose by centimetres barely touch the trees.
//! The loss, gradient and Gauss–Newton matrix are summed as pose-independent moments of the
//! correspondences ([`Moments`]), so near convergence, where a step moves every point less
//! than the margin of its proof, most correspondences are carried over without looking at
//! the point at all ([`Frozen`]).
//!
//! Frame: z up (the sensor/world frame of the lidar points); `R_yaw` turns about z.

use super::kdtree::KdTree;
use crate::geometry::angle_diff;
use nalgebra::{Matrix4, Point3, Vector3, Vector4};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;

/// Which Chamfer term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ChamferVariant {
    /// The paper's symmetric term: lidar→model plus model→lidar.
    Symmetric,
    /// Lidar→model plus model→lidar over the model points the sensor can see: facing it
    /// and, when the problem has a camera view, projecting into the image (the points
    /// were chosen in the image, so a car cut by the image border has none beyond it).
    Visible,
    /// Lidar→model only.
    LidarToModel,
}

/// How each half of the term is reduced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Reduction {
    /// Mean over each point set (the tool's convention, method.md).
    Mean,
    /// Sum over points (the perf workload's convention).
    Sum,
}

/// Gauss–Newton stops when a step moves the translation less than this, metres…
pub const GN_TOLERANCE_M: f64 = 1e-4;
/// …and the yaw less than this, radians.
pub const GN_TOLERANCE_RAD: f64 = 1e-5;

/// A model point cloud in the object frame (x forward, y left, z up), with its KD-tree.
pub struct ShapeCloud {
    /// Points, in Morton order (neighbours next to each other: the refinement visits them
    /// in this order, so its per-point data is read front to back).
    pub points: Vec<[f64; 3]>,
    /// Outward unit normals, one per point (the visibility-aware variant and the
    /// Gauss–Newton matrix's curvature).
    pub normals: Vec<Vector3<f64>>,
    tree: KdTree,
    /// Per point as given to [`ShapeCloud::new`], its position in `points`: the coarse
    /// stage subsamples in the given order (a Morton-strided sample fitted worse).
    rank: Vec<u32>,
    /// Per point, what its pose-independent part of a correspondence's [`Moments`] is
    /// computed from.
    block: Vec<ModelPoint>,
    /// The largest horizontal distance of a point from the object's vertical axis: a yaw
    /// change Δψ moves no point further than `arm · |Δψ|`, metres.
    arm: f64,
}

/// Entries of a model point's block: 1, s, ‖s‖², s_x² + s_y², then its point-to-plane
/// curvature terms in the object frame, normal n: n nᵀ (xx, xy, xz, yy, yz, zz), (n·a) n
/// and (n·a)², with n·a = n_x (−s_y) + n_y s_x. None depends on the pose: a = P R s and
/// n = R n, where P (a quarter turn in the ground plane that drops z) commutes with the yaw
/// R, so (R n)·(P R s) = n·(P s).
const MODEL_BLOCK: usize = 16;

/// What a model point's block is computed from, in one cache line: s, s_x² + s_y², n and
/// n·a. A correspondence reads its model point's block at a random place: the 16 entries
/// themselves spanned three cache lines, and computing them from these eight values
/// (the same operations, so the same values) costs less than the misses did.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct ModelPoint {
    s: [f64; 3],
    sxy2: f64,
    n: [f64; 3],
    na: f64,
}

impl ModelPoint {
    fn new(s: &[f64; 3], n: &Vector3<f64>) -> Self {
        Self {
            s: *s,
            sxy2: s[0] * s[0] + s[1] * s[1],
            n: [n.x, n.y, n.z],
            na: -n.x * s[1] + n.y * s[0],
        }
    }

    /// The point's block ([`MODEL_BLOCK`]).
    #[inline(always)]
    fn block(&self) -> [f64; MODEL_BLOCK] {
        let (s, [nx, ny, nz], na) = (&self.s, self.n, self.na);
        [
            1.0,
            s[0],
            s[1],
            s[2],
            self.sxy2 + s[2] * s[2],
            self.sxy2,
            nx * nx,
            nx * ny,
            nx * nz,
            ny * ny,
            ny * nz,
            nz * nz,
            na * nx,
            na * ny,
            na * nz,
            na * na,
        ]
    }
}

/// A model point's block ([`MODEL_BLOCK`]).
#[cfg(test)]
fn model_block(s: &[f64; 3], n: &Vector3<f64>) -> [f64; MODEL_BLOCK] {
    ModelPoint::new(s, n).block()
}

impl ShapeCloud {
    /// Sorts the points into Morton order and builds the tree once (`None` for an empty
    /// cloud, or one whose normals are not one per point).
    pub fn new(points: Vec<[f64; 3]>, normals: Vec<Vector3<f64>>) -> Option<Self> {
        if normals.len() != points.len() {
            return None;
        }
        let order = morton_order(&points);
        let mut rank = vec![0u32; points.len()];
        for (pos, &i) in (0u32..).zip(&order) {
            rank[i as usize] = pos;
        }
        let points: Vec<[f64; 3]> = order.iter().map(|&i| points[i as usize]).collect();
        let normals: Vec<Vector3<f64>> = order.iter().map(|&i| normals[i as usize]).collect();
        let tree = KdTree::new(&points)?;
        let block = points
            .iter()
            .zip(&normals)
            .map(|(s, n)| ModelPoint::new(s, n))
            .collect();
        let arm = points.iter().map(|s| s[0].hypot(s[1])).fold(0.0, f64::max);
        Some(Self {
            points,
            normals,
            tree,
            rank,
            block,
            arm,
        })
    }
}

/// Indices of `points` sorted by the Morton code of their 5 cm cell.
fn morton_order(points: &[[f64; 3]]) -> Vec<u32> {
    let lo = points.iter().fold([f64::INFINITY; 3], |m, p| {
        [m[0].min(p[0]), m[1].min(p[1]), m[2].min(p[2])]
    });
    // Spread the low 10 bits of v to every third bit.
    let spread = |v: u64| {
        let mut x = v & 0x3ff;
        x = (x | (x << 16)) & 0x0300_00ff;
        x = (x | (x << 8)) & 0x0300_f00f;
        x = (x | (x << 4)) & 0x030c_30c3;
        (x | (x << 2)) & 0x0924_9249
    };
    let code = |p: &[f64; 3]| {
        let c = |k: usize| ((p[k] - lo[k]) / 0.05).clamp(0.0, 1023.0) as u64;
        spread(c(0)) | (spread(c(1)) << 1) | (spread(c(2)) << 2)
    };
    let mut idx: Vec<u32> = (0..points.len() as u32).collect();
    idx.sort_by_key(|&i| code(&points[i as usize]));
    idx
}

/// A pose: translation and yaw about z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Translation (the object's bottom centre), metres.
    pub t: Vector3<f64>,
    /// Yaw, radians.
    pub yaw: f64,
}

/// One observation's problem: its lidar points and the temporal reference.
pub struct ChamferProblem<'a> {
    /// The model.
    pub shape: &'a ShapeCloud,
    /// Lidar points in the sensor/world frame.
    pub lidar: &'a [[f64; 3]],
    lidar_tree: KdTree,
    /// The origin o of the sums ([`Moments`]): the lidar points' centroid, so that the
    /// sums stay of the car's size.
    origin: Vector3<f64>,
    /// Per lidar point, x − o and ‖x − o‖².
    lidar_block: Vec<[f64; 4]>,
    /// The sensor position (for the visible variant).
    pub sensor: Point3<f64>,
    /// Temporal reference pose and weights (λ = 0 switches the term off).
    pub reference: Option<(Pose, f64, f64)>,
    /// A prior on the detector's own pose: its pose, the information matrix of its
    /// translation (velodyne frame) and that of its yaw.
    pub prior: Option<(Pose, nalgebra::Matrix3<f64>, f64)>,
    /// The camera the points were chosen in: lidar frame → pixels, and the image size.
    pub view: Option<(nalgebra::Matrix3x4<f64>, f64, f64)>,
    /// Which term.
    pub variant: ChamferVariant,
    /// Mean or sum.
    pub reduction: Reduction,
}

/// Loss, gradient and Gauss–Newton matrix at a pose.
#[derive(Debug, Clone, Copy)]
pub struct Linearisation {
    /// The Chamfer part of the loss.
    pub chamfer: f64,
    /// The temporal part (with the detector prior, when there is one).
    pub temporal: f64,
    /// ∂L/∂(t, yaw).
    pub gradient: Vector4<f64>,
    /// Σ w Jᵀ (α I + (1 − α) n nᵀ) J, α = [`POINT_CURVATURE`]: the Gauss–Newton
    /// approximation of half the Hessian, with the curvature of each correspondence taken
    /// mostly along the model normal `n` (see [`POINT_CURVATURE`]).
    pub jtj: Matrix4<f64>,
}

impl Linearisation {
    /// The whole loss, Chamfer plus temporal.
    pub fn total(&self) -> f64 {
        self.chamfer + self.temporal
    }
}

/// Where Levenberg–Marquardt stands: the pose, its linearisation, the damping and the loss
/// after each step so far.
struct LmState {
    pose: Pose,
    lin: Linearisation,
    mu: f64,
    history: Vec<f64>,
}

impl LmState {
    /// Moves to `pose` (whose loss is not above the current one) and relaxes the damping.
    fn accept(&mut self, pose: Pose, lin: Linearisation) {
        self.pose = pose;
        self.lin = lin;
        self.mu = (self.mu * 0.3).max(1e-7);
        self.history.push(lin.total());
    }

    /// Stays where it is, damping more.
    fn refuse(&mut self) {
        self.mu = (self.mu * 10.0).min(1e6);
        self.history.push(self.lin.total());
    }
}

/// The coarse stage of [`ChamferProblem::refine_gn_run`] uses every this-many-th point at
/// most…
pub const COARSE_STRIDE: usize = 8;
/// …keeping at least this many points of each side…
pub const COARSE_MIN_POINTS: usize = 100;
/// …until a step moves the translation less than this, metres…
pub const COARSE_TOLERANCE_M: f64 = 2e-3;
/// …and the yaw less than this, radians.
pub const COARSE_TOLERANCE_RAD: f64 = 2e-4;
/// With the symmetric term, sparse scans (under twice [`COARSE_MIN_POINTS`] lidar points)
/// subsample only the model in the coarse stage, and for this many loss evaluations at
/// most: the first, long steps, where nearly every model point moves centimetres a step
/// and looks its neighbour up in the tree again (fewer instructions, the label quality
/// unchanged). The visible term keeps no coarse stage on sparse scans: there the same
/// stage cost precision on the demo, and a longer one led sparse real scans to other
/// minima (lower BEV IoU on the object samples).
pub const SPARSE_COARSE_EVALUATIONS: usize = 6;

/// What one Gauss–Newton refinement did.
#[derive(Debug, Clone)]
pub struct GnRun {
    /// The refined pose.
    pub pose: Pose,
    /// The full loss after each step of the fine stage.
    pub history: Vec<f64>,
    /// The Chamfer part of the loss at `pose`, over every point (as
    /// [`ChamferProblem::linearise`] gives it, up to the order of the sums).
    pub chamfer: f64,
    /// Iterations of the coarse stage.
    pub coarse_steps: usize,
    /// Evaluations of the loss and its linearisation.
    pub linearisations: usize,
    /// KD-tree queries made.
    pub queries: usize,
    /// Nearest neighbours reused without a query.
    pub reused: usize,
    /// Of those, answered by a held winner (one distance test).
    pub held: usize,
    /// Correspondences carried over from a proof at an earlier pose without looking at
    /// the point (not among `reused`).
    pub carried: usize,
}

/// How much of the point-to-point curvature the Gauss–Newton matrix keeps; the rest is
/// point-to-plane, along the model normal n: Σ w Jᵀ (α I + (1 − α) n nᵀ) J. With the
/// point-to-point matrix alone (α = 1) a step treats every correspondence as fixed,
/// although along the surface the nearest neighbour slides with the point and the loss
/// barely changes, so the steps along a face were too short (on the perf workload fine
/// stages crept on in millimetre steps for dozens of iterations). The gradient stays exact
/// and a step is taken only where it lowers the loss, so the result is still a minimum of
/// Eq. (cd): the final poses' errors and losses are unchanged while the evaluations fall
/// (smaller α refuses more steps). Sparse scans, under twice [`COARSE_MIN_POINTS`] points,
/// keep α = 1: there the loss has many shallow minima and the longer steps found others
/// (a lower BEV IoU on the real object samples).
pub const POINT_CURVATURE: f64 = 0.5;

/// Entries of [`Moments`]: the model block's [`MODEL_BLOCK`], then x′ (3) and ‖x′‖², then
/// A, B and C (below).
const MOMENTS: usize = MODEL_BLOCK + 7;

/// Sums over correspondences, each a model point s (object frame) and a lidar point x,
/// taken relative to the problem's origin o as x′ = x − o, weighted by w: Σ w × (the
/// model block of s, x′, ‖x′‖², A = x′_x s_x + x′_y s_y, B = x′_y s_x − x′_x s_y,
/// C = x′_z s_z). None depends on the pose, and Eq. (cd)'s loss, gradient and Gauss–Newton
/// matrix over the correspondences follow from them at any pose in closed form
/// ([`Moments::linearise`]), so correspondences proven unchanged cost nothing to sum again.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Moments([f64; MOMENTS]);

impl Moments {
    /// No correspondences.
    const ZERO: Self = Self([0.0; MOMENTS]);

    /// One correspondence: model block `sb`, lidar point `x` relative to the origin (x′ and
    /// ‖x′‖²), weight `w`.
    #[inline]
    fn add(&mut self, sb: &[f64; MODEL_BLOCK], x: &[f64; 4], w: f64) {
        let m = &mut self.0;
        for (acc, v) in m.iter_mut().zip(sb) {
            *acc += w * v;
        }
        for (acc, v) in m[MODEL_BLOCK..].iter_mut().zip(x) {
            *acc += w * v;
        }
        let (s0, s1, s2) = (sb[1], sb[2], sb[3]);
        m[MODEL_BLOCK + 4] += w * (x[0] * s0 + x[1] * s1);
        m[MODEL_BLOCK + 5] += w * (x[1] * s0 - x[0] * s1);
        m[MODEL_BLOCK + 6] += w * (x[2] * s2);
    }

    /// One correspondence whose model block is summed elsewhere (a half whose model points
    /// and weights do not change with the pose: [`Workspace::model_blocks`]): model point
    /// `s`, lidar point `x` relative to the origin, weight `w`; the same sums as
    /// [`Moments::add`] less the model block's.
    #[inline]
    fn add_unblocked(&mut self, s: &[f64; 3], x: &[f64; 4], w: f64) {
        let m = &mut self.0;
        for (acc, v) in m[MODEL_BLOCK..].iter_mut().zip(x) {
            *acc += w * v;
        }
        m[MODEL_BLOCK + 4] += w * (x[0] * s[0] + x[1] * s[1]);
        m[MODEL_BLOCK + 5] += w * (x[1] * s[0] - x[0] * s[1]);
        m[MODEL_BLOCK + 6] += w * (x[2] * s[2]);
    }

    /// Adds another set's sums.
    #[inline]
    fn merge(&mut self, other: &Self) {
        for (acc, v) in self.0.iter_mut().zip(&other.0) {
            *acc += v;
        }
    }

    /// (loss Σ w‖e‖², ∇ = 2 Σ w Jᵀe, Σ w Jᵀ (α I + (1 − α) n nᵀ) J) at `pose`, with
    /// e = R s + t − x, ∂e/∂(t, yaw) = [I | a], a = (−(Rs)_y, (Rs)_x, 0), the model normal n
    /// and `alpha` the share of point-to-point curvature ([`POINT_CURVATURE`] or 1). With
    /// t′ = t − o, S = Σ w s, W = Σ w and R′ = ∂R/∂yaw:
    /// - Σ w ‖e‖² = Σ w ‖s‖² + Σ w ‖x′‖² + W ‖t′‖² + 2 t′·R S − 2 t′·Σ w x′
    ///   − 2 (cos·A + sin·B + C);
    /// - Σ w e = W t′ + R S − Σ w x′, and Σ w a·e = t′·R′S + sin·A − cos·B;
    /// - Σ w a = R′S, Σ w ‖a‖² = Σ w (s_x² + s_y²), and the object-frame plane sums turn
    ///   into the sensor frame as R N Rᵀ and R v.
    fn linearise(
        &self,
        pose: &Pose,
        origin: &Vector3<f64>,
        alpha: f64,
    ) -> (f64, Vector4<f64>, Matrix4<f64>) {
        let m = &self.0;
        let r = rot(pose.yaw);
        let (sn, c) = (r[(1, 0)], r[(0, 0)]);
        let t = pose.t - origin;
        let w = m[0];
        let rs = Vector3::new(c * m[1] - sn * m[2], sn * m[1] + c * m[2], m[3]);
        let drs = Vector3::new(-sn * m[1] - c * m[2], c * m[1] - sn * m[2], 0.0);
        let x = Vector3::new(m[MODEL_BLOCK], m[MODEL_BLOCK + 1], m[MODEL_BLOCK + 2]);
        let (a, b, cz) = (m[MODEL_BLOCK + 4], m[MODEL_BLOCK + 5], m[MODEL_BLOCK + 6]);
        let loss = m[4] + m[MODEL_BLOCK + 3] + w * t.norm_squared() + 2.0 * t.dot(&rs)
            - 2.0 * t.dot(&x)
            - 2.0 * (c * a + sn * b + cz);
        let we = t * w + rs - x;
        let wae = t.dot(&drs) + sn * a - c * b;
        let g = Vector4::new(we.x, we.y, we.z, wae) * 2.0;
        let [xx, xy, xz, yy, yz, zz] = [m[6], m[7], m[8], m[9], m[10], m[11]];
        let nn = r * nalgebra::Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz) * r.transpose();
        let nan = r * Vector3::new(m[12], m[13], m[14]);
        let beta = 1.0 - alpha;
        let mut h = Matrix4::zeros();
        for i in 0..3 {
            for j in 0..3 {
                h[(i, j)] = beta * nn[(i, j)];
            }
            h[(i, i)] += alpha * w;
            h[(i, 3)] = alpha * drs[i] + beta * nan[i];
            h[(3, i)] = h[(i, 3)];
        }
        h[(3, 3)] = alpha * m[5] + beta * m[15];
        (loss, g, h)
    }
}

mod cache;
use cache::*;

/// Anderson acceleration weighs yaw by this lever arm, metres per radian (about half a car
/// length), so that both parts of a step count alike.
const ANDERSON_YAW_M: f64 = 2.0;

/// A pose as (t, yaw · [`ANDERSON_YAW_M`]).
fn scaled(p: &Pose) -> Vector4<f64> {
    Vector4::new(p.t.x, p.t.y, p.t.z, p.yaw * ANDERSON_YAW_M)
}

/// The inverse of [`scaled`].
fn unscaled(x: &Vector4<f64>) -> Pose {
    Pose {
        t: Vector3::new(x[0], x[1], x[2]),
        yaw: x[3] / ANDERSON_YAW_M,
    }
}

/// Anderson acceleration of depth 1 for the fixed-point map x ↦ g(x) = x + f(x): from the
/// step g, f and the previous one g0, f0, `g − θ (g − g0)` with θ minimising
/// `‖f − θ (f − f0)‖`. `None` when the steps do not differ.
fn anderson(
    g: Vector4<f64>,
    f: Vector4<f64>,
    g0: Vector4<f64>,
    f0: Vector4<f64>,
) -> Option<Vector4<f64>> {
    let df = f - f0;
    let dd = df.norm_squared();
    (dd > 1e-24).then(|| g - (g - g0) * (df.dot(&f) / dd))
}

fn rot(yaw: f64) -> nalgebra::Matrix3<f64> {
    let (s, c) = yaw.sin_cos();
    nalgebra::Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

impl<'a> ChamferProblem<'a> {
    /// A problem; builds the lidar tree once. `None` without lidar points.
    pub fn new(
        shape: &'a ShapeCloud,
        lidar: &'a [[f64; 3]],
        sensor: Point3<f64>,
        variant: ChamferVariant,
        reduction: Reduction,
    ) -> Option<Self> {
        let lidar_tree = KdTree::new(lidar)?;
        let origin = lidar
            .iter()
            .fold(Vector3::zeros(), |a, x| a + Vector3::from(*x))
            / lidar.len() as f64;
        let lidar_block = lidar
            .iter()
            .map(|x| {
                let d = Vector3::from(*x) - origin;
                [d.x, d.y, d.z, d.norm_squared()]
            })
            .collect();
        Some(Self {
            shape,
            lidar,
            lidar_tree,
            origin,
            lidar_block,
            sensor,
            reference: None,
            prior: None,
            view: None,
            variant,
            reduction,
        })
    }

    /// The share of point-to-point curvature in the Gauss–Newton matrix: [`POINT_CURVATURE`]
    /// for scans of at least twice [`COARSE_MIN_POINTS`] points, else 1 (see there).
    fn point_curvature(&self) -> f64 {
        if self.lidar.len() >= 2 * COARSE_MIN_POINTS {
            POINT_CURVATURE
        } else {
            1.0
        }
    }

    /// Adds the camera the points were chosen in (`lidar_to_pixels`: lidar frame →
    /// homogeneous pixels), for the visible variant.
    pub fn with_view(
        mut self,
        lidar_to_pixels: nalgebra::Matrix3x4<f64>,
        width: u32,
        height: u32,
    ) -> Self {
        self.view = Some((lidar_to_pixels, f64::from(width), f64::from(height)));
        self
    }

    /// Whether lidar-frame point `y` projects into the image (true without a view).
    fn in_view(&self, y: &Vector3<f64>) -> bool {
        let Some((m, w, h)) = &self.view else {
            return true;
        };
        let q = m * y.push(1.0);
        q.z > 0.1 && (0.0..*w).contains(&(q.x / q.z)) && (0.0..*h).contains(&(q.y / q.z))
    }

    /// Adds the temporal term `λ_t‖t − t_ref‖² + λ_r (yaw − yaw_ref)²`.
    pub fn with_reference(mut self, reference: Pose, lambda_t: f64, lambda_r: f64) -> Self {
        self.reference = Some((reference, lambda_t, lambda_r));
        self
    }

    /// Adds a prior on the detector's pose, `(t − t₀)ᵀ W_t (t − t₀) + w_yaw (yaw − yaw₀)²`:
    /// a direction the points do not constrain stays where the detector put it.
    pub fn with_prior(mut self, detected: Pose, w_t: nalgebra::Matrix3<f64>, w_yaw: f64) -> Self {
        self.prior = Some((detected, w_t, w_yaw));
        self
    }

    /// Eq. (cd) (+ the temporal term) with its gradient and Gauss–Newton matrix, over every
    /// point, each nearest neighbour looked up afresh.
    pub fn linearise(&self, pose: &Pose) -> Linearisation {
        let mut ws = Workspace::new(self, 1, 1);
        ws.reuse = false;
        self.linearise_in(pose, &mut ws)
    }

    /// Eq. (cd) (+ the temporal term) over the points of `ws`, reusing its nearest
    /// neighbours where they provably still hold.
    fn linearise_in(&self, pose: &Pose, ws: &mut Workspace) -> Linearisation {
        let r = rot(pose.yaw);
        let rt = r.transpose();
        let t = pose.t;
        let mut m = Moments::ZERO;
        let (shape, lidar, lidar_block) = (self.shape, self.lidar, &self.lidar_block);
        // lidar → model: the lidar point in the object frame, nearest model point.
        let w_l = match self.reduction {
            Reduction::Mean => 1.0 / ws.lidar_idx.len().max(1) as f64,
            Reduction::Sum => ws.lidar_weight,
        };
        let half = HalfQuery {
            ids: &ws.lidar_idx,
            tree: &shape.tree,
            targets: &shape.points,
            reuse: ws.reuse,
            freeze: true,
            arm: None,
        };
        ws.lidar.evaluate(
            &half,
            pose,
            |i| {
                let p = rt * (Vector3::from(lidar[i as usize]) - t);
                [p.x, p.y, p.z]
            },
            |m, i, k| {
                m.add(
                    &shape.block[k as usize].block(),
                    &lidar_block[i as usize],
                    w_l,
                )
            },
            &mut m,
        );
        // model → lidar.
        if self.variant != ChamferVariant::LidarToModel {
            let sensor_obj = rt * (self.sensor.coords - t);
            let faces = |k: u32| {
                let s = Vector3::from(shape.points[k as usize]);
                (sensor_obj - s).dot(&shape.normals[k as usize]) > 0.0 && self.in_view(&(r * s + t))
            };
            // The visible points, and with them the Mean weight, change with the pose:
            // never frozen, though their neighbours are reused.
            let facing: Vec<u32>;
            let ids = if self.variant == ChamferVariant::Symmetric {
                &ws.model_idx
            } else {
                facing = ws.model_idx.iter().copied().filter(|&k| faces(k)).collect();
                &facing
            };
            let w_m = ws.model_half_weight(self.reduction, ids.len());
            let symmetric = self.variant == ChamferVariant::Symmetric;
            let half = HalfQuery {
                ids,
                tree: &self.lidar_tree,
                targets: lidar,
                reuse: ws.reuse,
                freeze: symmetric,
                arm: Some(shape.arm),
            };
            let query = |k: u32| {
                let y = r * Vector3::from(shape.points[k as usize]) + t;
                [y.x, y.y, y.z]
            };
            if symmetric {
                // Every model point of the stage has a correspondence: their blocks' sum is
                // the workspace's.
                ws.model.evaluate(
                    &half,
                    pose,
                    query,
                    |m, k, j| {
                        m.add_unblocked(&shape.points[k as usize], &lidar_block[j as usize], w_m)
                    },
                    &mut m,
                );
                m.merge(&ws.model_blocks);
            } else {
                ws.model.evaluate(
                    &half,
                    pose,
                    query,
                    |m, k, j| {
                        m.add(
                            &shape.block[k as usize].block(),
                            &lidar_block[j as usize],
                            w_m,
                        )
                    },
                    &mut m,
                );
            }
        }
        let (chamfer, mut g, mut h) = m.linearise(pose, &self.origin, self.point_curvature());
        ws.linearisations += 1;
        let mut temporal = 0.0;
        if let Some((rp, lt, lr)) = self.reference {
            let dt = t - rp.t;
            let dy = angle_diff(pose.yaw, rp.yaw);
            // λ_t‖t − t_ref‖² + λ_r (yaw − yaw_ref)²
            temporal = lt * dt.norm_squared() + lr * dy * dy;
            for i in 0..3 {
                g[i] += 2.0 * lt * dt[i];
                h[(i, i)] += lt;
            }
            g[3] += 2.0 * lr * dy;
            h[(3, 3)] += lr;
        }
        if let Some((p0, wt, wy)) = &self.prior {
            let dt = t - p0.t;
            let dy = angle_diff(pose.yaw, p0.yaw);
            // (t − t₀)ᵀ W_t (t − t₀) + w_yaw (yaw − yaw₀)², counted with the temporal part.
            let wdt = wt * dt;
            temporal += dt.dot(&wdt) + wy * dy * dy;
            for i in 0..3 {
                g[i] += 2.0 * wdt[i];
                for j in 0..3 {
                    h[(i, j)] += wt[(i, j)];
                }
            }
            g[3] += 2.0 * wy * dy;
            h[(3, 3)] += wy;
        }
        Linearisation {
            chamfer,
            temporal,
            gradient: g,
            jtj: h,
        }
    }

    /// Damped Gauss–Newton (Levenberg–Marquardt) for at most `steps` iterations, stopping
    /// early once a step moves the pose by less than [`GN_TOLERANCE_M`] and
    /// [`GN_TOLERANCE_RAD`] (or no damping lowers the loss); correspondences are found anew
    /// at every step. Returns the pose and the loss after each step taken.
    pub fn refine_gn(&self, init: Pose, steps: usize) -> (Pose, Vec<f64>) {
        let run = self.refine_gn_run(init, steps);
        (run.pose, run.history)
    }

    /// [`Self::refine_gn`] with its counts. Coarse to fine: while the pose still moves by
    /// centimetres, every [`COARSE_STRIDE`]-th point of each side stands for its neighbours
    /// (weighted by the stride); the last iterations use every point, so the result is a
    /// minimum of the full Eq. (cd). Both stages share the kept neighbours (`NnCache`:
    /// exact, not approximate); the coarse stage's points are among the fine stage's. The
    /// coarse stage is Anderson-accelerated; the fine stage is not: on sparse real scans
    /// acceleration reached lower losses but other minima (lower BEV IoU on the object
    /// samples), and on dense scans the few evaluations it saved cost static precision on
    /// the demo.
    pub fn refine_gn_run(&self, init: Pose, steps: usize) -> GnRun {
        // Each side keeps at least COARSE_MIN_POINTS points, and sparse scans (under twice
        // that) keep all their lidar points: subsampled, a handful of them lead it astray
        // (real object scans: median BEV IoU 0.37 instead of 0.47 with the visible
        // variant); with the symmetric term their coarse stage is short, with the others
        // there is none (SPARSE_COARSE_EVALUATIONS).
        let sparse = self.lidar.len() < 2 * COARSE_MIN_POINTS;
        let coarse_budget = match (sparse, self.variant) {
            (false, _) => steps / 2,
            (true, ChamferVariant::Symmetric) => SPARSE_COARSE_EVALUATIONS.min(steps / 2),
            (true, _) => 0,
        };
        let stride = |n: usize| (n / COARSE_MIN_POINTS).clamp(1, COARSE_STRIDE);
        let lidar_stride = if sparse { 1 } else { stride(self.lidar.len()) };
        let mut coarse = Workspace::new(self, lidar_stride, stride(self.shape.points.len()));
        let (mut pose, mut history) = if coarse_budget > 0 && coarse.is_coarser(self) {
            let (p, h, _) = self.lm(
                init,
                coarse_budget,
                &mut coarse,
                (COARSE_TOLERANCE_M, COARSE_TOLERANCE_RAD),
                true,
            );
            (p, h)
        } else {
            (init, Vec::new())
        };
        // The coarse losses are of a different sum: report the full loss from here on.
        let coarse_steps = history.len();
        history.clear();
        let mut full = coarse;
        full.set_strides(self, 1, 1);
        let (p, h, last) = self.lm(
            pose,
            steps.saturating_sub(coarse_steps).max(1),
            &mut full,
            (GN_TOLERANCE_M, GN_TOLERANCE_RAD),
            false,
        );
        pose = p;
        history.extend(h);
        GnRun {
            pose,
            history,
            chamfer: last.chamfer,
            coarse_steps,
            linearisations: full.linearisations,
            queries: full.queries(),
            reused: full.reused(),
            held: full.holds(),
            carried: full.carried(),
        }
    }

    /// Levenberg–Marquardt over the points of `ws` until a step moves the pose by less
    /// than the tolerances, `steps` evaluations at most. With `accelerate`, Anderson
    /// acceleration of depth 1 extrapolates each step from the previous one (GN with shifting
    /// correspondences converges linearly, often drifting the same way for many steps); the
    /// extrapolated pose is kept only where it lowers the loss, else the plain step is taken.
    fn lm(
        &self,
        init: Pose,
        steps: usize,
        ws: &mut Workspace,
        tol: (f64, f64),
        accelerate: bool,
    ) -> (Pose, Vec<f64>, Linearisation) {
        let mut st = LmState {
            pose: init,
            lin: self.linearise_in(&init, ws),
            mu: 1e-3,
            history: Vec::with_capacity(steps),
        };
        // The last step's end point g and length f, in metres (yaw × ANDERSON_YAW_M).
        let mut previous: Option<(Vector4<f64>, Vector4<f64>)> = None;
        let mut evaluations = 0;
        while evaluations < steps {
            let mut a = st.lin.jtj;
            for i in 0..4 {
                a[(i, i)] += st.mu * (1.0 + st.lin.jtj[(i, i)]);
            }
            // (JᵀJ + μ diag) δ = −½ ∇L
            let Some(delta) = a.try_inverse().map(|ai| -(ai * st.lin.gradient) / 2.0) else {
                break;
            };
            let plain = Pose {
                t: st.pose.t + delta.fixed_rows::<3>(0),
                yaw: st.pose.yaw + delta[3],
            };
            let converged = delta.fixed_rows::<3>(0).norm() < tol.0 && delta[3].abs() < tol.1;
            let current = st.lin.total();
            let g = scaled(&plain);
            let f = g - scaled(&st.pose);
            let extrapolated = previous
                .filter(|_| accelerate && !converged)
                .and_then(|(g0, f0)| anderson(g, f, g0, f0));
            previous = Some((g, f));
            if let Some(x) = extrapolated {
                let cand = unscaled(&x);
                let cl = self.linearise_in(&cand, ws);
                evaluations += 1;
                if cl.total() <= current {
                    st.accept(cand, cl);
                    continue;
                }
                // Extrapolation overshot: restart it after the plain step.
                previous = None;
                if evaluations >= steps {
                    break;
                }
            }
            let cl = self.linearise_in(&plain, ws);
            evaluations += 1;
            if cl.total() <= current {
                st.accept(plain, cl);
                // Converged: the step no longer moves the pose, so the remaining steps
                // would return the same pose.
                if converged {
                    break;
                }
            } else {
                previous = None;
                st.refuse();
                // No step of any damping lowers the loss: a minimum.
                if st.mu >= 1e6 {
                    break;
                }
            }
        }
        (st.pose, st.history, st.lin)
    }

    /// Adam on the exact gradient (the references' optimiser), `steps` iterations.
    pub fn refine_adam(&self, init: Pose, steps: usize, lr: f64) -> (Pose, Vec<f64>) {
        let mut x = Vector4::new(init.t.x, init.t.y, init.t.z, init.yaw);
        let (mut m, mut v) = (Vector4::zeros(), Vector4::zeros());
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        let mut history = Vec::with_capacity(steps);
        for k in 1..=steps {
            let pose = Pose {
                t: x.fixed_rows::<3>(0).into_owned(),
                yaw: x[3],
            };
            let lin = self.linearise(&pose);
            let g = lin.gradient;
            m = m * b1 + g * (1.0 - b1);
            v = v * b2 + g.component_mul(&g) * (1.0 - b2);
            let mh = m / (1.0 - b1.powi(k as i32));
            let vh = v / (1.0 - b2.powi(k as i32));
            for i in 0..4 {
                x[i] -= lr * mh[i] / (vh[i].sqrt() + eps);
            }
            history.push(lin.total());
        }
        (
            Pose {
                t: x.fixed_rows::<3>(0).into_owned(),
                yaw: x[3],
            },
            history,
        )
    }
}

#[cfg(test)]
mod tests;
