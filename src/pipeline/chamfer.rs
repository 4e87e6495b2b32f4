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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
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
/// and looks its neighbour up in the tree again (perf workload: 8.6 % fewer instructions,
/// the 34 sparse observations' median errors unchanged; real object samples: median BEV
/// IoU 0.274 as without the stage; lidar acceptance, symmetric columns: within 1.6 points).
/// The visible term keeps no coarse stage on sparse scans: there the same stage moved
/// lidar acceptance without masks (pre-pass) by −4.7 to +2.1 points and seed 13's static
/// precision from 100 % to 95.7 %; and a longer one led sparse real scans to other minima
/// (object samples, visible term: median BEV IoU 0.413 with 14 evaluations, 0.403 with 50,
/// against 0.475 without the stage).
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
/// Eq. (cd): on the perf workload the final poses' median errors and losses are unchanged
/// while the evaluations fall from 48.9 to 38.3 per observation (36.0 with α = 0.5 on the
/// sparse scans too; α = 0.3 and 0.4 refuse more steps and moved the median yaw error by
/// 0.05°). Sparse scans, under twice
/// [`COARSE_MIN_POINTS`] points, keep α = 1: there the loss has many shallow minima and the
/// longer steps found others (real object samples, visible term: median BEV IoU 0.475 with
/// α = 1 for them, 0.462 with α = 0.5 everywhere, 0.463 with it on the lidar→model half only).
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

/// Each point keeps this many nearest neighbours from its last KD-tree query (perf
/// workload, 5 interleaved runs: 6 against 8, 253.0 against 246.0 obs/s on 1 thread and
/// 489.6 against 479.7 on 2, though 870 more queries; 12 or more were slower).
pub const NEIGHBOURS_KEPT: usize = 6;
/// A point that has moved further than this since its previous lookup, and whose kept
/// neighbours no longer hold, asks the tree for its nearest neighbour only (a third of the
/// cost) and keeps none: it is still moving too fast for a list to last, metres.
pub const FAST_MOVE_M: f64 = 0.04;

/// Nearest neighbours without a KD-tree query where that is provably exact. A query from
/// `q0` keeps the [`NEIGHBOURS_KEPT`] nearest points, sorted; every point nearer to `q0`
/// than the farthest of them, at `R`, is among them. At a later `q`, δ = ‖q − q0‖, a scan
/// of the kept points finds the best distance `b`; the nearest neighbour of `q` lies within
/// `b` of `q`, hence within `b + δ` of `q0`, so when `b + δ < R` it is among them and the
/// scan found it (triangle inequality). Otherwise the point queries the tree again. The
/// radius adapts by itself: wide on sparse points, narrow where they are dense. A point
/// that moved more than [`FAST_MOVE_M`] since its previous lookup asks only for the nearest,
/// the search bounded by the distance to its previous winner.
///
/// Each lookup also records a lower bound `s0` on every other point's distance (the
/// runner-up's, or the list bound). Once the point has moved δ from there, every other
/// point is at least `s0 − δ` away, so while the winner's own distance stays below that it
/// is still the nearest: near convergence most lookups are two distance tests. (Testing
/// δ < (s0 − winner's distance) / 2 instead needs no winner distance, but the winner's
/// distance rarely grows by the whole move: holds 25 400 → 34 600 of the 47 800 reused
/// lookups per workload observation.) A new
/// list's query is bounded by the farthest point of an older list (any [`NEIGHBOURS_KEPT`]
/// points of the set bound where its as many nearest lie), which prunes the tree search.
struct NnCache {
    /// Per point: its list.
    lists: Vec<List>,
    /// Per point: its held winner, and where it looked up last.
    held: Vec<Held>,
    /// Lookups answered by a held winner (among `reused`).
    holds: usize,
    /// The point whose full list was made last.
    last_list: Option<usize>,
    /// The winner of the last nearest-only query.
    last_winner: u32,
    queries: usize,
    reused: usize,
}

/// A point's list of neighbours, in one cache line: where it made its last full query
/// (NaN: never, or a nearest-only query since), the radius `R` of its list, and the
/// [`NEIGHBOURS_KEPT`] nearest points' indices, nearest first (the first `len` used).
/// Their coordinates are read from the searched points: those are a few thousand at
/// most, mostly in the L1 cache, while copies in the lists (32 bytes a neighbour, with
/// its distance) took 0.4 MB an observation and missed it.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct List {
    anchor: [f64; 3],
    r: f64,
    idx: [u32; NEIGHBOURS_KEPT],
    len: u8,
}

// One cache line (NEIGHBOURS_KEPT of at most 8).
const _: () = assert!(std::mem::size_of::<List>() == 64);

impl List {
    /// No list.
    const NONE: Self = Self {
        anchor: [f64::NAN; 3],
        r: f64::NAN,
        idx: [0; NEIGHBOURS_KEPT],
        len: 0,
    };

    /// Valid nowhere, though its points still bound a new query.
    fn invalidate(&mut self) {
        (self.anchor, self.r) = ([f64::NAN; 3], f64::NAN);
    }
}

