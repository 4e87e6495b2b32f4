//! The Chamfer term of Eq. (cd) over a pose (t, yaw) — `P_lidar = R_yaw P + t`, Eq. (trans) —
//! with nearest neighbours from KD-trees (kiddo) built once per observation: the model's
//! in the object frame, the lidar points' in the sensor frame, transforming the other side
//! each step. Analytic gradient and Gauss–Newton normal equations; a damped Gauss–Newton
//! (Levenberg–Marquardt) optimiser and, for comparison, Adam.
//!
//! Frame: z up (the sensor/world frame of the lidar points); `R_yaw` turns about z.

use crate::geometry::angle_diff;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix4, Point3, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Which Chamfer term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChamferVariant {
    /// The paper's symmetric term: lidar→model plus model→lidar.
    Symmetric,
    /// Lidar→model plus model→lidar over the model points facing the sensor only.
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
pub const GN_TOLERANCE_M: f64 = 1e-5;
/// …and the yaw less than this, radians.
pub const GN_TOLERANCE_RAD: f64 = 1e-6;

/// A model point cloud in the object frame (x forward, y left, z up), with its KD-tree.
pub struct ShapeCloud {
    /// Points.
    pub points: Vec<[f64; 3]>,
    /// Outward normals (for the visibility-aware variant).
    pub normals: Vec<Vector3<f64>>,
    tree: ImmutableKdTree<f64, 3>,
}

impl ShapeCloud {
    /// Builds the tree once (`None` for an empty cloud).
    pub fn new(points: Vec<[f64; 3]>, normals: Vec<Vector3<f64>>) -> Option<Self> {
        let tree = ImmutableKdTree::new_from_slice(&points).ok()?;
        Some(Self {
            points,
            normals,
            tree,
        })
    }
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
    lidar_tree: ImmutableKdTree<f64, 3>,
    /// The sensor position (for the visible variant).
    pub sensor: Point3<f64>,
    /// Temporal reference pose and weights (λ = 0 switches the term off).
    pub reference: Option<(Pose, f64, f64)>,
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
    /// The temporal part.
    pub temporal: f64,
    /// ∂L/∂(t, yaw).
    pub gradient: Vector4<f64>,
    /// Σ w JᵀJ (Gauss–Newton approximation of half the Hessian).
    pub jtj: Matrix4<f64>,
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
        let lidar_tree = ImmutableKdTree::new_from_slice(lidar).ok()?;
        Some(Self {
            shape,
            lidar,
            lidar_tree,
            sensor,
            reference: None,
            variant,
            reduction,
        })
    }

    /// Adds the temporal term `λ_t‖t − t_ref‖² + λ_r (yaw − yaw_ref)²`.
    pub fn with_reference(mut self, reference: Pose, lambda_t: f64, lambda_r: f64) -> Self {
        self.reference = Some((reference, lambda_t, lambda_r));
        self
    }

    /// Eq. (cd) (+ the temporal term) with its gradient and Gauss–Newton matrix.
    pub fn linearise(&self, pose: &Pose) -> Linearisation {
        let r = rot(pose.yaw);
        let rt = r.transpose();
        let t = pose.t;
        let mut g = Vector4::zeros();
        let mut h = Matrix4::zeros();
        let add = |rs: Vector3<f64>,
                   e: Vector3<f64>,
                   w: f64,
                   g: &mut Vector4<f64>,
                   h: &mut Matrix4<f64>| {
            // e = R s + t − x; ∂e/∂t = I, ∂e/∂yaw = a = (−(Rs)_y, (Rs)_x, 0)
            let a = Vector3::new(-rs.y, rs.x, 0.0);
            let j =
                nalgebra::Matrix3x4::from_columns(&[Vector3::x(), Vector3::y(), Vector3::z(), a]);
            *g += j.transpose() * e * (2.0 * w);
            *h += j.transpose() * j * w;
            w * e.norm_squared()
        };
        // lidar → model: the lidar point in the object frame, nearest model point.
        let n_l = self.lidar.len().max(1) as f64;
        let w_l = if self.reduction == Reduction::Mean {
            1.0 / n_l
        } else {
            1.0
        };
        let mut chamfer = 0.0;
        for x in self.lidar {
            let xv = Vector3::new(x[0], x[1], x[2]);
            let p = rt * (xv - t);
            let nn = self
                .shape
                .tree
                .query(&[p.x, p.y, p.z])
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            let s = self.shape.points[nn.item as usize];
            let rs = r * Vector3::new(s[0], s[1], s[2]);
            chamfer += add(rs, rs + t - xv, w_l, &mut g, &mut h);
        }
        // model → lidar.
        if self.variant != ChamferVariant::LidarToModel {
            let sensor_obj = rt * (self.sensor.coords - t);
            let visible: Vec<usize> = (0..self.shape.points.len())
                .filter(|&k| {
                    self.variant == ChamferVariant::Symmetric || {
                        let s = self.shape.points[k];
                        (sensor_obj - Vector3::new(s[0], s[1], s[2])).dot(&self.shape.normals[k])
                            > 0.0
                    }
                })
                .collect();
            let n_m = visible.len().max(1) as f64;
            let w_m = if self.reduction == Reduction::Mean {
                1.0 / n_m
            } else {
                1.0
            };
            for k in visible {
                let s = self.shape.points[k];
                let rs = r * Vector3::new(s[0], s[1], s[2]);
                let y = rs + t;
                let nn = self
                    .lidar_tree
                    .query(&[y.x, y.y, y.z])
                    .nearest_one::<SquaredEuclidean<f64>>()
                    .execute();
                let x = self.lidar[nn.item as usize];
                chamfer += add(rs, y - Vector3::new(x[0], x[1], x[2]), w_m, &mut g, &mut h);
            }
        }
        let mut temporal = 0.0;
        if let Some((rp, lt, lr)) = self.reference {
            let dt = t - rp.t;
            let dy = angle_diff(pose.yaw, rp.yaw);
            temporal = lt * dt.norm_squared() + lr * dy * dy;
            for i in 0..3 {
                g[i] += 2.0 * lt * dt[i];
                h[(i, i)] += lt;
            }
            g[3] += 2.0 * lr * dy;
            h[(3, 3)] += lr;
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
        let mut pose = init;
        let mut lin = self.linearise(&pose);
        let mut mu = 1e-3;
        let mut history = Vec::with_capacity(steps);
        for _ in 0..steps {
            let mut a = lin.jtj;
            for i in 0..4 {
                a[(i, i)] += mu * (1.0 + lin.jtj[(i, i)]);
            }
            let Some(delta) = a.try_inverse().map(|ai| -(ai * lin.gradient) / 2.0) else {
                break;
            };
            let cand = Pose {
                t: pose.t + delta.fixed_rows::<3>(0),
                yaw: pose.yaw + delta[3],
            };
            let cl = self.linearise(&cand);
            if cl.chamfer + cl.temporal <= lin.chamfer + lin.temporal {
                pose = cand;
                lin = cl;
                mu = (mu * 0.3).max(1e-7);
                history.push(lin.chamfer + lin.temporal);
                // Converged: the step no longer moves the pose (0.01 mm, 1e-6 rad), so the
                // remaining steps would return the same pose.
                if delta.fixed_rows::<3>(0).norm() < GN_TOLERANCE_M
                    && delta[3].abs() < GN_TOLERANCE_RAD
                {
                    break;
                }
            } else {
                mu = (mu * 10.0).min(1e6);
                history.push(lin.chamfer + lin.temporal);
                // No step of any damping lowers the loss: a minimum.
                if mu >= 1e6 {
                    break;
                }
            }
        }
        (pose, history)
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
            history.push(lin.chamfer + lin.temporal);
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
}
