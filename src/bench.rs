//! `ttl bench`: measured performance of the refinement kernels on fixed workloads.

use crate::error::{Error, Result};
use crate::geometry::angle_diff;
use crate::pipeline::chamfer::{ChamferProblem, ChamferVariant, Pose, Reduction, ShapeCloud};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Deserialize)]
struct WPose {
    t: [f64; 3],
    yaw: f64,
}

#[derive(Deserialize)]
struct WObs {
    id: u64,
    lidar: Vec<[f64; 3]>,
    init: WPose,
    #[serde(rename = "ref")]
    reference: WPose,
    gt: WPose,
}

#[derive(Deserialize)]
struct WShape {
    points: Vec<[f64; 3]>,
    normals: Vec<[f64; 3]>,
}

#[derive(Deserialize)]
struct WParams {
    lambda_t: f64,
    lambda_r: f64,
    steps: usize,
    adam_lr: f64,
}

#[derive(Deserialize)]
struct Workload {
    params: WParams,
    shape: WShape,
    observations: Vec<WObs>,
}

/// The optimiser to benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Damped Gauss–Newton.
    Gn,
    /// Adam (the references' optimiser).
    Adam,
}

/// The result of one run.
#[derive(Debug, Clone, Serialize)]
pub struct ChamferBench {
    /// The optimiser.
    pub method: Method,
    /// The Chamfer term.
    pub variant: ChamferVariant,
    /// Observations refined.
    pub observations: usize,
    /// Threads used.
    pub threads: usize,
    /// The vector instructions the build was compiled for ([`crate::cpu::build_simd`]).
    pub simd: &'static str,
    /// Wall-clock seconds: the median run's.
    pub seconds: f64,
    /// Every run's wall-clock seconds, in order (the same refinement each time).
    pub run_seconds: Vec<f64>,
    /// Observations per second, of the median run.
    pub obs_per_s: f64,
    /// Median translation error before, metres.
    #[serde(rename = "initial_t_err_median_m")]
    pub initial_t_error: f64,
    /// Median yaw error before, degrees.
    #[serde(rename = "initial_yaw_err_median_deg")]
    pub initial_yaw_error_deg: f64,
    /// Median translation error after, metres.
    #[serde(rename = "t_err_median_m")]
    pub t_error: f64,
    /// Median yaw error after, degrees.
    #[serde(rename = "yaw_err_median_deg")]
    pub yaw_error_deg: f64,
    /// Median final loss (the workload's sum convention).
    pub final_loss: f64,
    /// Mean evaluations of the loss (with its gradient) per observation.
    pub linearisations_per_obs: f64,
    /// Mean KD-tree queries per observation.
    pub queries_per_obs: f64,
    /// Mean nearest neighbours reused without a query, per observation.
    pub reused_per_obs: f64,
    /// Of those, answered by a held winner, per observation.
    pub held_per_obs: f64,
    /// Correspondences carried over from an earlier proof without a lookup, per
    /// observation.
    pub carried_per_obs: f64,
    /// Mean iterations of Gauss–Newton's coarse stages per observation.
    pub coarse_steps_per_obs: f64,
    /// Every refined observation's final pose, as the Python references' result files
    /// list them (to compare with `results/*.json` there).
    pub poses: Vec<BenchPose>,
}

/// One observation's final pose.
#[derive(Debug, Clone, Serialize)]
pub struct BenchPose {
    /// The observation's id in the workload.
    pub id: u64,
    /// Translation, metres.
    pub t: [f64; 3],
    /// Yaw, radians.
    pub yaw: f64,
}

/// The median (the mean of the middle two of an even count, as Python's
/// `statistics.median` that the references report).
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => 0.0,
        _ if n % 2 == 1 => v[n / 2],
        _ => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// A perf workload: one shape, observations with initial, reference and true
/// poses (a perf workload JSON, `ttl bench chamfer --workload FILE`).
pub struct ChamferWorkload {
    w: Workload,
    shape: ShapeCloud,
}

impl ChamferWorkload {
    /// Reads and checks a workload file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = crate::fsutil::read_text(path)?;
        let w: Workload = serde_json::from_str(&text).map_err(|e| Error::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
        let shape = ShapeCloud::new(
            w.shape.points.clone(),
            w.shape
                .normals
                .iter()
                .map(|n| Vector3::new(n[0], n[1], n[2]))
                .collect(),
        )
        .ok_or_else(|| {
            Error::dataset(
                path,
                "the workload's shape has no points, or not one normal per point",
            )
        })?;
        Ok(Self { w, shape })
    }

    /// Observations in the workload.
    pub fn len(&self) -> usize {
        self.w.observations.len()
    }

    /// Whether it has no observations.
    pub fn is_empty(&self) -> bool {
        self.w.observations.is_empty()
    }
}

/// Refines every observation of a perf workload (100 steps, λ_t 0.25,
/// λ_r 2, the loss as a sum over points, the sensor at (0, 0, 1.73)) `runs` times (at
/// least once) and reports the median run's speed, and the accuracy.
pub fn chamfer_workload(
    path: &Path,
    method: Method,
    variant: ChamferVariant,
    threads: usize,
    runs: usize,
) -> Result<ChamferBench> {
    let w = ChamferWorkload::read(path)?;
    let mut first = run_workload(&w, method, variant, threads)?;
    for _ in 1..runs {
        let r = run_workload(&w, method, variant, threads)?;
        first.run_seconds.extend(r.run_seconds);
    }
    // The median run, as the Python references report theirs (the median of 3 clean runs).
    first.seconds = median(first.run_seconds.clone());
    first.obs_per_s = first.observations as f64 / first.seconds.max(1e-9);
    Ok(first)
}