/// A point's held winner and where it looked up last, in one cache line (a held lookup
/// reads and writes nothing else of the point, besides the winner's coordinates among the
/// searched points): where the winner was proven nearest, the bound on every other
/// point's distance from there, and the winner's index.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Held {
    /// Where the winner was proven nearest (NaN: no hold).
    at: [f64; 3],
    /// The bound `s0` on every other point's distance from `at` (NaN: none).
    s0: f64,
    /// Where the point looked up last (NaN: never).
    last: [f64; 3],
    /// The winner, which is also the point's last winner where it holds nothing (a fast
    /// mover's): it bounds the next query.
    idx: u32,
}

const _: () = assert!(std::mem::size_of::<Held>() == 64);

impl Held {
    /// Never looked up (and a last winner of 0, read only after a lookup wrote one).
    const NONE: Self = Self {
        at: [f64::NAN; 3],
        s0: f64::NAN,
        last: [f64::NAN; 3],
        idx: 0,
    };

    /// Winner `idx` found at `q`, holding nothing.
    fn unheld(idx: u32, q: [f64; 3]) -> Self {
        Self {
            last: q,
            idx,
            ..Self::NONE
        }
    }
}

thread_local! {
    /// Caches of finished refinements on this thread, for the next: their buffers are
    /// reset rather than allocated and filled anew (on the perf workload allocating them
    /// took 3 % of the instructions, half of it the zeroing of the neighbour slots).
    static SPARE_CACHES: RefCell<Vec<NnCache>> = const { RefCell::new(Vec::new()) };
}

/// Spare caches kept per thread at most (a refinement uses two).
const SPARE_CACHES_KEPT: usize = 4;

impl NnCache {
    /// A cache for `n` points: a spare one reset, else a new one.
    fn new(n: usize) -> Self {
        let spare = SPARE_CACHES
            .try_with(|s| s.borrow_mut().pop())
            .ok()
            .flatten();
        let mut c = spare.unwrap_or_else(Self::empty);
        c.reset(n);
        c
    }

    /// A cache without buffers.
    fn empty() -> Self {
        Self {
            lists: Vec::new(),
            held: Vec::new(),
            holds: 0,
            last_list: None,
            last_winner: 0,
            queries: 0,
            reused: 0,
        }
    }

    /// Forgets every point's lookups, for `n` points. The neighbour slots and held
    /// indices are only resized: a slot is read only below its point's `kept_len`, a held
    /// index only after a lookup wrote it.
    fn reset(&mut self, n: usize) {
        self.lists.clear();
        self.lists.resize(n, List::NONE);
        self.held.clear();
        self.held.resize(n, Held::NONE);
        self.holds = 0;
        self.last_list = None;
        self.last_winner = 0;
        self.queries = 0;
        self.reused = 0;
    }

    /// The nearest of `points` (indexed by `tree`) to `q`, for point `i` of this set, and
    /// with `margin` a lower bound on how much farther every other point is (0 where none
    /// is known or none was asked for).
    #[inline(always)]
    fn nearest(
        &mut self,
        tree: &KdTree,
        points: &[[f64; 3]],
        i: u32,
        q: [f64; 3],
        reuse: bool,
        margin: bool,
    ) -> (u32, f64) {
        let d2 = |a: &[f64]| dist2(&q, a);
        if reuse {
            // Every other point is at least s0 − δ from q; the winner is at dw. The most
            // frequent answer, so it is tested where the lookup is made, the rest out of line.
            let ix = i as usize;
            let h = &mut self.held[ix];
            let s0 = h.s0;
            let dq = d2(&h.at);
            if dq < s0 * s0 {
                let room = s0 - dq.sqrt();
                let dw = d2(&points[h.idx as usize]);
                if dw < room * room {
                    h.last = q;
                    self.reused += 1;
                    self.holds += 1;
                    let m = if margin { room - dw.sqrt() } else { 0.0 };
                    return (h.idx, m);
                }
            }
        }
        self.nearest_unheld(tree, points, i, q, reuse)
    }

    /// [`Self::nearest`] where the held winner does not hold: the kept list, else a query.
    #[inline(never)]
    fn nearest_unheld(
        &mut self,
        tree: &KdTree,
        points: &[[f64; 3]],
        i: u32,
        q: [f64; 3],
        reuse: bool,
    ) -> (u32, f64) {
        let i = i as usize;
        let d2 = |a: &[f64]| dist2(&q, a);
        let list = &self.lists[i];
        let big_r = list.r;
        let moved2 = d2(&list.anchor);
        if reuse && moved2 < big_r * big_r {
            let moved = moved2.sqrt();
            // The nearest and the runner-up of the whole list, by selects rather than
            // branches (which one wins is as good as random; the first of equals does).
            // Scanning every kept point, rather than stopping where the rest cannot win,
            // also bounds the others tighter: more holds and carried correspondences.
            let (mut best_d, mut best, mut second) = (f64::INFINITY, list.idx[0], f64::INFINITY);
            for &k in &list.idx[..usize::from(list.len)] {
                let d = d2(&points[k as usize]);
                let nearer = d < best_d;
                second = second.min(best_d.max(d));
                best_d = best_d.min(d);
                best = if nearer { k } else { best };
            }
            // Points not in the list are at least R − δ from q.
            let unseen = big_r - moved;
            let b = best_d.sqrt();
            if b + moved < big_r {
                self.reused += 1;
                let other = second.sqrt().min(unseen);
                self.hold(i, q, best, b, other);
                return (best, (other - b).max(0.0));
            }
        }
        self.queries += 1;
        let last = self.held[i].last;
        let first = last[0].is_nan();
        let fast = d2(&last) > FAST_MOVE_M * FAST_MOVE_M;
        if !reuse || fast {
            self.lists[i].invalidate();
            // The previous winner bounds the search (often it is still the nearest), or on
            // a first lookup the last one's winner, a neighbour's; no margin is known, so
            // it holds nothing.
            let c = if first {
                self.last_winner
            } else {
                self.held[i].idx
            };
            let (w, _) = tree.nearest_one_from(&q, (d2(&points[c as usize]), c));
            self.held[i] = Held::unheld(w, q);
            self.last_winner = w;
            return (w, 0.0);
        }
        // Any full list bounds the search — this point's earlier one, else the last one
        // made: its points are all within the farthest of them from q, so the
        // NEIGHBOURS_KEPT nearest are too.
        let source = if usize::from(self.lists[i].len) == NEIGHBOURS_KEPT {
            Some(i)
        } else {
            self.last_list
        };
        // (The farthest by a compare the compiler makes a `max`: the list is in no order,
        // and `f64::max` was compiled to a branch, mispredicted once a query.)
        let bound = source.map_or(f64::INFINITY, |j| {
            self.lists[j]
                .idx
                .iter()
                .map(|&c| d2(&points[c as usize]))
                .fold(0.0, |m, d| if d > m { d } else { m })
        });
        let nn = tree.nearest_n::<NEIGHBOURS_KEPT>(&q, bound);
        let list = &mut self.lists[i];
        list.idx = nn.idx;
        list.len = nn.len as u8;
        if nn.len == NEIGHBOURS_KEPT {
            self.last_list = Some(i);
        }
        // A tree with fewer points than that holds them all: the list is valid anywhere
        // (the farthest is then infinite).
        (list.anchor, list.r) = (q, nn.farthest.sqrt());
        let runner_up = nn.second.sqrt();
        // (None found only for a query of NaN, whose distances lie within no bound: the
        // nearest is then infinitely far, at the list's first slot.)
        let (best, winner) = (nn.first.0.sqrt(), nn.first.1);
        self.hold(i, q, winner, best, runner_up);
        (winner, runner_up - best)
    }

    /// Point `i` looked up at `q` and has neighbour `idx` as winner, at distance `b`,
    /// every other point at least `other` away: the winner holds while its distance stays
    /// below `other` less the point's move.
    #[inline]
    fn hold(&mut self, i: usize, q: [f64; 3], idx: u32, b: f64, other: f64) {
        self.held[i] = if other > b {
            Held {
                at: q,
                s0: other,
                last: q,
                idx,
            }
        } else {
            Held::unheld(idx, q)
        };
    }
}

/// Squared distance from `q` to the point in the first three entries of `a`.
#[inline(always)]
fn dist2(q: &[f64; 3], a: &[f64]) -> f64 {
    (q[0] - a[0]).powi(2) + (q[1] - a[1]).powi(2) + (q[2] - a[2]).powi(2)
}

impl Drop for NnCache {
    /// Gives the buffers to the thread's spares (none once the thread is ending).
    fn drop(&mut self) {
        if self.lists.capacity() == 0 {
            return;
        }
        let _ = SPARE_CACHES.try_with(|s| {
            if let Ok(mut spares) = s.try_borrow_mut()
                && spares.len() < SPARE_CACHES_KEPT
            {
                spares.push(std::mem::replace(self, Self::empty()));
            }
        });
    }
}

/// [`Frozen`]'s buckets: bucket 0 below [`FROZEN_MIN_M`], then quarter octaves.
const BUCKETS: usize = 96;
/// A point whose σ is below this (or unknown) is looked up at every evaluation, metres.
const FROZEN_MIN_M: f64 = 1.0 / 16_777_216.0;
/// An evaluation that would look up more than this share of a half's points looks up all
/// of them and proves them anew at its pose (0.3–0.9 measured alike on the perf workload).
const FULL_PASS_SHARE: f64 = 0.7;

/// The bucket of σ: 0 below [`FROZEN_MIN_M`] or NaN, else one more than the quarter
/// octaves above it (the float's exponent and top two mantissa bits), at most
/// `BUCKETS − 1`. Bucket b ≥ 1 holds the σ whose quarter octave is b − 1 above
/// [`FROZEN_MIN_M`]'s, so every σ of a bucket above `bucket(β)` exceeds β.
fn bucket(sigma: f64) -> usize {
    // NaN compares false: bucket 0.
    if sigma.partial_cmp(&FROZEN_MIN_M).is_none_or(|o| o.is_lt()) {
        return 0;
    }
    let quarter_octave = |v: f64| v.to_bits() >> 50;
    let b = quarter_octave(sigma) - quarter_octave(FROZEN_MIN_M) + 1;
    usize::try_from(b).map_or(BUCKETS - 1, |b| b.min(BUCKETS - 1))
}