/// [`chamfer_workload`] on a workload already read (the timing covers the refinement
/// only).
pub fn run_workload(
    workload: &ChamferWorkload,
    method: Method,
    variant: ChamferVariant,
    threads: usize,
) -> Result<ChamferBench> {
    let (w, shape) = (&workload.w, &workload.shape);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .thread_name(|i| format!("bench-{i}"))
        .build()
        .map_err(|e| Error::Internal(format!("cannot start the thread pool: {e}")))?;
    let pose = |p: &WPose| Pose {
        t: Vector3::new(p.t[0], p.t[1], p.t[2]),
        yaw: p.yaw,
    };
    let t0 = std::time::Instant::now();
    let results: Vec<Option<(Pose, f64, [usize; 6])>> = pool.install(|| {
        // One observation per task: rayon's default splitting leaves sequential runs of
        // observations that cannot be stolen, and observations differ tenfold in cost, so
        // one thread could idle for a large part of the run.
        w.observations
            .par_iter()
            .with_max_len(1)
            .map(|o| {
                let prob = ChamferProblem::new(
                    shape,
                    &o.lidar,
                    Point3::new(0.0, 0.0, 1.73),
                    variant,
                    Reduction::Sum,
                )?
                .with_reference(
                    pose(&o.reference),
                    w.params.lambda_t,
                    w.params.lambda_r,
                );
                let (p, hist, counts) = match method {
                    Method::Gn => {
                        let r = prob.refine_gn_run(pose(&o.init), w.params.steps);
                        let c = [
                            r.linearisations,
                            r.queries,
                            r.reused,
                            r.coarse_steps,
                            r.held,
                            r.carried,
                        ];
                        (r.pose, r.history, c)
                    }
                    Method::Adam => {
                        let (p, h) =
                            prob.refine_adam(pose(&o.init), w.params.steps, w.params.adam_lr);
                        let n = h.len();
                        (p, h, [n, 0, 0, 0, 0, 0])
                    }
                };
                Some((p, hist.last().copied().unwrap_or(0.0), counts))
            })
            .collect()
    });
    let seconds = t0.elapsed().as_secs_f64();
    let err = |p: &Pose, gt: &WPose| {
        let g = pose(gt);
        (
            (p.t - g.t).norm(),
            angle_diff(p.yaw, g.yaw).abs().to_degrees(),
        )
    };
    let counts: Vec<[usize; 6]> = results.iter().flatten().map(|r| r.2).collect();
    let per_obs =
        |k: usize| counts.iter().map(|c| c[k] as f64).sum::<f64>() / counts.len().max(1) as f64;
    let done: Vec<(&WObs, Pose, f64)> = w
        .observations
        .iter()
        .zip(results)
        .filter_map(|(o, r)| r.map(|(p, l, _)| (o, p, l)))
        .collect();
    Ok(ChamferBench {
        method,
        variant,
        observations: done.len(),
        threads: threads.max(1),
        simd: crate::cpu::build_simd(),
        seconds,
        run_seconds: vec![seconds],
        obs_per_s: done.len() as f64 / seconds.max(1e-9),
        initial_t_error: median(
            done.iter()
                .map(|(o, _, _)| err(&pose(&o.init), &o.gt).0)
                .collect(),
        ),
        initial_yaw_error_deg: median(
            done.iter()
                .map(|(o, _, _)| err(&pose(&o.init), &o.gt).1)
                .collect(),
        ),
        t_error: median(done.iter().map(|(o, p, _)| err(p, &o.gt).0).collect()),
        yaw_error_deg: median(done.iter().map(|(o, p, _)| err(p, &o.gt).1).collect()),
        final_loss: median(done.iter().map(|(_, _, l)| *l).collect()),
        linearisations_per_obs: per_obs(0),
        queries_per_obs: per_obs(1),
        reused_per_obs: per_obs(2),
        coarse_steps_per_obs: per_obs(3),
        held_per_obs: per_obs(4),
        carried_per_obs: per_obs(5),
        poses: done
            .iter()
            .map(|(o, p, _)| BenchPose {
                id: o.id,
                t: [p.t.x, p.t.y, p.t.z],
                yaw: p.yaw,
            })
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    #[cfg_attr(
        not(shared_perf),
        ignore = "needs ../shared/perf/workload.json, absent beside this clone"
    )]
    fn every_pose_is_reported_in_workload_order_and_the_errors_follow_from_them() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/perf/workload.json");
        let mut w = ChamferWorkload::read(&path).unwrap();
        w.w.observations.truncate(7);
        let r = run_workload(&w, Method::Gn, ChamferVariant::Symmetric, 2).unwrap();
        assert_eq!((r.observations, r.poses.len()), (7, 7));
        assert_eq!(r.run_seconds, vec![r.seconds]);
        let errors: Vec<f64> = r
            .poses
            .iter()
            .zip(&w.w.observations)
            .map(|(p, o)| {
                assert_eq!(p.id, o.id);
                (Vector3::from(p.t) - Vector3::from(o.gt.t)).norm()
            })
            .collect();
        assert_eq!(r.t_error, median(errors));
        // The refinement moves every pose: the initial errors are 0.5–1.5 m.
        assert!(r.t_error < r.initial_t_error);
    }
}