/// One half's correspondences, proven all at once at `pose`. Each point's σ is half the
/// margin by which every other candidate was farther than its winner: the winner stays the
/// nearest until the point has moved σ (triangle inequality, both distances changing by at
/// most the move). A pose change (Δt, Δψ) moves no point further than Δt + |Δψ| (arm + Δt),
/// where arm bounds the points' horizontal distance from the object's vertical axis at
/// `pose`; so at a new pose the points of σ above that bound keep their correspondences,
/// and their sums, grouped in buckets of σ, are added without looking at them.
struct Frozen {
    /// Where the proof was made (`None`: not yet, or the point set changed).
    pose: Option<Pose>,
    arm: f64,
    /// `order[start[b]..start[b + 1]]`: the points of bucket b, in the half's order.
    start: [u32; BUCKETS + 1],
    order: Vec<u32>,
    /// `suffix[b]`: the sums over buckets b and above (`suffix[BUCKETS]` is zero); empty
    /// until the first full pass.
    suffix: Vec<Moments>,
    /// Each bucket's sums (scratch for a full pass).
    sums: Vec<Moments>,
    /// Per point of the half (by position), its bucket.
    of: Vec<u8>,
}

impl Frozen {
    fn new() -> Self {
        Self {
            pose: None,
            arm: 0.0,
            start: [0; BUCKETS + 1],
            order: Vec::new(),
            // Allocated by the first full pass: a workspace without reuse (`linearise`,
            // Adam) never makes one.
            suffix: Vec::new(),
            sums: Vec::new(),
            of: Vec::new(),
        }
    }

    /// How far a point may have moved since the proof at `p0`, at most, metres.
    fn moved(&self, p0: &Pose, pose: &Pose) -> f64 {
        let dt = (pose.t - p0.t).norm();
        let bound = dt + (pose.yaw - p0.yaw).abs() * (self.arm + dt);
        // Room for rounding in the distances the margins came from.
        bound * (1.0 + 1e-9) + 1e-12
    }
}

/// One half of Eq. (cd): its nearest-neighbour cache and its frozen correspondences.
struct Side {
    nn: NnCache,
    frozen: Frozen,
    /// Correspondences carried over from a proof without looking at the point.
    carried: usize,
}

/// How one half looks its points up at a pose.
struct HalfQuery<'p> {
    /// The half's points, and the tree and points to search.
    ids: &'p [u32],
    tree: &'p KdTree,
    targets: &'p [[f64; 3]],
    /// Reuse neighbours and proofs from earlier evaluations.
    reuse: bool,
    /// Prove correspondences at full passes (the point set and weights do not change with
    /// the pose).
    freeze: bool,
    /// The bound on the points' horizontal distance from the object's axis, when known
    /// without looking (the model's); else the largest query's, in the object frame.
    arm: Option<f64>,
}

impl Side {
    fn new(n: usize) -> Self {
        Self {
            nn: NnCache::new(n),
            frozen: Frozen::new(),
            carried: 0,
        }
    }

    /// Adds the half's correspondences at `pose` into `m`: point `id` queries at
    /// `query(id)`, and `add(m, id, winner)` adds its correspondence.
    fn evaluate(
        &mut self,
        h: &HalfQuery,
        pose: &Pose,
        query: impl Fn(u32) -> [f64; 3],
        add: impl Fn(&mut Moments, u32, u32),
        m: &mut Moments,
    ) {
        if !(h.reuse && h.freeze) {
            for &id in h.ids {
                let (w, _) = self
                    .nn
                    .nearest(h.tree, h.targets, id, query(id), h.reuse, false);
                add(m, id, w);
            }
            return;
        }
        let fr = &mut self.frozen;
        if let Some(p0) = fr.pose {
            let b = bucket(fr.moved(&p0, pose));
            let active = fr.start[b + 1] as usize;
            if (active as f64) <= FULL_PASS_SHARE * h.ids.len() as f64 {
                m.merge(&fr.suffix[b + 1]);
                for &id in &fr.order[..active] {
                    let (w, _) = self
                        .nn
                        .nearest(h.tree, h.targets, id, query(id), true, false);
                    add(m, id, w);
                }
                self.carried += h.ids.len() - active;
                return;
            }
        }
        // A full pass: every point looked up, its σ bucketed.
        fr.sums.clear();
        fr.sums.resize(BUCKETS, Moments::ZERO);
        fr.suffix.resize(BUCKETS + 1, Moments::ZERO);
        let mut counts = [0u32; BUCKETS];
        let mut arm2: f64 = 0.0;
        fr.of.clear();
        for &id in h.ids {
            let q = query(id);
            if h.arm.is_none() {
                arm2 = arm2.max(q[0] * q[0] + q[1] * q[1]);
            }
            let (w, margin) = self.nn.nearest(h.tree, h.targets, id, q, true, true);
            let b = bucket(margin / 2.0);
            add(&mut fr.sums[b], id, w);
            counts[b] += 1;
            fr.of.push(b as u8);
        }
        fr.arm = h.arm.unwrap_or(arm2.sqrt());
        fr.start[0] = 0;
        for (b, c) in counts.iter().enumerate() {
            fr.start[b + 1] = fr.start[b] + c;
        }
        let mut next = fr.start;
        fr.order.clear();
        fr.order.resize(h.ids.len(), 0);
        for (&id, &b) in h.ids.iter().zip(&fr.of) {
            let slot = &mut next[usize::from(b)];
            fr.order[*slot as usize] = id;
            *slot += 1;
        }
        fr.suffix[BUCKETS] = Moments::ZERO;
        for b in (0..BUCKETS).rev() {
            let mut s = fr.suffix[b + 1];
            s.merge(&fr.sums[b]);
            fr.suffix[b] = s;
        }
        m.merge(&fr.suffix[0]);
        fr.pose = Some(*pose);
    }
}

/// The points one stage of the refinement uses, their weights, and their caches.
struct Workspace {
    lidar_idx: Vec<u32>,
    model_idx: Vec<u32>,
    lidar_weight: f64,
    model_weight: f64,
    lidar: Side,
    model: Side,
    /// Σ w × model block over `model_idx`: with the symmetric term every model point has a
    /// correspondence at every pose, so this part of the model half's sums never changes
    /// (reading each point's block per correspondence cost a fifth of the data-cache
    /// misses on the perf workload).
    /// (Zero for the other terms, whose model points change with the pose.)
    model_blocks: Moments,
    reuse: bool,
    linearisations: usize,
}

impl Workspace {
    /// Every `lidar_stride`-th lidar and `model_stride`-th model point, each standing for
    /// its stride's worth of points in a summed loss.
    fn new(p: &ChamferProblem, lidar_stride: usize, model_stride: usize) -> Self {
        let mut ws = Self {
            lidar_idx: Vec::new(),
            model_idx: Vec::new(),
            lidar_weight: 1.0,
            model_weight: 1.0,
            lidar: Side::new(p.lidar.len()),
            model: Side::new(p.shape.points.len()),
            model_blocks: Moments::ZERO,
            reuse: true,
            linearisations: 0,
        };
        ws.set_strides(p, lidar_stride, model_stride);
        ws
    }

    /// From here on every `lidar_stride`-th lidar and `model_stride`-th model point, each
    /// standing for its stride's worth of points in a summed loss; the kept neighbours stay.
    fn set_strides(&mut self, p: &ChamferProblem, lidar_stride: usize, model_stride: usize) {
        let pick = |n: usize, stride: usize| -> Vec<u32> {
            (0..n).step_by(stride.max(1)).map(|i| i as u32).collect()
        };
        // Lidar points keep their order (a scan's keeps neighbours together); the model's
        // are in Morton order, so that each new list's query is bounded by a near
        // neighbour's list, and a subsample of them follows the order they were given in.
        self.lidar_idx = pick(p.lidar.len(), lidar_stride);
        self.model_idx = pick(p.shape.points.len(), model_stride);
        if model_stride > 1 {
            for k in &mut self.model_idx {
                *k = p.shape.rank[*k as usize];
            }
        }
        // New points and weights: earlier proofs no longer sum them.
        self.lidar.frozen.pose = None;
        self.model.frozen.pose = None;
        self.lidar_weight = p.lidar.len() as f64 / self.lidar_idx.len().max(1) as f64;
        self.model_weight = p.shape.points.len() as f64 / self.model_idx.len().max(1) as f64;
        self.model_blocks = Moments::ZERO;
        if p.variant == ChamferVariant::Symmetric {
            let w = self.model_half_weight(p.reduction, self.model_idx.len());
            for &k in &self.model_idx {
                // The block alone: no lidar point, so the other sums stay zero.
                self.model_blocks
                    .add(&p.shape.block[k as usize].block(), &[0.0; 4], w);
            }
        }
    }

    /// The weight of each of `n` model points' correspondences in the model → lidar half.
    fn model_half_weight(&self, reduction: Reduction, n: usize) -> f64 {
        match reduction {
            Reduction::Mean => 1.0 / n.max(1) as f64,
            Reduction::Sum => self.model_weight,
        }
    }

    /// Whether this workspace uses fewer points than the whole problem.
    fn is_coarser(&self, p: &ChamferProblem) -> bool {
        self.lidar_idx.len() < p.lidar.len() || self.model_idx.len() < p.shape.points.len()
    }

    fn queries(&self) -> usize {
        self.lidar.nn.queries + self.model.nn.queries
    }

    fn reused(&self) -> usize {
        self.lidar.nn.reused + self.model.nn.reused
    }

    fn holds(&self) -> usize {
        self.lidar.nn.holds + self.model.nn.holds
    }

    fn carried(&self) -> usize {
        self.lidar.carried + self.model.carried
    }
}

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
    /// (which then had no coarse stage) acceleration reached lower losses in 55 of 100 fits but
    /// other minima, and the object samples' median BEV IoU fell from 0.475 to 0.450. On
    /// dense scans alone (those with a coarse stage) it took 0.9 fewer evaluations per
    /// observation on the perf workload (5 % less time), but on lidar acceptance seed 13
    /// without masks (visible term, pre-pass) static precision fell from 100 % to 95.5 %.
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
mod tests {
    use super::*;

    /// A box surface sampled on a grid.
    fn box_cloud() -> ShapeCloud {
        let mut pts = Vec::new();
        let mut nrm = Vec::new();
        for i in 0..=20 {
            for j in 0..=10 {
                let (u, v) = (i as f64 / 20.0, j as f64 / 10.0);
                for (p, n) in [
                    ([-2.0 + 4.0 * u, 0.9, 1.5 * v], [0.0, 1.0, 0.0]),
                    ([-2.0 + 4.0 * u, -0.9, 1.5 * v], [0.0, -1.0, 0.0]),
                    ([2.0, -0.9 + 1.8 * v, 1.5 * u], [1.0, 0.0, 0.0]),
                    ([-2.0, -0.9 + 1.8 * v, 1.5 * u], [-1.0, 0.0, 0.0]),
                    ([-2.0 + 4.0 * u, -0.9 + 1.8 * v, 1.5], [0.0, 0.0, 1.0]),
                ] {
                    pts.push(p);
                    nrm.push(Vector3::from(n));
                }
            }
        }
        ShapeCloud::new(pts, nrm).unwrap()
    }

    #[test]
    fn morton_order_is_a_permutation_that_follows_space() {
        // Points 10 cm apart along x, listed shuffled: Morton order lists them along x.
        let xs: Vec<f64> = (0..50).map(|i| ((i * 17) % 50) as f64 * 0.1).collect();
        let pts: Vec<[f64; 3]> = xs.iter().map(|&x| [x, 1.0, 0.5]).collect();
        let order = morton_order(&pts);
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..50).collect::<Vec<u32>>());
        assert!(
            order
                .windows(2)
                .all(|w| xs[w[0] as usize] < xs[w[1] as usize])
        );
    }

    #[test]
    fn buckets_follow_sigma_and_a_higher_bucket_exceeds_any_sigma_below() {
        // σ from 1e-9 m to 10 m in steps of 1 %, plus the edge cases.
        let sigmas: Vec<f64> = (0..2100).map(|k| 1e-9 * 1.01f64.powi(k)).collect();
        for w in sigmas.windows(2) {
            assert!(bucket(w[0]) <= bucket(w[1]), "{} {}", w[0], w[1]);
        }
        for &beta in &sigmas {
            let b = bucket(beta);
            for &s in &sigmas {
                if bucket(s) > b {
                    assert!(
                        s > beta,
                        "σ {s} in bucket {} above β {beta}'s {b}",
                        bucket(s)
                    );
                }
            }
        }
        assert_eq!(bucket(f64::NAN), 0);
        assert_eq!(bucket(0.0), 0);
        assert_eq!(bucket(-1.0), 0);
        assert_eq!(bucket(f64::INFINITY), BUCKETS - 1);
        assert!(bucket(FROZEN_MIN_M) == 1 && bucket(FROZEN_MIN_M * 0.999) == 0);
    }

    #[test]
    fn anderson_finds_the_fixed_point_of_a_uniform_contraction() {
        // g(x) = 0.9 x + c: its fixed point is 10 c; two plain steps suffice for depth 1.
        let c = Vector4::new(0.1, -0.2, 0.05, 0.3);
        let g = |x: Vector4<f64>| x * 0.9 + c;
        let x0 = Vector4::zeros();
        let (g0, g1) = (g(x0), g(g(x0)));
        let x = anderson(g1, g1 - g0, g0, g0 - x0).unwrap();
        assert!((x - c * 10.0).norm() < 1e-12, "{x}");
        assert!(anderson(g0, g0 - x0, g0, g0 - x0).is_none());
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let shape = box_cloud();
        let truth = Pose {
            t: Vector3::new(10.0, 3.0, 0.0),
            yaw: 0.4,
        };
        let lidar: Vec<[f64; 3]> = shape
            .points
            .iter()
            .step_by(3)
            .map(|s| {
                let p = rot(truth.yaw) * Vector3::new(s[0], s[1], s[2]) + truth.t;
                [p.x + 0.01, p.y - 0.02, p.z]
            })
            .collect();
        let prob = ChamferProblem::new(
            &shape,
            &lidar,
            Point3::new(0.0, 0.0, 1.73),
            ChamferVariant::Symmetric,
            Reduction::Mean,
        )
        .unwrap()
        .with_reference(truth, 0.25, 2.0);
        let at = Pose {
            t: Vector3::new(10.05, 2.98, 0.01),
            yaw: 0.41,
        };
        let lin = prob.linearise(&at);
        let f = |p: &Pose| {
            let l = prob.linearise(p);
            l.chamfer + l.temporal
        };
        let h = 1e-6;
        for i in 0..4 {
            let mut a = at;
            let mut b = at;
            if i < 3 {
                a.t[i] += h;
                b.t[i] -= h;
            } else {
                a.yaw += h;
                b.yaw -= h;
            }
            let fd = (f(&a) - f(&b)) / (2.0 * h);
            assert!(
                (fd - lin.gradient[i]).abs() < 1e-3 * (1.0 + fd.abs()),
                "axis {i}: {fd} vs {}",
                lin.gradient[i]
            );
        }
    }

    /// Σ_lidar min_model ‖x − y‖² + Σ_model min_lidar ‖x − y‖², by brute force, with the
    /// model at `pose` (Eq. cd with sums).
    fn brute_force_chamfer(model: &[[f64; 3]], lidar: &[[f64; 3]], pose: &Pose) -> f64 {
        let r = rot(pose.yaw);
        let placed: Vec<Vector3<f64>> = model
            .iter()
            .map(|s| r * Vector3::from(*s) + pose.t)
            .collect();
        let lidar: Vec<Vector3<f64>> = lidar.iter().map(|x| Vector3::from(*x)).collect();
        let nearest = |q: &Vector3<f64>, set: &[Vector3<f64>]| {
            set.iter()
                .map(|p| (p - q).norm_squared())
                .fold(f64::INFINITY, f64::min)
        };
        lidar.iter().map(|x| nearest(x, &placed)).sum::<f64>()
            + placed.iter().map(|y| nearest(y, &lidar)).sum::<f64>()
    }

    #[test]
    fn reused_neighbours_are_the_nearest() {
        // A pose walking in steps of up to 6 cm, 2.5 cm, 2.5 mm and 0.25 mm (fast moves,
        // kept lists, held winners) and 0–1 mrad: the linearisation that reuses candidate
        // lists equals the one from fresh queries at every pose.
        let shape = box_cloud();
        let truth = Pose {
            t: Vector3::new(9.0, 2.0, 0.0),
            yaw: 0.3,
        };
        let lidar: Vec<[f64; 3]> = shape
            .points
            .iter()
            .step_by(2)
            .enumerate()
            .map(|(i, s)| {
                let p = rot(truth.yaw) * Vector3::new(s[0], s[1], s[2]) + truth.t;
                let n = ((i * 7919) % 13) as f64 * 0.002;
                [p.x + n, p.y - n, p.z]
            })
            .collect();
        let prob = ChamferProblem::new(
            &shape,
            &lidar,
            Point3::new(0.0, 0.0, 1.73),
            ChamferVariant::Symmetric,
            Reduction::Sum,
        )
        .unwrap();
        let mut ws = Workspace::new(&prob, 1, 1);
        let mut pose = Pose {
            t: truth.t + Vector3::new(0.3, -0.2, 0.05),
            yaw: truth.yaw + 0.05,
        };
        for k in 0..120 {
            let f = k as f64;
            let scale = [0.06, 0.025, 0.0025, 0.00025][k % 4];
            pose.t += Vector3::new((f * 0.7).sin(), (f * 1.3).cos(), 0.2 * (f * 0.4).sin()) * scale;
            pose.yaw -= scale / 25.0 * (f * 0.9).cos();
            let reused = prob.linearise_in(&pose, &mut ws);
            let fresh = prob.linearise(&pose);
            // An oracle independent of the trees: every pair, both halves summed.
            let brute = brute_force_chamfer(&shape.points, &lidar, &pose);
            assert!(
                (fresh.chamfer - brute).abs() <= 1e-9 * brute,
                "step {k}: tree {} vs brute force {brute}",
                fresh.chamfer
            );
            assert!(
                (reused.chamfer - fresh.chamfer).abs() <= 1e-9 * fresh.chamfer,
                "step {k}: {} vs {}",
                reused.chamfer,
                fresh.chamfer
            );
            assert!(
                (reused.gradient - fresh.gradient).norm() <= 1e-9 * (1.0 + fresh.gradient.norm())
            );
        }
        assert!(
            ws.reused() > ws.queries(),
            "{} reused, {} queries",
            ws.reused(),
            ws.queries()
        );
        let holds = ws.holds();
        assert!(holds > 0 && holds < ws.reused(), "{holds} held");
        // Some evaluations carried correspondences over from a proof at an earlier pose.
        assert!(ws.carried() > 0);
    }

    #[test]
    fn the_gauss_newton_matrix_takes_curvature_along_the_normal() {
        // One correspondence: model point s = (1, 0, 0), normal x̂, at yaw 0 (so a = (0, 1, 0))
        // and at yaw 90° (Rs = ŷ, a = (−1, 0, 0), normal ŷ).
        let (s, n) = ([1.0, 0.0, 0.0], Vector3::x());
        let e = Vector3::new(0.1, 0.2, -0.3);
        // The lidar point x = R s − e, so that the residual R s + t − x is e at t = 0.
        let matrix = |alpha: f64, yaw: f64| {
            let x = rot(yaw) * Vector3::from(s) - e;
            let mut m = Moments::ZERO;
            m.add(
                &model_block(&s, &n),
                &[x.x, x.y, x.z, x.norm_squared()],
                2.0,
            );
            let pose = Pose {
                t: Vector3::zeros(),
                yaw,
            };
            m.linearise(&pose, &Vector3::zeros(), alpha)
        };
        // Σ w Jᵀ (α I + (1 − α) n nᵀ) J with J = [I | a], w = 2.
        let (loss, g, h) = matrix(0.5, 0.0);
        let expected = Matrix4::new(
            2.0, 0.0, 0.0, 0.0, //
            0.0, 1.0, 0.0, 1.0, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 1.0, 0.0, 1.0,
        );
        assert!((h - expected).norm() < 1e-12, "{h}");
        // Turned a quarter: the normal is ŷ and a = (−1, 0, 0).
        let (_, _, h90) = matrix(0.5, std::f64::consts::FRAC_PI_2);
        let expected90 = Matrix4::new(
            1.0, 0.0, 0.0, -1.0, //
            0.0, 2.0, 0.0, 0.0, //
            0.0, 0.0, 1.0, 0.0, //
            -1.0, 0.0, 0.0, 1.0,
        );
        assert!((h90 - expected90).norm() < 1e-12, "{h90}");
        // The loss and gradient do not depend on the curvature model.
        let (loss1, g1, h1) = matrix(1.0, 0.0);
        assert_eq!((loss, g), (loss1, g1));
        assert!(
            (g - Vector4::new(0.4, 0.8, -1.2, 0.8)).norm() < 1e-12,
            "{g}"
        );
        // α = 1 is the plain point-to-point JᵀJ.
        let plain = Matrix4::new(
            2.0, 0.0, 0.0, 0.0, //
            0.0, 2.0, 0.0, 2.0, //
            0.0, 0.0, 2.0, 0.0, //
            0.0, 2.0, 0.0, 2.0,
        );
        assert!((h1 - plain).norm() < 1e-12, "{h1}");
    }

    #[test]
    fn gauss_newton_reduces_the_loss_on_a_full_view() {
        let shape = box_cloud();
        let truth = Pose {
            t: Vector3::new(12.0, -4.0, 0.0),
            yaw: -0.7,
        };
        let lidar: Vec<[f64; 3]> = shape
            .points
            .iter()
            .map(|s| {
                let p = rot(truth.yaw) * Vector3::new(s[0], s[1], s[2]) + truth.t;
                [p.x, p.y, p.z]
            })
            .collect();
        let prob = ChamferProblem::new(
            &shape,
            &lidar,
            Point3::new(0.0, 0.0, 1.73),
            ChamferVariant::Symmetric,
            Reduction::Mean,
        )
        .unwrap();
        let init = Pose {
            t: truth.t + Vector3::new(0.4, -0.3, 0.0),
            yaw: truth.yaw + 0.1,
        };
        let (p, hist) = prob.refine_gn(init, 100);
        let l = |q: &Pose| prob.linearise(q).chamfer;
        // Point-to-point correspondences on a grid-sampled box stall in a shallow local
        // minimum (the points slide along the faces): the loss falls by over 90 % and the
        // pose error by half.
        assert!(l(&p) < 0.1 * l(&init), "{} vs {}", l(&p), l(&init));
        assert!(
            (p.t - truth.t).norm() < 0.5 * (init.t - truth.t).norm(),
            "{p:?}"
        );
        assert!(
            angle_diff(p.yaw, truth.yaw).abs() < angle_diff(init.yaw, truth.yaw).abs(),
            "{p:?}"
        );
        assert!(hist.windows(2).all(|w| w[1] <= w[0] + 1e-12));
    }

    #[test]
    fn the_visible_term_leaves_out_model_points_beyond_the_image_border() {
        // A car cut by the image border: the lidar points stop at x = 10.4 m, where a
        // "camera" whose pixel u is the lidar x (image 0 ≤ u < 10.4) ends. Without the view
        // the model→lidar half drags the model's cut-off end onto the seen part.
        let shape = box_cloud();
        let truth = Pose {
            t: Vector3::new(10.0, 3.0, 0.0),
            yaw: 0.3,
        };
        let sensor = Point3::new(0.0, 0.0, 1.73);
        let s_obj = rot(-truth.yaw) * (sensor.coords - truth.t);
        let lidar: Vec<[f64; 3]> = shape
            .points
            .iter()
            .zip(&shape.normals)
            .filter(|(s, n)| (s_obj - Vector3::from(**s)).dot(n) > 0.0)
            .map(|(s, _)| rot(truth.yaw) * Vector3::from(*s) + truth.t)
            .filter(|p| p.x < 10.4)
            .map(|p| [p.x, p.y, p.z])
            .collect();
        // Pixels 1 cm wide along x: u = 100 x, v = 1, an image 1040 × 10.
        #[rustfmt::skip]
        let m = nalgebra::Matrix3x4::new(
            100.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            0.0, 0.0, 0.0, 1.0,
        );
        let prob = |view: bool| {
            let p = ChamferProblem::new(
                &shape,
                &lidar,
                sensor,
                ChamferVariant::Visible,
                Reduction::Mean,
            )
            .unwrap();
            if view { p.with_view(m, 1040, 10) } else { p }
        };
        assert!(prob(true).in_view(&Vector3::new(10.3, 5.0, 1.0)));
        assert!(!prob(true).in_view(&Vector3::new(10.5, 5.0, 1.0)));
        assert!(prob(false).in_view(&Vector3::new(10.5, 5.0, 1.0)));
        let init = Pose {
            t: truth.t + Vector3::new(0.25, 0.15, 0.0),
            yaw: truth.yaw + 0.05,
        };
        let err = |p: &ChamferProblem| (p.refine_gn(init, 100).0.t - truth.t).norm();
        let (e_view, e_plain) = (err(&prob(true)), err(&prob(false)));
        assert!(e_view < 0.05, "with the view: {e_view} m");
        assert!(
            e_view < 0.5 * e_plain,
            "{e_view} m vs {e_plain} m without the view"
        );
    }
}
